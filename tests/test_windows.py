"""The tuner in parallel time: the guard, the optimizer loop, the front's comparisons, the spec (cheap);
parallel windows equal the sequential truncated loss and gradient (slow: two CPU compiles)."""

import shutil

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pandas as pd
import pytest

from mjx_quadarm.control import laws as C
from mjx_quadarm.tune import front as F
from mjx_quadarm.tune import objective as T
from mjx_quadarm.tune.descent import optimize
from mjx_quadarm.tune.windows import Estimate, guarded_mean
from mjx_quadarm.sweep import spec as S

V = jax.tree_util.tree_map(np.asarray, __import__("mjx_quadarm.model.params", fromlist=["x"]).nominal_vehicle())
RAW = T.from_gains(T.project(C.mcg_gains(0.5), V), V)
REFERENCE_OPTIONS = {"xla_cpu_use_fusion_emitters": False} if jax.default_backend() == "cpu" else {}


def _grads(n, value=1.0):
    return jax.tree_util.tree_map(lambda x: jnp.full((n,) + jnp.shape(x), value, jnp.float32), RAW)


def test_guard_leaves_out_non_finite_windows_and_counts_them():
    losses = jnp.asarray([1.0, 3.0, jnp.nan, 5.0])
    terms = jnp.ones((4, 4)).at[3, 1].set(jnp.inf)
    grads = _grads(4)
    grads = grads._replace(kp_pos=grads.kp_pos.at[1, 0].set(jnp.nan))
    e = guarded_mean(losses, terms, grads)
    assert int(e.n_bad) == 3 and float(e.loss) == 1.0  # only window 0 is finite everywhere
    assert all(np.all(np.asarray(g) == 1.0) for g in jax.tree_util.tree_leaves(e.grads))
    none = guarded_mean(jnp.full(2, jnp.nan), jnp.ones((2, 4)), _grads(2))
    assert int(none.n_bad) == 2 and not np.isfinite(float(none.loss))


def test_optimizer_reanchors_on_schedule_and_moves_on_after_a_skip():
    anchored, calls = [], []

    def anchor(raw):
        anchored.append(len(calls))
        return len(anchored)

    def objective(raw, anchors):  # quadratic; the third evaluation is not finite
        calls.append(anchors)
        x = float(raw.k_coup)
        bad = len(calls) == 3
        g = jax.tree_util.tree_map(jnp.zeros_like, raw)._replace(k_coup=jnp.asarray(np.nan if bad else 2 * x))
        return Estimate(jnp.asarray(np.nan if bad else x * x), jnp.zeros(4), g, jnp.int32(0))

    raw0 = RAW._replace(k_coup=jnp.asarray(1.0))
    last, best, hist = optimize(objective, anchor, raw0, optax.sgd(0.1), n_steps=6, reanchor_every=4)
    assert len(hist) == 7 and [h["finite"] for h in hist].count(False) == 1
    # fresh at 0 and 4 (schedule), at 3 (after the skip at step 2) and at 6 (the last evaluation)
    assert [h["fresh"] for h in hist] == [True, False, False, True, True, False, True]
    assert len(anchored) == 4
    assert float(best.k_coup) == pytest.approx(float(last.k_coup))  # the loss only falls: best is the last
    assert float(last.k_coup) == pytest.approx(0.8 ** 5)  # x <- x - 0.1 * 2x, five updates: the skipped step moved nothing


def _quadratic_problem():
    """A loss whose gradient depends on the anchors (the reals at the last re-anchoring), as the
    windows' does, so a resume that lost its anchors, moments or step would not reproduce the run."""
    def anchor(raw):
        return jax.tree_util.tree_map(lambda x: 0.5 * x, raw)

    def objective(raw, anchors):
        x, a = raw.k_coup, anchors.k_coup
        loss = (x - 0.3) ** 2 + 0.1 * (x - a) ** 2 + 1e-3 * jnp.sin(7.0 * x)
        g = jax.tree_util.tree_map(jnp.zeros_like, raw)._replace(k_coup=jax.grad(
            lambda y: (y - 0.3) ** 2 + 0.1 * (y - a) ** 2 + 1e-3 * jnp.sin(7.0 * y))(x))
        return Estimate(loss, jnp.stack([loss, x, a, 0.0]), g, jnp.int32(0))

    return objective, anchor, RAW._replace(k_coup=jnp.asarray(0.9, jnp.float32))


