import os
import subprocess
import sys

from mjx_quadarm import cli, validation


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


def test_xla_flag_set_only_when_user_has_none():
    code = "import os, mjx_quadarm; print(os.environ['XLA_FLAGS'])"
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout
    assert out.strip() == "--xla_cpu_multi_thread_eigen=false"
    env["XLA_FLAGS"] = "--xla_dump_to=/tmp/x"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout
    assert out.strip() == "--xla_dump_to=/tmp/x"
