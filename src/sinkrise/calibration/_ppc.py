"""Posterior predictive checks over the amplitude-frequency plane and against each observed run."""

from __future__ import annotations

import arviz as az
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import xarray as xr

from .._registry import resolve_model
from .._simulate import af_grid
from .._trajectory import FATES, trajectory
from ._meta import base_from, fitted_model, observation_times, runs_of
from ._model import FIT_PARAMS, MODEL_PARAMS, NOISE_NAMES, RUN_EFFECTS, params_from

__all__ = ["posterior_draws", "data_setup", "observed_rise", "loo_pit_inputs", "ppc_plane"]


def posterior_draws(idata: az.InferenceData, n: int) -> dict:
    """`n` draws spread evenly over all chains and draws, as {name: array(n, ...)}: the physical
    parameters, the model's own, the error model's and the per-run effects (where the fit has them)."""
    post = idata.posterior.stack(sample=("chain", "draw"))
    total = post.sizes["sample"]
    take = np.linspace(0, total - 1, min(n, total)).astype(int)
    names = [k for k in (*FIT_PARAMS, *MODEL_PARAMS, *NOISE_NAMES, *RUN_EFFECTS) if k in post]
    return {k: jnp.asarray(post[k].transpose("sample", ...).values[take]) for k in names}


def data_setup(idata: az.InferenceData) -> dict:
    """The experiment the fitted runs describe: the median over the runs of h0 (m), R (m), rho_m
    (kg/m^3) and H (m); empty for a fit without runs (the paper's claims)."""
    runs = runs_of(idata)
    if not runs:
        return {}
    return {k: float(np.median([r[k] for r in runs])) for k in ("h0", "R", "rho_m", "H")}


def observed_rise(idata: az.InferenceData, t_end: float = 1.0) -> list[float]:
    """Per fitted run, the observed initial dh/dt (m/s, positive = sinking): the least-squares
    slope of the observed depths over the first `t_end` s (at least its first 3 points), the
    quantity the PPC map's initial velocity predicts."""
    t, mask = observation_times(idata)
    h = np.asarray(idata.observed_data["h"].values, float)
    out = []
    for k in range(t.shape[0]):
        tk, hk = t[k][mask[k]], h[k][mask[k]]
        n = max(3, int(np.searchsorted(tk, t_end)))
        out.append(float(np.polyfit(tk[:n], hk[:n], 1)[0]))
    return out


def loo_pit_inputs(idata: az.InferenceData) -> dict:
    """`y`, `y_hat` and `log_weights` for arviz's `az.loo_pit(**...)` and `az.plot_loo_pit(**...)`
    on a trajectory fit: the log-likelihood has one value per run (a trajectory is one observation
    for LOO), so each run's Pareto-smoothed leave-one-run-out weights (`az.psislw`) apply to
    every depth of that run; padded observations are dropped. Needs the posterior predictive of
    every draw (`FitSettings.ppc_draws=None`, the default)."""
    ll = idata.log_likelihood["h"].stack(__sample__=("chain", "draw")).transpose("run", "__sample__")
    pp = idata.posterior_predictive["h"].stack(__sample__=("chain", "draw")).transpose("run", "obs", "__sample__")
    if pp.sizes["__sample__"] != ll.sizes["__sample__"]:
        raise ValueError(f"the posterior predictive holds {pp.sizes['__sample__']} draws and the log-likelihood "
                         f"{ll.sizes['__sample__']}: refit with `FitSettings(ppc_draws=None)` for LOO-PIT")  # fmt: skip
    lw, _ = az.psislw(-ll.values)
    _, mask = observation_times(idata)
    lw = np.broadcast_to(np.asarray(lw)[:, None, :], pp.shape)
    y = np.asarray(idata.observed_data["h"].values)
    return {"y": y[mask], "y_hat": pp.values[mask], "log_weights": lw[mask]}