@pytest.mark.parametrize("stop_after", [0, 3, 5, 8])
def test_a_stopped_optimizer_resumes_to_the_uninterrupted_run_bit_for_bit(tmp_path, stop_after):
    """Stopped from the log after step ``stop_after`` (what Ctrl-C or a kill leaves: the state saved
    after that step), a second call with the same checkpoint ends where one uninterrupted call does:
    the same reals and best reals to the bit and the same history; a checkpoint of another key is ignored."""
    from mjx_quadarm.tune.resume import Checkpoint

    objective, anchor, raw0 = _quadratic_problem()
    opt = lambda: optax.chain(optax.clip_by_global_norm(1.0), optax.adam(0.08))  # noqa: E731
    last, best, hist = optimize(objective, anchor, raw0, opt(), n_steps=8, reanchor_every=3)

    class Stop(Exception):
        pass

    def stop(rec):
        if rec["step"] == stop_after:
            raise Stop

    ck = Checkpoint(tmp_path / "w0.pkl", "hash:0")
    with pytest.raises(Stop):
        optimize(objective, anchor, raw0, opt(), n_steps=8, reanchor_every=3, log=stop, checkpoint=ck)
    assert ck.load()["next"] == stop_after + 1
    shutil.copy(tmp_path / "w0.pkl", tmp_path / "other.pkl")
    assert optimize(objective, anchor, raw0, opt(), 8, 3, checkpoint=Checkpoint(tmp_path / "other.pkl", "other:0"))[2][0][
        "step"] == 0  # another tuning's state is not taken
    last2, best2, hist2 = optimize(objective, anchor, raw0, opt(), n_steps=8, reanchor_every=3, checkpoint=ck)
    for a, b in zip(jax.tree_util.tree_leaves((last, best)), jax.tree_util.tree_leaves((last2, best2))):
        assert np.asarray(a).tobytes() == np.asarray(b).tobytes()
    drop = ("wall_s", "anchor_s")
    assert [{k: v for k, v in r.items() if k not in drop} for r in hist] == \
           [{k: v for k, v in r.items() if k not in drop} for r in hist2]
    assert float(hist[-1]["loss"]) < float(hist[0]["loss"])  # it does move


def test_optimizer_stops_after_two_skips_in_a_row():
    def objective(raw, anchors):
        g = jax.tree_util.tree_map(lambda x: jnp.full_like(x, jnp.nan), raw)
        return Estimate(jnp.asarray(np.nan), jnp.zeros(4), g, jnp.int32(4))

    _, best, hist = optimize(objective, lambda raw: 0, RAW, optax.sgd(0.1), n_steps=10)
    assert len(hist) == 2 and not any(h["finite"] for h in hist) and hist[0]["n_bad"] == 4
    assert best is RAW


def _rows(candidate, rms, swing, status=None):
    n = len(rms)
    return pd.DataFrame({"experiment": "e", "candidate": candidate, "scenario": "figure8", "m_p": 0.2, "l_p": 1.0,
                         "speed": 1.5, "seed": np.arange(n), "rms_error_m": rms, "max_swing_deg": swing,
                         "status": status or ["ok"] * n})


def test_paired_comparison_dominance_and_selection():
    base = _rows(F.TABLE4, [0.10, 0.20], [20.0, 30.0])
    better = _rows("w0", [0.09, 0.18], [18.0, 29.0])
    trade = _rows("w1", [0.05, 0.10], [30.0, 40.0])  # tracking bought with swing
    exits = _rows("w2", [0.05, 0.10], [10.0, 15.0], ["ok", "left_domain"])
    df = pd.concat([base, better, trade, exits], ignore_index=True)
    p = F.paired(df, F.TABLE4, "w0")
    assert p.n_pairs == 2 and p.dominates and p.rms_lower == 2 and p.swing_lower == 2
    assert not F.paired(df, F.TABLE4, "w1").dominates
    assert not F.paired(df, F.TABLE4, "w2").dominates  # lower means, but a new domain exit
    assert F.score(F.paired(df, F.TABLE4, "w2")) == -np.inf
    i, comps = F.select(df, ["w1", "w0", "w2"])
    assert i == 1 and len(comps) == 3


