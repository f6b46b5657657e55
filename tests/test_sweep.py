"""The sweep engine: specs, batched == single runs, divergence isolation, resume after kill -9, devices, seeds."""

import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from mjx_quadarm import cli
from mjx_quadarm.tune import run as tuner
from mjx_quadarm.sweep import engine, plan, spec, store
from mjx_quadarm.sweep.plan import plan_chunks
from mjx_quadarm.sweep.rows import expand
from mjx_quadarm.sweep.loading import load_inputs
from mjx_quadarm.control import laws as C

import row_tolerance

ROOT = Path(__file__).resolve().parents[1]
# columns that describe how a row was computed, not what it is
NON_RESULT = set(store.EXCLUDE_FROM_EQUALITY) | {"chunk", "n_devices", "config_hash"}

BASE = """
[sweep]
name = "t"
plant = "tendon"
seeds = 1
chunk_size = 4
[montecarlo]
sigma_mass = 0.0
sigma_inertia = 0.0
sigma_length = 0.0
[[experiment]]
name = "e"
scenario = "square"
controllers = ["pd"]
m_p = [0.24]
l_p = [1.15]
speed = [1.5]
horizon_s = 5.0
"""

# Monte-Carlo model on (perturbations, noise, gust), pd on a 6-s square start, 2 rows a chunk
MC_SPEC = """
[sweep]
name = "mc"
plant = "tendon"
seeds = 2
base_seed = 7
chunk_size = 2
[montecarlo]
sigma_mass = 0.05
sigma_inertia = 0.10
sigma_length = 0.01
[montecarlo.noise]
position_m = 0.002
rate_rad_s = 0.01
swing_rad = 0.005
[montecarlo.gust]
force_n = 2.0
duration_s = 1.0
start_s = [4.5, 5.5]
[[experiment]]
name = "e"
scenario = "square"
controllers = ["pd"]
m_p = [0.10, 0.50]
l_p = [1.15]
speed = [1.5]
horizon_s = 6.0
"""


def _results(df):
    return df[[c for c in df.columns if c not in NON_RESULT]].reset_index(drop=True)


def _env(**extra):
    env = dict(os.environ)
    env.update(extra)
    return env


# ---------------------------------------------------------------------------------------------- specs
def _write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


BAD = [
    ("unknown key", BASE.replace('plant = "tendon"', 'plant = "tendon"\nchunks = 3'), "sweep.chunks"),
    ("negative mass", BASE.replace("m_p = [0.24]", "m_p = [0.24, -0.1]"), "experiment.e.m_p[1]"),
    ("k_coup > 1", BASE.replace('["pd"]', '["mcg/coop"]') + "k_coup = [1.5]\n", "experiment.e.k_coup[0]"),
    ("zero seeds", BASE.replace("seeds = 1", "seeds = 0"), "sweep.seeds"),
    ("empty grid", BASE.replace("l_p = [1.15]", "l_p = []"), "experiment.e.l_p"),
    ("unknown controller", BASE.replace('["pd"]', '["lqr"]'), "experiment.e.controllers[0]"),
    ("malformed toml", BASE.replace("[sweep]", "[sweep"), "malformed TOML"),
    ("no experiment", BASE.split("[[experiment]]")[0], "experiment"),
    ("horizon before window", BASE.replace("horizon_s = 5.0", "horizon_s = 2.0"), "experiment.e.horizon_s"),
    ("cable of 1e9 m", BASE.replace("l_p = [1.15]", "l_p = [1e9]"), "experiment.e.l_p[0]"),
    ("duplicate grid value", BASE.replace("m_p = [0.24]", "m_p = [0.24, 0.3, 0.24]"), "experiment.e.m_p[2]"),
    ("base seed past int32", BASE.replace("seeds = 1", f"seeds = 1\nbase_seed = {2**32}"), "sweep.base_seed"),
    ("base seed past int64", BASE.replace("seeds = 1", f"seeds = 1\nbase_seed = {2**64}"), "sweep.base_seed"),
    ("horizon past the end", BASE.replace("horizon_s = 5.0", "horizon_s = 1000.0"), "experiment.e.horizon_s"),
    ("1e8 seeds", BASE.replace("seeds = 1", "seeds = 100000000"), "sweep.seeds"),
    ("grid too big", BASE.replace("m_p = [0.24]", f"m_p = {[round(0.1 + i * 1e-4, 5) for i in range(3000)]}")
     .replace("l_p = [1.15]", f"l_p = {[round(0.5 + i * 1e-3, 4) for i in range(2000)]}"), "experiment: the grid"),
]


