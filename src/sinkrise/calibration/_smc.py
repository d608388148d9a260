"""Tempered sequential Monte Carlo through blackjax: a sampler for multimodal posteriors.

NUTS started round one optimum explores that optimum's basin. On sparse designs the posterior
of (C, C_sink, beta) is a thin ridge broken into basins by barriers (benchmarks/log.md, SBC v5:
replicate 3 has optima of potential -127.4 and -125.9 behind a barrier of about 145), so the
chains sit in one basin and the pooled draws are narrower than the posterior. Tempered SMC
(Del Moral, Doucet & Jasra 2006) moves a population of particles from a reference density to the
posterior through

    pi_b(z) ∝ q(z) [p(z) / q(z)]^b,     b: 0 = b_0 < b_1 < ... < b_K = 1,

where p is the model's joint density (minus numpyro's potential) and q the density the sample
sites are drawn from (their base distributions, with the Jacobian of the map to the unconstrained
space). Every piece is blackjax's: `adaptive_tempered_smc` chooses b_{k+1} so that the effective
sample size of the incremental weights is `ess_target` of the population (bisection), resamples
(systematic) and moves every particle by `num_mcmc_steps` random-walk Metropolis steps that leave
pi_{b_{k+1}} invariant; `inner_kernel_tuning` sets the proposal N(0, (2.38^2 / d) Sigma) from the
covariance Sigma of the particles after each stage (Chopin & Papaspiliopoulos 2020, ch. 17),
times a factor s per population that follows the stage's acceptance rate towards 0.234
(s <- s rate / 0.234, by at most a factor 4 per stage): a population spread over two modes has a covariance far wider
than either mode, and without s its acceptance fell to 2 % on the bimodal test posterior. A
basin keeps the share of particles its posterior mass gives it, which the reweighting sets while
the tempered density is still wide enough for particles to reach every basin; no chain has to
cross a barrier at b = 1.

The moves may instead be HMC (`kernel="hmc"`, `FitSettings.smc_kernel`): `num_mcmc_steps` HMC
moves of `HMC_LEAPFROG` leapfrog steps each, with the covariance of the particles a stage starts
from as the inverse mass matrix and a step size per particle chosen by blackjax's `pretuning`
(Buchholz, Chopin & Jacob 2021): before a stage's moves every particle takes one trial step with
its own step size, the step sizes are resampled in proportion to the trials' expected squared
jump and perturbed (noise of sd `HMC_LOG_STEP_NOISE` on the log step); the first stage's step
sizes spread over `HMC_LOG_STEP_RANGE` in log below d^(-1/4). It is meant for posteriors in many
dimensions, where a random walk's steps shrink as d^(-1/2) and a gradient's as d^(-1/4) (the 24
of the persistent-lift rate fit, where 25 and 100 random-walk steps per stage did not mix). On
the bimodal test posterior both kernels give the modes' masses and the evidence
(tests/test_smc.py; benchmarks/log.md has the figures).

The sum of the stages' log mean incremental weights estimates the log
marginal likelihood (`log_evidence`; the factors that turn the base densities into the
documented priors are part of p / q, so the estimate is of the model's evidence).

Why q rather than the prior: the calibration model samples its sites from base densities and a
`factor` makes them the documented priors (`_model.sample_theta`), so the prior itself cannot be
drawn from, but q can. A point where the model's density is zero or not finite (outside the
support, a solver breakdown) gets log p / q = -1e30 instead of -inf, so that b = 0 times it is 0
(not NaN) and any b > 0 gives it zero weight.

Independent populations are the chains (as in PyMC), so R-hat and ESS compare them; each runs its
own adaptive schedule, all advanced together in one vectorised program per stage (the program is
compiled once per model, static arguments and data shapes, and takes the data as an argument).
After the last population reaches b = 1, one more stage resamples and moves every population at
b = 1, so the returned particles are equally weighted. Particles are kept in ancestor order, so
arviz's ESS counts the surviving lineages' likeness as autocorrelation (a conservative figure).

Simulation-based calibration on the sparse 3-run design (benchmarks/log.md): v6 calibrated the
hand-written sampler this replaces; v7 repeats it with this one (same replicates).

`smc_chains` is the fit's sampler; `temper` is its loop for any first population and any pair
of densities (log q, log ratio) compiled by `_programs_for`: `_loro` tempers one run's
likelihood away from a fit's draws.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import blackjax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from blackjax.smc.inner_kernel_tuning import StateWithParameterOverride
from blackjax.smc.pretuning import build_pretune
from blackjax.smc.resampling import systematic
from numpyro.distributions import biject_to

from .._compile_cache import static_key
from . import _density as density
from ._chains import Chains

__all__ = ["SmcError", "SmcResult", "log_density_split", "smc_chains"]

# log p/q at points where the model's density is zero or not finite (see the module docstring)
_FLOOR = -1e30


class SmcError(RuntimeError):
    """The SMC population degenerated or its schedule did not reach the posterior."""


def _layout(sites: dict) -> tuple:
    return tuple((name, tuple(fn.shape())) for name, fn in sorted(sites.items()))


def _unravel(flat, layout):
    """(..., d) -> {name: (..., *shape)} in the sorted-site order of `ravel_pytree`."""
    out, i = {}, 0
    for name, shape in layout:
        n = int(np.prod(shape)) if shape else 1
        out[name] = flat[..., i : i + n].reshape(*flat.shape[:-1], *shape)
        i += n
    return out


def _ravel(z: dict, layout, batch_ndim: int):
    return jnp.concatenate(
        [jnp.reshape(z[name], (*jnp.shape(z[name])[:batch_ndim], -1)) for name, _ in layout], axis=-1
    )


def _dim(layout) -> int:
    """Number of unconstrained coordinates of a site layout."""
    return sum(int(np.prod(s)) if s else 1 for _, s in layout)


def _reference(sites, layout, x):
    """log q at one flat unconstrained point x (d,): the sample sites' own densities with the
    Jacobian, the density `density.prior_draws_z` draws from."""
    z = _unravel(x, layout)
    total = 0.0
    for name, fn in sites.items():
        t = biject_to(fn.support)
        v = t(z[name])
        total = total + jnp.sum(fn.log_prob(v)) + jnp.sum(t.log_abs_det_jacobian(z[name], v))
    return total


def _densities(model_fn, dynamic, static, sites, layout):
    """(log q, log p/q) at one flat point, the second floored at -1e30 where it is not finite."""
    potential = density._potential(model_fn, dynamic, static)

    def log_q(x):
        return _reference(sites, layout, x)

    def log_ratio(x):
        r = -potential(_unravel(x, layout)) - log_q(x)
        return jnp.where(jnp.isfinite(r), r, _FLOOR)

    return log_q, log_ratio


def _setup(model_fn, model_args):
    dynamic, static = density._split(model_args)
    sites = density._latent_sites(model_fn, dynamic, static)
    return dynamic, static, sites, _layout(sites)


@eqx.filter_jit
def _split_batch(model_fn, dynamic, static, layout, flat):
    sites = density._latent_sites(model_fn, dynamic, static)
    log_q, log_ratio = _densities(model_fn, dynamic, static, sites, layout)
    return jax.vmap(log_q)(flat), jax.vmap(log_ratio)(flat)


def log_density_split(model_fn, model_args, zs: dict):
    """(log q, log p/q) at each of the unconstrained points `zs` (leading batch axis): the
    reference density the first population is drawn from and the part that is tempered, whose
    sum is minus numpyro's potential (log p/q is -1e30 where p is zero or not finite)."""
    dynamic, static, _, layout = _setup(model_fn, model_args)
    return _split_batch(model_fn, dynamic, static, layout, _ravel(zs, layout, 1))


