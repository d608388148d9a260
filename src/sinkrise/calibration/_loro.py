"""Leave one run out by tempering it away: the full fit's draws moved to the posterior without one
run by blackjax's tempered SMC, instead of a refit from scratch.

The posterior without run i is the full posterior times the inverse of run i's likelihood,

    p(theta | D_-i) ∝ p(theta | D) p(y_i | theta)^(-1),

so the tempered SMC of `_smc` runs from the reference q = p(theta | D) (the full fit's draws are
its first population, already equally weighted) through

    pi_b(theta) ∝ p(theta | D) p(y_i | theta)^(-b),     b: 0 -> 1,

with the same adaptive schedule, resampling and moves (random-walk Metropolis or HMC) as a fit by
SMC. Where run i barely moves the posterior (PSIS's Pareto k small) one stage suffices; where it
moves it far, the schedule takes as many stages as the effective sample size asks, each followed by
moves under the tempered density, which is what PSIS lacks.

The stages' product of mean incremental weights estimates

    E_{p(theta | D)}[p(y_i | theta)^(-1)] = p(D_-i) / p(D) = 1 / p(y_i | D_-i),

so minus the log evidence is the exact leave-one-run-out log predictive density of run i, with
the Monte Carlo error of its populations (`lpd`, `lpd_se`); the final particles give the same
density a second way, the log of the mean of p(y_i | theta) over draws from p(theta | D_-i)
(`lpd_draws`, what a refit's prediction of run i computes). Where run i lies far from the
others, p(y_i | theta) peaks in the tail of p(theta | D_-i), and that mean over draws falls
short of the density by more than its spread suggests (tests/test_loro.py has such a run); the
evidence does not depend on reaching that tail.

Run i's likelihood is the model's observed site (`site`) for a dataset that holds run i alone
(`one_args`): one run's solve per evaluation beside the full density's. The full and the one-run
model must have the same latent sites (the `iid` and `ou` likelihoods; a likelihood with a latent
per run, `rate`, does not).
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from numpyro import handlers
from numpyro.distributions import biject_to
from numpyro.infer.util import constrain_fn
from scipy.special import logsumexp

from .._compile_cache import static_key
from ..data import TrajectorySet
from . import _density as density
from ._meta import base_from, fitted_model, observation_times, runs_of
from ._model import make_batch, model
from ._settings import recorded_settings
from ._smc import _FLOOR, SmcResult, _check_settings, _dim, _layout, _programs_for, _ravel, _unravel, temper

__all__ = ["LeftOut", "fit_loro", "fit_model_args", "temper_away", "unconstrained_draws"]


class LeftOut(NamedTuple):
    """A run tempered away: `lpd` = log p(y_i | D_-i) from the SMC's evidence (the log of the mean
    over populations of their estimates of 1 / p(y_i | D_-i), negated), `lpd_se` its Monte Carlo
    standard error from the spread of the populations' estimates, `lpd_draws` the same density as
    the log mean of p(y_i | theta) over the final particles, and `smc` the `SmcResult` (its
    chains are draws from p(theta | D_-i), leading axes (population, particle))."""

    lpd: float
    lpd_se: float
    lpd_draws: float
    smc: SmcResult


def unconstrained_draws(model_fn, model_args, samples: dict) -> dict:
    """The latent sites of `samples` (constrained values, any leading axes: a fit's posterior) in
    the unconstrained space the samplers move in."""
    dynamic, static = density._split(model_args)
    sites = density._latent_sites(model_fn, dynamic, static)
    missing = sorted(set(sites) - set(samples))
    if missing:
        raise ValueError(f"the draws lack the latent site(s) {', '.join(missing)} of the model")
    return {name: biject_to(fn.support).inv(jnp.asarray(samples[name])) for name, fn in sites.items()}


def _left_out_densities(model_fn, static, layout, static_one, site):
    """The tempered pair: log q = the full log density, log ratio = minus run i's log likelihood
    (both floored at -1e30 where not finite: a rejected point)."""

    def make(dynamic):
        dyn, dyn_one = dynamic
        potential = density._potential(model_fn, dyn, static)
        args_one = eqx.combine(dyn_one, static_one)

        def log_q(x):
            r = -potential(_unravel(x, layout))
            return jnp.where(jnp.isfinite(r), r, _FLOOR)

        def log_ratio(x):
            values = constrain_fn(model_fn, args_one, {}, _unravel(x, layout))
            tr = handlers.trace(handlers.substitute(handlers.seed(model_fn, 0), data=values)).get_trace(*args_one)
            r = -jnp.sum(tr[site]["fn"].log_prob(tr[site]["value"]))
            return jnp.where(jnp.isfinite(r), r, _FLOOR)

        return log_q, log_ratio

    return make


def temper_away(model_fn, model_args, one_args, z_draws: dict, key, *, ess_target: float = 0.5,
                num_mcmc_steps: int = 25, kernel: str = "rw", site: str = "h", max_stages: int = 200,
                progress: bool = False) -> LeftOut:  # fmt: skip
    """Move the full fit's draws `z_draws` (unconstrained, leading axes (population, particle):
    e.g. `unconstrained_draws` of a fit's posterior, one population per chain) of
    `model_fn(*model_args)` to the posterior without the run that `model_fn(*one_args)` holds
    alone, and estimate that run's leave-one-run-out log predictive density (module docstring).
    `ess_target`, `num_mcmc_steps`, `kernel` and `max_stages` are `_smc.smc_chains`'s. The
    compiled programs are shared by every left-out run of the same shapes. Raises ValueError
    when the one-run model's latent sites differ from the full model's."""
    dynamic, static = density._split(model_args)
    dyn_one, static_one = density._split(one_args)
    layout = _layout(density._latent_sites(model_fn, dynamic, static))
    if _layout(density._latent_sites(model_fn, dyn_one, static_one)) != layout:
        raise ValueError("the one-run model's latent sites differ from the full model's (a latent per run, as the "
                         "`rate` likelihood has): tempering a run away needs the same parameters in both")  # fmt: skip
    leaves = jax.tree_util.tree_leaves(z_draws)
    if not leaves or np.ndim(leaves[0]) < 2:
        raise ValueError("`z_draws` must have leading axes (population, particle)")
    chains, particles = np.shape(leaves[0])[:2]
    _check_settings(kernel, ess_target, chains, particles, num_mcmc_steps)
    d = _dim(layout)
    make = _left_out_densities(model_fn, static, layout, static_one, site)
    programs = _programs_for(make, ("left out", model_fn, static_key(static), static_key(static_one), layout, site),
                             d, ess_target, num_mcmc_steps, kernel)  # fmt: skip
    X = jnp.reshape(_ravel(z_draws, layout, 2), (chains, particles, d))
    both = (dynamic, dyn_one)
    res = temper(programs, X, both, layout, key, num_mcmc_steps=num_mcmc_steps, max_stages=max_stages,
                 kernel=kernel, progress=progress, desc="leave one run out", first_from_particles=True)  # fmt: skip
    # log Z per population estimates -log p(y_i | D_-i); their mean in the linear scale, and its error
    log_z = np.asarray(res.log_evidence, float)
    lpd = -(logsumexp(log_z) - np.log(chains))
    lpd_se = float(np.std(-log_z, ddof=1) / np.sqrt(chains)) if chains > 1 else float("nan")
    # the final particles: log mean of p(y_i | theta), from the init program (same shapes, no compile)
    X_end = jnp.reshape(_ravel(res.chains.z, layout, 2), (chains, particles, d))
    ll = -np.asarray(programs[0](X_end, both)[1], float).ravel()
    ll = ll[ll < -0.5 * _FLOOR]
    lpd_draws = float(logsumexp(ll) - np.log(len(ll)))
    return LeftOut(float(lpd), lpd_se, lpd_draws, res)


def fit_model_args(idata, runs, data) -> tuple:
    """The arguments of `_model.model` for the fit `idata`'s own model, error model, solver and
    fixed parameters on `runs` (of the `TrajectorySet` `data`), padded as the fit's runs were."""
    physics, smooth, likelihood = fitted_model(idata)
    base = base_from(idata)
    batch = make_batch(
        TrajectorySet(list(runs), data.attrs).validate(), base, pad_to=observation_times(idata)[0].shape[1]
    )
    return (batch, base, physics, smooth, True, recorded_settings(idata).solver, likelihood)


def fit_loro(idata, data, key, *, run_ids=None, ess_target: float = 0.5, num_mcmc_steps: int = 25,
             kernel: str = "rw", max_stages: int = 200, progress: bool = False) -> dict:  # fmt: skip
    """{run id: `LeftOut`} for the runs `run_ids` (default: every fitted run) of the fit `idata`
    to `data` (the `TrajectorySet` it was fitted to): its posterior draws, one population per
    chain, tempered away from each run in turn (`temper_away`) under the fit's own model, error
    model, solver and fixed parameters (`fit_model_args`). The runs' programs are compiled once."""
    fitted = [r["run_id"] for r in runs_of(idata)]
    by_id = {r.run_id: r for r in data.runs}
    missing = [rid for rid in fitted if rid not in by_id]
    if missing:
        raise ValueError(f"the data lack the fitted run(s) {', '.join(missing)}")
    full = fit_model_args(idata, [by_id[rid] for rid in fitted], data)
    post = idata.posterior
    z = unconstrained_draws(model, full, {k: post[k].values for k in post.data_vars})
    out = {}
    for rid in run_ids or fitted:
        out[rid] = temper_away(model, full, fit_model_args(idata, [by_id[rid]], data), z,
                               jax.random.fold_in(key, fitted.index(rid)), ess_target=ess_target,
                               num_mcmc_steps=num_mcmc_steps, kernel=kernel, max_stages=max_stages,
                               progress=progress)  # fmt: skip
    return out
