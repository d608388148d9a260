"""Convergence diagnostics of a fit: R-hat, bulk and tail ESS, divergences, and the MAP optima
that the sampler's draws did not reach (a missed mode)."""

from __future__ import annotations

import json
import warnings

import arviz as az
import jax
import numpy as np
from jax.flatten_util import ravel_pytree

from .._registry import MODELS
from ._chains import Chains
from ._map import MapResult
from ._model import REPORTED

__all__ = ["optima_outside_draws", "dead_chains", "diagnostics", "max_rhat"]


def dead_chains(fit) -> np.ndarray:
    """Per chain, True where NUTS diverged at every draw (its step size collapsed, so its "draws"
    are one point, not a posterior); all False for SMC, whose populations have no trajectories.
    `fit` is a `SamplerFit` (or anything with `.sampler` and `.chains.diverging`)."""
    div = np.asarray(fit.chains.diverging, bool)
    if fit.sampler != "nuts":
        return np.zeros(div.shape[0], bool)
    return div.all(axis=1)


def optima_outside_draws(fit: MapResult, chains: Chains) -> list[dict]:
    """The MAP fit's end points that the chains did not reach: potential below the median
    potential of the draws, and a Mahalanobis distance from the draws' mean (in the draws'
    covariance, unconstrained coordinates) beyond that of every draw. A unimodal posterior has no
    such point (a point more probable than half the draws lies inside their bulk), so each one is
    a mode the chains missed, and the pooled draws are then not the posterior. Found in
    simulation-based calibration on 3 runs: replicate 3 has two optima of potential -127.4 and
    -125.9 (draws' median -124.3) past a barrier of about 145 on the straight line between them;
    the chains stayed at one, and the other lies 14 such distances from the draws' mean (every
    draw within 6.1). Returns [{"start", "potential", "distance", "draws_max_distance",
    "draws_median_potential"}]."""
    if fit.ends is None:
        return []
    n_chains, n_draws = chains.diverging.shape
    flat = lambda tree: jax.vmap(lambda t: ravel_pytree(t)[0])(tree)  # noqa: E731
    X = np.asarray(flat({k: np.asarray(v).reshape(n_chains * n_draws, *v.shape[2:]) for k, v in chains.z.items()}))
    ends = np.asarray(flat(fit.ends))
    mu, cov = X.mean(axis=0), np.cov(X.T) + 1e-12 * np.eye(X.shape[1])
    dist2 = lambda Y: np.einsum("ij,ij->i", Y - mu, np.linalg.solve(cov, (Y - mu).T).T)  # noqa: E731
    d_draws, d_ends = np.sqrt(dist2(X).max()), np.sqrt(dist2(ends))
    u_med = float(np.median(np.asarray(chains.potential_energy)))
    pot = np.asarray(fit.start_losses)
    return [{"start": int(i), "potential": float(pot[i]), "distance": float(d_ends[i]),
             "draws_max_distance": float(d_draws), "draws_median_potential": u_med}
            for i in range(len(pot)) if np.isfinite(pot[i]) and pot[i] < u_med and d_ends[i] > d_draws]  # fmt: skip


def max_rhat(idata: az.InferenceData, *more: az.InferenceData) -> float:
    """The largest R-hat (arviz's rank-normalised split R-hat) over every variable and element of
    a fit's posterior: one figure per fit, as the prediction report's tables give it (a model's
    constants, `fixed_entries`, have none). With `more` fits of the same model (other seeds), over
    the chains of all of them together, on the draws they all have: whether independent fits
    agree, which chains started from one fit's MAP can hide."""
    post = idata.posterior
    if more:
        import xarray as xr

        fits = (idata, *more)
        n = min(f.posterior.sizes["draw"] for f in fits)
        post = xr.concat([f.posterior.isel(draw=slice(0, n)) for f in fits], dim="chain", join="exact")
        post = post.assign_coords(chain=np.arange(post.sizes["chain"]))
    with warnings.catch_warnings():  # arviz divides by the zero variance of a constant
        warnings.simplefilter("ignore", RuntimeWarning)
        return float(az.rhat(post).to_array().max())


