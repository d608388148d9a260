"""The samplers behind one interface, `run_sampler(model_fn, model_args, settings, key)`:
multi-start MAP, then NUTS (numpyro's kernel, `programs.nuts_chains`, from Laplace-dispersed
starts with the Laplace covariance as the initial dense mass matrix) or blackjax's tempered SMC
(`_smc.smc_chains`); either way a `SamplerFit` with numpyro-like accessors and
`to_inference_data`. Solver breakdowns inside a fit are rejections (`solver_errors_as_nan`)."""

from __future__ import annotations

import contextlib
import time
from typing import TYPE_CHECKING

import arviz as az
import jax
import numpy as np

from . import _programs as programs
from ._diagnostics import optima_outside_draws
from ._map import chain_starts, laplace_covariance, map_fit

if TYPE_CHECKING:  # pragma: no cover
    from ._fit import FitSettings

__all__ = ["SAMPLERS", "SamplerFit", "NutsFit", "solver_errors_as_nan", "run_sampler"]

SAMPLERS = ("nuts", "smc")


class SamplerFit:
    """A finished fit (NUTS or SMC): the chains (`programs.Chains`), their constrained samples (every
    latent and deterministic site, leading axes (chain, draw)) and the model they sampled.
    `get_samples` / `get_extra_fields` read like numpyro's `MCMC`."""

    def __init__(self, chains: programs.Chains, model_fn, model_args, sampler: str = "nuts"):
        self.chains, self.model_fn, self.model_args, self.sampler = chains, model_fn, model_args, sampler
        n_chains, n_draws = chains.diverging.shape
        flat = {k: np.asarray(v).reshape(n_chains * n_draws, *v.shape[2:]) for k, v in chains.z.items()}
        values = programs.constrain(model_fn, model_args, flat)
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
        (`log_likelihood=True`), of the named sites only (a sequence of names), or none (False)."""
        c = self.chains
        if self.sampler == "smc":  # no trajectories: the last stage's Metropolis acceptance and scale
            stats = {"diverging": c.diverging, "acceptance_rate": c.accept_prob, "step_size": c.step_size,
                     "lp": -c.potential_energy}  # fmt: skip
        else:
            stats = {"diverging": c.diverging, "n_steps": c.num_steps, "tree_depth": c.tree_depth,
                     "acceptance_rate": c.accept_prob, "step_size": c.step_size, "lp": -c.potential_energy}  # fmt: skip
        ll = None
        if log_likelihood:
            n_chains, n_draws = c.diverging.shape
            flat = self.get_samples()
            raw = programs.log_likelihood(self.model_fn, self.model_args, flat)
            names = raw if log_likelihood is True else log_likelihood
            ll = {k: np.asarray(raw[k]).reshape(n_chains, n_draws, *raw[k].shape[1:]) for k in names}
        return az.from_dict(posterior=self.samples, sample_stats=stats, log_likelihood=ll, observed_data=observed,
                            coords=coords, dims=dims)  # fmt: skip


NutsFit = SamplerFit  # the earlier name


@contextlib.contextmanager
def solver_errors_as_nan():
    """While tracing inside this context, a runtime check of the solver stack (equinox
    `error_if`, e.g. lineax refusing a non-finite input in the event root-finder's Newton solve)
    returns NaN instead of raising. Used around the fits: a leapfrog step or Adam step into a
    region where one trajectory's solve breaks down must become a rejected point (NaN potential
    = a divergence for NUTS, a skipped step for the MAP fit), not a crash of the whole fit.
    Programs traced outside it keep equinox's default (raise), with one caveat measured on the
    jaxpr of `predict_runs` (2026-12-17): JAX's own trace caches keep the mode a diffrax solve was
    first traced in, so a solve of the same shapes traced inside stays NaN-mode outside, and one
    traced outside first keeps its checks inside; only `jax.clear_caches()` resets that, at the
    cost of every compiled program. So `calibrate` checks what it writes (`FitError`). equinox
    caches its jitted check per signature, so that cache is cleared on entry and exit (all of
    JAX's caches where equinox no longer exposes it).

    Why it is still here (it writes equinox's private `_errors.EQX_ON_ERROR`; the only public
    switch is the `EQX_ON_ERROR` environment variable, read once at import): the trajectory
    solvers now guard non-finite inputs themselves (`sinkrise.trajectory`), but with finite
    parameters the DEM fit with the diffrax likelihood still crashed in NUTS on lineax's
    non-finite-input check inside the event root-finder's implicit JVP (2026-12-15, lab DEM runs,
    2 x (150 + 150)). The quadrature likelihood has no such check."""
    try:
        import equinox._errors as eqx_errors
    except ImportError:  # pragma: no cover - equinox internals moved; keep the default
        yield
        return
    old = getattr(eqx_errors, "EQX_ON_ERROR", None)
    if old is None:  # pragma: no cover
        yield
        return
    cached = getattr(getattr(eqx_errors, "branched_error_if_impl_jit", None), "_cached", None)
    clear = cached.clear_cache if hasattr(cached, "clear_cache") else jax.clear_caches
    clear()
    eqx_errors.EQX_ON_ERROR = "nan"
    try:
        yield
    finally:
        eqx_errors.EQX_ON_ERROR = old
        clear()


def run_sampler(model_fn, model_args, settings: FitSettings, key):
    """The fitting recipe shared by `calibrate`, the claims fit and the SBC: multi-start MAP, then
    `settings.sampler`. NUTS: a Laplace covariance at the MAP as the initial (dense) inverse mass
    matrix and `settings.chains` vectorised chains started from independent draws of that Laplace
    approximation (`chain_starts`). SMC: blackjax's tempered SMC from the sample sites' base
    densities (`_smc.smc_chains`, `settings.chains` populations of `settings.draws` particles,
    `settings.smc_steps` Metropolis steps per stage); the MAP then serves
    the multimodality check and the provenance only. Returns (SamplerFit, MapResult, timings).
    The compiled programs are shared by every fit of the same model, static arguments and shapes.
    Solver breakdowns at extreme parameters are rejections, not errors (`solver_errors_as_nan`)."""
    with solver_errors_as_nan():
        return _run_sampler(model_fn, model_args, settings, key)


def _run_sampler(model_fn, model_args, settings: FitSettings, key):
    k_map, k_mcmc = jax.random.split(key)
    t0 = time.perf_counter()
    fit = map_fit(model_fn, model_args, k_map, steps=settings.map_steps, n_starts=settings.map_starts)
    nuts = settings.sampler == "nuts"
    # every gradient of the fit in blocks of the MAP's starts: one compiled gradient program
    width = settings.map_starts
    cov = laplace_covariance(model_fn, model_args, fit.z, width=width) if (settings.dense_mass and nuts) else None
    t_map = time.perf_counter() - t0
    t0 = time.perf_counter()
    extra = {}
    if nuts:
        z_init = chain_starts(fit.z, cov, jax.random.fold_in(k_mcmc, 1), settings.chains, settings.init_spread)
        chains = programs.nuts_chains(
            model_fn, model_args, z_init, cov, k_mcmc, warmup=settings.warmup, draws=settings.draws,
            target_accept=settings.target_accept, max_tree_depth=settings.max_tree_depth,
            dense_mass=settings.dense_mass, progress=settings.progress, z_fallback=fit.z, width=width,
        )  # fmt: skip
    else:
        from ._smc import smc_chains

        res = smc_chains(model_fn, model_args, k_mcmc, chains=settings.chains, particles=settings.draws,
                         ess_target=settings.smc_ess, num_mcmc_steps=settings.smc_steps,
                         progress=settings.progress)  # fmt: skip
        chains = res.chains
        extra = {"smc_betas": [b.tolist() for b in res.betas], "smc_log_evidence": res.log_evidence.tolist(),
                 "smc_stages": res.stages.tolist(), "smc_acceptance": res.acceptance.tolist()}  # fmt: skip
    result = SamplerFit(chains, model_fn, model_args, sampler=settings.sampler)
    t_sample = time.perf_counter() - t0
    timing = {"map": t_map, "sample": t_sample, "sampler": settings.sampler,
              "mass_init": "laplace" if cov is not None else ("identity" if nuts else "none (smc)"),
              "optima_outside_draws": optima_outside_draws(fit, chains), **extra}  # fmt: skip
    if nuts:
        timing["nuts"] = t_sample
    return result, fit, timing
