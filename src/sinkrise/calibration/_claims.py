"""Conditioning the model on a paper's own statements: categorical fates and point values.

`data/paper_claims.json` encodes what the paper states in numbers: the fate at A = 0.1 m,
h0 = 0.5 m for f = 1..20 Hz (surface below 9 Hz, equilibrium for 9-14 Hz, bottom above 14 Hz),
v_c = 3.1 ± 0.1 m/s at h = 0.3 m and 4.2 ± 0.5 m/s at h = 0.7 m, and C = 1770 ± 10 N/m.

Likelihoods:

- point claims are Gaussian: value ~ Normal(model value, sd);
- a fate claim is a soft classification of the model's depth at t1 (held at the surface or bottom
  once reached): with margin d = 2 cm and softness s = 1 cm, p(surface) = sigmoid((R + d - h)/s),
  p(bottom) = sigmoid((h - (H - R - d))/s), p(equilibrium) = sigmoid((h - R - d)/s) *
  sigmoid((H - R - d - h)/s) ("still inside the bed at t1"); a claim is read with a 5 %
  misclassification floor, log((1 - eps) p + eps/3), so one contradicted claim cannot dominate.
  It is differentiable in the parameters, so NUTS can be used with the smooth switches. The end
  depths come from the likelihood's `solver` (`claims_solver_options`): the quadrature by default,
  as for trajectory data (the same likelihood and gradient as diffrax's at the synthetic truth to
  1e-13, tested).
"""

from __future__ import annotations

import json
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpyro

from .._params import Params
from .._trajectory import FATES, trajectory
from ..data import DataError
from ._fit import _check_chains_moved, fit_provenance
from ._meta import constant_data
from ._model import DEFAULT_SOLVER, SOLVER_SETTINGS, params_from, sample_theta
from ._ppc import ppc_plane
from ._samplers import run_sampler

__all__ = [
    "load_claims",
    "claims_log_likelihood",
    "claims_model",
    "calibrate_claims",
    "fate_check",
    "claims_solver_options",
]

# the fates a claim can name: `FATES` without "moving" (a claim is about where a run ends), same order
FATE_NAMES = tuple(f for f in FATES if f != "moving")
MARGIN, SOFTNESS, EPS = 0.02, 0.01, 0.05


def load_claims(path) -> dict:
    """Read and validate a claims file (see `data/paper_claims.json`)."""
    path = Path(path)
    try:
        c = json.loads(path.read_text())
    except FileNotFoundError:
        raise DataError(f"{path}: file not found") from None
    except json.JSONDecodeError as e:
        raise DataError(f"{path}: invalid JSON ({e})") from None
    fates = c.get("fates")
    if fates is not None:
        for key in ("A", "h0", "t1", "frequencies", "claims"):
            if key not in fates:
                raise DataError(f"{path}: field `fates.{key}` is missing")
        if len(fates["frequencies"]) != len(fates["claims"]):
            raise DataError(f"{path}: `fates.frequencies` and `fates.claims` differ in length")
        for i, name in enumerate(fates["claims"]):
            if name not in FATE_NAMES:
                raise DataError(f"{path}: `fates.claims[{i}]` must be one of {FATE_NAMES}, got {name!r}")
    for i, v in enumerate(c.get("vc", [])):
        if not (v.get("h", 0) > 0 and v.get("sd", 0) > 0 and v.get("value", 0) > 0):
            raise DataError(f"{path}: `vc[{i}]` needs h > 0 m, value > 0 m/s and sd > 0 m/s")
    if "C" in c and not (c["C"].get("value", 0) > 0 and c["C"].get("sd", 0) > 0):
        raise DataError(f"{path}: `C` needs value > 0 N/m and sd > 0 N/m")
    return c


def _fate_logp(h_end, claim_index, p: Params):
    sig = jax.nn.sigmoid
    lo, hi = p.R + MARGIN, p.H - p.R - MARGIN
    probs = {
        "surface": sig((lo - h_end) / SOFTNESS),
        "equilibrium": sig((h_end - lo) / SOFTNESS) * sig((hi - h_end) / SOFTNESS),
        "bottom": sig((h_end - hi) / SOFTNESS),
    }
    probs = jnp.stack([probs[name] for name in FATE_NAMES])
    return jnp.log((1 - EPS) * probs[claim_index] + EPS / 3)


def claims_solver_options(solver: str = DEFAULT_SOLVER) -> dict:
    """`trajectory`'s keywords for the fate claims' end depths with the likelihood's `solver`:
    "quadrature" as the trajectory likelihood's (`SOLVER_SETTINGS`), "diffrax" the tolerances the
    claims fits had before the choice existed (rtol 1e-6, atol 1e-8 m, 1024 steps); both with a
    64-point equilibrium scan, as before."""
    if solver == "diffrax":
        return {"solver": "diffrax", "n_grid": 64, "rtol": 1e-6, "atol": 1e-8, "max_steps": 1024}
    return dict(SOLVER_SETTINGS[solver], n_grid=64)


