"""Sensitivity gradients by autodiff: derivatives and elasticities d ln y / d ln theta of the
initial velocity, equilibrium depth and event time with respect to every parameter, over an
(A, f) grid."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import xarray as xr

from ._params import Params, SaturatingVc
from ._simulate import af_grid
from ._trajectory import FATES, trajectory

__all__ = ["SENS_PARAMS", "OUTPUTS", "sensitivity_grid", "plot_elasticities"]

from .plotting import plot_elasticities  # noqa: E402  (drawn in the plotting module; re-exported here)

SENS_PARAMS = ("R", "rho_m", "rho_b", "C", "C_sink", "alpha", "beta", "eta", "v_inf", "vc_length")
OUTPUTS = ("initial_velocity", "equilibrium_depth", "event_time")


def _vector(p: Params):
    return jnp.array(
        [p.R, p.rho_m, p.rho_b, p.C, p.C_sink, p.alpha, p.beta, p.eta, p.vc.v_inf, p.vc.length], dtype=float
    )


def _params(x, base: Params) -> Params:
    return Params(R=x[0], rho_m=x[1], rho_b=x[2], H=base.H, g=base.g, C=x[3], C_sink=x[4], alpha=x[5], beta=x[6],
                  eta=x[7], vc=SaturatingVc(v_inf=x[8], length=x[9]))  # fmt: skip


def outputs_at(x, A, f, h0, base, variant, smooth, t1):
    """(initial velocity, equilibrium depth, event time) at one (A, f), non-finite values as 0
    (their gradients are then 0 and masked by the caller)."""
    tr = trajectory(A, f, h0, _params(x, base), variant, smooth, t1=t1, n_save=2)
    y = jnp.stack([tr.initial_velocity, tr.equilibrium_depth, tr.event_time])
    return jnp.where(jnp.isfinite(y), y, 0.0), jnp.isfinite(y) & jnp.array(
        [True, True, tr.fate != FATES.index("equilibrium")]
    )


@eqx.filter_jit
def _grid_program(x0, AA, FF, h0, base, variant, smooth, t1):
    """Values, validity and Jacobians at every grid point, one program per grid shape and
    options: a module-level function, so later grids of the same shape (new parameter values,
    new amplitudes) reuse the compiled program instead of tracing and compiling it again."""

    def one(a, ff):
        y, ok = outputs_at(x0, a, ff, h0, base, variant, smooth, t1)
        J = jax.jacrev(lambda x: outputs_at(x, a, ff, h0, base, variant, smooth, t1)[0])(x0)
        return y, ok, J

    return jax.vmap(one)(AA, FF)


GRID_A = np.linspace(0.05, 0.25, 9)
GRID_F = np.linspace(1.0, 20.0, 10)


def sensitivity_grid(params: Params | None = None, amplitudes=GRID_A, frequencies=GRID_F, h0: float = 0.5, variant: str = "derived",
                     smooth=None, t1: float = 60.0) -> xr.Dataset:  # fmt: skip
    """Values, derivatives and elasticities of `OUTPUTS` w.r.t. `SENS_PARAMS` on the grid.

    Event times are kept only where the AO reaches the surface or bottom (an equilibrium arrival
    time depends on the arbitrary eq_tol); undefined outputs are NaN and so are their gradients.
    """
    base = Params.paper() if params is None else params
    x0 = _vector(base)
    A = np.asarray(amplitudes, float)
    f = np.asarray(frequencies, float)
    AA, FF = (jnp.asarray(v) for v in af_grid(A, f)[:2])

    smooth = None if smooth is None else float(smooth)
    y, ok, J = _grid_program(x0, AA, FF, float(h0), base, variant, smooth, float(t1))  # options static
    y, ok, J = np.asarray(y), np.asarray(ok), np.asarray(J)
    y = np.where(ok, y, np.nan)
    J = np.where(ok[..., None], J, np.nan)
    shape = (len(A), len(f))
    with np.errstate(divide="ignore", invalid="ignore"):
        E = J * np.asarray(x0)[None, None, :] / y[..., None]
    ds = xr.Dataset(
        coords={
            "amplitude": ("amplitude", A, {"units": "m"}),
            "frequency": ("frequency", f, {"units": "Hz"}),
            "parameter": ("parameter", list(SENS_PARAMS)),
        },  # fmt: skip
        attrs={"variant": variant, "h0": h0, "t1": t1, "smooth": "none" if smooth is None else smooth},
    )
    for k, name in enumerate(OUTPUTS):
        ds[name] = (("amplitude", "frequency"), y[:, k].reshape(shape))
        ds[f"d_{name}"] = (("amplitude", "frequency", "parameter"), J[:, k, :].reshape(shape + (len(SENS_PARAMS),)))
        ds[f"elasticity_{name}"] = (
            ("amplitude", "frequency", "parameter"),
            E[:, k, :].reshape(shape + (len(SENS_PARAMS),)),
        )
    return ds
