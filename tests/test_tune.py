"""Tuning, part two: gains files, the [tune] spec section, the `tuned` controller in run and sweep, `quadarm tune`."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from mjx_quadarm import cli
from mjx_quadarm.control import gains_file
from mjx_quadarm.sweep.loading import load_inputs
from mjx_quadarm.sweep import engine, spec, store
from mjx_quadarm.sweep.plan import check_out_for, spec_hash
from mjx_quadarm.sweep.rows import expand
from mjx_quadarm.control import laws as C

ROOT = Path(__file__).resolve().parents[1]
NON_RESULT = set(store.EXCLUDE_FROM_EQUALITY) | {"chunk", "config_hash", "row", "controller"}

SPEC = """
[sweep]
name = "tt"
plant = "tendon"
seeds = 1
chunk_size = 4
[montecarlo]
sigma_mass = 0.05
sigma_inertia = 0.0
sigma_length = 0.0
[[experiment]]
name = "e"
scenario = "square"
controllers = ["mcg/coop", "tuned/coop"]
m_p = [0.24]
l_p = [1.15]
speed = [1.5]
horizon_s = 4.5
"""

TUNE = """
[tune]
mode = "coop"
steps = 2
front = [1.0, 10.0]
reanchor_every = 2
start_s = 0.5
horizon_s = 0.7
window_s = 0.1
seeds = 1
[tune.weights]
tracking = 10.0
swing = 1.0
[[tune.train]]
scenario = "figure8"
points = [[0.24, 1.15, 1.5]]
"""


def _write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


# ---------------------------------------------------------------------------------------------- gains files
def test_gains_file_round_trip(tmp_path):
    g = C.mcg_gains(0.7)._replace(kp_pos=np.array([3.5, 2.5, 6.0]))
    gains_file.write_gains(tmp_path / "g.toml", g, "arm", {"steps": 3, "note": "x"})
    back, mode = gains_file.read_gains(tmp_path / "g.toml")
    assert mode == "arm"
    for a, b in zip(back, g):
        np.testing.assert_allclose(np.asarray(a, float), np.asarray(b, float))


@pytest.mark.parametrize("edit,field", [
    (lambda t: t.replace("k_coup = 0.7", "k_coup = 1.5"), "gains.k_coup"),
    (lambda t: t.replace("kp_pos = [3.0, 3.0, 5.0]", "kp_pos = [3.0, -3.0, 5.0]"), "gains.kp_pos"),
    (lambda t: t.replace("kd_arm = [10.0, 10.0]", "kd_arm = [10.0]"), "gains.kd_arm"),
    (lambda t: t.replace("eps_wls = 0.001\n", ""), "gains.eps_wls"),
    (lambda t: t.replace('mode = "coop"', 'mode = "both"'), "gains.mode"),
    (lambda t: t.replace("[gains]", "[gains"), "malformed TOML"),
    (lambda t: t + "kp_foo = 1.0\n", "gains"),
])
def test_bad_gains_file_names_the_field(tmp_path, edit, field):
    p = gains_file.write_gains(tmp_path / "g.toml", C.mcg_gains(0.7), "coop")
    p.write_text(edit(p.read_text()))
    with pytest.raises(ValueError, match=field.replace("[", r"\[")):
        gains_file.read_gains(p)


# ---------------------------------------------------------------------------------------------- specs
def test_tune_section_defaults_and_hash():
    s = spec.parse(SPEC + TUNE)
    assert s.tune.plant == "model" and s.tune.n_windows == 2 and s.tune.base_seed == 1
    assert s.tune.weights == (10.0, 1.0, 0.0, 100.0)
    rows = expand(s)
    assert rows.loc[rows.controller == "tuned", "k_coup"].isna().all()  # known only once tuned
    other = spec.parse(SPEC + TUNE.replace("steps = 2", "steps = 3"))
    assert spec_hash(s) != spec_hash(other)


BAD = [
    ("tuned without gains", SPEC, "experiment.e.controllers"),
    ("window does not divide", SPEC + TUNE.replace("window_s = 0.1", "window_s = 0.15"), "tune.window_s"),
    ("horizon before start", SPEC + TUNE.replace("horizon_s = 0.7", "horizon_s = 0.4"), "tune.horizon_s"),
    ("unknown tune key", SPEC + TUNE.replace("steps = 2", "steps = 2\nepochs = 3"), "tune.epochs"),
    ("bad train point", SPEC + TUNE.replace("[[0.24, 1.15, 1.5]]", "[[-0.24, 1.15, 1.5]]"),
     "tune.train[0].points[0].m_p"),
    ("no train set", SPEC + TUNE.split("[[tune.train]]")[0], "tune.train"),
    ("init k_coup 1", SPEC + TUNE.replace('mode = "coop"', 'mode = "coop"\ninit_k_coup = 1.0'), "tune.init_k_coup"),
    ("gains and tune", SPEC.replace('chunk_size = 4', 'chunk_size = 4\ngains = "g.toml"') + TUNE, "sweep.gains"),
    ("missing gains file", SPEC.replace('chunk_size = 4', 'chunk_size = 4\ngains = "nope.toml"'), "sweep.gains"),
    ("tuned without mode", SPEC.replace('"tuned/coop"', '"tuned"') + TUNE, "experiment.e.controllers[1]"),
]


@pytest.mark.parametrize("label,text,field", BAD, ids=[b[0] for b in BAD])
def test_invalid_tune_spec_exits_2_naming_the_field(tmp_path, capsys, label, text, field):
    for cmd in ("sweep", "tune"):
        rc = cli.main([cmd, str(_write(tmp_path, text)), "--out", str(tmp_path / "out")])
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2
        assert len(err) == 1 and err[0].startswith("quadarm: error: ") and field in err[0], err
    assert not (tmp_path / "out" / "tuning").exists()


def test_run_tuned_needs_a_gains_file_and_pd_refuses_one(tmp_path, capsys):
    base = ["run", "--scenario", "figure8", "--mass", "0.24", "--length", "1.15", "--out", str(tmp_path / "r")]
    assert cli.main(base + ["--controller", "tuned"]) == 2
    assert "gains:" in capsys.readouterr().err
    p = gains_file.write_gains(tmp_path / "g.toml", C.mcg_gains(), "coop")
    assert cli.main(base + ["--controller", "pd", "--gains", str(p)]) == 2
    assert "gains:" in capsys.readouterr().err


@pytest.mark.slow  # compiles its own program: over a minute on 2 cores (CI's budget)
# ---------------------------------------------------------------------------------------------- sweeps
def test_tuned_rows_with_table4_gains_equal_the_mcg_rows(tmp_path):
    """The `tuned` variant is the mcg law with the file's gains: Table 4's give the mcg rows bit for bit;
    other gains give other rows, and the rows carry the file's k_coup.

    Bit for bit holds for a row in the same lane of the same program: XLA's CPU code is
    vectorized across the batch, so two identical rows side by side in one batch differ in their
    last bits (tests/row_tolerance.py). Each row therefore flies alone (batch 1, one program)."""
    gains_file.write_gains(tmp_path / "t4.toml", C.mcg_gains(1.0), "coop")
    alone = lambda c: SPEC.replace('controllers = ["mcg/coop", "tuned/coop"]', f'controllers = ["{c}"]')  # noqa: E731
    s_m = spec.load(_write(tmp_path, alone("mcg/coop"), "m.toml"))
    s = spec.load(_write(tmp_path, alone("tuned/coop").replace("chunk_size = 4", 'chunk_size = 4\ngains = "t4.toml"')))
    m = engine.sweep(s_m, tmp_path / "m", progress=False).rows
    res = engine.sweep(s, tmp_path / "a", progress=False)
    t = res.rows
    assert res.n_programs == 0  # the mcg row's program, reused: the same arithmetic
    assert len(m) == len(t) == 1 and t["k_coup"].iloc[0] == 1.0
    cols = [c for c in t.columns if c not in NON_RESULT | {"controller"}]
    pd.testing.assert_frame_equal(m[cols].reset_index(drop=True), t[cols].reset_index(drop=True))

    gains_file.write_gains(tmp_path / "other.toml", C.mcg_gains(0.4)._replace(kp_pos=np.array([4.0, 4.0, 6.0])), "coop")
    s2 = spec.load(_write(tmp_path, alone("tuned/coop").replace("chunk_size = 4", 'chunk_size = 4\ngains = "other.toml"'),
                          "s2.toml"))
    assert spec_hash(load_inputs(s2)) != spec_hash(load_inputs(s))  # the gains are part of the config
    t2 = engine.sweep(s2, tmp_path / "b", progress=False).rows.query("controller == 'tuned'")
    assert t2["k_coup"].iloc[0] == pytest.approx(0.4)
    assert t2["rms_error_m"].iloc[0] != t["rms_error_m"].iloc[0]


@pytest.mark.slow
def test_quadarm_tune_end_to_end_and_reuse(tmp_path, capsys):
    """`quadarm tune` on a tiny spec: gains, history, held-out loss, report; a rerun retunes nothing;
    the gains file runs in `quadarm run`; a sweep of the same spec with [tune] adds `tuned` rows."""
    p = _write(tmp_path, SPEC + TUNE)
    out = tmp_path / "out"
    assert cli.main(["tune", str(p), "--out", str(out), "--no-progress"]) == 0
    hist = pd.read_parquet(out / "tuning" / "history.parquet")
    assert len(hist) == 2 * 3 and hist["finite"].all() and np.isfinite(hist["grad_norm"]).all()
    assert set(hist["swing_weight"]) == {1.0, 10.0} and (hist["n_bad"] == 0).all()
    assert (out / "tuning" / "front" / "w0.toml").exists() and (out / "tuning" / "front" / "w1.toml").exists()
    assert len(pd.read_parquet(out / "tuning" / "validation.parquet")["candidate"].unique()) == 3
    held = pd.read_parquet(out / "tuning" / "heldout_front.parquet")
    assert {"pd", "table4", "table4_k0", "w0", "w1"} <= set(held["candidate"])
    assert np.isfinite(held["rms_error_m"]).all()
    report = (out / "TUNING.md").read_text()
    assert "Time per optimizer step" in report and "The front" in report and "Held-out" in report
    assert (out / "tuning" / "pareto.png").exists()
    gains, mode = gains_file.read_gains(out / "tuning" / "gains.toml")
    from mjx_quadarm.tune.objective import violations
    from mjx_quadarm.model.params import nominal_vehicle

    assert mode == "coop" and all(v <= 1e-6 for v in violations(gains, nominal_vehicle()).values())
    stamp = (out / "tuning" / "tune.json").stat().st_mtime_ns
    capsys.readouterr()
    assert cli.main(["tune", str(p), "--out", str(out), "--no-progress"]) == 0
    assert "reused the tuning" in capsys.readouterr().out
    assert (out / "tuning" / "tune.json").stat().st_mtime_ns == stamp
    assert cli.main(["run", "--scenario", "square", "--controller", "tuned", "--gains",
                     str(out / "tuning" / "gains.toml"), "--mass", "0.24", "--length", "1.15", "--speed", "1.5",
                     "--horizon", "4.5",
                     "--out", str(tmp_path / "run"), "--no-plot"]) == 0
    row = pd.read_parquet(tmp_path / "run" / "metrics.parquet").iloc[0]
    assert row["controller"] == "tuned" and row["k_coup"] == pytest.approx(gains.k_coup)
    rows = store.load_rows(out)
    assert row["rms_error_m"] == pytest.approx(rows.query("controller == 'tuned'")["rms_error_m"].iloc[0], rel=0.2)


def test_sweep_loads_a_finished_tuning_even_when_every_chunk_file_exists(tmp_path, monkeypatch):
    """A chunk file can exist and still be bad: the store's check (not the file's existence) says the
    chunk is missing, so the sweep tunes first (its rows need the tuned gains); a finished tuning
    under out/tuning is loaded whenever it is there."""
    from mjx_quadarm import commands
    from mjx_quadarm.tune import run as tuner
    from mjx_quadarm.sweep.plan import plan_chunks

    s = spec.load(_write(tmp_path, SPEC + TUNE))
    out = tmp_path / "out"
    check_out_for(s, out)  # the manifest, as a first sweep writes it
    (out / "rows").mkdir(parents=True)
    for c in plan_chunks(expand(s), s.chunk_size):
        store.chunk_path(out, c.index).write_bytes(b"")  # present, not valid
    tuned, swept = [], []
    monkeypatch.setattr(tuner, "tune", lambda job, o, progress, validate: tuned.append(o) or type("R", (), {"gains": "G"}))
    monkeypatch.setattr(engine, "sweep", lambda sp, o, **kw: swept.append(sp.tuned_gains))
    commands.sweep(s, out, progress=False)
    assert len(tuned) == 1 and swept == ["G"]  # bad files are missing chunks: tuned first
    assert list((out / "rows" / "_bad").iterdir())  # and moved aside by the check
    (out / tuner.TUNING_DIR).mkdir()
    (out / tuner.TUNING_DIR / "tune.json").write_text("{}")
    commands.sweep(s, out, progress=False)
    assert len(tuned) == 2 and swept[-1] == "G"
