"""Fault injection: a sweep killed (SIGKILL) at random moments, then resumed, ends with exactly the
rows of a run that was never interrupted, and ``pandas.read_parquet(DIR/rows)`` works after every
kill; SIGINT while compiling exits 130 with the resume message, never a segfault.

The CI-sized kill loop runs the real command line, commands, folder lock, manifest, chunk plan,
stale-temporary cleanup, chunk checks and atomic writes in child processes, with the compiled
program replaced by a stand-in (``_FAKE``: a short sleep for "compiling", deterministic rows per
chunk, a write that pauses between its temporary and the rename, so kills land during writes
too). The physics is not what can break here, and a real program costs a minute to compile on 2
cores; the ``slow`` variant kills the real program.
"""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

SPEC = """
[sweep]
name = "faults"
plant = "tendon"
seeds = 2
chunk_size = 2
[montecarlo]
sigma_mass = 0.05
sigma_inertia = 0.0
sigma_length = 0.0
[[experiment]]
name = "e"
scenario = "square"
controllers = ["pd", "mcg/coop"]
m_p = [0.10, 0.24, 0.50]
l_p = [1.15]
speed = [1.5]
horizon_s = 4.05
"""

# SPEC's sweep with tuned rows, tuned first ([tune]: 12 Adam steps of one weighting, re-anchored every 3)
TUNE_SPEC = SPEC.replace('controllers = ["pd", "mcg/coop"]', 'controllers = ["pd", "tuned/coop"]') + """
[tune]
mode = "coop"
steps = 12
reanchor_every = 3
start_s = 0.5
horizon_s = 0.7
window_s = 0.1
seeds = 1
[[tune.train]]
scenario = "figure8"
points = [[0.24, 1.15, 1.5]]
"""

# The child: the real CLI with the compiled program replaced (see the module docstring).
_FAKE = r"""
import os, sys, time
import pandas as pd
from mjx_quadarm import cli
from mjx_quadarm.sweep import engine, program, store

def compile_program(plant, spec, sample, devices, batch, budget):
    time.sleep(0.5)  # "compiling"
    return program.Compiled(None, None, batch, None, None, 0, 0.5, True)

def run_chunk(comp, rows, spec, prov, out, chunk):
    time.sleep(float(os.environ.get("QUADARM_FAKE_CHUNK_S", "0.2")))  # "simulating"
    df = rows.drop(columns=["window_start_s"]).reset_index(drop=True)
    df["rms_error_m"] = 0.01 * df["m_p"] + 1e-3 * df["seed"] + 1e-4 * df["row"]
    df["max_swing_deg"] = 10.0 * df["m_p"]
    df["status"] = "ok"
    df["config_hash"] = prov["config_hash"]
    df["chunk"] = chunk.index
    store.write_chunk(df, store.chunk_path(out, chunk.index))
    return int(rows["n_steps"].sum())

real_replace = os.replace
def slow_replace(src, dst):  # a window between the temporary and the rename, for kills to land in
    if str(src).endswith(".tmp") and "chunk-" in str(src):
        time.sleep(0.3)
    return real_replace(src, dst)

def compile_objective(obj, gradient, precision=None):  # the tuner's objective: a quadratic bowl, a pause a call
    import jax, jax.numpy as jnp, numpy as np
    from mjx_quadarm.tune.windows import Estimate
    pause = float(os.environ.get("QUADARM_FAKE_STEP_S", "0.15"))
    tm = jax.tree_util.tree_map
    target = tm(lambda x: np.asarray(x, np.float32) + np.float32(0.3), obj.raw0)
    def anchor(raw, fleet):
        time.sleep(pause)
        return np.float32(0.01) * sum(np.sum(np.asarray(x)) for x in jax.tree_util.tree_leaves(raw))
    def estimate(raw, w, fleet, anchors):
        time.sleep(pause)
        d = tm(lambda a, b: np.asarray(a, np.float32) - b, raw, target)
        loss = np.float32(w[0]) * sum(np.sum(x * x) for x in jax.tree_util.tree_leaves(d)) + np.float32(anchors)
        return Estimate(loss, np.zeros(4, np.float32), tm(lambda x: np.float32(2 * w[0]) * x, d), np.int32(0))
    time.sleep(0.5)  # "compiling"
    return anchor, estimate, 0.5

from mjx_quadarm.tune import run as tuner
tuner.compile_objective = compile_objective
program.compile_program = compile_program
program.plant_for = lambda spec: None
engine._run_chunk = run_chunk
store.os.replace = slow_replace
sys.exit(cli.main(sys.argv[1:]))
"""


