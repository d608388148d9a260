"""Sensitivity gradients (autodiff) against central finite differences."""

import jax
import numpy as np
import pytest

from sinkrise.sensitivity import SENS_PARAMS, _params, _vector, outputs_at, sensitivity_grid


@pytest.mark.extended
def test_sensitivity_matches_finite_differences(paper):
    A, f = np.array([0.1, 0.15]), np.array([3.0, 12.0])
    ds = sensitivity_grid(paper, A, f, t1=30.0)
    x0 = np.asarray(_vector(paper))
    fun = jax.jit(lambda x, a, ff: outputs_at(x, a, ff, 0.5, paper, "derived", None, 30.0)[0])
    checked = 0
    for i, a in enumerate(A):
        for j, ff in enumerate(f):
            for k, out in enumerate(("initial_velocity", "equilibrium_depth", "event_time")):
                d = ds[f"d_{out}"].values[i, j]
                if not np.all(np.isfinite(d)):
                    continue
                for p in range(len(SENS_PARAMS)):
                    step = 1e-5 * abs(x0[p])  # the solver tolerance (1e-8) sets the FD noise floor
                    up, dn = x0.copy(), x0.copy()
                    up[p] += step
                    dn[p] -= step
                    yu = float(fun(up, a, ff)[k])
                    yd = float(fun(dn, a, ff)[k])
                    fd = (yu - yd) / (2 * step)
                    np.testing.assert_allclose(d[p], fd, rtol=3e-3, atol=1e-9 * max(1.0, abs(fd)) + 1e-12)
                    checked += 1
                E = ds[f"elasticity_{out}"].values[i, j]
                y = ds[out].values[i, j]
                np.testing.assert_allclose(E, d * x0 / y, rtol=1e-12)
    assert checked >= 30
    assert _params(x0, paper).C == paper.C


@pytest.mark.xdist_group("sensitivity")  # with the documented `sinkrise sensitivity` command (test_docs.py)
def test_sensitivity_cli(tmp_path):
    from sinkrise.cli import main

    out = tmp_path / "s"
    assert main(["sensitivity", "--out", str(out), "--na", "2", "--nf", "2", "--t1", "10"]) == 0
    assert (out / "sensitivity.nc").exists() and (out / "elasticity-initial_velocity.png").exists()
    assert main(["sensitivity", "--out", str(out), "--na", "2", "--nf", "2"]) == 2
