"""Sequential Monte Carlo with adaptive likelihood tempering: a sampler for multimodal posteriors.

NUTS started round one optimum explores that optimum's basin. On sparse designs the posterior
of (C, C_sink, beta) is a thin ridge broken into basins by barriers (benchmarks/README.md, SBC v5:
replicate 3 has optima of potential -127.4 and -125.9 behind a barrier of about 145), so the
chains sit in one basin and the pooled draws are narrower than the posterior. Tempered SMC
(Del Moral, Doucet & Jasra 2006; the adaptive schedule of Jasra et al. 2011, as in PyMC's
`sample_smc`) moves a population of particles from the prior to the posterior through

    pi_b(z) ∝ prior(z) L(z)^b,     b: 0 = b_0 < b_1 < ... < b_K = 1,

choosing each b_{k+1} so that the effective sample size of the incremental weights
L^(b_{k+1} - b_k) is `ess_target` of the population, resampling (systematic), then moving every
particle by random-walk Metropolis steps that leave pi_{b_{k+1}} invariant. A basin keeps the
share of particles its posterior mass gives it, which the reweighting sets while the tempered
posterior is still wide enough for particles to reach every basin; no chain has to cross a
barrier at b = 1. The product of the mean incremental weights estimates the marginal likelihood
(`log_evidence`).

Proposals: N(0, s^2 Sigma) with Sigma the population's covariance after resampling (in the
unconstrained, ravelled coordinates) and s adapted towards an acceptance rate of 0.234
(starting at 2.38 / sqrt(d)) after every `block` steps, from the population's acceptance rate;
a stage moves until the particles have made `moves` accepted moves on average (at least
`min_steps`, at most `max_steps` steps). The schedule, Sigma and s depend on the population only
through summaries of the whole population, the usual adaptive SMC practice.

Prior draws. The model samples its sites from base densities and a `factor` turns them into the
documented priors (`_model.sample_theta`), so the first population is drawn from the base
densities and weighted by the factors (importance sampling of the prior; `log_evidence` includes
that normalisation, which is 0 for a proper prior and is tested to be).

Independent populations are the chains (as in PyMC), so R-hat and ESS compare them; all
populations are advanced together, in one batched evaluation per step, on a common schedule
(the smallest next b any population allows). Particles are kept in ancestor order, so arviz's
ESS counts the surviving lineages' likeness as autocorrelation (a conservative figure).

Checked by simulation-based calibration on the sparse 3-run design (benchmarks/README.md, v6,
N = 100, 2 populations x 500 particles): ranks at the ends 10-14 of 100 for every parameter
(NUTS on the same replicates: 20 for C_sink and for beta), no divergences, smallest bulk ESS
median 353, no MAP optimum outside the particles.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from numpyro import handlers
from numpyro.distributions import Unit, biject_to

from . import _programs as programs

__all__ = ["SmcError", "SmcResult", "log_density_parts", "smc_chains"]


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


def _parts(model_fn, dynamic, static, sites, data_sites, z):
    """(log prior, log likelihood) at one unconstrained point `z`: the log density of the sample
    sites (with the Jacobian of the map to the unconstrained space) plus every `factor` not in
    `data_sites`, and the observed sites in `data_sites`; their sum is minus the potential."""
    args = eqx.combine(dynamic, static)
    x, log_prior = {}, 0.0
    for name, fn in sites.items():
        t = biject_to(fn.support)
        x[name] = t(z[name])
        log_prior = log_prior + jnp.sum(t.log_abs_det_jacobian(z[name], x[name]))
    tr = handlers.trace(handlers.substitute(handlers.seed(model_fn, rng_seed=0), data=x)).get_trace(*args)
    log_lik = 0.0
    for name, site in tr.items():
        if site["type"] != "sample":
            continue
        lp = site["fn"].log_prob(site["value"])
        if site.get("scale") is not None:
            lp = lp * site["scale"]
        lp = jnp.sum(lp)
        if name in data_sites:
            log_lik = log_lik + lp
        else:
            log_prior = log_prior + lp
    return log_prior, log_lik


def _data_sites(model_fn, dynamic, static) -> tuple:
    """Names of the observed sites that are data, not `factor`s (numpyro's `Unit` sites)."""
    found = []

    def trace(dyn):
        tr = handlers.trace(handlers.seed(model_fn, rng_seed=0)).get_trace(*eqx.combine(dyn, static))
        found.extend(k for k, v in tr.items() if v["type"] == "sample" and v["is_observed"] and not isinstance(v["fn"], Unit))  # fmt: skip
        return 0.0

    jax.eval_shape(trace, dynamic)
    return tuple(sorted(found))


def _setup(model_fn, model_args, data_sites):
    """(dynamic, static, latent sites, site layout, data-site names) of a model and its arguments."""
    dynamic, static = programs._split(model_args)
    sites = programs._latent_sites(model_fn, dynamic, static)
    data_sites = _data_sites(model_fn, dynamic, static) if data_sites is None else tuple(sorted(data_sites))
    return dynamic, static, sites, _layout(sites), data_sites


@eqx.filter_jit
def _parts_batch(model_fn, dynamic, static, layout, data_sites, flat):
    sites = programs._latent_sites(model_fn, dynamic, static)
    one = lambda f: _parts(model_fn, dynamic, static, sites, data_sites, _unravel(f, layout))  # noqa: E731
    lp, ll = jax.vmap(one)(flat.reshape(-1, flat.shape[-1]))
    return lp.reshape(flat.shape[:-1]), ll.reshape(flat.shape[:-1])


def log_density_parts(model_fn, model_args, zs: dict, data_sites: tuple | None = None):
    """(log prior, log likelihood) at each of the unconstrained points `zs` (leading batch axis):
    `log prior + log likelihood = -potential`. `data_sites` (default: every observed site that
    is not a `factor`) make up the likelihood; the claims model passes its `factor("claims")`."""
    dynamic, static, _, layout, data_sites = _setup(model_fn, model_args, data_sites)
    return _parts_batch(model_fn, dynamic, static, layout, data_sites, _ravel(zs, layout, 1))


@eqx.filter_jit
def _mh_steps(model_fn, dynamic, static, layout, data_sites, n_steps, X, lp, ll, beta, root, key):
    """`n_steps` (traced: one program for every count) random-walk Metropolis steps for every
    particle of every population: X (C, N, d), lp and ll (C, N), root (C, d, d) the proposal's
    square root. Returns the new state and the acceptance rate per population. With root = 0 and
    lp = -inf, one step evaluates the density parts at X (every finite point is accepted), so the
    first population needs no program of its own."""

    def step(_, carry):
        X, lp, ll, acc, k = carry
        k, k1, k2 = jax.random.split(k, 3)
        prop = X + jnp.einsum("cij,cnj->cni", root, jax.random.normal(k1, X.shape))
        lp2, ll2 = _parts_batch(model_fn, dynamic, static, layout, data_sites, prop)
        log_r = (lp2 + beta * ll2) - (lp + beta * ll)
        ok = jnp.isfinite(lp2) & jnp.isfinite(ll2) & (jnp.log(jax.random.uniform(k2, lp.shape)) < log_r)
        X = jnp.where(ok[..., None], prop, X)
        lp, ll = jnp.where(ok, lp2, lp), jnp.where(ok, ll2, ll)
        return X, lp, ll, acc + ok.mean(axis=1), k

    X, lp, ll, acc, _ = jax.lax.fori_loop(0, n_steps, step, (X, lp, ll, jnp.zeros(X.shape[0]), key))
    return X, lp, ll, acc / n_steps


class SmcResult(NamedTuple):
    """Tempered SMC output: `chains` (a `programs.Chains`, leading axes (population, particle):
    `z` the final particles, `potential_energy` theirs, `diverging` all False, `num_steps` the
    Metropolis steps of the last stage, `accept_prob` its acceptance rate, `step_size` its
    proposal scale), `betas` the tempering schedule, `log_evidence` per population, and per stage
    the Metropolis `steps` and `acceptance` (mean over populations)."""

    chains: programs.Chains
    betas: np.ndarray
    log_evidence: np.ndarray
    steps: np.ndarray
    acceptance: np.ndarray


def _ess(logw):
    w = np.exp(logw - logw.max(axis=-1, keepdims=True))
    return w.sum(axis=-1) ** 2 / (w**2).sum(axis=-1)


def _increment(beta, new, ll):
    """Log incremental weights (new - beta) ll; a zero likelihood stays zero weight once new > beta."""
    with np.errstate(invalid="ignore"):
        return np.where(
            np.isfinite(ll), (new - beta) * np.where(np.isfinite(ll), ll, 0.0), -np.inf if new > beta else 0.0
        )


def _next_beta(beta, logw, ll, target):
    """Largest b' in [beta, 1] with every population's ESS of logw + (b' - beta) ll >= target
    (bisection; the ESS falls as b' grows). `beta` itself when the weights are already below the
    target (the first population's prior weights can be): then the stage resamples and moves
    without tempering."""
    ok = lambda b: bool(np.all(_ess(logw + _increment(beta, b, ll)) >= target))  # noqa: E731
    if not ok(beta):
        return beta
    if ok(1.0):
        return 1.0
    lo, hi = beta, 1.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return lo if lo > beta else hi


def _take(a, idx):
    """Rows `idx` (C, N) of every population of `a` (C, N, ...)."""
    a = np.asarray(a)
    return np.take_along_axis(a, idx.reshape(*idx.shape, *([1] * (a.ndim - 2))), axis=1)


def _systematic(rng, logw):
    """Systematic resampling indices per population (rows of logw)."""
    C, N = logw.shape
    w = np.exp(logw - logw.max(axis=1, keepdims=True))
    cdf = np.cumsum(w / w.sum(axis=1, keepdims=True), axis=1)
    u = (rng.uniform(size=(C, 1)) + np.arange(N)) / N
    return np.stack([np.minimum(np.searchsorted(cdf[c], u[c]), N - 1) for c in range(C)])


def smc_chains(model_fn, model_args, key, *, chains: int = 4, particles: int = 500, ess_target: float = 0.5,
               moves: float = 5.0, block: int = 5, min_steps: int = 10, max_steps: int = 100, max_stages: int = 1000,
               data_sites: tuple | None = None,
               progress: bool = True, desc: str = "SMC") -> SmcResult:  # fmt: skip
    """Tempered SMC of `model_fn(*model_args)` with `chains` independent populations of
    `particles` each (module docstring). Raises `SmcError` when the population degenerates
    (every particle of a population at zero weight) or the schedule needs more than `max_stages`."""
    if not (0.0 < ess_target < 1.0):
        raise ValueError(f"`ess_target` must lie in (0, 1), got {ess_target}")
    if chains < 1 or particles < 2:
        raise ValueError(f"`chains` must be >= 1 and `particles` >= 2, got {chains} and {particles}")
    dynamic, static, sites, layout, data_sites = _setup(model_fn, model_args, data_sites)
    d = sum(int(np.prod(s)) if s else 1 for _, s in layout)
    k_init, k_run = jax.random.split(key)
    rng = np.random.default_rng(np.asarray(jax.random.key_data(k_run) if hasattr(jax.random, "key_data") else k_run))
    z0 = programs.prior_draws_z(model_fn, model_args, k_init, chains * particles)
    X = jnp.reshape(_ravel(z0, layout, 1), (chains, particles, d))
    zeros = jnp.zeros((chains, particles))
    X, lp, ll, _ = _mh_steps(model_fn, dynamic, static, layout, data_sites, jnp.asarray(1), X, zeros - jnp.inf, zeros,
                             jnp.asarray(0.0), jnp.zeros((chains, d, d)), jax.random.fold_in(k_init, 1))  # fmt: skip
    # the draws come from the sample sites' base densities: weight them by the prior's factors
    base = np.asarray(_base_log_density(sites, layout, X))
    lp_np, ll_np = np.asarray(lp), np.asarray(ll)
    logw = np.where(np.isfinite(lp_np) & np.isfinite(ll_np), lp_np - base, -np.inf)
    log_z = _log_mean_exp(logw)
    beta, betas, steps_log, acc_log = 0.0, [0.0], [], []
    scale = np.full(chains, 2.38 / math.sqrt(d))
    block = int(min(block, max_steps))
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=1.0, desc=desc, unit="beta", bar_format="{desc}: {percentage:3.0f}%|{bar}| {postfix}")
    target = ess_target * particles
    while True:
        if not np.all(np.isfinite(logw).any(axis=1)):
            raise SmcError("SMC population degenerated: every particle of a population has zero weight (no prior "
                           "draw gives a finite likelihood); check the data and the priors")  # fmt: skip
        ll_np = np.asarray(ll)
        if len(betas) > max_stages:
            raise SmcError(f"SMC needed more than `max_stages` = {max_stages} tempering stages")
        new = _next_beta(beta, logw, ll_np, target) if beta < 1.0 else 1.0
        inc = _increment(beta, new, ll_np)
        w_norm = logw - _logsumexp(logw)[:, None]
        log_z = log_z + _logsumexp(w_norm + inc)
        logw = logw + inc
        beta = new
        betas.append(beta)
        idx = _systematic(rng, logw)
        X, lp, ll = (jnp.asarray(_take(a, idx)) for a in (X, lp, ll))
        logw = np.zeros((chains, particles))
        cov = np.stack([np.cov(np.asarray(X[c]).T) + 1e-10 * np.eye(d) for c in range(chains)]).reshape(chains, d, d)
        lam, vec = np.linalg.eigh(cov)
        sqrt_cov = vec * np.sqrt(np.maximum(lam, 0.0))[:, None, :]
        moved, n_steps = np.zeros(chains), 0
        while n_steps < max_steps and (n_steps < min_steps or moved.min() < moves):
            k_run, k_mh = jax.random.split(k_run)
            root = jnp.asarray(sqrt_cov * scale[:, None, None])
            X, lp, ll, acc = _mh_steps(model_fn, dynamic, static, layout, data_sites, jnp.asarray(block), X, lp, ll,
                                       jnp.asarray(beta), root, k_mh)  # fmt: skip
            acc = np.asarray(acc)
            moved += acc * block
            n_steps += block
            scale = scale * np.exp(2.0 * (np.clip(acc, 1e-3, 1.0) - 0.234))
        steps_log.append(n_steps)
        acc_log.append(float(moved.mean() / n_steps))
        if bar is not None:
            bar.n = beta
            bar.set_postfix_str(f"stage {len(betas) - 1}, beta {beta:.3g}, MH steps {n_steps}, "
                                f"accept {moved.mean() / n_steps:.2f}")  # fmt: skip
            bar.refresh()
        if beta >= 1.0:
            break
    if bar is not None:
        bar.close()
    z = _unravel(np.asarray(X), layout)
    pe = -(np.asarray(lp) + np.asarray(ll))
    ch = programs.Chains(z=z, diverging=np.zeros((chains, particles), bool),
                         num_steps=np.full((chains, particles), steps_log[-1]),
                         accept_prob=np.repeat((moved / n_steps)[:, None], particles, axis=1),
                         step_size=np.repeat(scale[:, None], particles, axis=1), potential_energy=pe)  # fmt: skip
    return SmcResult(ch, np.asarray(betas), np.asarray(log_z), np.asarray(steps_log), np.asarray(acc_log))


def _base_log_density(sites, layout, X):
    """Log density of the sample sites' own distributions at the unconstrained points X (..., d),
    with the Jacobian: the density `prior_draws_z` draws from."""
    z = _unravel(X, layout)
    total = 0.0
    for name, fn in sites.items():
        t = biject_to(fn.support)
        x = t(z[name])
        lp = fn.log_prob(x) + t.log_abs_det_jacobian(z[name], x)
        total = total + jnp.reshape(lp, (*X.shape[:-1], -1)).sum(-1)
    return total


def _logsumexp(a):
    m = np.max(a, axis=-1)
    m = np.where(np.isfinite(m), m, 0.0)
    with np.errstate(divide="ignore"):
        return m + np.log(np.exp(a - m[..., None]).sum(axis=-1))


def _log_mean_exp(a):
    return _logsumexp(a) - math.log(a.shape[-1])
