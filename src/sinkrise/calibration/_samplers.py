"""The samplers behind one interface, `run_sampler(model_fn, model_args, settings, key)`:
multi-start MAP, then the step the registry `SAMPLER_STEPS[settings.sampler]` names: NUTS
(numpyro's kernel, `_nuts.nuts_chains`, from Laplace-dispersed starts with the Laplace covariance
as the initial dense mass matrix) or blackjax's tempered SMC (`_smc.smc_chains`); either way a
`SamplerFit` with numpyro-like accessors and `to_inference_data`. Solver breakdowns inside a fit are rejections (NaN: `sinkrise._errors_mode`)."""

from __future__ import annotations

import time

import arviz as az
import jax
import numpy as np

from .._errors_mode import check_fit_error_mode
from . import _density as density
from ._chains import Chains
from ._diagnostics import optima_outside_draws
from ._map import chain_starts, laplace_covariance, map_fit
from ._nuts import nuts_chains
from ._settings import SAMPLERS, FitSettings
from ._smc import smc_chains

__all__ = ["SAMPLERS", "SAMPLER_STEPS", "SamplerFit", "NutsFit", "run_sampler"]


class SamplerFit:
    """A finished fit (NUTS or SMC): the chains (`Chains`), their constrained samples (every
    latent and deterministic site, leading axes (chain, draw)) and the model they sampled.
    `get_samples` / `get_extra_fields` read like numpyro's `MCMC`."""

    def __init__(self, chains: Chains, model_fn, model_args, sampler: str = "nuts"):
        self.chains, self.model_fn, self.model_args, self.sampler = chains, model_fn, model_args, sampler
        n_chains, n_draws = chains.diverging.shape
        flat = {k: np.asarray(v).reshape(n_chains * n_draws, *v.shape[2:]) for k, v in chains.z.items()}
        values = density.constrain(model_fn, model_args, flat)
        self.samples = {k: np.asarray(v).reshape(n_chains, n_draws, *v.shape[1:]) for k, v in values.items()}

    def get_samples(self, group_by_chain: bool = False) -> dict:
        if group_by_chain:
            return dict(self.samples)
        return {k: v.reshape(-1, *v.shape[2:]) for k, v in self.samples.items()}

    def get_extra_fields(self, group_by_chain: bool = False) -> dict:
        c = self.chains
        out = {"diverging": c.diverging, "num_steps": c.num_steps, "accept_prob": c.accept_prob,
               "step_size": c.step_size, "potential_energy": c.potential_energy}  # fmt: skip
        return out if group_by_chain else {k: v.reshape(-1) for k, v in out.items()}

    def to_inference_data(self, log_likelihood=True, observed: dict | None = None, coords=None,
                          dims=None) -> az.InferenceData:  # fmt: skip
        """posterior, sample_stats (diverging, n_steps, tree_depth, acceptance_rate, step_size,
        lp), `observed` data, and the pointwise log_likelihood of every observed site
        (`log_likelihood=True`), of the named sites only (a sequence of names), the values given
        ({site: array}, one row per draw in `get_samples()`'s order: computed already, as
        `calibrate` does with its predictive) or none (False)."""
        c = self.chains
        if self.sampler == "smc":  # no trajectories: the last stage's Metropolis acceptance and scale
            stats = {"diverging": c.diverging, "acceptance_rate": c.accept_prob, "step_size": c.step_size,
                     "lp": -c.potential_energy}  # fmt: skip
        else:
            stats = {"diverging": c.diverging, "n_steps": c.num_steps, "tree_depth": c.tree_depth,
                     "acceptance_rate": c.accept_prob, "step_size": c.step_size, "lp": -c.potential_energy}  # fmt: skip
        ll = None
        if log_likelihood is not False:
            n_chains, n_draws = c.diverging.shape
            if isinstance(log_likelihood, dict):
                raw = names = log_likelihood
            else:
                raw = density.log_likelihood(self.model_fn, self.model_args, self.get_samples())
                names = raw if log_likelihood is True else log_likelihood
            ll = {k: np.asarray(raw[k]).reshape(n_chains, n_draws, *raw[k].shape[1:]) for k in names}
        return az.from_dict(posterior=self.samples, sample_stats=stats, log_likelihood=ll, observed_data=observed,
                            coords=coords, dims=dims)  # fmt: skip


NutsFit = SamplerFit  # the earlier name


