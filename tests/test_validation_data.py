"""The validation DEM runs (issue: predict runs no fit has seen) are shipped apart from the training
runs and read by nothing that fits: only the validation step may load them."""

from pathlib import Path

import numpy as np

from sinkrise import data

ROOT = Path(__file__).resolve().parents[1]
VALIDATION = ROOT / "data" / "dem" / "lab-validation-trajectories.nc"
NAMES = ("lab-validation", "validation-records")
# the replicate runs (training points in a bed from another seed) are predicted, never fitted, too
NAMES += ("lab-replicates", "replicate-records")
# the one place allowed to read them: the prediction report's validation step
ALLOWED: set[str] = {"inference/predict_dem.py"}


def test_no_fitting_code_reads_the_validation_runs():
    readers = []
    for folder in ("src", "inference", "benchmarks", "notebooks"):
        for path in (ROOT / folder).rglob("*"):
            if path.suffix not in (".py", ".ipynb") or "__pycache__" in path.parts:
                continue
            text = path.read_text(errors="replace")
            if any(name in text for name in NAMES):
                readers.append(str(path.relative_to(ROOT)))
    assert sorted(set(readers) - ALLOWED) == []


def test_validation_runs_are_new_points_with_provenance():
    val = data.load(VALIDATION)
    train = data.load(ROOT / "data" / "dem" / "lab-trajectories.nc")
    seen = {r.design_point for r in train.runs}
    assert len(val.runs) >= 1
    for r in val.runs:
        assert r.design_point not in seen
        assert r.source == "dem" and "LIGGGHTS-PUBLIC 3.8.0" in r.provenance
        # the same settled bed as the training runs (re-settled from the same seed and deck)
        np.testing.assert_allclose(r.h0, train.runs[0].h0, rtol=0, atol=1e-12)