KERNELS = ("rw", "hmc")  # the inner kernels: random-walk Metropolis, HMC
HMC_LEAPFROG = 10  # leapfrog steps of one HMC move
HMC_LOG_STEP_NOISE = 0.2  # sd of the noise on the log step sizes between stages (pretuning)
HMC_LOG_STEP_RANGE = 5.0  # the first stage's log step sizes span this below d^(-1/4)


def _first_scale(kernel: str, d: int) -> float:
    """The random walk's 2.38 / sqrt(d) (times the particles' covariance root); HMC's step
    d^(-1/4) in the metric of the particles' covariance (Beskos et al. 2013)."""
    return 2.38 / math.sqrt(d) if kernel == "rw" else d**-0.25


def _algorithm(log_q, log_ratio, d, ess_target, num_mcmc_steps, kernel="rw", n_particles=None):
    """blackjax's adaptive tempered SMC from `log_q` to `log_q + log_ratio` (flat points of `d`
    coordinates) with random-walk moves tuned from the particles (`inner_kernel_tuning`), or HMC
    moves with the particles' covariance as inverse mass matrix and a step size per particle
    tuned before each stage (`pretuning`, below)."""
    if kernel == "rw":
        rw = blackjax.additive_step_random_walk.build_kernel()

        def step(key, state, logdensity, sigma):
            return rw(key, state, logdensity, blackjax.mcmc.random_walk.normal(sigma))

        return blackjax.inner_kernel_tuning(
            smc_algorithm=blackjax.adaptive_tempered_smc,
            logprior_fn=log_q,
            loglikelihood_fn=log_ratio,
            mcmc_step_fn=step,
            mcmc_init_fn=blackjax.additive_step_random_walk.init,
            resampling_fn=systematic,
            mcmc_parameter_update_fn=lambda key, state, info: {"sigma": _proposal_root(state.particles, d)[None]},
            initial_parameter_value={"sigma": jnp.eye(d)[None] * _first_scale(kernel, d)},
            num_mcmc_steps=num_mcmc_steps,
            target_ess=ess_target,
        )
    hmc = blackjax.hmc.build_kernel()

    def step(key, state, logdensity, log_step, inverse_mass_matrix):
        return hmc(key, state, logdensity, jnp.exp(log_step), inverse_mass_matrix, HMC_LEAPFROG)

    # Buchholz, Chopin & Jacob (2021): before each stage's moves, one trial HMC step of every
    # particle with its own step size; the step sizes are resampled by the expected squared jump
    # of their trials and perturbed (noise on the log step: a relative change)
    tune = build_pretune(blackjax.hmc.init, step, alpha=1e-8, sigma_parameters={"log_step": jnp.asarray(HMC_LOG_STEP_NOISE)},
                         n_particles=n_particles)  # fmt: skip

    def pretune(key, state, logposterior):  # the metric from the particles the stage starts from
        cov = _covariance(state.sampler_state.particles, d)[None]
        return tune(key, StateWithParameterOverride(state.sampler_state, {**state.parameter_override,
                                                                          "inverse_mass_matrix": cov}), logposterior)  # fmt: skip

    # the first step sizes spread evenly in log over HMC_LOG_STEP_RANGE below d^(-1/4), for the trials to choose from
    spread = jnp.linspace(0.0, -HMC_LOG_STEP_RANGE, n_particles)
    first = {"log_step": math.log(_first_scale(kernel, d)) + spread, "inverse_mass_matrix": jnp.eye(d)[None]}
    return blackjax.pretuning(blackjax.adaptive_tempered_smc, log_q, log_ratio, step, blackjax.hmc.init, systematic,
                              num_mcmc_steps, first, pretune, target_ess=ess_target)  # fmt: skip


