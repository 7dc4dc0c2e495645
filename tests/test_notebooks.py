"""Every notebook in notebooks/ runs top to bottom in a fresh kernel."""

import pathlib

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

ROOT = pathlib.Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs(path, tmp_path, monkeypatch):
    # the notebooks show their figures inline; headless here (the kernel inherits
    # the environment), so no notebook needs to force a backend itself
    monkeypatch.setenv("MPLBACKEND", "Agg")
    nb = nbformat.read(path, as_version=4)
    text = "".join(c.source for c in nb.cells if c.cell_type == "code")
    assert 'matplotlib.use("Agg")' not in text, f"{path.name} forces a backend"
    assert not any(
        cell.get("outputs") for cell in nb.cells if cell.cell_type == "code"
    ), f"{path.name} is committed with outputs; clear them"
    client = nbclient.NotebookClient(
        nb,
        timeout=600,
        kernel_name="python3",
        resources={"metadata": {"path": str(ROOT)}},
    )
    client.execute()


CALIBRATIONS = ("calibrate_bccm", "calibrate_stress", "travel_distance")


@pytest.mark.parametrize("name", CALIBRATIONS)
def test_calibration_notebooks_walk_a_gradient_step(name):
    """Each calibration notebook calls jax.grad (or equinox.filter_grad) itself,
    checks it against a finite difference and takes one step by hand."""
    nb = nbformat.read(ROOT / "notebooks" / f"{name}.ipynb", as_version=4)
    text = "".join(c.source for c in nb.cells if c.cell_type == "code")
    assert "jax.grad(" in text or "filter_grad(" in text
    assert "central difference" in text and "downhill(" in text