def ppc_plane(idata: az.InferenceData, amplitudes, frequencies, h0: float | None = None, t1: float = 60.0,
              n_draws: int = 50, variant: str | None = None, smooth="from-fit", setup: dict | None = None
              ) -> xr.Dataset:  # fmt: skip
    """Posterior predictive over (A, f): the initial velocity (median, 5 % and 95 %), the fate
    probabilities and the equilibrium depth (median over draws that equilibrate, and 90 % interval).
    A fit with the `"rate"` likelihood predicts each cell as a new run: its initial velocity is
    scaled by e^b, b ~ N(0, sigma_rate^2) per draw and cell (fates and stops do not change).

    The plane is drawn in the fitted runs' own set-up (`data_setup`: their h0, R, rho_m and bed
    depth H) unless `setup` (a dict with any of those keys) or `h0` says otherwise; a fit without
    runs uses its fixed parameters and h0 = 0.5 m."""
    fit_variant, fit_smooth, _ = fitted_model(idata)
    variant = variant or fit_variant
    if smooth == "from-fit":
        smooth = fit_smooth
    chosen = data_setup(idata) | (setup or {})
    if h0 is not None:
        chosen["h0"] = float(h0)
    h0 = float(chosen.get("h0", 0.5))
    fixed = base_from(idata)
    base = eqx.tree_at(
        lambda p: [p.R, p.rho_m, p.H], fixed, [chosen.get(k, getattr(fixed, k)) for k in ("R", "rho_m", "H")]
    )
    draws = posterior_draws(idata, n_draws)
    A = np.asarray(amplitudes, float)
    f = np.asarray(frequencies, float)
    AA, FF, _ = af_grid(A, f)

    @jax.jit
    def one_draw(theta):
        p = params_from(theta, base)
        physics = resolve_model(variant).with_values(theta)

        def cell(a, ff):
            tr = trajectory(a, ff, h0, p, physics, smooth, t1=t1, n_save=2)
            return tr.initial_velocity, tr.fate, tr.equilibrium_depth

        return jax.vmap(cell)(jnp.asarray(AA), jnp.asarray(FF))

    v, fate, heq = jax.lax.map(one_draw, draws)
    physics_form = resolve_model(variant)
    shape = (len(draws["C"]), len(A), len(f))
    v, fate, heq = (np.asarray(x).reshape(shape) for x in (v, fate, heq))
    if "sigma_rate" in draws:  # `"rate"` fits: every cell is a new run, with a rate of its own (same fate and stop)
        z = np.asarray(jax.random.normal(jax.random.PRNGKey(0), shape))
        v = v * np.exp(np.asarray(draws["sigma_rate"])[:, None, None] * z)
    dims = ("amplitude", "frequency")
    out = {
        "v_median": (dims, np.median(v, 0), {"units": "m/s"}),
        "v_q05": (dims, np.quantile(v, 0.05, 0), {"units": "m/s"}),
        "v_q95": (dims, np.quantile(v, 0.95, 0), {"units": "m/s"}),
    }
    for k, name in enumerate(FATES):
        out[f"p_{name}"] = (dims, (fate == k).mean(0))
    eq = np.where(fate == FATES.index("equilibrium"), heq, np.nan)
    with np.errstate(all="ignore"):
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            out["h_eq_median"] = (dims, np.nanmedian(eq, 0), {"units": "m"})
            out["h_eq_q05"] = (dims, np.nanquantile(eq, 0.05, 0), {"units": "m"})
            out["h_eq_q95"] = (dims, np.nanquantile(eq, 0.95, 0), {"units": "m"})
    return xr.Dataset(
        out,
        coords={"amplitude": ("amplitude", A, {"units": "m"}), "frequency": ("frequency", f, {"units": "Hz"})},
        attrs={
            "variant": physics_form.name,
            "smooth_switch": physics_form.switch,
            "h0": h0,
            "R": float(base.R),
            "rho_m": float(base.rho_m),
            "H": float(base.H),
            "t1": t1,
            "n_draws": shape[0],
            "smooth": "none" if smooth is None else smooth,
        },
    )
