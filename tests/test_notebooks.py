"""Notebooks are executed at tiny sizes so that they never rot, and are committed without outputs.

Every notebook's first code cell says `TINY = False`; the test sets it to True, which shrinks
each size knob (grids, fits, runs drawn) to seconds."""

from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))
EXPECTED = {"quickstart", "explore", "calibrate", "sensitivity", "claims", "dem-data"}
# run by `.ci/run` after the default run (`-m extended`): each spends 1-4 min compiling fits and
# grids in its own kernel (2-core machine: claims 246 s, sensitivity 122 s, calibrate 106 s,
# quickstart 74 s); explore and dem-data stay in the default run
EXTENDED = {"quickstart", "calibrate", "sensitivity", "claims"}


def test_every_notebook_is_here_and_clean():
    assert {p.stem for p in NOTEBOOKS} == EXPECTED
    for path in NOTEBOOKS:
        nb = nbformat.read(path, as_version=4)
        first = next(c for c in nb.cells if c.cell_type == "code")
        assert "TINY = False" in first.source, path.name
        stale = [c for c in nb.cells if c.cell_type == "code" and (c.get("outputs") or c.get("execution_count"))]
        assert not stale, f"{path.name}: committed with outputs"


def _param(path):
    # the calibrate notebook's tiny fit is the demo's (12 lab runs, 1 x (10 + 10), 2 MAP starts x
    # 20): in the demo test's worker, after it, its programs come from the session's compilation
    # cache (one core: 164 s warm against 293 s for the former 1-run tiny fit, cold)
    marks = [pytest.mark.xdist_group("demo-fit")] if path.stem == "calibrate" else []
    if path.stem in EXTENDED:
        marks.append(pytest.mark.extended)
    return pytest.param(path, marks=marks, id=path.stem)


@pytest.mark.parametrize("path", [_param(p) for p in NOTEBOOKS])
def test_notebook_runs(path, tmp_path):
    nb = nbformat.read(path, as_version=4)
    first = next(c for c in nb.cells if c.cell_type == "code")
    first.source = first.source.replace("TINY = False", "TINY = True")
    NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}).execute()
    errors = [
        o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if o.get("output_type") == "error"
    ]
    assert not errors, "\n".join("\n".join(e.get("traceback", [])) for e in errors)