def _child(args, fake=True, **popen):
    env = dict(os.environ, QUADARM_CACHE_DIR=os.environ.get("QUADARM_TEST_CACHE", ""))
    cmd = [sys.executable, "-c", _FAKE, *args] if fake else [sys.executable, "-m", "mjx_quadarm.cli", *args]
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **popen)


def _rows(out: Path) -> pd.DataFrame:
    df = pd.read_parquet(out / "rows")  # the README's reader, on the folder itself
    return df.sort_values("row").reset_index(drop=True)


def _results(df: pd.DataFrame) -> pd.DataFrame:
    drop = {"wall_time_s", "chunk_wall_time_s", "git_commit"}
    return df[[c for c in df.columns if c not in drop]]


def _n_chunks(rows_dir: Path) -> int:
    """Chunk files written so far (a temporary is not one)."""
    return len(list(rows_dir.glob("chunk-*.parquet")))


def _timed_run(args, fake, rows_dir: Path) -> tuple[float, float]:
    """A clean run to the end: (seconds to its first chunk file, seconds in all)."""
    t0 = time.perf_counter()
    p = _child(args, fake)
    t_first = None
    while True:
        try:
            _, err = p.communicate(timeout=0.02)
            break
        except subprocess.TimeoutExpired:
            if t_first is None and _n_chunks(rows_dir):
                t_first = time.perf_counter() - t0
    t_run = time.perf_counter() - t0
    assert p.returncode == 0, err
    return (t_run if t_first is None else t_first), t_run


def _kill_loop(tmp_path, fake: bool, iterations: int, window_s: tuple = (0.05, 0.9)):
    """``iterations`` runs, each SIGKILLed after a random fraction (``window_s``) of the time that run
    would take to the end (start-up, compiling, chunks and writes alike), then one run to the end.

    A resumed run has only the chunks left to do: its length is the start-up plus its share of the
    chunks, both measured on this machine by a clean run with the compile cache warm. (Drawing the
    kills over a whole clean run instead let late runs finish before their kill: 4 of 10 killed on a
    2-core AMD EPYC.)"""
    spec = tmp_path / "s.toml"
    spec.write_text(SPEC)
    ref = tmp_path / "ref"
    p = _child(["sweep", str(spec), "--out", str(ref), "--no-progress"], fake)
    _, err = p.communicate(timeout=1200)
    assert p.returncode == 0, err
    warm = tmp_path / "warm"  # a second clean run, with the compile cache warm, times a resumed run
    t_first, t_run = _timed_run(["sweep", str(spec), "--out", str(warm), "--no-progress"], fake, warm / "rows")
    n_chunks = _n_chunks(warm / "rows")
    t_chunks = (t_run - t_first) * n_chunks / max(n_chunks - 1, 1)  # every chunk, the first included
    t_start = max(t_run - t_chunks, 0.1 * t_run)  # start-up and the cached compile
    want = _rows(ref)
    assert len(want) == 12 and n_chunks == 6
    out = tmp_path / "out"
    rng = np.random.default_rng(2026)
    kills = 0
    for i in range(iterations):
        t_expected = t_start + t_chunks * (n_chunks - _n_chunks(out / "rows")) / n_chunks
        p = _child(["sweep", str(spec), "--out", str(out), "--no-progress"], fake)
        # random moments over a whole run: starting, compiling, between chunks, during a write
        time.sleep(float(rng.uniform(*window_s)) * t_expected)
        if p.poll() is None:
            p.send_signal(signal.SIGKILL)
            kills += 1
        p.communicate(timeout=600)
        assert p.returncode in (0, -signal.SIGKILL), p.returncode
        if _n_chunks(out / "rows"):
            _rows(out)  # readable after every kill (temporaries are hidden)
    print(f"{kills} of {iterations} runs killed")
    assert kills >= iterations // 2, f"only {kills} of {iterations} runs were killed: widen the window"
    p = _child(["sweep", str(spec), "--out", str(out), "--no-progress"], fake)
    _, err = p.communicate(timeout=1200)
    assert p.returncode == 0, err
    pd.testing.assert_frame_equal(_results(_rows(out)), _results(want))
    assert not list((out / "rows").glob("*.tmp")) and not list(out.glob("_*.tmp"))
    # the folder's run log: the clean run's events in order; the killed runs' whole lines, then a finish
    from mjx_quadarm.sweep.run_log import read_log

    ref_events = read_log(ref)
    assert [e["event"] for e in ref_events] == ["started", "compiled"] + ["chunk"] * 6 + ["finished"]
    if not fake:  # the real program's tracing timed apart from XLA's compile
        assert 0 < ref_events[1]["trace_s"] < ref_events[1]["seconds"]
    assert sum(e["rollouts"] for e in ref_events if e["event"] == "chunk") == 12 == ref_events[-1]["rollouts_computed"]
    events = read_log(out)
    assert events[-1]["event"] == "finished" and {e["chunk"] for e in events if e["event"] == "chunk"} <= set(range(6))


