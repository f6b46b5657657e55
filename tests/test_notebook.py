"""``examples/quickstart.ipynb``: committed without outputs, and it runs top to bottom (nbclient) on
a small spec (tests/data/api_small.toml in place of sweeps/quick.toml)."""

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOK = ROOT / "examples" / "quickstart.ipynb"


def _outputs(cell):
    return [o.get("text", "") + str(o.get("data", {}).get("text/plain", "")) for o in cell.get("outputs", [])]


def test_the_notebook_is_committed_without_outputs():
    import nbformat

    nb = nbformat.read(NOTEBOOK, as_version=4)
    nbformat.validate(nb)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert len(code) >= 6
    assert all(c.outputs == [] and c.execution_count is None for c in code), "strip the outputs before committing"


@pytest.mark.slow  # a sweep, a rollout and the tuner's compile on 2 cores: a few minutes
def test_the_quickstart_notebook_runs(tmp_path, monkeypatch):
    import nbclient
    import nbformat

    monkeypatch.setenv("QUADARM_NOTEBOOK_SPEC", str(ROOT / "tests" / "data" / "api_small.toml"))
    monkeypatch.setenv("QUADARM_NOTEBOOK_OUT", str(tmp_path / "out"))
    nb = nbformat.read(NOTEBOOK, as_version=4)
    nbclient.NotebookClient(nb, timeout=1800, kernel_name="python3",
                            resources={"metadata": {"path": str(ROOT / "examples")}}).execute()
    text = "\n".join(t for c in nb.cells if c.cell_type == "code" for t in _outputs(c))
    assert "backend" in text and "4 rows, 4 computed" in text and "Table 7" in text
    images = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if "image/png" in o.get("data", {})]
    assert len(images) == 2  # the figure and the rendered frame
    assert (tmp_path / "out" / "render" / "flight.png").exists()
    assert (tmp_path / "out" / "tune" / "tuning" / "tune.json").exists()
