"""The trajectory data format: round trips, loader error paths (file, row and field named),
refusal to overwrite, the WebPlotDigitizer reader and the synthetic-data script."""

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sinkrise import data

ROOT = Path(__file__).resolve().parents[1]


def small_set():
    runs = [
        data.Run("r1", 0.1, 4.0, 0.5, 0.06, 5000.0, np.array([0.0, 1.0, 2.0]), np.array([0.5, 0.45, 0.4]),
                 sigma=np.array([1e-3, 1e-3, 2e-3]), mu=0.5, H=1.0, source="synthetic", provenance='{"a": 1}'),
        data.Run("r2", 0.15, 10.0, 0.3, 0.06, 5000.0, np.array([0.0, 0.5]), np.array([0.3, 0.35]),
                 sigma=np.array([1e-3, 1e-3])),
    ]  # fmt: skip
    return data.TrajectorySet(runs, {"truth": {"C": 1600.0}})


@pytest.mark.parametrize("name", ["set.nc", "csvdir"])
def test_round_trip(tmp_path, name):
    ts = small_set()
    path = data.save(ts, tmp_path / name)
    back = data.load(path)
    assert back.attrs == ts.attrs and [r.run_id for r in back.runs] == ["r1", "r2"]
    for a, b in zip(ts.runs, back.runs):
        for k in ("A", "f", "h0", "R", "rho_m"):
            assert getattr(a, k) == getattr(b, k)
        np.testing.assert_array_equal(a.t, b.t)
        np.testing.assert_array_equal(a.h, b.h)
        np.testing.assert_array_equal(a.sigma, b.sigma)
        assert (math.isnan(a.mu) and math.isnan(b.mu)) or a.mu == b.mu
        assert a.provenance == b.provenance and a.source == b.source


@pytest.mark.parametrize("name", ["set.nc", "csvdir"])
def test_refuses_to_overwrite(tmp_path, name):
    path = data.save(small_set(), tmp_path / name)
    before = sorted(p.read_bytes() for p in ([path] if path.is_file() else path.iterdir()))
    with pytest.raises(FileExistsError, match="refusing to overwrite"):
        data.save(small_set(), path)
    after = sorted(p.read_bytes() for p in ([path] if path.is_file() else path.iterdir()))
    assert before == after
    data.save(small_set(), path, overwrite=True)


def test_failed_csv_overwrite_leaves_the_old_dataset_whole(tmp_path):
    """A CSV save that fails half way (one run with sigma, one without) changes no file and
    leaves no temporary: the three files are moved into place together."""
    import dataclasses

    path = data.save(small_set(), tmp_path / "csvdir")
    before = {p.name: p.read_bytes() for p in path.iterdir()}
    runs = small_set().runs
    bad = data.TrajectorySet([runs[0], dataclasses.replace(runs[1], sigma=None, source="other")], {"new": 1})
    with pytest.raises(data.DataError, match="`sigma` must be given for every run or none"):
        data.save(bad, path, overwrite=True)
    assert {p.name: p.read_bytes() for p in path.iterdir()} == before


def write_csv(tmp_path, runs_text, samples_text):
    d = tmp_path / "ds"
    d.mkdir()
    (d / "runs.csv").write_text(runs_text)
    (d / "samples.csv").write_text(samples_text)
    return d


GOOD_RUNS = "run_id,A [m],f [Hz],h0 [m],R [m],rho_m [kg/m^3]\nr1,0.1,4,0.5,0.06,5000\n"
GOOD_SAMPLES = "run_id,t [s],h [m]\nr1,0,0.5\nr1,1,0.45\n"


@pytest.mark.parametrize(
    "runs,samples,match",
    [
        (GOOD_RUNS.replace("A [m]", "A [cm]"), GOOD_SAMPLES, r"runs.csv: row 1: field `A` is in 'cm'"),
        (GOOD_RUNS.replace(",5000", ",-5000"), GOOD_SAMPLES, r"runs.csv: row 2: field `rho_m` must be a finite number"),
        (GOOD_RUNS.replace(",0.1,", ",abc,"), GOOD_SAMPLES, r"runs.csv: row 2: field `A` is not a number: 'abc'"),
        (GOOD_RUNS.replace(",4,", ",nan,"), GOOD_SAMPLES, r"runs.csv: row 2: field `f` must be finite"),
        (
            GOOD_RUNS.replace(",0.5,", ",0.01,"),
            GOOD_SAMPLES,
            r"runs.csv: row 2: field `h0` must be a finite number in \(0.06",
        ),
        (GOOD_RUNS.replace("rho_m [kg/m^3]", "rho [kg/m^3]"), GOOD_SAMPLES, r"row 1: unknown column `rho`"),
        (GOOD_RUNS, GOOD_SAMPLES.replace("r1,1,0.45", "r1,1,-0.45"), r"samples.csv: row 3: field `h`"),
        (
            GOOD_RUNS,
            GOOD_SAMPLES.replace("r1,1,0.45", "r2,1,0.45"),
            r"samples.csv: row 3: field `run_id` 'r2' is not in",
        ),
        (GOOD_RUNS, GOOD_SAMPLES.replace("r1,1,0.45", "r1,0,0.45"), r"field `t` must increase strictly"),
        (GOOD_RUNS, GOOD_SAMPLES.replace("r1,1,0.45", "r1,1"), r"samples.csv: row 3: expected 3 fields, got 2"),
        (GOOD_RUNS + "r1,0.1,4,0.5,0.06,5000\n", GOOD_SAMPLES, r"run_id 'r1' appears more than once"),
        # an observed depth below the bed's floor (5 m in a 0.6 m bed): the sample's row, the field, the range
        (
            GOOD_RUNS.replace("rho_m [kg/m^3]", "rho_m [kg/m^3],H [m]").replace(",5000\n", ",5000,0.6\n"),
            GOOD_SAMPLES.replace("r1,1,0.45", "r1,1,5"),
            r"samples.csv: row 3: field `h` must be a finite number in \(0, 0.6\), got 5",
        ),
    ],
)
def test_csv_loader_errors(tmp_path, runs, samples, match):
    with pytest.raises(data.DataError, match=match):
        data.load(write_csv(tmp_path, runs, samples))


