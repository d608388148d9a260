"""The smooth model's A/B switch (`Model.switch`): "clipped" (the form of every fit made before
the soft switch) leaves a square-root cusp in dh/dt where A omega = v_c(h); "soft" (the default since)
evaluates the B branch at a smooth minimum of r = v_c / (A omega) and 1, which does not. Checked at
the point that made the likelihood rough: `persistent-lift` at its archived posterior median on
lab A = 0.1 m, 8 Hz (benchmarks/log.md, "The smooth model's A/B switch")."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import arviz as az
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import sinkrise as sr
from sinkrise.calibration import FIT_PARAMS, FitSettings, fitted_model, params_from

ROOT = Path(__file__).resolve().parents[1]
ARCHIVE = ROOT / "inference" / "fits" / "prediction" / "persistent-lift-iid.nc"
A, F = 0.1, 8.0  # the lab run lab-A0.100-f8


@pytest.fixture(scope="module")
def run():
    from sinkrise.data import load

    (r,) = [r for r in load(ROOT / "data" / "dem" / "lab-trajectories.nc").runs if r.run_id == "lab-A0.100-f8"]
    return r


@pytest.fixture(scope="module")
def median_point(run):
    idata = az.from_netcdf(ARCHIVE)
    names = FIT_PARAMS + tuple(sr.resolve_model("persistent-lift").own_fields())
    theta = {k: jnp.asarray(idata.posterior[k].median(("chain", "draw")).values) for k in names}
    base = sr.Params.paper(R=run.R, rho_m=run.rho_m, H=run.H)
    return idata, params_from(theta, base), theta


def _models(theta):
    base = sr.resolve_model("persistent-lift").with_values(theta)
    return {s: dataclasses.replace(base, switch=s) for s in ("clipped", "soft")}


def _r(p, model, h):
    omega = 2 * np.pi * F
    return float(model.effective_params(p, A, omega).vc(h)) / (A * omega)


def _switch_depth(p, model, h0):
    """The depth h* where A omega = v_c(h) (r = 1), by bisection on r(h) - 1."""
    omega = 2 * np.pi * F
    q = model.effective_params(p, A, omega)
    lo, hi = float(p.R) + 1e-4, h0
    f_lo = float(q.vc(lo)) / (A * omega) - 1.0
    assert f_lo * (float(q.vc(hi)) / (A * omega) - 1.0) < 0, "no A/B switch on the way"
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        f_mid = float(q.vc(mid)) / (A * omega) - 1.0
        lo, hi, f_lo = (mid, hi, f_mid) if f_mid * f_lo > 0 else (lo, mid, f_lo)
    return 0.5 * (lo + hi)


def test_soft_switch_removes_the_cusp_of_the_smooth_model(median_point, run):
    """One-sided slopes of dh/dt at the switch: the clipped form's differ by far more than its
    curvature allows (the cusp), the soft form's agree; jax.grad is finite at the switch in both;
    away from the switch the two smoothings agree to the smoothing's own order."""
    _, p, theta = median_point
    models = _models(theta)
    h_star = _switch_depth(p, models["soft"], run.h0)
    d = 2e-6
    jumps = {}
    for s, m in models.items():
        rate = jax.jit(lambda h, m=m: sr.depth_rate(h, A, F, p, m, 0.02))
        r0, rl, rr = (float(rate(h_star + k * d)) for k in (0.0, -1.0, 1.0))
        r2l, r2r = float(rate(h_star - 2 * d)), float(rate(h_star + 2 * d))
        left, right = (r0 - rl) / d, (rr - r0) / d
        scale = max(abs((rl - r2l) / d), abs((r2r - rr) / d), 1e-3)  # the slopes one step further out
        jumps[s] = abs(right - left) / scale
        g = float(jax.grad(lambda h, m=m: sr.depth_rate(h, A, F, p, m, 0.02))(h_star))
        assert np.isfinite(g), (s, g)
    assert jumps["clipped"] > 0.5, jumps  # the slope changes sign or doubles across one step
    assert jumps["soft"] < 0.01, jumps
    for h in (0.2, 0.3):  # r = 1.12, 1.13: 6 logistic widths from the switch (measured rel. 4e-4, 2e-4)
        assert abs(_r(p, models["soft"], h) - 1.0) > 0.1
        a, b = (float(sr.depth_rate(h, A, F, p, m, 0.02)) for m in models.values())
        assert a == pytest.approx(b, rel=1e-3), h