TUNE = """
[sweep]
name = "t"
[[experiment]]
name = "e"
scenario = "square"
controllers = ["mcg/coop", "tuned/coop"]
m_p = [0.24]
l_p = [1.15]
[tune]
{extra}
[[tune.train]]
scenario = "figure8"
points = [[0.24, 1.15, 1.5]]
"""


def test_tune_spec_gradient_reanchoring_and_front():
    t = S.parse(TUNE.format(extra='gradient = "forward"\nreanchor_every = 3\nfront = [1, 10]')).tune
    assert t.gradient == "forward" and t.reanchor_every == 3 and t.front == (1.0, 10.0)
    assert [w[1] for w in t.weightings] == [1.0, 10.0] and all(w[0] == t.weights[0] for w in t.weightings)
    d = S.parse(TUNE.format(extra="")).tune
    assert d.gradient == "reverse" and d.weightings == (d.weights,)
    assert d.batching == "auto" and "batching" not in d.normalized()  # auto keeps every tuning's hash
    assert S.parse(TUNE.format(extra='batching = "soa"')).tune.normalized()["batching"] == "soa"
    from mjx_quadarm.tune.windows import resolve_batching

    assert resolve_batching("auto", "gpu", "model") == "vmap" and resolve_batching("auto", "cpu", "model") == "vmap"
    assert resolve_batching("soa", "cpu", "model") == "soa"
    for extra, field in (('gradient = "sideways"', "tune.gradient"), ("reanchor_every = 0", "tune.reanchor_every"),
                         ("front = 3", "tune.front"), ("front = [1, -2]", "tune.front"),
                         ('batching = "simd"', "tune.batching")):
        with pytest.raises(S.SpecError, match=field):
            S.parse(TUNE.format(extra=extra))


def _compiled(program: str, f, *args):
    """``f`` compiled for ``args`` as the tuner compiles its ``program`` (``windows.compiler_options``);
    ``program="reference"``: a test's own reference, run once, compiled with XLA's loop emitters
    (about 20 % quicker to compile on the CPU, slower to run: what a program run once wants)."""
    from mjx_quadarm.tune.windows import compiler_options

    options = REFERENCE_OPTIONS if program == "reference" else compiler_options(jax.default_backend(), program)
    return jax.jit(f).lower(*args).compile(compiler_options=options)


@pytest.mark.slow  # two CPU compiles of the closed loop's gradient (on the model plant, the tuner's default)
def test_parallel_windows_equal_the_sequential_truncated_loss_and_gradient():
    """At the anchoring gains, all windows side by side give the sequential truncated loss and
    gradient (``tuning.make_window_loss``) of each vehicle, averaged (float32)."""
    from mjx_quadarm.loop import montecarlo as mc
    from mjx_quadarm.loop import scenarios as TR
    from mjx_quadarm.model.params import nominal_params
    from mjx_quadarm.tune.windows import Windows, make_fleet
    from mjx_quadarm.plant.registry import make_plant

    nom = nominal_params()
    f32 = lambda t: jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float32), t)  # noqa: E731
    ref, tmpl = f32(nom.vehicle), f32(T.project(C.mcg_gains(0.9), V))
    raw0 = f32(T.from_gains(tmpl, V))
    plant = make_plant("model")
    scen = TR.SCENARIOS.index("figure8")
    win = Windows(plant, "coop", 150, 50, 3, tmpl, ref, scenario=scen)
    sp = TR.make_params("figure8", 1.5)
    fleet = make_fleet(nom.vehicle, nom.actuator, [0.24, 0.4], [1.15, 0.8], [scen] * 2, [1.5] * 2,
                       [float(sp.accel)] * 2, [0, 1], 1, mc.Perturbation())
    w = jnp.asarray([10.0, 1.0, 0.01, 100.0])
    anchors = _compiled("anchors", win.anchors, raw0, fleet)(raw0, fleet)
    e = _compiled("reverse", win.reverse, raw0, w, fleet, anchors)(raw0, w, fleet, anchors)
    loss = T.make_window_loss(plant, "coop", "figure8", 50, 3, T.LossWeights(10.0, 1.0, 0.01, 100.0),
                              start_steps=150, param_model=ref)
    one = [(raw0,) + tuple(jax.tree_util.tree_map(lambda x: x[i], t) for t in (fleet.pp, fleet.model, fleet.sp))
           for i in range(2)]
    vg = _compiled("reference", jax.value_and_grad(lambda r, pp, m, s: loss(r, tmpl, pp, m, s), has_aux=True),
                   *one[0])
    seq = [vg(*args) for args in one]
    assert int(e.n_bad) == 0
    assert float(e.loss) == pytest.approx(np.mean([float(s[0][0]) for s in seq]), rel=1e-4)
    g_seq = np.concatenate([np.ravel(np.mean([np.asarray(a), np.asarray(b)], axis=0)) for a, b in
                            zip(jax.tree_util.tree_leaves(seq[0][1]), jax.tree_util.tree_leaves(seq[1][1]))])
    g_par = np.concatenate([np.ravel(np.asarray(x)) for x in jax.tree_util.tree_leaves(e.grads)])
    assert np.linalg.norm(g_par - g_seq) <= 1e-3 * np.linalg.norm(g_seq)
    # the element form's reverse mode (core.adjoint: one step's VJP in a reverse loop), here batched
    # by jax.vmap, is the same derivative of the same windows (float32: the same arithmetic in
    # another order; its element form against jax.vmap measured at 1.0e-6 in norm, NOTES.md)
    by_hand = _compiled("reverse", lambda r, a: win.reverse_by_adjoint(r, w, fleet, a, jax.vmap), raw0, anchors)
    e2 = by_hand(raw0, anchors)
    assert int(e2.n_bad) == 0 and float(e2.loss) == pytest.approx(float(e.loss), rel=1e-5)
    g_hand = np.concatenate([np.ravel(np.asarray(x)) for x in jax.tree_util.tree_leaves(e2.grads)])
    assert np.linalg.norm(g_hand - g_par) <= 1e-4 * np.linalg.norm(g_par)