def test_sigkill_at_random_moments_then_resume_equals_a_clean_run(tmp_path):
    """6 kills at seeded random moments of the stand-in program (about 1 min on 2 cores; the slow
    variant kills the real program 6 times, as many as this one)."""
    _kill_loop(tmp_path, fake=True, iterations=6)


@pytest.mark.slow  # the real program: a compile (cached after the first) and 4,050 steps a chunk
def test_sigkill_the_real_program_then_resume_equals_a_clean_run(tmp_path, monkeypatch):
    monkeypatch.setenv("QUADARM_TEST_CACHE", str(tmp_path / "xla-cache"))
    _kill_loop(tmp_path, fake=False, iterations=6, window_s=(0.02, 0.9))


@pytest.mark.parametrize("second", [True, pytest.param(False, marks=pytest.mark.slow)], ids=["twice", "once"])
def test_sigint_while_compiling_exits_130_with_the_resume_message(tmp_path, second):
    """The real program, no compile cache: SIGINT 10 s in (tracing or compiling). Once: it stops
    right after compiling, between jit calls (slow: it waits for the compile); twice: at once.
    Never a segfault (-11 / 139)."""
    spec = tmp_path / "s.toml"
    spec.write_text(SPEC)
    out = tmp_path / "out"
    p = _child(["sweep", str(spec), "--out", str(out), "--no-progress"], fake=False)
    time.sleep(10.0)
    assert p.poll() is None, p.communicate()
    p.send_signal(signal.SIGINT)
    if second:
        time.sleep(1.0)
        p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=600)
    assert p.returncode == 130, (p.returncode, err)
    assert "rerun the same command to resume" in err and "Traceback" not in err
    assert not list(out.glob("rows/chunk-*.parquet"))  # stopped before any chunk ran


# ---------------------------------------------------------------------------------------------- tuning
_TIMING = {"wall_s", "anchor_s"}
_INFO_TIMING = {"compile_s", "seconds_per_step_median", "seconds_anchor_median", "seconds_total", "date"}


def _tuning(out: Path):
    """What a tuning leaves that must not depend on interruptions: gains, history, tune.json."""
    hist = pd.read_parquet(out / "tuning" / "history.parquet")
    info = {k: v for k, v in __import__("json").loads((out / "tuning" / "tune.json").read_text()).items()
            if k not in _INFO_TIMING}
    return (out / "tuning" / "gains.toml").read_text(), hist[[c for c in hist.columns if c not in _TIMING]], info


def _next_step(out: Path) -> int:
    """The next optimizer step of an interrupted tuning (0: none saved yet; the file is the tuner's)."""
    import pickle

    try:
        with open(out / "tuning" / "resume" / "w0.pkl", "rb") as fh:
            return int(pickle.load(fh)["state"]["next"])
    except (OSError, EOFError, pickle.UnpicklingError):
        return 13 if (out / "tuning" / "tune.json").exists() else 0


