"""Several processes on one sweep folder through JAX's distributed runtime (sweep/hosts.py), on
127.0.0.1 and a free port only; the default of one CPU device per usable core.

The protocol tests run the real command line, supervisor, runtime, lock, manifest, chunk split and
atomic writes with the compiled program replaced by test_faults' stand-in (a compile costs a
minute on 2 cores and the physics is not what can break here); the slow test flies the real
program and compares its rows with one process's."""

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

import mjx_quadarm
import row_tolerance
from conftest import TEST_COMPILE_FLAGS
from test_faults import _FAKE, SPEC, TUNE_SPEC, _next_step, _tuning
from test_sweep import MC_SPEC  # the Monte-Carlo model on: 4 rows in 2 chunks, one per process

ONE_DEVICE = " ".join(("--xla_force_host_platform_device_count=1 --xla_cpu_multi_thread_eigen=false",
                       *TEST_COMPILE_FLAGS))


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env(**extra) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("QUADARM_")}
    env.update(XLA_FLAGS=ONE_DEVICE, QUADARM_CACHE_DIR=os.environ.get("QUADARM_TEST_CACHE", ""),
               QUADARM_HEARTBEAT_TIMEOUT_S="5", QUADARM_INIT_TIMEOUT_S="120")
    env.update(extra)
    return env


def _cmd(fake: bool, args) -> list:
    return [sys.executable, "-c", _FAKE, *args] if fake else [sys.executable, "-m", "mjx_quadarm.cli", *args]


def _start(spec, out, n: int, fake: bool = True, port: int | None = None, extra=(), **env) -> list:
    """``n`` processes of one sweep; ``spec`` and ``out`` a path each or one per process."""
    port = port or _free_port()
    specs = spec if isinstance(spec, (list, tuple)) else [spec] * n
    outs = out if isinstance(out, (list, tuple)) else [out] * n
    procs = []
    for i in range(n):
        args = ["sweep", str(specs[i]), "--out", str(outs[i]), "--no-progress", "--coordinator", f"127.0.0.1:{port}",
                "--num-processes", str(n), "--process-id", str(i), *(extra[i] if extra else ())]
        procs.append(subprocess.Popen(_cmd(fake, args), env=_env(**env), stdout=subprocess.PIPE,
                                      stderr=subprocess.PIPE, text=True))
    return procs


def _wait(procs, timeout=600):
    return [p.communicate(timeout=timeout) + (p.returncode,) for p in procs]


def _one(spec: Path, out: Path, fake: bool = True):
    p = subprocess.run(_cmd(fake, ["sweep", str(spec), "--out", str(out), "--no-progress"]), env=_env(),
                       capture_output=True, text=True, timeout=1200)
    assert p.returncode == 0, p.stderr[-3000:]
    if not (out / "rows").exists():  # a study: its rows are under out/variants
        return None
    return pd.read_parquet(out / "rows").sort_values("row").reset_index(drop=True)


def _results(df: pd.DataFrame) -> pd.DataFrame:
    drop = {"wall_time_s", "chunk_wall_time_s", "git_commit"}
    return df.sort_values("row").reset_index(drop=True)[[c for c in df.columns if c not in drop]]


def _errors(stderr: str) -> list[str]:
    return [ln for ln in stderr.splitlines() if ln.strip() and not ln.startswith(("chunk ", "tune w"))
            and "sweep program" not in ln]


@pytest.fixture
def spec(tmp_path) -> Path:
    p = tmp_path / "s.toml"
    p.write_text(SPEC)  # 12 rows in 6 chunks of 2
    return p


def test_two_processes_share_one_folder_and_an_unrelated_third_is_refused(tmp_path, spec):
    """Both processes finish the sweep on one folder, with every row exactly once and the rows of
    one process; each wrote its own chunks; a third, unrelated invocation gets the lock's one line."""
    want = _one(spec, tmp_path / "one")
    out = tmp_path / "two"
    procs = _start(spec, out, 2, QUADARM_FAKE_CHUNK_S="3")  # 9 s of "simulating" each: the third comes meanwhile
    t0 = time.time()
    while not (out / "manifest.json").exists() and time.time() - t0 < 120:
        time.sleep(0.1)
    third = subprocess.run(_cmd(True, ["sweep", str(spec), "--out", str(out), "--no-progress"]), env=_env(),
                           capture_output=True, text=True, timeout=120)
    results = _wait(procs)
    for _, err, rc in results:
        assert rc == 0, err[-3000:]
    assert third.returncode == 2 and "in use by pid" in third.stderr, third.stderr
    assert len(third.stderr.strip().splitlines()) == 1, third.stderr
    got = pd.read_parquet(out / "rows")
    assert got["row"].is_unique and len(got) == len(want) == 12
    pd.testing.assert_frame_equal(_results(got), _results(want))
    assert sorted(int(f.stem.split("-")[1]) for f in (out / "rows").glob("chunk-*.parquet")) == list(range(6))
    for i, (_, err, _) in enumerate(results):  # process i computed the chunks c with c % 2 == i
        assert sorted(int(ln.split()[1].rstrip(":")) for ln in err.splitlines() if ln.startswith("chunk ")) == \
            [c for c in range(6) if c % 2 == i], err


