"""The Python API a newcomer uses (README, "The same from Python"): lazy, light, and the README's lines run."""

import os
import re
import subprocess
import sys
from pathlib import Path

import mjx_quadarm as mq

ROOT = Path(__file__).resolve().parents[1]


def _readme_python() -> str:
    text = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    assert blocks, "README.md has no python block"
    return blocks[0]


def test_import_is_light():
    """``import mjx_quadarm`` loads neither JAX, MuJoCo nor pandas (a fresh interpreter)."""
    code = "import sys, mjx_quadarm; print(sorted(m for m in ('jax', 'mujoco', 'pandas') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**os.environ}).stdout.strip()
    assert out == "[]", out


def test_api_names():
    for name in ("sweep", "load_rows", "tables", "tune", "run", "validate", "sysid", "bench"):
        assert callable(getattr(mq, name)), name
    assert set(mq.__all__) >= {"sweep", "load_rows", "tables", "tune", "run", "validate"}


def test_sweep_stays_callable_after_its_subpackage_is_imported():
    """``mq.sweep`` is the subpackage ``mjx_quadarm.sweep`` (Python sets it as the attribute on import),
    made callable as ``commands.sweep``."""
    import mjx_quadarm.sweep.engine  # noqa: F401

    assert callable(mq.sweep) and mq.sweep.engine.sweep is not None


def test_the_readme_lines_run(tmp_path, capsys):
    """The README's five lines, on a small spec in place of sweeps/quick.toml."""
    code = _readme_python()
    assert code.count("\n") == 5, code
    code = code.replace('"sweeps/quick.toml"', repr(str(ROOT / "tests" / "data" / "api_small.toml")))
    code = code.replace('"out/quick"', repr(str(tmp_path / "quick")))
    exec(compile(code, "README.md", "exec"), {})
    printed = capsys.readouterr().out
    assert "Table 7" in printed and "max_swing_deg" in printed, printed
    assert len(mq.load_rows(tmp_path / "quick")) == 4