def test_sigkill_while_tuning_then_resume_equals_a_clean_run(tmp_path, monkeypatch):
    """``quadarm sweep`` of a spec with ``[tune]`` (13 evaluations of the stand-in objective, 0.3 s
    each, then 6 chunks) SIGKILLed 5 times at seeded random moments (once starting up, twice in the
    tuning, twice in the sweep: computing a step or chunk, or writing its file), then run
    to the end: the same gains,
    optimizer history, tune.json and rows as a run never interrupted, bit for bit. The tuning goes
    on from its last saved step (``tune.resume``), the sweep from its last chunk."""
    monkeypatch.setenv("QUADARM_FAKE_STEP_S", "0.3")
    spec = tmp_path / "t.toml"
    spec.write_text(TUNE_SPEC)
    args = lambda out: ["sweep", str(spec), "--out", str(out), "--no-progress"]  # noqa: E731
    ref = tmp_path / "ref"
    t_step0, _, _ = _phases(_child(args(ref)), ref)  # the clean run, timed
    out, rng, phases = tmp_path / "out", np.random.default_rng(46), []
    for where in ("start-up", "tuning", "tuning", "sweep", "sweep"):
        step, chunks = _next_step(out), _n_chunks(out / "rows")
        p, t0 = _child(args(out)), time.perf_counter()
        if where == "start-up":  # loading, building the objective, "compiling"
            time.sleep(float(rng.uniform(0.2, 0.9)) * t_step0)
        else:  # a random moment of a random later step or chunk: computing it, or writing its file
            target = step + int(rng.integers(1, 4)) if where == "tuning" else chunks + 1
            while p.poll() is None and (_next_step(out) if where == "tuning" else _n_chunks(out / "rows")) < target:
                time.sleep(0.01)
            time.sleep(float(rng.uniform(0.0, 0.5)))
        assert p.poll() is None, f"the run ended before its kill ({where}): {p.communicate()[1][-2000:]}"
        p.send_signal(signal.SIGKILL)
        p.communicate(timeout=600)
        phases.append((where, round(time.perf_counter() - t0, 1), _next_step(out), _n_chunks(out / "rows")))
    print("killed (where, after s, next step of 13, chunks of 6): " + str(phases))
    steps = [s for _, _, s, _ in phases]
    assert 0 < steps[1] < steps[2] < 13 or steps[2] == 13, phases  # each tuning run went on from the last
    p = _child(args(out))
    _, err = p.communicate(timeout=600)
    assert p.returncode == 0, err
    want, got = _tuning(ref), _tuning(out)
    assert got[0] == want[0]
    pd.testing.assert_frame_equal(got[1], want[1])
    assert got[2] == want[2]
    pd.testing.assert_frame_equal(_results(_rows(out)), _results(_rows(ref)))
    assert not (out / "tuning" / "resume").exists()  # the tuning's resume state goes once it is complete


def _phases(p, out: Path):
    """A clean run's seconds to its first tuning step and to its first chunk, and in all."""
    t0, t_step0, t_chunk0 = time.perf_counter(), None, None
    while p.poll() is None:
        t = time.perf_counter() - t0
        if t_step0 is None and (out / "tuning" / "resume" / "w0.pkl").exists():
            t_step0 = t
        if t_chunk0 is None and _n_chunks(out / "rows"):
            t_chunk0 = t
        time.sleep(0.02)
    _, err = p.communicate()
    assert p.returncode == 0 and t_step0 and t_chunk0, err
    return t_step0, t_chunk0, time.perf_counter() - t0


def test_a_time_budget_stops_after_a_step_and_the_rerun_goes_on(tmp_path, monkeypatch):
    """``quadarm tune --max-seconds``: exit 75 with the resume line after a whole optimizer step,
    its steps kept; the same command without the budget then ends with the gains, history and
    report of an uninterrupted run."""
    # 1 s a step: the tuning takes ~17 s, and the budget lands in its middle, so a process start a few
    # seconds quicker or slower than the reference's (a loaded 2-core machine) still stops inside it
    monkeypatch.setenv("QUADARM_FAKE_STEP_S", "1.0")
    spec = tmp_path / "t.toml"
    spec.write_text(TUNE_SPEC)
    ref, out = tmp_path / "ref", tmp_path / "out"
    t_step0, t_chunk0, _ = _phases(_child(["tune", str(spec), "--out", str(ref), "--no-progress"]), ref)
    budget = f"{t_step0 + 0.5 * (t_chunk0 - t_step0):.1f}"  # inside this machine's tuning (from the start)
    p = _child(["tune", str(spec), "--out", str(out), "--no-progress", "--max-seconds", budget])
    _, err = p.communicate(timeout=600)
    assert p.returncode == 75, (p.returncode, err)
    last = err.strip().splitlines()[-1]
    assert last.startswith(f"quadarm: stopped after --max-seconds {float(budget):g}") and "rerun the same" in last
    assert "Traceback" not in err
    n = _next_step(out)
    assert 0 < n < 13, n  # stopped inside the tuning, between two steps
    assert not (out / "tuning" / "tune.json").exists()
    p = _child(["tune", str(spec), "--out", str(out), "--no-progress"])
    _, err = p.communicate(timeout=600)
    assert p.returncode == 0, err
    assert f"tune w0 step {n}:" in err and f"tune w0 step {n - 1}:" not in err  # went on, nothing redone
    want, got = _tuning(ref), _tuning(out)
    assert got[0] == want[0] and got[2] == want[2]
    pd.testing.assert_frame_equal(got[1], want[1])
    assert (out / "TUNING.md").exists()