def _ends_with_one_line(results, failing: int, words: str, code: int = 2, within_s: float | None = None):
    """Process ``failing`` exits ``code`` with its own one line holding ``words``; every other
    process exits 3 with one line that names process ``failing`` and gives the same message."""
    n = len(results)
    for i, (_, err, rc) in enumerate(results):
        lines = _errors(err)
        assert len(lines) == 1 and words in lines[0], (i, err[-3000:])
        assert "Traceback" not in err, err
        if i == failing:
            assert rc == code and lines[0].startswith("quadarm: error: ") and "process" not in lines[0][:24], (rc, err)
        else:
            assert rc == 3 and lines[0].startswith(f"quadarm: error: process {failing} of {n} failed: "), (rc, err)


def test_process_0s_refusal_ends_every_process_with_its_line(tmp_path, spec):
    """A folder of another spec: process 0 refuses it (exit 2), and the other process ends with
    that message (exit 3)."""
    other = tmp_path / "other.toml"
    other.write_text(SPEC.replace('name = "faults"', 'name = "other"'))
    out = tmp_path / "out"
    _one(other, out)
    _ends_with_one_line(_wait(_start(spec, out, 2)), 0, "holds results of another spec")


def test_a_bad_output_folder_on_process_1_only_reaches_both(tmp_path, spec):
    """Process 1's --out is a file (a host whose share is not mounted): its one line reaches
    process 0 within seconds, not as a lost process after the heartbeat timeout."""
    bad = tmp_path / "not-a-folder"
    bad.write_text("")
    t0 = time.time()
    results = _wait(_start(spec, [tmp_path / "out", bad], 2, QUADARM_FAKE_CHUNK_S="2"))
    _ends_with_one_line(results, 1, "is a file, not a folder")
    assert time.time() - t0 < 60


def test_a_missing_gains_file_on_process_1_only_reaches_both(tmp_path):
    """Process 1's spec names a gains file its host lacks: exit 2 there with the spec's one line,
    exit 3 on process 0 with the same line."""
    text = SPEC.replace('controllers = ["pd", "mcg/coop"]', 'controllers = ["pd", "tuned/coop"]').replace(
        'chunk_size = 2', 'chunk_size = 2\ngains = "gains.toml"')
    here, there = tmp_path / "host0", tmp_path / "host1"
    for d in (here, there):
        d.mkdir()
        (d / "s.toml").write_text(text)
    (here / "gains.toml").write_text((Path(__file__).parent / "data" / "tuned_gains.toml").read_text())
    results = _wait(_start([here / "s.toml", there / "s.toml"], tmp_path / "out", 2, QUADARM_FAKE_CHUNK_S="2"))
    _ends_with_one_line(results, 1, "sweep.gains")


def test_a_wait_past_its_deadline_ends_both_while_process_0_tunes(tmp_path):
    """Process 1 waits for process 0's tuning at most --wait-timeout 4 s: it ends with a line
    naming the deadline (exit 3, a runtime failure, not bad input), and process 0, in the middle
    of its tuning, ends with that line too."""
    spec = tmp_path / "t.toml"
    spec.write_text(TUNE_SPEC)
    results = _wait(_start(spec, tmp_path / "out", 2, extra=[(), ("--wait-timeout", "4")], QUADARM_FAKE_STEP_S="1"))
    _ends_with_one_line(results, 1, "wait_timeout_s: waited 4 s", code=3)
    assert _next_step(tmp_path / "out") < 13  # process 0 was stopped inside its tuning (13 evaluations of 2 s)


