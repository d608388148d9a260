"""The solvers' one options object (`sinkrise.SolverOptions`): validated once, the same fields for
`trajectory`, `simulate`, the grids and calibration; and the input rules found by reading the code
as a newcomer (a start depth that is not the first observed depth)."""

import dataclasses

import numpy as np
import pytest

import sinkrise as sr
from sinkrise.calibration import SOLVER_SETTINGS
from sinkrise.data import DataError, Run, TrajectorySet


def test_every_option_is_one_field_and_is_validated_once():
    opts = sr.SolverOptions()
    assert {f.name for f in dataclasses.fields(opts)} == {"solver", "rtol", "atol", "eq_tol", "max_steps", "n_grid",
                                                          "checkpoints", "n_nodes", "n_newton", "adjoint", "window"}  # fmt: skip
    assert hash(opts) == hash(sr.SolverOptions())  # static in compiled programs
    for settings in SOLVER_SETTINGS.values():  # calibration's settings are valid options
        assert sr.SolverOptions.of(**settings).solver == settings["solver"]
    for bad, match in [
        (dict(solver="euler"), "`solver` must be one of diffrax, quadrature; got 'euler'"),
        (dict(rtol=0.0), r"`rtol` must be in \(0, inf\)"),
        (dict(eq_tol=float("nan")), "`eq_tol` must be finite"),
        (dict(max_steps=10.5), "`max_steps` must be an integer >= 1, got 10.5"),
        (dict(n_grid=1), "`n_grid` must be an integer >= 2"),
        (dict(n_newton=-1), "`n_newton` must be an integer >= 0"),
        (dict(window="no"), "`window` must be True or False"),
    ]:
        with pytest.raises(sr.ParameterError, match=match):
            sr.SolverOptions(**bad)
    with pytest.raises(TypeError, match=r"unknown solver option\(s\) \['windows'\]; allowed: \['adjoint'"):
        sr.simulate(0.1, 4.0, 0.3, windows=False)


def test_simulate_takes_every_option_trajectory_takes(paper):
    """`simulate(..., window=False)` was refused although `trajectory` took it: now both read one
    `SolverOptions`, by fields or whole, and give the same trajectory."""
    kw = dict(smooth=0.02, t1=6.0, n_save=13)
    a = sr.simulate(0.1, 6.0, 0.3, paper, "derived", solver="quadrature", window=False, **kw)
    opts = sr.SolverOptions(solver="quadrature", window=False)
    b = sr.simulate(0.1, 6.0, 0.3, paper, "derived", options=opts, **kw)
    c = sr.trajectory(0.1, 6.0, 0.3, paper, "derived", options=opts, **kw)
    np.testing.assert_array_equal(np.asarray(a.h), np.asarray(b.h))
    np.testing.assert_allclose(np.asarray(a.h), np.asarray(c.h), rtol=1e-11)  # compiled against op by op
    windowed = sr.simulate(0.1, 6.0, 0.3, paper, "derived", solver="quadrature", **kw)
    np.testing.assert_allclose(np.asarray(a.h), np.asarray(windowed.h), atol=1e-4)  # another panel layout
    grid = sr.simulate_grid([0.1], [6.0], 0.3, paper, "derived", solver="quadrature", window=False, **kw)
    np.testing.assert_allclose(np.asarray(grid.h)[0, 0], np.asarray(a.h), rtol=1e-11)  # vmapped


def _run(h0, h_first, sigma=None):
    t = np.array([0.0, 1.0, 2.0])
    h = np.array([h_first, 0.29, 0.28])
    return Run(run_id="r1", A=0.1, f=4.0, h0=h0, R=0.06, rho_m=5000.0, H=1.0, source="digitised", t=t, h=h,
               sigma=None if sigma is None else np.full(3, sigma))  # fmt: skip


def test_a_start_depth_that_is_not_the_first_observed_depth_is_refused(tmp_path):
    """h0 is the depth at t = 0: a run whose sample at t = 0 is more than 5 mm (or 3 sigma) from it
    is a one-line DataError naming the run and both depths, in memory and on load, and nothing is
    written."""
    TrajectorySet([_run(0.3, 0.303)]).validate()  # a digitising error
    TrajectorySet([_run(0.3, 0.33, sigma=0.011)]).validate()  # within 3 sigma
    with pytest.raises(DataError, match=r"run 'r1': `h0` = 0.3 m but its depth at t = 0 is 0.35 m; h0 is the depth"):
        TrajectorySet([_run(0.3, 0.35)]).validate()
    # a file written by another tool with the mismatch is refused on load
    good = TrajectorySet([_run(0.3, 0.3)]).validate()
    path = tmp_path / "runs.nc"
    sr.data.save(good, path)
    import xarray as xr

    ds = xr.load_dataset(path, engine="h5netcdf")
    ds["h0"].values[:] = 0.4
    bad = tmp_path / "bad.nc"
    ds.to_netcdf(bad, engine="h5netcdf")
    with pytest.raises(DataError, match=r"bad.nc: run 'r1': `h0` = 0.4 m but its depth at t = 0 is 0.3 m"):
        sr.data.load(bad)
    # a run observed only from a later time has no sample to compare
    t = np.array([0.5, 1.0])
    TrajectorySet([Run(run_id="r2", A=0.1, f=4.0, h0=0.3, R=0.06, rho_m=5000.0, H=1.0, source="digitised",
                       t=t, h=np.array([0.35, 0.34]))]).validate()  # fmt: skip