@pytest.mark.parametrize("label,text,field", BAD, ids=[b[0] for b in BAD])
def test_invalid_spec_exits_2_naming_the_field(tmp_path, capsys, label, text, field):
    rc = cli.main(["sweep", str(_write(tmp_path, text)), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert len(err) == 1 and err[0].startswith("quadarm: error: ") and field in err[0], err
    assert not (tmp_path / "out" / "rows").exists()


def test_shipped_specs_expand_to_the_rows_they_imply():
    quick = spec.load(ROOT / "sweeps" / "quick.toml")
    # table7: 3 controllers x 4 seeds; corners: 2 x 4 points x 1 seed; coupling: 2 speeds x 2 k_coup;
    # brake: 2 x 1 point x 2 seeds
    assert len(expand(quick)) == spec.n_rows(quick) == 16 + 8 + 4 + 4
    scaling = spec.load(ROOT / "sweeps" / "scaling.toml")  # quick.toml's rows in 4 chunks (the scaling bench)
    assert replace(scaling, name=quick.name, chunk_size=quick.chunk_size, source="").normalized() == \
        replace(quick, source="").normalized()
    assert len(plan_chunks(expand(scaling), scaling.chunk_size)) == 4
    paper = spec.load(ROOT / "sweeps" / "paper.toml")
    k = 5
    tuned = 32 * (1 + 9 + 6) + 8 * 25 + 8 * 5  # one tuned/coop row per point and seed in tables 7-9 and both grids
    expected = 32 * (2 + 2 * 3 + (1 + 2 * k) + 9 * (1 + k) + 6 * (1 + 3 * k)) + 8 * 25 * (2 + 2 * 1) + 8 * 5 * k * 2 \
        + tuned
    rows = expand(paper)
    assert len(rows) == spec.n_rows(paper) == expected
    paper_cpu = spec.load(ROOT / "sweeps" / "paper_cpu.toml")  # paper.toml with the committed CPU tuning's gains
    assert paper_cpu.tune is None and paper_cpu.tuned_gains is None and paper_cpu.gains_path  # parsing reads no file
    paper_cpu = load_inputs(paper_cpu)  # where a run starts
    assert paper_cpu.tuned_gains is not None
    cpu_rows = expand(paper_cpu)
    same = [c for c in rows.columns if c != "k_coup"]  # tuned rows carry their gains' k_coup
    pd.testing.assert_frame_equal(cpu_rows[same], rows[same])
    assert replace(paper_cpu, name=paper.name, chunk_size=paper.chunk_size, source="", tune=None, gains_path=None,
                   tuned_gains=None, loaded=False).normalized() == replace(paper, source="", tune=None).normalized()
    paper_gpu = load_inputs(spec.load(ROOT / "sweeps" / "paper_gpu.toml"))  # paper_cpu's rows in one GPU chunk
    assert paper_gpu.chunk_size >= spec.n_rows(paper_cpu)
    assert replace(paper_gpu, name=paper_cpu.name, chunk_size=paper_cpu.chunk_size, source="").normalized() == \
        replace(paper_cpu, source="").normalized()
    assert set(rows.loc[rows.controller == "pd", "k_coup"]) == {0.0}
    assert rows.loc[rows.controller == "tuned", "k_coup"].isna().all() and paper.tune is not None
    assert sorted(set(rows.loc[(rows["mode"] == "coop") & (rows.controller == "mcg"), "k_coup"])) == [0.0, 0.25, 0.5, 0.75, 1.0]
    assert not rows.duplicated([c for c in rows.columns if c != "row"]).any()
    tune = spec.load(ROOT / "sweeps" / "tune.toml")
    assert spec.n_rows(tune) == 2 * 4 * 4 and not tune.tune.front
    front = spec.load(ROOT / "sweeps" / "tune_front.toml")  # the paper's [tune] is the GPU front's, one weighting
    assert len(front.tune.weightings) == 5 and replace(front.tune, front=()).normalized() == paper.tune.normalized()
    tp = spec.load(ROOT / "sweeps" / "tune_paper.toml")  # its tuning is the paper sweep's (out/.../tuning reusable)
    assert tuner.tune_hash(tp) == tuner.tune_hash(paper) and tp.experiments == front.experiments
    for name, kind in (("tune_tendon_cpu", "tendon"), ("tune_model", "model")):  # tune.toml on other training plants
        other = spec.load(ROOT / "sweeps" / f"{name}.toml")
        assert other.tune.plant == kind and replace(other.tune, plant=tune.tune.plant).normalized() \
            == tune.tune.normalized()
        assert (other.experiments, other.perturbation, other.base_seed, other.plant) == \
            (tune.experiments, tune.perturbation, tune.base_seed, tune.plant)


def test_non_utf8_spec_is_one_line_exit_2(tmp_path, capsys):
    p = tmp_path / "s.toml"
    p.write_bytes(BASE.replace('name = "t"', 'name = "t\xe9"').encode("latin-1"))
    assert cli.main(["sweep", str(p), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not UTF-8" in err[0], err


def test_bad_devices_writes_nothing(tmp_path, capsys):
    out = tmp_path / "out"
    assert cli.main(["sweep", str(_write(tmp_path, BASE)), "--out", str(out), "--devices", "64"]) == 2
    assert "devices:" in capsys.readouterr().err
    assert not (out / store.MANIFEST).exists()


@pytest.mark.parametrize("where", ["a file", "under a file", "read-only"])
def test_unwritable_out_is_one_line_exit_2_before_any_compute(tmp_path, capsys, where):
    f = tmp_path / "f"
    f.write_text("x")
    out = {"a file": f, "under a file": f / "out", "read-only": tmp_path / "ro" / "out"}[where]
    if where == "read-only":
        (tmp_path / "ro").mkdir()
        os.chmod(tmp_path / "ro", 0o555)
        if os.access(tmp_path / "ro", os.W_OK):  # root ignores permission bits
            pytest.skip("running as root: permission bits do not make a folder read-only")
    t0 = time.perf_counter()
    rc = cli.main(["sweep", str(_write(tmp_path, BASE)), "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith("quadarm: error: out: "), err
    assert time.perf_counter() - t0 < 20  # refused before compiling (compiling takes about a minute)


def test_a_second_process_on_the_folder_exits_2_at_once(tmp_path):
    out = tmp_path / "out"
    with store.lock(out):
        r = subprocess.run([sys.executable, "-m", "mjx_quadarm.cli", "sweep", str(_write(tmp_path, BASE)), "--out",
                            str(out)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    assert f"{out} is in use by pid {os.getpid()}" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    with store.lock(out):  # released when the holder leaves
        pass


def test_stale_temporaries_are_hidden_and_removed_and_a_bad_chunk_is_moved_aside(tmp_path, capsys):
    """What a kill -9 during a write leaves: hidden from dataset readers, removed at the next start;
    a truncated chunk file fails its check and is moved to rows/_bad/ (no program runs here: the
    plan's chunks are checked against a folder prepared by hand)."""
    s = spec.parse(BASE)
    out = tmp_path / "out"
    rows = plan.check_out_for(s, out)
    chunks = engine.plan_chunks(rows, s.chunk_size)
    (out / "rows").mkdir()
    good = pd.DataFrame({"row": [0], "config_hash": [plan.spec_hash(s)], "x": [1.0]})
    store.write_chunk(good, store.chunk_path(out, 0))
    stale = out / "rows" / "_chunk-00001.parquet.12345.tmp"
    stale.write_bytes(b"PAR1 half a file")
    assert pd.read_parquet(out / "rows").shape == (1, 3)  # the README's reader skips the hidden temporary
    assert store.remove_stale_temporaries(out) == 1 and not stale.exists()
    assert store.finished_chunks(out, chunks, plan.spec_hash(s)) == {0}
    data = store.chunk_path(out, 0).read_bytes()
    store.chunk_path(out, 0).write_bytes(data[: len(data) // 2])  # truncated
    assert store.finished_chunks(out, chunks, plan.spec_hash(s)) == set()
    assert "failed its check" in capsys.readouterr().err
    assert not store.chunk_path(out, 0).exists() and len(list((out / "rows" / "_bad").iterdir())) == 1
    other = good.assign(config_hash="another")
    store.write_chunk(other, store.chunk_path(out, 0))
    assert store.finished_chunks(out, chunks, plan.spec_hash(s)) == set()


def test_chunk_columns_carry_their_units(tmp_path):
    import pyarrow.parquet as pq

    path = tmp_path / "c.parquet"
    store.write_chunk(pd.DataFrame({"row": [0], "m_p": [0.24], "l_p": [1.15], "true_I0_xx": [0.01],
                                    "tendon_stretch_max": [1e-5]}), path)
    schema = pq.read_schema(path)
    unit = {f.name: (f.metadata or {}).get(b"unit", b"").decode() for f in schema}
    assert unit == {"row": "", "m_p": "kg", "l_p": "m", "true_I0_xx": "kg m^2", "tendon_stretch_max": "m"}


def test_other_spec_in_out_is_refused(tmp_path, capsys):
    out = tmp_path / "out"
    s1 = spec.parse(BASE)
    store.check_out(out, plan.manifest_of(s1))
    s2 = _write(tmp_path, BASE.replace("m_p = [0.24]", "m_p = [0.30]"))
    assert cli.main(["sweep", str(s2), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "out:" in err and "another spec" in err


# ---------------------------------------------------------------------------------------------- rows
@pytest.mark.slow  # compiles its own program: over a minute on 2 cores (CI's budget)
def test_batched_rows_equal_single_runs_and_a_divergence_stays_in_its_row(tmp_path, monkeypatch):
    """Three pd rows in one chunk; the third has destabilizing attitude gains (a test hook)."""
    from mjx_quadarm.sweep.one_run import run

    s = spec.parse(BASE.replace("m_p = [0.24]", "m_p = [0.24, 0.50]"))
    rows = expand(s)
    bad = rows.iloc[[1]].assign(row=2, k_coup=0.5)  # pd ignores k_coup: it marks the sabotaged row
    rows = pd.concat([rows, bad], ignore_index=True)
    real = C.default_gains

    def gains(name, k_coup=1.0):
        g = real(name, k_coup)
        return g._replace(kp_att=-20.0 * g.kp_att) if k_coup == 0.5 else g

    monkeypatch.setattr(C, "default_gains", gains)
    res = engine.sweep(s, tmp_path / "out", progress=False, _rows=rows).rows
    assert list(res["status"]) == ["ok", "ok", "diverged"]
    assert np.isfinite(res["status_time_s"].iloc[2])
    monkeypatch.setattr(C, "default_gains", real)
    for i, m in ((0, 0.24), (1, 0.50)):
        single, _ = run("square", "pd", "none", 1.0, m, 1.15, 1.5, "tendon", horizon_s=5.0)
        assert res["status"].iloc[i] == single["status"] == "ok"
        for col in ("rms_error_m", "rms_swing_deg", "max_swing_deg", "max_swing_all_deg", "max_roll_deg",
                    "max_pitch_deg", "tendon_stretch_max", "true_mp", "true_lp", "n_steps", "horizon_s"):
            np.testing.assert_allclose(res[col].iloc[i], single[col], rtol=1e-4, atol=2e-6, err_msg=col)  # stretch ~1e-5 m: float32 ulps


@pytest.mark.slow  # compiles its own program: over a minute on 2 cores (CI's budget)
def test_a_seed_reproduces_exactly(tmp_path):
    text = MC_SPEC.replace("chunk_size = 2", "chunk_size = 1").replace("m_p = [0.10, 0.50]", "m_p = [0.24]")
    a = engine.sweep(spec.parse(text.replace("seeds = 2", "seeds = 3")), tmp_path / "a", progress=False).rows
    b = engine.sweep(spec.parse(text.replace("seeds = 2", "seeds = [2]")), tmp_path / "b", progress=False).rows
    assert len(a) == 3 and len(b) == 1
    pd.testing.assert_frame_equal(_results(a.iloc[[2]]).drop(columns="row"), _results(b).drop(columns="row"))
    assert len(set(a["true_mp"])) == 3 and len(set(a["rms_error_m"])) == 3  # seeds differ


# ---------------------------------------------------------------------------------------------- resume, devices
@pytest.fixture(scope="module")
def mc_reference(tmp_path_factory):
    """The Monte-Carlo spec run uninterrupted, in this process, on one device."""
    d = tmp_path_factory.mktemp("mc")
    path = d / "mc.toml"
    path.write_text(MC_SPEC)
    return path, engine.sweep(spec.load(path), d / "ref", progress=False).rows


@pytest.mark.slow  # compiles its own program: over a minute on 2 cores (CI's budget)
def test_kill_9_then_rerun_equals_an_uninterrupted_run(tmp_path, mc_reference, capsys):
    path, ref = mc_reference
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "mjx_quadarm.cli", "sweep", str(path), "--out", str(out), "--no-progress"]
    proc = subprocess.Popen(cmd, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    first = out / "rows" / "chunk-00000.parquet"
    t0 = time.time()
    while not first.exists() and proc.poll() is None and time.time() - t0 < 300:
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done = sorted((out / "rows").glob("chunk-*.parquet"))
    assert first.exists(), proc.stderr.read().decode()[-2000:]
    assert len(done) < 2, "the sweep finished before it could be killed; lengthen the spec"
    rerun = subprocess.run(cmd, env=_env(), capture_output=True, text=True)
    assert rerun.returncode == 0, rerun.stderr[-2000:]
    assert "computed 2 rollouts" in rerun.stdout  # only the missing chunk
    got = store.load_rows(out)
    pd.testing.assert_frame_equal(_results(got), _results(ref))
    assert cli.main(["sweep", str(path), "--out", str(out), "--no-progress"]) == 0  # a second call does no work
    assert "nothing to do" in capsys.readouterr().out


@pytest.mark.slow  # compiles its own program: over a minute on 2 cores (CI's budget)
def test_four_cpu_devices_give_the_rows_of_one(tmp_path, mc_reference):
    path, ref = mc_reference
    out = tmp_path / "out4"
    flags = "--xla_force_host_platform_device_count=4 --xla_cpu_multi_thread_eigen=false"
    code = ("import jax, sys; from mjx_quadarm.sweep import engine, spec; assert len(jax.local_devices()) == 4;"
            f"engine.sweep(spec.load({str(path)!r}), {str(out)!r}, progress=False)")
    r = subprocess.run([sys.executable, "-c", code], env=_env(XLA_FLAGS=flags), capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    got = store.load_rows(out)
    assert set(got["n_devices"]) == {4} and set(ref["n_devices"]) == {1}
    # Not bit for bit: a row's float32 last bits depend on its lane (4 devices: batches of 2, one
    # device: 8), so rows agree to the spread that the same-numbers method measures (row_tolerance)
    bad = row_tolerance.mismatches(ref, got, ["row"])
    assert not bad, "\n".join(bad[:20])
    # the comparison sees a real change: one metric moved by 1e-3 (relative) in one row fails it
    moved = ref.copy()
    moved.loc[moved.index[0], "rms_error_m"] *= 1.001
    assert row_tolerance.mismatches(moved, got, ["row"])


@pytest.mark.slow  # compiles its own program: over a minute on 2 cores (CI's budget)
def test_memory_budget_too_small_is_one_line_exit_2(tmp_path, capsys):
    p = _write(tmp_path, BASE.replace("chunk_size = 4", "chunk_size = 4\nmemory_budget_mb = 0.001"))
    assert cli.main(["sweep", str(p), "--out", str(tmp_path / "out"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "sweep.memory_budget_mb" in err[0]


def test_chunks_with_and_without_the_estimator_read_as_one_dataset(tmp_path):
    """The README's reader, ``pandas.read_parquet(DIR/rows)``, merges the chunks' schemas: a chunk whose
    rows all lack the estimator (yes/no metrics all null) and one with them (the paper sweep's case)."""
    base = {"row": [0, 1], "settled": [True, None], "rls_converged": [None, None],
            "rls_converged_effective": [None, None], "config_hash": ["h", "h"]}
    store.write_chunk(pd.DataFrame(base), store.chunk_path(tmp_path, 0))
    store.write_chunk(pd.DataFrame({**base, "row": [2, 3], "rls_converged_effective": [True, False]}),
                      store.chunk_path(tmp_path, 1))
    df = pd.read_parquet(tmp_path / "rows").sort_values("row")
    col = df["rls_converged_effective"]
    assert str(col.dtype) == "boolean" and col.isna().tolist() == [True, True, False, False]
    assert col.iloc[2] and not col.iloc[3]


def test_the_run_log_is_json_lines_and_a_cut_last_line_is_skipped(tmp_path):
    from mjx_quadarm.sweep import run_log

    run_log.append(tmp_path, "started", 1, 2, spec="s", rows=3)
    run_log.append(tmp_path, "finished", 1, 2, seconds=np.float32(1.5), rollouts_computed=3)
    with open(tmp_path / run_log.RUN_LOG, "a") as f:
        f.write('{"event": "chunk", "chu')  # a process killed in the middle of a line
    events = run_log.read_log(tmp_path)
    assert [e["event"] for e in events] == ["started", "finished"] and events[1]["seconds"] == 1.5
    assert events[0]["process"] == 1 and events[0]["processes"] == 2 and events[0]["time"].endswith("Z")
    assert len(pd.read_json(tmp_path / run_log.RUN_LOG, lines=True, nrows=2)) == 2
    assert run_log.read_log(tmp_path / "none") == []