def test_quadrature_meets_diffrax_on_the_run_that_crosses_the_switch(median_point, run):
    """Depths of lab A = 0.1 m, 8 Hz at its observation times: the quadrature at the likelihood's
    settings against diffrax at rtol 1e-12. With the cusp (clipped) the quadrature is ~1e-5 m off
    at 96 panels (its Gauss panels straddle the cusp); with the soft switch it agrees to < 2e-7 m
    at 96 and to < 2e-6 m at the likelihood's 32 (measured 6e-7 m)."""
    from sinkrise.calibration import SOLVER_SETTINGS

    _, p, theta = median_point
    t = jnp.asarray(run.t)
    err = {}
    for s, m in _models(theta).items():
        ref = sr.trajectory(A, F, run.h0, p, m, 0.02, save_times=t, rtol=1e-12, atol=1e-14, max_steps=16384).h
        for n in (96, SOLVER_SETTINGS["quadrature"]["n_nodes"]):
            opts = SOLVER_SETTINGS["quadrature"] | {"n_nodes": n}
            quad = sr.trajectory(A, F, run.h0, p, m, 0.02, save_times=t, **opts).h
            err[s, n] = float(jnp.max(jnp.abs(quad - ref)))
    assert SOLVER_SETTINGS["quadrature"]["n_nodes"] == 32
    assert err["clipped", 96] > 1e-6, err
    assert err["soft", 96] < 2e-7, err
    assert err["soft", 32] < 2e-6, err


def test_fits_record_their_switch_and_are_predicted_with_it(median_point):
    """A fit that records no switch (every archive made before it was recorded) is read back as "clipped";
    FitSettings records its own and refuses an unknown one, naming it."""
    idata, _, _ = median_point
    assert idata.posterior.attrs["smooth_switch"] == "soft"  # refitted with the soft switch
    assert fitted_model(idata)[0].switch == "soft"
    old = az.from_netcdf(ARCHIVE.with_name("speed-amplitude-ratchet-iid-seed1.nc"))  # fitted before the choice
    assert "smooth_switch" not in old.posterior.attrs
    model, smooth, likelihood = fitted_model(old)
    assert (model.name, model.switch, smooth, likelihood) == ("speed-amplitude-ratchet", "clipped", 0.02, "iid")
    tagged = old.copy()
    tagged.posterior.attrs["smooth_switch"] = "soft"
    assert fitted_model(tagged)[0].switch == "soft"
    assert FitSettings(variant="ratchet", switch="soft").model == dataclasses.replace(
        sr.resolve_model("ratchet"), switch="soft"
    )
    # the default everywhere is soft: the Model, the fit's settings and calibrate's option
    from sinkrise.cli import build_parser

    args = build_parser().parse_args(["calibrate", "x.nc", "--out", "p.nc"])
    assert sr.DEFAULT_SWITCH == sr.MODELS["derived"].switch == FitSettings().switch == args.switch == "soft"
    assert FitSettings().model.switch == "soft"
    with pytest.raises(ValueError, match="switch.*soft, clipped.*'smooth'"):
        FitSettings(switch="smooth")
    with pytest.raises(ValueError, match="switch"):
        sr.Model("derived", switch="cusp")


def test_cli_rejects_an_unknown_switch(tmp_path, capsys):
    from sinkrise.cli import main

    out = tmp_path / "p.nc"
    code = main(["calibrate", "data/dem/lab-trajectories.nc", "--switch", "smooth", "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "`--switch` must be one of soft, clipped" in err[0] and not out.exists()


@pytest.mark.parametrize("switch", ["soft", "clipped"])
def test_benchmark_reference_eom_takes_the_switch(switch, monkeypatch):
    """The benchmarks' plain-numpy EoM (`benchmarks/bench_grid.NumpyEoM`, the reference that
    `bench_calibration.py` runs inside emcee) is the library's smooth `derived` dh/dt with either
    switch, across A, B and the switch itself: so both samplers target the same posterior."""
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    from bench_grid import NumpyEoM

    p = sr.Params.paper()
    model = dataclasses.replace(sr.MODELS["derived"], switch=switch)
    worst = 0.0
    for amp in (0.05, 0.1, 0.15):
        for f in (2.0, 6.0, 12.0, 16.0):
            ref = NumpyEoM(p, amp, f, "derived", width=0.02, switch=switch)
            for h in np.linspace(0.05, 0.5, 25):
                lib = float(sr.depth_rate(h, amp, f, p, model, smooth=0.02))
                worst = max(worst, abs(lib - ref(0.0, [h])[0]) / max(abs(lib), 1e-6))
    assert worst < 1e-9
