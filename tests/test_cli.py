import os
import subprocess
import sys
from contextlib import nullcontext as _nullcontext

import numpy as np
import pytest

import mjx_quadarm
from mjx_quadarm import cli
from mjx_quadarm.checks import validation


def test_validate_subset_passes(capsys):
    assert cli.main(["validate", "--only", "thrust_clip"]) == 0
    out = capsys.readouterr().out
    assert "thrust_clip_error_N" in out and "3 passed, 0 failed" in out


def test_validate_unknown_check_is_one_line_exit_2(capsys):
    assert cli.main(["validate", "--only", "nope"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--only" in err[0] and "nope" in err[0]


def test_validate_exits_nonzero_on_failure(monkeypatch, capsys):
    bad = validation.Check("forced", 1.0, 0.5, False, "forced failure")
    monkeypatch.setitem(validation.CHECKS, "thrust_clip", lambda: bad)
    assert cli.main(["validate", "--only", "thrust_clip"]) == 1
    assert "FAIL" in capsys.readouterr().out


def test_xla_cpu_guard_is_added_beside_the_users_flags_unless_they_set_it():
    """Where a run starts (``set_cpu_flags``; the CLI and the API call it), never at import; not
    once JAX's backends have started."""
    code = "import os, mjx_quadarm; mjx_quadarm.set_cpu_flags(); print(os.environ['XLA_FLAGS'])"
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    run = lambda c: subprocess.run([sys.executable, "-c", c], env=env, capture_output=True, text=True,  # noqa: E731
                                   check=True).stdout.strip()
    flags = lambda: run(code)  # noqa: E731
    n = mjx_quadarm.usable_cores()
    assert flags() == f"--xla_cpu_multi_thread_eigen=false --xla_force_host_platform_device_count={n}"
    env["XLA_FLAGS"] = "--xla_force_host_platform_device_count=4"  # docs/sweeps.md's own example
    assert flags() == "--xla_force_host_platform_device_count=4 --xla_cpu_multi_thread_eigen=false"
    env["XLA_FLAGS"] = "--xla_cpu_multi_thread_eigen=true"  # the user's explicit choice stays
    assert flags() == f"--xla_cpu_multi_thread_eigen=true --xla_force_host_platform_device_count={n}"
    del env["XLA_FLAGS"]
    assert run("import os, mjx_quadarm, mjx_quadarm.cli, mjx_quadarm.sweep.engine; "
               "print(os.environ.get('XLA_FLAGS'))") == "None"  # importing changes nothing
    assert run("import os, jax, mjx_quadarm; jax.devices(); print(mjx_quadarm.set_cpu_flags(), "
               "os.environ.get('XLA_FLAGS'))") == "False None"  # a started JAX is left as it is


@pytest.mark.slow  # compiles its own program: over a minute on 2 cores (CI's budget)
def test_run_writes_row_timeseries_and_figure(tmp_path, capsys):
    import pandas as pd

    out = tmp_path / "run"
    rc = cli.main(["run", "--scenario", "step", "--controller", "mcg", "--mode", "coop", "--k-coup", "0.5",
                   "--mass", "0.24", "--length", "1.15", "--out", str(out)])
    assert rc == 0
    row = pd.read_parquet(out / "metrics.parquet")
    assert len(row) == 1
    for col in ("scenario", "controller", "mode", "k_coup", "m_p", "l_p", "speed", "seed", "true_mp", "true_I0_xx",
                "rms_error_m", "max_swing_deg", "settling_time_s", "overshoot_pct", "steady_state_error_cm",
                "tendon_stretch_max", "slack_fraction", "status", "config_hash", "package_version", "git_commit",
                "jax_version", "mujoco_version", "device_kind", "wall_time_s"):
        assert col in row.columns, col
    assert row["status"].iloc[0] != "diverged"
    ts = pd.read_parquet(out / "timeseries.parquet")
    assert np.allclose(np.diff(ts["t"]), 0.01, atol=1e-5) and ts["t"].iloc[-1] >= 24.9
    assert (out / "run.png").stat().st_size > 10_000


def test_run_rows_record_k_coup_as_sweep_rows_do():
    from mjx_quadarm.sweep.one_run import row_k_coup

    assert row_k_coup("pd", "none", 1.0) == 0.0 and row_k_coup("mcg", "none", 0.7) == 0.0
    assert row_k_coup("mcg", "coop", 0.5) == 0.5 and row_k_coup("tuned", "coop", 0.93) == 0.93


@pytest.mark.parametrize("args,field", [
    (["--controller", "lqr"], "controller"),
    (["--scenario", "circle"], "scenario"),
    (["--mass", "-0.1"], "mass"),
    (["--mass", "3.0"], "mass"),
    (["--length", "0"], "length"),
    (["--k-coup", "1.5"], "k-coup"),
    (["--controller", "pd", "--mode", "coop"], "mode"),
    (["--mode", "both"], "mode"),
    (["--mass", "heavy"], "--mass"),
    (["--plant", "rope"], "plant"),
    (["--length", "1e9"], "length"),
    (["--horizon", "1000"], "horizon"),
    (["--out", "FILE"], "out"),
    (["--out", "FILE/under"], "out"),
])
def test_run_bad_input_is_one_line_exit_2(args, field, tmp_path, capsys):
    base = {"--scenario": "step", "--controller": "mcg", "--mass": "0.24", "--length": "1.15", "--out": str(tmp_path)}
    (tmp_path / "FILE").write_text("a file, not a folder")
    for k, v in zip(args[::2], args[1::2]):
        base[k] = v.replace("FILE", str(tmp_path / "FILE"))
    argv = ["run"] + [x for kv in base.items() for x in kv]
    with pytest.raises(SystemExit) if field.startswith("--") else _nullcontext():
        rc = cli.main(argv)
        assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and field in err[0], err
    assert not (tmp_path / "metrics.parquet").exists()
