"""The MuJoCo release pair: installed versions match, and a mismatch is one actionable line."""

import subprocess
import sys
import tomllib
from importlib import metadata
from pathlib import Path

import pytest

from mjx_quadarm.plant import versions


def test_installed_mujoco_packages_are_one_release():
    problem = versions.pair_problem(versions.installed_versions())
    if problem is not None:
        pytest.fail(problem, pytrace=False)


def test_installed_pair_is_the_pinned_one():
    """pyproject.toml pins all three to one release; the environment under test has exactly it."""
    deps = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())["project"]["dependencies"]
    pins = {d.split("==")[0].strip(): d.split("==")[1].strip() for d in deps if "==" in d}
    assert set(pins) == {"mujoco", "mujoco-core", "mujoco-mjx"}
    assert len(set(pins.values())) == 1, pins
    for name, v in pins.items():
        assert metadata.version(name) == v, f"{name} {metadata.version(name)} installed, {v} pinned"


@pytest.mark.parametrize("mj, core, mjx, ok", [
    ("4.1.0", "4.1.0", "4.1.0", True),
    ("4.1.0", None, "4.1.0", True),
    ("4.0.1", "4.0.1", "3.17.0", True),  # the legacy pair of the last green CI before 4.1.0
    ("4.1.0", "4.1.0", "3.17.0", False),  # the broken fresh install
    ("4.2.0", "4.2.0", "4.1.0", False),
    ("4.1.0", "4.0.1", "4.1.0", False),
    ("4.1.0", "4.1.0", None, False),
    (None, None, "4.1.0", False),
])
def test_pair_problem(mj, core, mjx, ok):
    problem = versions.pair_problem({"mujoco": mj, "mujoco-core": core, "mujoco-mjx": mjx})
    assert (problem is None) == ok
    if not ok:
        assert "\n" not in problem and "pip install" in problem


def test_mismatch_message_names_both_and_the_fix():
    problem = versions.pair_problem({"mujoco": "4.1.0", "mujoco-core": "4.1.0", "mujoco-mjx": "3.17.0"})
    assert problem == ("mujoco 4.1.0 and mujoco-mjx 3.17.0 are not a matched pair; "
                       "pip install mujoco-mjx==4.1.0")


_FAKE_MJX = """
import sys
from importlib import metadata
real = metadata.version
metadata.version = lambda n: "3.17.0" if n == "mujoco-mjx" else real(n)
from mjx_quadarm import cli
sys.exit(cli.main({argv!r}))
"""


@pytest.mark.parametrize("argv", [["validate", "--only", "thrust_clip"], ["sweep", "sweeps/quick.toml", "--out", "x"]])
def test_quadarm_exits_2_on_a_mismatched_pair(argv, tmp_path):
    r = subprocess.run([sys.executable, "-c", _FAKE_MJX.format(argv=argv)], capture_output=True, text=True,
                       cwd=tmp_path, timeout=120)
    assert r.returncode == 2, r.stderr
    err = r.stderr.strip().splitlines()
    assert len(err) == 1, r.stderr
    assert "not a matched pair; pip install mujoco-mjx==" in err[0]
    assert not (tmp_path / "x").exists()


def test_package_import_of_mjx_refuses_a_mismatched_pair():
    code = ("from importlib import metadata\nreal = metadata.version\n"
            "metadata.version = lambda n: '3.17.0' if n == 'mujoco-mjx' else real(n)\n"
            "from mjx_quadarm.plant.versions import MujocoPairError\n"
            "try:\n    import mjx_quadarm.plant.mjx_plant\nexcept MujocoPairError as e:\n    print('refused:', e)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("refused: mujoco ") and "pip install mujoco-mjx==" in r.stdout


def test_the_cuda_extra_resolves_with_the_installed_jax(tmp_path):
    """The README's GPU line (``pip install -e ".[cuda]"``) resolves: pip's resolver on the extra's
    requirements as pyproject.toml lists them, beside the jax installed here (``--dry-run``: no CUDA
    wheel downloaded), picks the CUDA plugin of that jax release."""
    import json

    extra = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())["project"][
        "optional-dependencies"]["cuda"]
    report = tmp_path / "report.json"
    r = subprocess.run([sys.executable, "-m", "pip", "install", "--dry-run", "--quiet", "--report", str(report),
                        *extra, f"jax=={metadata.version('jax')}"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    names = {i["metadata"]["name"].lower(): i["metadata"]["version"] for i in json.loads(report.read_text())["install"]}
    plugins = {n: v for n, v in names.items() if n.startswith("jax-cuda")}
    assert plugins and set(plugins.values()) == {metadata.version("jax")}, plugins


def test_info_names_the_backend_devices_and_the_mujoco_release(capsys):
    from mjx_quadarm import cli

    assert cli.main(["info"]) == 0
    out = capsys.readouterr().out
    lines = dict((s.strip() for s in line.split("  ", 1)) for line in out.splitlines())
    assert lines["backend"] == "cpu" and "cpu" in lines["devices"]
    assert lines["mujoco-mjx"] == metadata.version("mujoco-mjx") and lines["jax"] == metadata.version("jax")
    assert "compile cache" in lines
