"""Every notebook in notebooks/ runs from top to bottom (at the small sizes of JAXAVOID_QUICK=1), so none rots."""

from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = sorted((Path(__file__).resolve().parent.parent / "notebooks").glob("*.ipynb"))


def test_the_exploration_notebook_is_there():
    assert "explore.ipynb" in {path.name for path in NOTEBOOKS}


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[path.stem for path in NOTEBOOKS])
def test_notebook_runs(path, tmp_path, monkeypatch):
    if path.stem == "learning":
        pytest.importorskip("gymnax")  # the learning notebook needs the rl extra
    notebook = nbformat.read(path, as_version=4)
    stored = [cell for cell in notebook.cells if cell.cell_type == "code" and cell.get("outputs")]
    assert not stored, f"{path.name} is stored with outputs; clear them so the file shows only the code"
    monkeypatch.setenv("JAXAVOID_QUICK", "1")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    client = NotebookClient(notebook, timeout=600, kernel_name="python3", resources={"metadata": {"path": tmp_path}})
    client.execute()
    errors = [output for cell in notebook.cells if cell.cell_type == "code" for output in cell.get("outputs", [])
              if output.get("output_type") == "error"]
    assert not errors
    assert not list(tmp_path.iterdir()), "a notebook wrote files into its working folder"
