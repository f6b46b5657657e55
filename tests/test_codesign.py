"""The co-design study: its spec's bounds and errors, the held-out spec it writes, the update's
algebra (cheap); its gradient against central differences on a small case in float64 (slow: one
mode's two programs)."""

import tomllib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_quadarm.core.errors import SpecError
from mjx_quadarm.sweep import codesign_spec as S
from mjx_quadarm.tune import codesign as C

SPEC = "sweeps/codesign.toml"


def _text(**changes) -> str:
    text = open(SPEC).read()
    for old, new in changes.items():
        assert old in text, old
        text = text.replace(old, new)
    return text


def test_the_shipped_specs_parse_and_their_held_out_sweeps_too():
    for path in (SPEC, "sweeps/codesign_cmaes.toml"):
        study = S.load_study(path)
        cs = study.codesign
        assert cs.n_windows * cs.window_s == pytest.approx(cs.horizon_s - cs.start_s)
        designs = [("s0", 0.07, 0.5, {"coop": "/tmp/c.toml", "uav": "/tmp/u.toml"}), ("s1", 0.05, 0.3, {"uav": "/u1.toml"})]
        spec = S.parse_sweep(S.heldout_spec_text(study, designs), path)
        tables = [n for n, _ in S.heldout_tables(study)]
        assert [e.name for e in spec.experiments] == [S.heldout_name(t, d, m) for d, _, _, g in designs for m in g
                                                     for t in tables]
        assert spec.plant == study.sweep_table["plant"] and not spec.has_tuned  # every experiment has its own gains
        for e in spec.experiments:
            _, d_name, mode = e.name.rsplit("-", 2)
            ((c, m),) = e.controllers
            assert c == "tuned" and m.value == mode and e.gains_path == dict(designs[int(d_name[1])][3])[mode].__str__()
            (d,) = e.designs
            assert d.l2 == designs[int(d_name[1])][1] and d.m2 == pytest.approx(S.same_section_m2(d.l2))


def test_the_thrust_bound_on_link_2_is_where_thrust_over_weight_meets_its_minimum():
    from mjx_quadarm.tune.codesign_run import thrust_weight

    cs = S.load_study(SPEC).codesign
    lim = S.l2_thrust_limit(cs)
    heaviest = max(p[0] for p in cs.points)
    assert thrust_weight(S.same_section_m2(lim), heaviest) == pytest.approx(cs.thrust_weight_min, rel=1e-12)
    assert thrust_weight(S.same_section_m2(0.9 * lim), heaviest) > cs.thrust_weight_min
    assert S.effective_bounds(cs)["l2"] == (cs.bound("l2")[0], min(cs.bound("l2")[1], lim))


@pytest.mark.parametrize("old,new,field", [
    ('parameters = ["l2",', 'parameters = ["l3", "l2",', "codesign.parameters"),
    ("l2 = [0.03, 0.20]", "l2 = [0.2, 0.03]", "codesign.bounds.l2"),
    ("alpha2_max = [0.1, 1.0]", "alpha2_max = [0.1, 1.2]", "codesign.bounds.alpha2_max"),
    ("thrust_weight_min = 1.3", "thrust_weight_min = 1.6", "codesign.thrust_weight_min"),
    ("[[0.0589, 0.2, 0.4],", "[[0.0589, 0.2, 0.05],", "codesign.starts[0]"),
    ('name = "table7"\n', 'name = "table7"\ncontrollers = ["pd"]\n', "codesign.heldout[0].controllers"),
    ("window_s = 2.0", "window_s = 3.0", "codesign.window_s"),
    ("steps = 20", "steps = 0", "codesign.steps"),
    ("steps = 20", 'steps = 20\nbatching = "simd"', "codesign.batching"),
    ("[sweep]                   # the held-out sweeps", "[sweep]\ngains = 'x.toml'", "sweep.gains"),
    ('scenario = "accel_brake"', 'scenario = "loop"', "codesign.heldout[2].scenario"),
])
def test_bad_input_is_one_error_naming_the_field(old, new, field):
    with pytest.raises(SpecError, match=f"^{field.replace('[', '.').replace(']', '.')}"):
        S.load_study(SPEC, _text(**{old: new}))