def test_process_1_killed_during_the_tuning_then_both_resume(tmp_path):
    """SIGKILL of process 1 while process 0 tunes ([tune]): process 0 stops with one line (exit 3);
    rerun, both go on from process 0's last tuning step and end with the tuning and rows of one
    process that was never interrupted."""
    spec = tmp_path / "t.toml"
    spec.write_text(TUNE_SPEC)
    want = _one(spec, tmp_path / "one")
    out = tmp_path / "out"
    procs = _start(spec, out, 2, QUADARM_FAKE_STEP_S="1")  # 13 evaluations, 5 anchors: ~36 s of tuning
    t0 = time.time()
    while _next_step(out) < 3 and time.time() - t0 < 120:
        time.sleep(0.05)
    at_kill, t_kill = _next_step(out), time.time()
    procs[1].send_signal(signal.SIGKILL)
    (_, err0, rc0), _ = _wait(procs)
    stopped_s = time.time() - t_kill
    lines = _errors(err0)
    assert rc0 == 3 and len(lines) == 1 and "lost process 1" in lines[0], (rc0, err0[-3000:])
    step = _next_step(out)
    assert 3 <= step < 13, step
    print(f"killed at step {at_kill}; process 0 stopped {stopped_s:.1f} s later with step {step} next")
    results = _wait(_start(spec, out, 2, QUADARM_FAKE_STEP_S="0.2"))
    for _, err, rc in results:
        assert rc == 0, err[-3000:]
    assert f"tune w0 step {step}:" in results[0][1] and "tune w0 step 0:" not in results[0][1]
    assert _tuning(out)[0] == _tuning(tmp_path / "one")[0]
    pd.testing.assert_frame_equal(_tuning(out)[1], _tuning(tmp_path / "one")[1])
    pd.testing.assert_frame_equal(_results(pd.read_parquet(out / "rows")), _results(want))


def test_two_processes_run_a_variants_study(tmp_path):
    """A ``[variants]`` study (two plant variants, each its own sweep folder) split over two
    processes gives one process's rows of every variant."""
    spec = tmp_path / "v.toml"
    spec.write_text(SPEC + '\n[variants]\nours = {}\nrk4 = { integrator = "RK4" }\n')
    _one(spec, tmp_path / "one")
    for _, err, rc in _wait(_start(spec, tmp_path / "two", 2)):
        assert rc == 0, err[-3000:]
    for v in ("ours", "rk4"):
        want = pd.read_parquet(tmp_path / "one" / "variants" / v / "rows")
        got = pd.read_parquet(tmp_path / "two" / "variants" / v / "rows")
        assert got["row"].is_unique and len(got) == 12
        pd.testing.assert_frame_equal(_results(got), _results(want))


@pytest.mark.parametrize("victim", [1, 0])
def test_a_killed_process_stops_the_other_with_one_line_and_a_rerun_resumes(tmp_path, spec, victim):
    """SIGKILL of one process (the coordinator, or not) mid-run: the other stops within the
    heartbeat timeout (5 s here) with one line and exit 3, never a hang or the runtime's stack
    trace; rerunning the same commands gives every row exactly once, as one process would."""
    want = _one(spec, tmp_path / "one")
    out = tmp_path / "out"
    procs = _start(spec, out, 2)
    first = out / "rows" / "chunk-00000.parquet"
    t0 = time.time()
    while not first.exists() and time.time() - t0 < 120:
        time.sleep(0.05)
    assert first.exists(), "no chunk within 120 s"
    procs[victim].send_signal(signal.SIGKILL)
    t_kill = time.time()
    other = procs[1 - victim]
    _, err = other.communicate(timeout=120)
    stopped_s = time.time() - t_kill
    procs[victim].communicate(timeout=60)
    assert other.returncode == 3, (other.returncode, err[-3000:])
    assert stopped_s < 60, stopped_s
    lines = _errors(err)
    assert len(lines) == 1 and lines[0].startswith("quadarm: error: sweep: this process stopped"), err
    assert "rerun the same commands" in lines[0]
    for _, e, rc in _wait(_start(spec, out, 2)):
        assert rc == 0, e[-3000:]
    got = pd.read_parquet(out / "rows")
    assert got["row"].is_unique
    pd.testing.assert_frame_equal(_results(got), _results(want))
    assert not list((out / "rows").glob("*.tmp")) and not list(out.glob("_*.tmp"))