def _covariance(particles, d):
    """The particles' covariance (d, d), regularised."""
    cov = blackjax.smc.tuning.from_particles.particles_covariance_matrix(particles)
    return jnp.reshape(cov, (d, d)) + 1e-10 * jnp.eye(d)


def _proposal_root(particles, d):
    """A square root of (2.38^2 / d) Sigma, Sigma the particles' covariance (regularised)."""
    lam, vec = jnp.linalg.eigh(_covariance(particles, d))
    return vec * jnp.sqrt(jnp.maximum(lam, 0.0)) * (2.38 / math.sqrt(d))


_PROGRAMS: dict = {}


def _model_densities(model_fn, static, layout):
    """The tempered pair of a model: from its sample sites' base densities q to its posterior."""

    def make(dynamic):
        sites = density._latent_sites(model_fn, dynamic, static)
        return _densities(model_fn, dynamic, static, sites, layout)

    return make


def _programs_for(make_densities, key, d, ess_target, num_mcmc_steps, kernel="rw"):
    """(init, stage) for the tempered pair `make_densities(dynamic) -> (log q, log ratio)` (one
    per `key`: model, static arguments and layout) and these settings, jitted once: both take
    the data (`dynamic`) as an argument and advance every population (leading axis) at once."""
    key = (key, d, float(ess_target), int(num_mcmc_steps), kernel)
    if key not in _PROGRAMS:

        def init(X, dynamic):  # -> (SMC states, log ratio floored, log q + log ratio)
            log_q, log_ratio = make_densities(dynamic)
            alg = _algorithm(log_q, log_ratio, d, ess_target, num_mcmc_steps, kernel, X.shape[1])
            states = jax.vmap(alg.init)(X)
            ratio = jax.vmap(jax.vmap(log_ratio))(X)
            return states, ratio, jax.vmap(jax.vmap(log_q))(X) + ratio

        def stage(states, scale, keys, dynamic):
            n = states.sampler_state.particles.shape[1]
            alg = _algorithm(*make_densities(dynamic), d, ess_target, num_mcmc_steps, kernel, n)
            states, info = jax.vmap(alg.step)(keys, states)
            rate = info.update_info.acceptance_rate
            acc = jnp.mean(rate, axis=tuple(range(1, rate.ndim)))
            if kernel == "hmc":  # step sizes tuned by pretuning: the scale reports their mean
                scale = jnp.mean(jnp.exp(states.parameter_override["log_step"]), axis=1) / _first_scale(kernel, d)
            else:  # the proposal's scale follows the acceptance rate towards 0.234 from stage to stage
                scale = scale * jnp.clip(acc / 0.234, 0.25, 4.0)
                sigma = states.parameter_override["sigma"] * scale[:, None, None, None]
                states = states._replace(parameter_override={"sigma": sigma})
            return states, scale, info.log_likelihood_increment, acc

        _PROGRAMS[key] = (jax.jit(init), jax.jit(stage))
    return _PROGRAMS[key]