def reported_summary(idata: az.InferenceData):
    """`az.summary` (unrounded) of every calibrated parameter the fit has (`REPORTED`; a claims fit
    has no sigma_model), one row per scalar. arviz divides by a zero variance for a chain that
    never moved or a model's constant; the callers report those instead of its warning."""
    names = [k for k in REPORTED if k in idata.posterior]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return az.summary(idata, var_names=names, round_to="none")


def fixed_entries(idata: az.InferenceData, summary) -> np.ndarray:
    """Which rows of an `az.summary` table (one per scalar, `name[i, j]` for vector sites) are
    constants of the fitted model rather than sampled (`Model.fixed_sites`: the weights a learned
    correction does not learn), as its recorded model names them. Boolean, one per row."""
    model = MODELS.get(idata.posterior.attrs.get("variant"))
    fixed = set(model.fixed_sites()) if model is not None else set()
    return np.asarray([str(k) in fixed for k in summary.index], bool)


def diagnostics(idata: az.InferenceData, rhat_max: float = 1.01, ess_min: float = 100.0) -> tuple[bool, str, object]:
    """(passed, report text, az.summary table). Fails on R-hat >= rhat_max, bulk or tail ESS below
    `ess_min`, or any divergence."""
    summary = reported_summary(idata)
    div = int(np.asarray(idata.sample_stats["diverging"]).sum())
    problems = []
    if idata.posterior.sizes["chain"] < 2:
        problems.append("R-hat needs at least 2 chains")
    cols = ["ess_bulk", "ess_tail"] + (["r_hat"] if idata.posterior.sizes["chain"] >= 2 else [])
    # one row per scalar (vector sites: `name[i, j]`); the model's constants (a weight it does not
    # learn) have no R-hat or ESS, and are not a sampler fault
    fixed_rows = summary.index[fixed_entries(idata, summary)]
    summary = summary.drop(index=fixed_rows)
    values = summary[cols].astype(float).to_numpy()
    bad = ~np.isfinite(values).all(axis=1) | (summary["sd"].astype(float).to_numpy() == 0.0)
    stuck = [str(k) for k in summary.index[bad]]
    if stuck:
        problems.append(f"R-hat and ESS not computable for {', '.join(stuck)} (a chain that never moved, or too "
                        "few draws)")  # fmt: skip
    if float(summary["r_hat"].max()) >= rhat_max:
        problems.append(f"R-hat up to {summary['r_hat'].max():.3f} (>= {rhat_max})")
    if float(summary["ess_bulk"].min()) < ess_min:
        problems.append(f"bulk ESS down to {summary['ess_bulk'].min():.0f} (< {ess_min:g})")
    if float(summary["ess_tail"].min()) < ess_min:
        problems.append(f"tail ESS down to {summary['ess_tail'].min():.0f} (< {ess_min:g})")
    if div:
        problems.append(f"{div} divergent transitions")
    missed = json.loads(idata.posterior.attrs.get("map_optima_outside_draws", "[]"))
    if missed:
        pots = ", ".join(f"{m['potential']:.1f}" for m in missed)
        far = max(m["distance"] for m in missed)
        problems.append(
            f"posterior multimodal: {len(missed)} MAP optima (potential {pots}, below the draws' median "
            f"{missed[0]['draws_median_potential']:.1f}) lie outside every draw (Mahalanobis "
            f"distance up to {far:.1f} > {missed[0]['draws_max_distance']:.1f}): the sampler missed a mode"
            + ("" if json.loads(idata.posterior.attrs.get("sampler", "{}")).get("sampler") == "smc"
               else " (tempered SMC, `--sampler smc`, samples across modes)")
        )  # fmt: skip
    passed = not problems
    head = "DIAGNOSTICS PASSED" if passed else "WARNING: DIAGNOSTICS FAILED: " + "; ".join(problems)
    text = head + "\n" + summary[["mean", "sd", "hdi_3%", "hdi_97%", "r_hat", "ess_bulk", "ess_tail"]].to_string()
    text += f"\ndivergences: {div}"
    if len(fixed_rows):
        text += f"\nfixed by the model (not sampled): {', '.join(map(str, fixed_rows))}"
    return passed, text, summary
