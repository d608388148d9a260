"""Notebooks are executed at tiny sizes so that they never rot, and are committed without outputs.

Every notebook's first code cell says `TINY = False`; the test sets it to True, which shrinks
each size knob (grids, fits, runs drawn) to seconds."""

from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))
EXPECTED = {"quickstart", "explore", "calibrate", "sensitivity", "claims", "dem-data"}


def test_every_notebook_is_here_and_clean():
    assert {p.stem for p in NOTEBOOKS} == EXPECTED
    for path in NOTEBOOKS:
        nb = nbformat.read(path, as_version=4)
        first = next(c for c in nb.cells if c.cell_type == "code")
        assert "TINY = False" in first.source, path.name
        stale = [c for c in nb.cells if c.cell_type == "code" and (c.get("outputs") or c.get("execution_count"))]
        assert not stale, f"{path.name}: committed with outputs"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_runs(path, tmp_path):
    nb = nbformat.read(path, as_version=4)
    first = next(c for c in nb.cells if c.cell_type == "code")
    first.source = first.source.replace("TINY = False", "TINY = True")
    NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}).execute()
    errors = [
        o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if o.get("output_type") == "error"
    ]
    assert not errors, "\n".join("\n".join(e.get("traceback", [])) for e in errors)