@pytest.mark.slow  # two CPU compiles of the closed loop's gradient (on the model plant, the tuner's default)
def test_forward_mode_equals_reverse_mode_over_one_window_spanning_the_horizon():
    """With one window over the whole span, the truncation is gone: ``jacfwd`` over the span
    (``Windows.forward``) and reverse mode through the window (``Windows.reverse``) are the same
    derivative of the same loss (float32)."""
    from mjx_quadarm.loop import montecarlo as mc
    from mjx_quadarm.loop import scenarios as TR
    from mjx_quadarm.model.params import nominal_params
    from mjx_quadarm.tune.windows import Windows, make_fleet
    from mjx_quadarm.plant.registry import make_plant

    nom = nominal_params()
    f32 = lambda t: jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float32), t)  # noqa: E731
    ref, tmpl = f32(nom.vehicle), f32(T.project(C.mcg_gains(0.9), V))
    raw0 = f32(T.from_gains(tmpl, V))
    scen = TR.SCENARIOS.index("figure8")
    win = Windows(make_plant("model"), "coop", 150, 120, 1, tmpl, ref, scenario=scen)
    sp = TR.make_params("figure8", 1.5)
    fleet = make_fleet(nom.vehicle, nom.actuator, [0.24, 0.4], [1.15, 0.8], [scen] * 2, [1.5] * 2,
                       [float(sp.accel)] * 2, [0, 1], 1, mc.Perturbation())
    w = jnp.asarray([10.0, 1.0, 0.01, 100.0])
    anchors = _compiled("anchors", win.anchors, raw0, fleet)(raw0, fleet)
    rev = _compiled("reverse", win.reverse, raw0, w, fleet, anchors)(raw0, w, fleet, anchors)
    fwd = _compiled("forward", win.forward, raw0, w, fleet, anchors)(raw0, w, fleet, anchors)
    assert int(rev.n_bad) == int(fwd.n_bad) == 0
    assert float(fwd.loss) == pytest.approx(float(rev.loss), rel=1e-5)
    np.testing.assert_allclose(np.asarray(fwd.terms), np.asarray(rev.terms), rtol=1e-5)
    g_rev = np.concatenate([np.ravel(np.asarray(x)) for x in jax.tree_util.tree_leaves(rev.grads)])
    g_fwd = np.concatenate([np.ravel(np.asarray(x)) for x in jax.tree_util.tree_leaves(fwd.grads)])
    assert np.linalg.norm(g_fwd) > 0 and np.linalg.norm(g_fwd - g_rev) <= 1e-3 * np.linalg.norm(g_rev)