def test_toml_writer_round_trips_the_tables_a_held_out_spec_holds():
    doc = {"sweep": {"name": "x", "seeds": 3, "ok": True, "gains": "/a/b.toml"},
           "montecarlo": {"sigma_mass": 0.05, "noise": {"position_m": 0.002}},
           "experiment": [{"name": "a", "points": [[0.24, 1.15, 1.5]], "l2": [0.06]}, {"name": "b", "m_p": [0.1]}]}
    assert tomllib.loads(S.to_toml(doc)) == doc


def _theta(v):
    one = jnp.zeros(())
    tp = C.TunableParams(*([jnp.zeros(3)] * 4 + [jnp.zeros(2)] * 4 + [one]))
    t = C.Theta(C.DesignReals(one, one, one), tp, C.ArmReals(one, one, one, jnp.zeros(2), jnp.zeros(2)), tp)
    return jax.tree_util.tree_map(lambda x: np.full(np.shape(x), v, float), t)


def test_each_start_s_design_descends_the_ratio_and_each_mode_its_own_loss():
    # lanes: start 0 coop, start 0 uav, start 1 coop, start 1 uav, one window each; rows (own gains, design)
    lanes = C.Lanes(np.array([0, 0, 1, 1]), np.array([True, False, True, False]), *([np.zeros(4)] * 3), None)
    rows = [(1.0, 1.0), (2.0, -3.0), (4.0, 4.0), (5.0, -6.0)]
    grads = jax.tree_util.tree_map(lambda *xs: np.stack(xs), *[
        jax.tree_util.tree_map(lambda a, b: np.stack([a, b]), _theta(r0), _theta(r1)) for r0, r1 in rows])
    values = np.ones((4, 2))
    d, n_bad = C.reduce(values, grads, lanes, 2, 1)
    assert d.design.l2.tolist() == [1.0 - 3.0, 4.0 - 6.0]  # d/d design of L_coop - log S_uav (its row is minus)
    assert d.coop.k_coup.tolist() == [1.0, 4.0] and d.arm.k_arm.tolist() == [1.0, 4.0]
    assert d.uav.k_coup.tolist() == [2.0, 5.0] and n_bad.tolist() == [0, 0]
    values[3, 0] = np.nan  # start 1's uav window is left out: its mode has no finite window
    d, n_bad = C.reduce(values, grads, lanes, 2, 1)
    assert n_bad.tolist() == [0, 1] and np.isnan(d.uav.k_coup[1]) and d.coop.k_coup[1] == 4.0
    m = C.free_mask(_theta(0.0), ("l2", "k_coup", "arm"))
    assert float(m.design.l2) == 1 and float(m.design.tau_arm_max) == 0 and float(m.coop.k_coup) == 1
    assert not np.any(m.coop.kp_pos) and np.all(m.arm.kp_hold == 1) and float(m.uav.k_coup) == 1
    frozen = C.free_mask(_theta(0.0), S.PARAMETERS, design_free=False)
    assert not any(np.any(x) for x in frozen.design) and np.all(frozen.uav.kp_pos == 1)


@pytest.mark.parametrize("edit, field", [('method = "lbfgs"', "codesign.method"), ("population = 2", "codesign.population"),
                                         ("sigma = 0", "codesign.sigma")])