def test_depth_outside_the_bed_is_rejected_in_memory_too():
    import dataclasses

    r = small_set().runs[0]
    bad = dataclasses.replace(r, H=0.6, h=np.where(np.arange(len(r.h)) == 2, 5.0, np.minimum(r.h, 0.5)))
    with pytest.raises(data.DataError, match=r"field `h` must be a depth in \(0, H = 0.6\) m \(sample 3: 5 m\)"):
        data.TrajectorySet([bad], {}).validate()


def test_missing_and_malformed_files(tmp_path):
    with pytest.raises(data.DataError, match="file not found"):
        data.load(tmp_path / "none.nc")
    bad = tmp_path / "bad.nc"
    bad.write_text("not netcdf")
    with pytest.raises(data.DataError, match="bad.nc: not a readable netCDF"):
        data.load(bad)
    with pytest.raises(data.DataError, match="runs.csv: file not found"):
        (tmp_path / "empty").mkdir()
        data.load(tmp_path / "empty")


def test_webplotdigitizer(tmp_path):
    csv_text = "run a,,run b,\nX,Y,X,Y\n0,0.5,0,0.3\n1.0,0.45,0.5,0.32\n2.0,0.41,,\n0.5,0.47,,\n"
    path = tmp_path / "wpd.csv"
    path.write_text(csv_text)
    runs = [dict(A=0.1, f=4, h0=0.5, R=0.06, rho_m=5000), dict(A=0.1, f=12, h0=0.3, R=0.06, rho_m=5000, t_scale=1.0)]
    ts = data.load_webplotdigitizer(path, runs)
    assert [r.run_id for r in ts.runs] == ["run a", "run b"]
    np.testing.assert_array_equal(ts["run a"].t, [0, 0.5, 1, 2])  # sorted
    np.testing.assert_array_equal(ts["run b"].h, [0.3, 0.32])
    assert ts["run a"].source == "digitised"
    with pytest.raises(data.DataError, match="2 series in the file but 1 run"):
        data.load_webplotdigitizer(path, runs[:1])
    path.write_text(csv_text.replace("1.0,0.45", "1.0,oops"))
    with pytest.raises(data.DataError, match=r"wpd.csv: row 4: series 'run a': non-numeric"):
        data.load_webplotdigitizer(path, runs)


def test_synthetic_script_records_truth(tmp_path):
    out = tmp_path / "syn.nc"
    cmd = [sys.executable, str(ROOT / "inference" / "make_synthetic.py"), str(out), "--seed", "3", "--n-obs", "11"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    ts = data.load(out)
    assert ts.attrs["truth"]["C"] == 1600.0 and ts.attrs["seed"] == 3 and len(ts) == 5
    assert all(r.source == "synthetic" and len(r.t) <= 11 for r in ts.runs)
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert again.returncode == 2 and "refusing to overwrite" in again.stderr


def test_shipped_dem_dataset_loads():
    ts = data.load(ROOT / "data" / "dem" / "lab-trajectories.nc")
    spec = json.loads((ROOT / "data" / "dem" / "campaign-lab.json").read_text())
    # the whole committed campaign, nothing else
    assert sorted((r.A, r.f) for r in ts.runs) == sorted((float(x["A"]), float(x["f"])) for x in spec["runs"])
    for r in ts.runs:  # each to the surface region or the full duration (one 0.05 s window short)
        assert r.t[-1] > spec["duration"] - 0.1 or r.h[-1] < r.R + 0.02, r.run_id
    for r in ts.runs:
        assert r.source == "dem" and r.R == 0.06 and r.sigma is not None
        prov = json.loads(r.provenance)
        assert prov["liggghts_version"].startswith("LIGGGHTS") and len(prov["deck_hash"]) == 64