class SmcResult(NamedTuple):
    """Tempered SMC output: `chains` (a `Chains`, leading axes (population, particle):
    `z` the final particles, `potential_energy` theirs, `diverging` all False, `num_steps` the
    Metropolis steps per stage (HMC: its leapfrog steps), `accept_prob` the last stage's
    acceptance rate, `step_size` the proposal's scale s 2.38 / sqrt(d), HMC's step s d^(-1/4)), `betas` the tempering schedule of every population (a list of
    arrays, each from 0 to 1), `log_evidence` per population, `stages` per population, and
    `acceptance` the mean Metropolis acceptance rate of every stage (mean over populations)."""

    chains: Chains
    betas: list
    log_evidence: np.ndarray
    stages: np.ndarray
    acceptance: np.ndarray


def _check_settings(kernel, ess_target, chains, particles, num_mcmc_steps):
    if kernel not in KERNELS:
        raise ValueError(f"`kernel` must be one of {', '.join(KERNELS)}, got {kernel!r}")
    if not (0.0 < ess_target < 1.0):
        raise ValueError(f"`ess_target` must lie in (0, 1), got {ess_target}")
    if chains < 1 or particles < 2:
        raise ValueError(f"`chains` must be >= 1 and `particles` >= 2, got {chains} and {particles}")
    if num_mcmc_steps < 1:
        raise ValueError(f"`num_mcmc_steps` must be >= 1, got {num_mcmc_steps}")


def smc_chains(model_fn, model_args, key, *, chains: int = 4, particles: int = 500, ess_target: float = 0.5,
               num_mcmc_steps: int = 25, max_stages: int = 500, kernel: str = "rw",
               progress: bool = True, desc: str = "SMC") -> SmcResult:  # fmt: skip
    """Tempered SMC of `model_fn(*model_args)` with `chains` independent populations of
    `particles` each, by blackjax (module docstring), moving the particles by `num_mcmc_steps`
    steps of `kernel` per stage: `"rw"` random-walk Metropolis, `"hmc"` HMC (`HMC_LEAPFROG`
    leapfrog steps each, gradients of the log density). Raises `SmcError` when a population
    degenerates (no particle with a finite density) or its schedule needs more than `max_stages`
    stages."""
    _check_settings(kernel, ess_target, chains, particles, num_mcmc_steps)
    dynamic, static, _, layout = _setup(model_fn, model_args)
    d = _dim(layout)
    programs = _programs_for(_model_densities(model_fn, static, layout), (model_fn, static_key(static), layout), d,
                             ess_target, num_mcmc_steps, kernel)  # fmt: skip
    k_init, k_run = jax.random.split(key)
    z0 = density.prior_draws_z(model_fn, model_args, k_init, chains * particles)
    X = jnp.reshape(_ravel(z0, layout, 1), (chains, particles, d))
    return temper(programs, X, dynamic, layout, k_run, num_mcmc_steps=num_mcmc_steps, max_stages=max_stages,
                  kernel=kernel, progress=progress, desc=desc)  # fmt: skip


