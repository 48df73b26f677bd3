"""The notebooks run end to end on small settings (``GMDS_JAX_NOTEBOOK_SMALL``), so that they
cannot rot; the saved copies keep their full-size outputs."""

import os
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

NOTEBOOKS = Path(__file__).resolve().parent.parent / "notebooks"
MYTH_TOOLS = NOTEBOOKS.parent.parent / "shared" / "data" / "myth-tools"


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(p.name for p in NOTEBOOKS.glob("*.ipynb")))
def test_notebook_runs(name, monkeypatch):
    if name.startswith("03_") and not (os.environ.get("GMDS_DATA") or MYTH_TOOLS.is_dir()):
        pytest.skip("the partial-similarity notebook needs the myth-tools folder (GMDS_DATA)")
    monkeypatch.setenv("GMDS_JAX_NOTEBOOK_SMALL", "1")
    notebook = nbformat.read(NOTEBOOKS / name, as_version=4)
    client = nbclient.NotebookClient(
        notebook,
        timeout=900,
        kernel_name="python3",
        resources={"metadata": {"path": str(NOTEBOOKS)}},
    )
    client.execute()  # raises CellExecutionError naming the failing cell
    errors = [
        o for c in notebook.cells for o in c.get("outputs", []) if o.get("output_type") == "error"
    ]
    assert not errors