@eqx.filter_jit
def _end_depths(f, A, h0, t1, p, variant, smooth, opts):
    """Depth at t1 of the runs at frequencies `f`, one vmapped solve with `trajectory`'s keywords
    `opts` (`claims_solver_options`); jitted on its own so that its trace is made once per process
    and shapes and reused by the fit's programs (as `_model._run_depths`)."""

    def one(ff):
        return trajectory(A, ff, h0, p, variant, smooth, t1=t1, n_save=2, **opts).h[-1]

    return jax.vmap(one)(f)


def claims_log_likelihood(theta: dict, claims: dict, base: Params, variant: str = "derived", smooth=0.02,
                          solver: str = DEFAULT_SOLVER):  # fmt: skip
    """Total log-likelihood of all claims at parameters `theta` (dict keyed by FIT_PARAMS); the
    fates' end depths come from `solver` ("quadrature" or "diffrax", `claims_solver_options`)."""
    p = params_from(theta, base)
    total = 0.0
    fates = claims.get("fates")
    if fates is not None:
        f = jnp.asarray(fates["frequencies"], float)
        idx = jnp.asarray([FATE_NAMES.index(c) for c in fates["claims"]])

        h_end = _end_depths(f, float(fates["A"]), float(fates["h0"]), float(fates["t1"]), p, variant, smooth,
                            claims_solver_options(solver))  # fmt: skip
        total = total + jnp.sum(jax.vmap(lambda h, k: _fate_logp(h, k, p))(h_end, idx))
    for v in claims.get("vc", []):
        total = total + jax.scipy.stats.norm.logpdf(v["value"], p.vc(v["h"]), v["sd"])
    if "C" in claims:
        total = total + jax.scipy.stats.norm.logpdf(claims["C"]["value"], p.C, claims["C"]["sd"])
    return total


def claims_model(claims: dict, base: Params, variant: str = "derived", smooth=0.02, solver: str = DEFAULT_SOLVER):
    """numpyro model: the calibration priors conditioned on a paper's claims. A claim on C itself
    makes C a sampling coordinate (`sample_theta(direct_C=True)`): with C pinned, the trajectory
    coordinate log C sin 2 alpha would tie alpha to a curved ridge."""
    theta = sample_theta(direct_C="C" in claims)
    numpyro.factor("claims", claims_log_likelihood(theta, claims, base, variant, smooth, solver))


def calibrate_claims(claims: dict, settings, base: Params | None = None, claims_file=None):
    """Fit the model to a paper's claims (`claims_model`) with the recipe of `calibrate` (multi-
    start MAP, Laplace mass matrix, NUTS); returns InferenceData with posterior, sample_stats and
    the provenance attributes and `constant_data` (the fixed parameters; no runs) that `ppc_plane` reads."""
    base = Params.paper() if base is None else base
    key = jax.random.PRNGKey(settings.seed)
    args = (claims, base, settings.model, settings.smooth, settings.solver)
    mcmc, fit, timing = run_sampler(claims_model, args, settings, key)
    _check_chains_moved(mcmc)
    idata = mcmc.to_inference_data(log_likelihood=False)
    files = [] if claims_file is None else [claims_file]
    prov = fit_provenance(settings, fit, timing, base, files, solver_options=claims_solver_options(settings.solver))
    prov |= {"claims": json.dumps(claims)}
    idata.add_groups(constant_data=constant_data(base))
    for group in idata.groups():
        getattr(idata, group).attrs.update(prov)
    return idata


def fate_check(idata, claims: dict, n_draws: int = 100):
    """Posterior predictive fate probabilities at the claims' (A, h0, t1) for each claimed
    frequency, beside the claim: a list of dicts (f, claim, p_surface, p_equilibrium, p_bottom,
    p_moving, modal fate, whether the modal fate is the claim). Fates come from the trajectory
    solver at the fit's variant and smooth width (`ppc_plane`)."""
    fates = claims["fates"]
    ds = ppc_plane(idata, [fates["A"]], fates["frequencies"], h0=fates["h0"], t1=fates["t1"], n_draws=n_draws)
    rows = []
    for j, (f, claim) in enumerate(zip(fates["frequencies"], fates["claims"])):
        p = {k: float(ds[f"p_{k}"].values[0, j]) for k in ("surface", "equilibrium", "bottom", "moving")}
        modal = max(p, key=p.get)
        # a trajectory still moving at t1 is inside the bed, which is what the soft claim scores
        read = "equilibrium" if modal == "moving" else modal
        rows.append({"f": float(f), "claim": claim, **{f"p_{k}": v for k, v in p.items()}, "modal": modal,
                     "agrees": read == claim})  # fmt: skip
    return rows
