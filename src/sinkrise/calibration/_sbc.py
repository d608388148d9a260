"""Simulation-based calibration (Talts et al. 2018) of the whole fitting recipe.

Each replicate draws parameters from `priors()`, simulates a dataset from the model itself
(`predict_runs` plus Gaussian noise of the drawn `sigma_model`, every observation kept, the model
holding depths at a boundary exactly as the likelihood does), fits it with `run_sampler` (the recipe
of `calibrate`), and records the rank of each true value among `n_rank` posterior draws thinned
evenly from all chains. If the recipe samples the true posterior, every parameter's ranks are
uniform on {0, ..., n_rank}; `rank_uniformity` tests that with a chi-square test on equal bins.
Every replicate has the same design, so all of them run the programs compiled for the first
(`_programs`): after it, a replicate costs its sampling time only.
"""

from __future__ import annotations

import arviz as az
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from scipy import stats

from .._params import Params
from ._diagnostics import dead_chains
from ._likelihood import tau_prior, trajectory_likelihood
from ._model import DEFAULT_SOLVER, FIT_PARAMS, VAR_NAMES, Batch, model, predict_runs, priors
from ._samplers import run_sampler
from ._settings import FitSettings

__all__ = ["design_batch", "simulate_design", "sbc", "rank_uniformity"]


def design_batch(runs, t_obs, base: Params) -> Batch:
    """A Batch for the design `runs` = [(A m, f Hz, h0 m), ...] observed at times `t_obs` (s);
    depths are placeholders (filled by each replicate)."""
    n, m = len(runs), len(t_obs)
    col = np.asarray(runs, float)
    full = lambda x: jnp.full(n, float(x))  # noqa: E731
    t = jnp.tile(jnp.asarray(t_obs, float), (n, 1))
    return Batch(A=jnp.asarray(col[:, 0]), f=jnp.asarray(col[:, 1]), h0=jnp.asarray(col[:, 2]), R=full(base.R),
                 rho_m=full(base.rho_m), H=full(base.H), t=t, h=jnp.zeros((n, m)), sigma=jnp.zeros((n, m)),
                 mask=jnp.ones((n, m), bool))  # fmt: skip


@eqx.filter_jit
def simulate_design(theta, batch, base, variant, smooth, solver=DEFAULT_SOLVER):
    """`predict_runs`, compiled once for every replicate (an eager call would rebuild the solver's
    closures and recompile it each time)."""
    return predict_runs(theta, batch, base, variant, smooth, solver=solver)