def temper(programs, X, dynamic, layout, key, *, num_mcmc_steps: int, max_stages: int, kernel: str,
           progress: bool = True, desc: str = "SMC", first_from_particles: bool = False) -> SmcResult:  # fmt: skip
    """Advance the populations `X` (population, particle, d), drawn from the pair's log q, to
    log q + log ratio with the compiled `programs` (`_programs_for`), and one more stage at
    b = 1; the `SmcResult` (module docstring). With `first_from_particles` the first stage's
    random walk takes its proposal from the covariance of `X` (a population that is already a
    posterior's draws), not from the unit one. Raises `SmcError` as `smc_chains` says."""
    init, stage = programs
    chains, particles, d = X.shape
    k_run = key
    states, ratio, _ = init(X, dynamic)
    if first_from_particles and kernel == "rw":
        sigma = jax.vmap(lambda x: _proposal_root(x, d))(jnp.asarray(X))[:, None]
        states = states._replace(parameter_override={"sigma": sigma})
    alive = np.asarray(ratio) > 0.5 * _FLOOR
    if not alive.any(axis=1).all():
        raise SmcError("SMC population degenerated: every particle of a population has zero density (no draw "
                       "gives a finite likelihood); check the data and the priors")  # fmt: skip
    betas = [[0.0] for _ in range(chains)]
    log_z, acc_log = np.zeros(chains), []
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=1.0, desc=desc, unit="beta", bar_format="{desc}: {percentage:3.0f}%|{bar}| {postfix}")
    scale = jnp.ones(chains)
    while True:
        if len(acc_log) > max_stages:  # stages run so far, the last one at b = 1 included
            raise SmcError(f"SMC needed more than `max_stages` = {max_stages} tempering stages")
        finished = np.array([b[-1] >= 1.0 for b in betas])
        k_run, k = jax.random.split(k_run)
        states, scale, inc, acc = stage(states, scale, jax.random.split(k, chains), dynamic)
        beta_now = np.asarray(states.sampler_state.tempering_param)
        weights = np.asarray(states.sampler_state.weights)
        if not np.all(np.isfinite(weights).all(axis=1) & np.isfinite(beta_now)):
            raise SmcError("SMC population degenerated: the weights of a population are not finite (every particle "
                           "at zero density)")  # fmt: skip
        log_z += np.asarray(inc)
        acc_log.append(float(np.mean(acc)))
        for c in range(chains):
            if not finished[c]:
                betas[c].append(float(beta_now[c]))
        if bar is not None:
            bar.n = float(beta_now.min())
            bar.set_postfix_str(f"stage {len(acc_log)}, beta {beta_now.min():.3g}, accept {np.mean(acc):.2f}")
            bar.refresh()
        if finished.all():  # this was one more stage at b = 1: resampled and moved, equal weights
            break
    if bar is not None:
        bar.close()
    X = np.asarray(states.sampler_state.particles)
    z = _unravel(X, layout)
    # minus the log density of the final particles: the init program again (same shapes, no compile)
    pe = -np.asarray(init(jnp.asarray(X), dynamic)[2])
    ch = Chains(z=z, diverging=np.zeros((chains, particles), bool),
                         num_steps=np.full((chains, particles), num_mcmc_steps * (HMC_LEAPFROG if kernel == "hmc" else 1)),
                         accept_prob=np.repeat(np.asarray(acc)[:, None], particles, axis=1),
                         step_size=np.repeat(np.asarray(scale)[:, None] * _first_scale(kernel, d), particles, axis=1),
                         potential_energy=pe)  # fmt: skip
    stages = np.array([len(b) - 1 for b in betas])
    return SmcResult(ch, [np.asarray(b) for b in betas], log_z, stages, np.asarray(acc_log))
