"""The DEM's run-to-run spread: replicate runs of the same (A, f) from beds poured with other seeds."""

import numpy as np
import pytest

from sinkrise import dem
from sinkrise.data import Run, TrajectorySet
from sinkrise.dem import campaign
from sinkrise.dem.reproducibility import replicate_pairs, rise_speed


def _run(rid, A, f, h0, t, h):
    return Run(rid, A, f, h0, 0.06, 5000.0, np.asarray(t, float), np.asarray(h, float))


def test_rise_speed_of_a_straight_line():
    t = np.arange(0.025, 4.0, 0.05)
    assert rise_speed(t, 0.3 - 0.05 * t) == pytest.approx(0.05)
    assert rise_speed(t, 0.3 + 0.01 * t) == pytest.approx(-0.01)


def test_replicate_pairs_measure_the_difference_of_depth_changes():
    t = np.arange(0.025, 3.0, 0.05)
    drift = 0.01 * t  # the replicate rises 1 cm/s faster
    a = TrajectorySet([_run("lab-A0.100-f4", 0.1, 4, 0.30, t, 0.30 - 0.05 * t),
                       _run("lab-A0.100-f8", 0.1, 8, 0.30, t, 0.30 - 0.02 * t)])  # fmt: skip
    # other settled surface (h0 3 mm deeper) and shorter: compared on depth changes over the common span
    tb = t[t < 2.0]
    b = TrajectorySet([_run("lab-s2-A0.100-f4", 0.1, 4, 0.303, tb, 0.303 - 0.05 * tb - drift[t < 2.0]),
                       _run("lab-s2-A0.050-f4", 0.05, 4, 0.303, tb, 0.303 - 0.01 * tb)])  # fmt: skip
    rows = replicate_pairs(a, b)
    assert len(rows) == 1  # (0.05, 4) has no original
    r = rows[0]
    assert r["run_ids"] == ("lab-A0.100-f4", "lab-s2-A0.100-f4")
    assert r["h0"] == (0.30, 0.303)
    d = 0.01 * tb
    assert r["n"] == tb.size
    assert r["rmse"] == pytest.approx(np.sqrt(np.mean(d**2)))
    assert r["max_abs"] == pytest.approx(d[-1])
    assert r["floor"] == pytest.approx(r["rmse"] / np.sqrt(2))
    assert r["lag1"] == pytest.approx(1.0, abs=1e-9)  # a drift: perfectly correlated from point to point
    assert r["rise_speed"][0] == pytest.approx(0.05) and r["rise_speed"][1] == pytest.approx(0.06)


def test_identical_runs_have_no_spread():
    t = np.arange(0.025, 2.0, 0.05)
    a = TrajectorySet([_run("x", 0.1, 4, 0.3, t, 0.3 - 0.04 * t)])
    r = replicate_pairs(a, a)[0]
    assert r["rmse"] == 0.0 and r["max_abs"] == 0.0 and np.isnan(r["lag1"])


def test_run_ids_name_a_seed_other_than_the_presets():
    assert campaign.run_id(dem.preset("lab"), 0.1, 4) == "lab-A0.100-f4"
    assert campaign.run_id(dem.preset("lab", seed=2), 0.1, 4) == "lab-s2-A0.100-f4"
    assert campaign.run_id(dem.preset("paper", seed=7), 0.1, 12) == "paper-s7-A0.100-f12"


def test_shipped_replicates_repeat_training_points_in_another_bed():
    import json
    from pathlib import Path

    from sinkrise import data

    dem_dir = Path(__file__).resolve().parents[1] / "data" / "dem"
    train = data.load(dem_dir / "lab-trajectories.nc")
    reps = data.load(dem_dir / "lab-replicates-trajectories.nc")
    spec = json.loads((dem_dir / "campaign-lab-replicates.json").read_text())
    assert len(reps.runs) == len(spec["runs"])
    rows = replicate_pairs(train, reps)
    assert len(rows) == len(reps.runs)  # every replicate has its training run
    for r in reps.runs:
        prov = json.loads(r.provenance)
        assert prov["seed"] == spec["overrides"]["seed"] != json.loads(train.runs[0].provenance)["seed"]
        assert prov["liggghts_version"] == "LIGGGHTS-PUBLIC 3.8.0" and r.run_id.startswith("lab-s2-")
        assert abs(r.h0 - train.runs[0].h0) > 1e-5  # another packing settles to another surface
    for row in rows:
        assert 0.0 < row["rmse"] < 0.2 and row["n"] >= 10
