"""The notebooks are committed executed (a reader on the web sees the figures, from the full
run) and run top to bottom here again (on a small grid, short rollouts)."""

from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = Path(__file__).resolve().parent.parent / "notebooks"


def _images(nb) -> int:
    return sum("image/png" in o.get("data", {}) for c in nb.cells for o in c.get("outputs", []))


def _errors(nb) -> list:
    return [
        o for c in nb.cells if c.cell_type == "code" for o in c.outputs if o.output_type == "error"
    ]


@pytest.mark.parametrize("name", sorted(p.name for p in NOTEBOOKS.glob("*.ipynb")))
def test_notebook_is_committed_executed_and_runs(name, monkeypatch):
    nb = nbformat.read(NOTEBOOKS / name, as_version=4)
    code = [c for c in nb.cells if c.cell_type == "code"]
    counts = [c.execution_count for c in code]
    assert counts == list(range(1, len(code) + 1)), f"commit it executed top to bottom: {counts}"
    assert not _errors(nb) and _images(nb) >= 4, "commit it executed, with its figures"
    for cell in code:
        cell.outputs, cell.execution_count = [], None
    monkeypatch.setenv("JAXCABLE_NOTEBOOK_N", "25")  # small grid; the kernel inherits it
    monkeypatch.setenv("JAXCABLE_NOTEBOOK_FAST", "1")  # short rollouts
    # The suite's strict rank promotion (tests/conftest.py) in the kernel too: the notebook's
    # code passes it, and the kernel's kept programs (notebook 04 installs the session's
    # program store, as the command line does) have the keys of the tests' own, so it loads
    # the derivatives tests/test_design.py compiled instead of compiling them again.
    monkeypatch.setenv("JAX_NUMPY_RANK_PROMOTION", "raise")
    client = NotebookClient(
        nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(NOTEBOOKS)}}
    )
    client.execute()  # raises CellExecutionError naming the failing cell
    assert not _errors(nb)
    images = _images(nb)
    assert images >= 4, f"expected the notebook's figures to render, got {images}"