def _expected_cores() -> int:
    """What this machine allows, read here on its own: the affinity mask, and the cgroup v2 quota
    where there is one (a container limited to fewer cores than it sees)."""
    n = len(os.sched_getaffinity(0))
    try:
        quota, period = open("/sys/fs/cgroup/cpu.max").read().split()[:2]
    except (OSError, ValueError):
        return n
    return n if quota == "max" else min(n, max(1, int(quota) // int(period)))


@pytest.mark.parametrize("files,want", [
    ({"cpu.max": "150000 100000\n"}, 1), ({"cpu.max": "max 100000\n"}, None), ({"cpu.max": "50000 100000"}, 1),
    ({"cpu/cpu.cfs_quota_us": "200000", "cpu/cpu.cfs_period_us": "100000"}, 2),
    ({"cpu/cpu.cfs_quota_us": "-1", "cpu/cpu.cfs_period_us": "100000"}, None), ({}, None)])
def test_a_cpu_quota_caps_the_usable_cores(tmp_path, files, want):
    """cgroup v2 and v1 quotas, fractional ones rounded down (at least 1); none: the affinity mask."""
    for name, text in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    n = len(os.sched_getaffinity(0))
    assert mjx_quadarm.usable_cores(str(tmp_path)) == (n if want is None else min(n, want))


def test_every_usable_core_is_a_cpu_device_by_default(tmp_path):
    """No device count in XLA_FLAGS: a run (the API's first use, here ``mq.sweep``) gets one CPU
    device per usable core; a count the user sets wins; the import alone changes nothing."""
    code = "import mjx_quadarm as mq, jax; mq.sweep; print(len(jax.local_devices()))"
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    n = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout
    assert int(n) == mjx_quadarm.usable_cores() == _expected_cores()
    bare = "import mjx_quadarm, jax; print(len(jax.local_devices()))"
    n = subprocess.run([sys.executable, "-c", bare], env=env, capture_output=True, text=True, check=True).stdout
    assert int(n) == 1  # JAX's own default: the import set nothing
    env["XLA_FLAGS"] = "--xla_force_host_platform_device_count=3"
    n = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout
    assert int(n) == 3


@pytest.mark.slow  # three compiles of the real program (two processes side by side, one alone)
def test_two_processes_fly_the_rows_of_one(tmp_path):
    """The real program split over 2 processes x 1 device gives one process's rows (within the
    float32 spread: row_tolerance) and the same Monte-Carlo draws exactly (keys of the base seed and the row's seed)."""
    spec = tmp_path / "mh.toml"
    spec.write_text(MC_SPEC)
    want = _one(spec, tmp_path / "one", fake=False)
    out = tmp_path / "two"
    for _, err, rc in _wait(_start(spec, out, 2, fake=False), timeout=1200):
        assert rc == 0, err[-3000:]
    got = pd.read_parquet(out / "rows").sort_values("row").reset_index(drop=True)
    assert got["row"].is_unique and len(got) == len(want) == 4
    bad = row_tolerance.mismatches(want, got, ["row"])
    assert not bad, "\n".join(bad[:20])
    true_cols = [c for c in want.columns if c.startswith("true_")]
    pd.testing.assert_frame_equal(got[true_cols], want[true_cols])


def test_the_private_key_value_store_is_where_hosts_reaches_it():
    """jax has no public key-value store: the private one and the methods used must be there (a
    JAX upgrade that moves them fails here, and at start with one line)."""
    from mjx_quadarm.core.errors import RunFailure
    from mjx_quadarm.sweep import hosts

    hosts.check_store()  # the class of this JAX
    with pytest.raises(RunFailure, match="key-value store.*missing: key_value_dir_get"):
        hosts.check_store(type("Client", (), {m: None for m in hosts.STORE_METHODS if m != "key_value_dir_get"}))


def test_deadlines_come_from_the_flag_then_the_environment_then_the_spec(tmp_path):
    from mjx_quadarm.core.errors import SpecError
    from mjx_quadarm.sweep import deadlines as D

    spec = tmp_path / "s.toml"
    spec.write_text(SPEC + "\n[processes]\nwait_timeout_s = 7200\nheartbeat_timeout_s = 30\n")
    assert D.resolve(spec, {}, {}) == D.Deadlines(30, 300, 7200)
    assert D.resolve(spec, {}, {"QUADARM_WAIT_TIMEOUT_S": "60"}).wait_timeout_s == 60
    assert D.resolve(spec, {"wait_timeout_s": "5"}, {"QUADARM_WAIT_TIMEOUT_S": "60"}).wait_timeout_s == 5
    with pytest.raises(SpecError, match="wait-timeout"):
        D.resolve(spec, {"wait_timeout_s": "0"}, {})
    bad = tmp_path / "bad.toml"
    bad.write_text(SPEC + "\n[processes]\nwait_timeout_s = 1.5\n")
    with pytest.raises(SpecError, match="processes.wait_timeout_s"):
        mjx_quadarm.sweep.spec.load(bad)
    assert D.resolve(bad, {}, {}) == D.Deadlines()  # the spec's own check reports it, once every process joined