def sbc(n_replicates: int, runs, t_obs, settings: FitSettings, n_rank: int = 19, seed: int = 0,
        base: Params | None = None, progress=None, start: int = 0) -> dict:  # fmt: skip
    """Run replicates `start`, ..., `n_replicates - 1` of the SBC sequence of `seed` with sampler
    `settings` (replicate i is the same whatever `start`: a long run can be done in pieces).
    Returns {"ranks": {name: int array}, "truths": {name: array}, "n_rank", "divergences", "wall_s"
    and "ess_min" (smallest bulk ESS over the parameters), "missed_modes" (the number of MAP
    optima outside the draws, `optima_outside_draws`) and "dead_chains" (NUTS chains that diverged
    at every draw, `dead_chains`: their ranks come from one point) per replicate run}. `progress(i, record)`
    is called after each replicate, with record = {"ranks": {name: rank}, "truths": {name: value},
    "divergences": int, "wall_s": float, "ess_min": float, "missed_modes": int, "dead_chains": int}."""
    base = Params.paper() if base is None else base
    template = design_batch(runs, t_obs, base)
    pri = priors()
    key = jax.random.PRNGKey(seed)
    if settings.likelihood not in ("iid", "ou"):
        raise ValueError(f"simulation-based calibration supports the likelihoods 'iid' and 'ou', got "
                         f"{settings.likelihood!r}")  # fmt: skip
    names = [*VAR_NAMES, "tau_noise"] if settings.likelihood == "ou" else list(VAR_NAMES)
    pri["tau_noise"] = tau_prior()
    ranks = {k: [] for k in names}
    truths = {k: [] for k in names}
    divergences, walls, ess_min, missed, dead = [], [], [], [], []
    for i in range(n_replicates):
        key, k_theta, k_noise, k_fit = jax.random.split(key, 4)
        if i < start:
            continue
        ks = jax.random.split(k_theta, len(names))
        theta = {k: pri[k].sample(kk) for k, kk in zip(names, ks)}
        h = simulate_design({k: theta[k] for k in FIT_PARAMS}, template, base, settings.model,
                      settings.smooth, settings.solver)  # fmt: skip
        if settings.likelihood == "iid":
            h = h + theta["sigma_model"] * jax.random.normal(k_noise, h.shape)
        else:  # errors correlated in time, drawn from the likelihood itself
            h = trajectory_likelihood("ou", h, template, theta["sigma_model"], theta["tau_noise"]).sample(k_noise)
        batch = template._replace(h=h)
        args = (batch, base, settings.model, settings.smooth, True, settings.solver, settings.likelihood)
        mcmc, _, timing = run_sampler(model, args, settings, k_fit)
        samples = mcmc.get_samples()
        n = len(samples["C"])
        take = np.linspace(0, n - 1, n_rank).astype(int)
        for k in names:
            draws = np.asarray(samples[k])[take]
            ranks[k].append(int(np.sum(draws < float(theta[k]))))
            truths[k].append(float(theta[k]))
        divergences.append(int(np.asarray(mcmc.get_extra_fields()["diverging"]).sum()))
        walls.append(timing["map"] + timing["sample"])
        # ranks are uniform only for (nearly) independent draws: n_rank draws from fewer effective
        # ones pile ranks at the ends, so the smallest bulk ESS is recorded beside them
        grouped = mcmc.get_samples(group_by_chain=True)
        ess = az.ess({k: np.asarray(grouped[k]) for k in names})
        ess_min.append(float(min(float(ess[k]) for k in names)))
        missed.append(len(timing["optima_outside_draws"]))
        dead.append(int(dead_chains(mcmc).sum()))
        if progress is not None:
            progress(i, {"ranks": {k: ranks[k][-1] for k in names}, "truths": {k: truths[k][-1] for k in names},
                         "divergences": divergences[-1], "wall_s": walls[-1], "ess_min": ess_min[-1],
                         "missed_modes": missed[-1], "dead_chains": dead[-1]})  # fmt: skip
    return {
        "ranks": {k: np.asarray(v) for k, v in ranks.items()},
        "truths": {k: np.asarray(v) for k, v in truths.items()},
        "n_rank": n_rank,
        "divergences": np.asarray(divergences),
        "wall_s": np.asarray(walls),
        "ess_min": np.asarray(ess_min),
        "missed_modes": np.asarray(missed),
        "dead_chains": np.asarray(dead),
    }


def rank_uniformity(ranks, n_rank: int, n_bins: int = 5) -> tuple[float, np.ndarray]:
    """Chi-square test that `ranks` (integers in 0..n_rank) are uniform, on `n_bins` bins of equal
    width over the n_rank + 1 possible values (n_bins must divide n_rank + 1). Returns (p-value,
    counts per bin)."""
    ranks = np.asarray(ranks)
    if (n_rank + 1) % n_bins:
        raise ValueError(f"`n_bins` must divide n_rank + 1 = {n_rank + 1}, got {n_bins}")
    if ranks.size == 0 or ranks.min() < 0 or ranks.max() > n_rank:
        raise ValueError(f"ranks must be integers in [0, {n_rank}]")
    counts = np.bincount(ranks // ((n_rank + 1) // n_bins), minlength=n_bins)
    return float(stats.chisquare(counts).pvalue), counts