def run_sampler(model_fn, model_args, settings: FitSettings, key):
    """The fitting recipe shared by `calibrate`, the claims fit and the SBC: multi-start MAP, then
    `settings.sampler`. NUTS: a Laplace covariance at the MAP as the initial (dense) inverse mass
    matrix and `settings.chains` chains started from independent draws of that Laplace
    approximation (`chain_starts`). SMC: blackjax's tempered SMC from the sample sites' base
    densities (`_smc.smc_chains`, `settings.chains` populations of `settings.draws` particles,
    `settings.smc_steps` moves of `settings.smc_kernel` per stage); the MAP then serves
    the multimodality check and the provenance only. Returns (SamplerFit, MapResult, timings).
    The compiled programs are shared by every fit of the same model, static arguments and shapes.
    Solver breakdowns at extreme parameters are rejections, not errors (NaN: `sinkrise._errors_mode`)."""
    check_fit_error_mode()
    return _run_sampler(model_fn, model_args, settings, key)


def _nuts(model_fn, model_args, settings: FitSettings, fit, key):
    """NUTS after the MAP: a Laplace covariance at the MAP as the initial (dense) inverse mass
    matrix, chains started from independent draws of that Laplace approximation."""
    # every gradient of the fit in blocks of the MAP's starts: one compiled gradient program
    width = settings.map_starts
    t0 = time.perf_counter()
    cov = laplace_covariance(model_fn, model_args, fit.z, width=width) if settings.dense_mass else None
    t_laplace = time.perf_counter() - t0  # counted with the MAP's time, as its approximation
    z_init = chain_starts(fit.z, cov, jax.random.fold_in(key, 1), settings.chains, settings.init_spread)
    chains = nuts_chains(
        model_fn, model_args, z_init, cov, key, warmup=settings.warmup, draws=settings.draws,
        target_accept=settings.target_accept, max_tree_depth=settings.max_tree_depth,
        dense_mass=settings.dense_mass, progress=settings.progress, z_fallback=fit.z, width=width,
    )  # fmt: skip
    return chains, {"mass_init": "laplace" if cov is not None else "identity", "laplace_s": t_laplace}


def _smc(model_fn, model_args, settings: FitSettings, fit, key):
    """Tempered SMC (blackjax) from the sample sites' base densities; the MAP serves the
    multimodality check and the provenance only."""
    res = smc_chains(model_fn, model_args, key, chains=settings.chains, particles=settings.draws,
                     ess_target=settings.smc_ess, num_mcmc_steps=settings.smc_steps,
                     kernel=settings.smc_kernel, progress=settings.progress)  # fmt: skip
    extra = {"mass_init": "none (smc)", "smc_betas": [b.tolist() for b in res.betas],
             "smc_log_evidence": res.log_evidence.tolist(), "smc_stages": res.stages.tolist(),
             "smc_acceptance": res.acceptance.tolist()}  # fmt: skip
    return res.chains, extra


# The sampler registry: name -> step run after the MAP, `(model_fn, model_args, settings, map
# result, key) -> (Chains, provenance extras)`, the extras' `laplace_s` (time spent on the MAP's
# Laplace approximation) counted with the MAP; `FitSettings.sampler` is one of its names.
# A new sampler is one function here and its name in `_settings.SAMPLERS`.
SAMPLER_STEPS = {"nuts": _nuts, "smc": _smc}


def _run_sampler(model_fn, model_args, settings: FitSettings, key):
    k_map, k_mcmc = jax.random.split(key)
    t0 = time.perf_counter()
    fit = map_fit(model_fn, model_args, k_map, steps=settings.map_steps, n_starts=settings.map_starts)
    t_map = time.perf_counter() - t0
    t0 = time.perf_counter()
    chains, extra = SAMPLER_STEPS[settings.sampler](model_fn, model_args, settings, fit, k_mcmc)
    result = SamplerFit(chains, model_fn, model_args, sampler=settings.sampler)
    # the Laplace approximation at the MAP (NUTS's mass matrix) is timed with the MAP
    t_laplace = extra.pop("laplace_s", 0.0)
    t_map += t_laplace
    t_sample = time.perf_counter() - t0 - t_laplace
    timing = {"map": t_map, "sample": t_sample, "sampler": settings.sampler, "mass_init": extra.pop("mass_init"),
              "optima_outside_draws": optima_outside_draws(fit, chains), **extra}  # fmt: skip
    if settings.sampler == "nuts":
        timing["nuts"] = t_sample
    return result, fit, timing