def test_a_bad_search_is_one_line_naming_the_field(tmp_path, capsys, edit, field):
    from mjx_quadarm import cli

    p = tmp_path / "c.toml"
    p.write_text(_text(**{"[codesign]\n": f"[codesign]\n{edit}\n"}))
    assert cli.main(["codesign", str(p), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert field in err and "\n" not in err and "Traceback" not in err


def test_the_default_method_leaves_the_study_hash_as_it_was():
    from mjx_quadarm.tune import codesign_run as R

    def h(text):
        st = S.load_study(SPEC, text)
        return R.study_hash(st, R._perturbation(st))

    plain = _text()
    assert "method" not in S.load_study(SPEC, plain).codesign.normalized()
    assert h(plain) == h(_text(**{"[codesign]\n": '[codesign]\nmethod = "adam"\n'}))
    assert h(plain) != h(_text(**{"[codesign]\n": '[codesign]\nmethod = "cmaes"\n'}))


def test_box_inverts_inside_its_bounds():
    v = np.array([0.031, 0.0589, 0.19])
    np.testing.assert_allclose(np.asarray(C.box(jnp.asarray(C.box_inv(v, 0.03, 0.2)), 0.03, 0.2)), v, rtol=1e-6)


def _small() -> str:
    """The shipped study cut to one start, one vehicle per mode, two windows of 0.3 s, 3 steps and
    one held-out point flown 0.5 s into its evaluation window on 2 seeds: the slow tests' study,
    whose two programs both tests share (``codesign_run.make_programs`` compiles once a process)."""
    text = _text(**{"points = [[0.24, 1.15, 1.5], [0.32, 1.40, 1.25]]": "points = [[0.24, 1.15, 1.5]]",
                    "seeds = 2                 #": "seeds = 1 #", "start_s = 4.0": "start_s = 0.5",
                    "horizon_s = 12.0": "horizon_s = 1.1", "window_s = 2.0": "window_s = 0.3",
                    "steps = 20": "steps = 3", "gains_only = true": "gains_only = false",
                    "[[0.0589, 0.2, 0.4], [0.075, 0.8, 0.8]]": "[[0.0589, 0.12, 0.4]]", "seeds = 32\n": "seeds = 2\n"})
    return text[:text.index("[[codesign.heldout]]")] + (
        '[[codesign.heldout]]\nname = "table7"\nscenario = "figure8"\npoints = [[0.24, 1.15, 1.5]]\nhorizon_s = 6.5\n')


@pytest.mark.slow  # two float64 CPU compiles of the closed loop's rollouts and gradients
def test_gradient_matches_central_differences_on_a_small_case(x64):
    """One start, one vehicle per mode, two windows: each lane's autodiff gradients (its mode's
    loss; coop's loss and minus uav's log soft peak for the design) in the design, the arm
    channel's and both platform channels' reals, against central differences of the objective they
    differentiate (the windows from their anchors, coefficients held; float64)."""
    from mjx_quadarm.tune import codesign_run as R

    study = S.load_study(SPEC, _small())
    pr = R.make_programs(study, jnp.float64)
    theta = pr.theta()
    assert list(np.asarray(pr.lanes.coop)) == [True, False] and pr.codesign.n_windows == 2
    a = pr.anchors(theta, pr.lanes)
    values, grads = jax.device_get(pr.gradients(theta, pr.lanes, a.carries, a.coefs))
    # the windows partition the span: their mean linearized losses are the coefficients times its means
    np.testing.assert_allclose(values.reshape(2, 2, 2).mean(axis=1),
                               np.einsum("lkt,lt->lk", np.asarray(a.coefs), np.asarray(a.means)), rtol=1e-9)

    def windowed(th):
        return np.asarray(jax.device_get(pr.gradients(th, pr.lanes, a.carries, a.coefs)[0]))

    checked = 0
    for path, idx in ((("design", "l2"), None), (("design", "tau_arm_max"), None), (("design", "alpha2_max"), None),
                      (("arm", "arm_damping"), None), (("arm", "kd_hold"), 1), (("coop", "swing_damping"), 0),
                      (("uav", "swing_damping"), 0), (("uav", "k_coup"), None)):
        h = 1e-6
        fd = (windowed(R._shifted(theta, path, idx, h, 0)) - windowed(R._shifted(theta, path, idx, -h, 0))) / (2 * h)
        ad = np.array([[R._get(jax.tree_util.tree_map(lambda x: x[w, k], grads), path, idx) for k in range(2)]
                       for w in range(4)])
        assert np.allclose(ad, fd, rtol=1e-5, atol=1e-7 * max(1e-3, np.abs(fd).max())), (path, ad, fd)
        checked += int(np.abs(fd).max() > 1e-6)
    assert checked >= 5  # most of the checked reals move the losses in this case
    d, n_bad = C.reduce(values, grads, pr.lanes, 1, 2)
    assert n_bad.tolist() == [0]
    assert float(d.design.l2[0]) == pytest.approx(grads.design.l2[0:2, 1].mean() + grads.design.l2[2:4, 1].mean())
    assert float(d.uav.k_coup[0]) == pytest.approx(grads.uav.k_coup[2:4, 0].mean())
    assert float(d.coop.k_coup[0]) == pytest.approx(grads.coop.k_coup[0:2, 0].mean())
    # the element form's reverse mode (core.adjoint: a step's VJP in a reverse loop), batched by
    # jax.vmap here (its element form is tests/test_soa_derivatives.py's and test_adjoint.py's), is
    # the same derivative
    v2, g2 = jax.device_get(jax.jit(lambda th, c, k: pr.codesign.gradients_by_adjoint(th, pr.lanes, c, k, jax.vmap))(
        theta, a.carries, a.coefs))
    np.testing.assert_allclose(v2, values, rtol=1e-9)
    for x, y in zip(jax.tree_util.tree_leaves(g2), jax.tree_util.tree_leaves(grads)):
        np.testing.assert_allclose(x, y, rtol=1e-6, atol=1e-9 * max(1.0, float(np.abs(y).max())))


def test_an_experiment_s_own_gains_fly_its_tuned_rows(tmp_path):
    """Held-out sweeps give each experiment its own gains (``[[experiment]] gains``): its tuned rows
    carry them (and their k_coup), the hash holds them, and rows without tuned rows refuse the key."""
    from mjx_quadarm.control import laws
    from mjx_quadarm.control.gains_file import write_gains
    from mjx_quadarm.sweep import program as P
    from mjx_quadarm.sweep.loading import load_inputs
    from mjx_quadarm.sweep.plan import spec_hash
    from mjx_quadarm.sweep.rows import expand
    from mjx_quadarm.sweep.spec import parse

    for name, k in (("a", 0.3), ("b", 0.7)):
        write_gains(tmp_path / f"{name}.toml", laws.mcg_gains(k), "coop")
    text = f"""
[sweep]
seeds = 1
[[experiment]]
name = "a"
scenario = "figure8"
controllers = ["tuned/coop", "pd"]
gains = "{tmp_path / 'a.toml'}"
[[experiment]]
name = "b"
scenario = "figure8"
controllers = ["tuned/coop"]
gains = "{tmp_path / 'b.toml'}"
"""
    spec = load_inputs(parse(text))
    rows = expand(spec)
    assert rows.loc[rows["controller"] == "tuned", "k_coup"].tolist() == pytest.approx([0.3, 0.7])
    inp = P.row_inputs(rows, experiment_gains=spec.experiment_gains)
    assert np.asarray(inp.row.gains["mcg"].k_coup).tolist() == pytest.approx([0.3, 0.0, 0.7])  # pd rows: defaults at 0
    write_gains(tmp_path / "b.toml", laws.mcg_gains(0.6), "coop")
    assert spec_hash(load_inputs(parse(text))) != spec_hash(spec)
    with pytest.raises(SpecError, match=r"^experiment\.c\.gains"):
        parse(text + f'[[experiment]]\nname = "c"\nscenario = "step"\ncontrollers = ["pd"]\ngains = "x.toml"\n')
    with pytest.raises(SpecError, match=r"^experiment\.a\.controllers"):  # tuned rows without any gains
        parse(text.replace(f"gains = \"{tmp_path / 'a.toml'}\"", ""))


@pytest.mark.slow  # the small study end to end: its two float64 programs (shared) and a held-out tendon sweep
def test_a_small_study_trains_checks_its_gradient_holds_out_and_reports(x64, tmp_path):
    import pandas as pd

    from mjx_quadarm.analysis.codesign import heldout_cells
    from mjx_quadarm.sweep.store import load_rows
    from mjx_quadarm.tune import codesign_run as R

    study = S.load_study(SPEC, _small())
    out = tmp_path / "cd"
    info = R.run_study(study, out, progress=False, dtype=jnp.float64)
    from mjx_quadarm.analysis.codesign import write_codesign_report

    report = write_codesign_report(out).read_text()
    hist = pd.read_parquet(out / "training.parquet")
    assert hist["step"].tolist() == [0, 1, 2, 3] and set(hist["start"]) == {"s0"}
    # the objective is not one function both sides descend (uav's gains lower log S_uav, which raises it)
    lo, hi = S.effective_bounds(study.codesign)["l2"]
    assert np.isfinite(hist["objective"]).all() and hist["l2"].between(lo, hi).all() and hist["l2"].nunique() == 4
    check = pd.read_parquet(out / "gradcheck.parquet")
    moving = check[check["autodiff"].abs() > 1e-6]
    assert len(moving) >= 4 and (moving["rel_diff_windowed"] < 1e-3).all(), check
    rows = load_rows(out / R.HELDOUT_DIR)
    assert len(rows) == 2 * 2 and set(rows["controller"]) == {"tuned"} and (rows["status"] != "diverged").all()
    designs = pd.read_parquet(out / "designs.parquet")
    assert rows["l2"].unique().tolist() == pytest.approx([float(designs["l2"].iloc[0])])
    cells = heldout_cells(out, designs)
    assert cells["pairs"].tolist() == ["2/2"] and np.isfinite(cells["reduction_pct"]).all()
    assert "## What the paper's claims need: the most a cooperative arm can do" in report and "gradcheck" not in report
    assert R.run_study(study, out, progress=False, dtype=jnp.float64) == info  # a finished study is reused
    with pytest.raises(SpecError, match="^out: .* another co-design study"):
        R.run_study(S.load_study(SPEC, _small().replace("steps = 3", "steps = 2")), out, progress=False)
    # the same study searched by CMA-ES (tune.codesign_search): the same outputs, no gradient check
    cma = S.load_study(SPEC, _small().replace("[codesign]\n", '[codesign]\nmethod = "cmaes"\npopulation = 4\n', 1))
    out2 = tmp_path / "cma"
    info2 = R.run_study(cma, out2, progress=False)
    assert info2["method"] == "cmaes" and info2["population"] == 4 and info2["rollouts"] == 4 * 5 * 2
    hist = pd.read_parquet(out2 / "training.parquet")
    assert hist["step"].tolist() == [0, 1, 2, 3] and hist["member"].between(0, 4).all()
    assert (hist["loss"] == hist["objective"]).all()
    d2 = pd.read_parquet(out2 / "designs.parquet").iloc[0]
    best = hist[hist["feasible"]].loc[hist[hist["feasible"]]["objective"].idxmin()] if hist["feasible"].any() else \
        hist.loc[hist["objective"].idxmin()]
    assert d2["l2"] == pytest.approx(best["l2"], rel=1e-5) and d2["objective"] == best["objective"]
    assert hist["best_loss"].iloc[-1] == pytest.approx(best["objective"])  # the search's best is the design's row
    assert not (out2 / "gradcheck.parquet").exists() and not list(out2.glob("*.ckpt"))
    rows = load_rows(out2 / R.HELDOUT_DIR)
    assert len(rows) == 2 * 2 and rows["l2"].unique().tolist() == pytest.approx([float(d2["l2"])])
    report = write_codesign_report(out2).read_text()
    assert "Searched by CMA-ES" in report and "Gradient check" not in report
