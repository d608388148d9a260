"""The fit's compiled log density, shared by every program of a fit and by every fit of the same
shape.

A numpyro model closed over its data is a new program for every dataset: each fit would compile
the MAP optimiser, the Laplace gradient and the NUTS kernel afresh. Here the model's arguments are
split with `equinox.partition`: arrays (the data batch) are traced arguments, everything else (the
fixed parameters, the model, the smooth width, a claims dictionary) is static and part of the
cache key. So simulation-based-calibration replicates, leave-one-run-out fits and repeated
`calibrate` calls on datasets of the same shape compile once per process. Solver breakdowns in
them are NaN (a rejected point; `sinkrise._errors_mode`), and, having no host callbacks, they can
be kept in JAX's persistent compilation cache.

- `potential_and_grad`: the potential energy (negative log joint in the unconstrained space) and
  its gradient at a batch of points (compiled with `sinkrise._compile_cache.GRADIENT_COMPILE_OPTIONS`:
  half the compiling at the same evaluation time); `potential` alone.
- `prior_median_z`, `prior_draws_z`: points in the unconstrained space from the sample sites' base
  densities (the MAP's screen, SMC's first population).
- `constrain` and `log_likelihood`: constrained values with deterministic sites, and the pointwise
  log likelihood of every observed site, for a batch of unconstrained draws.
- `predictive` and `predictive_log_likelihood`: posterior predictive draws, and those with the
  pointwise log likelihood from one trace (what a fit stores).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from numpyro import handlers
from numpyro.distributions import biject_to
from numpyro.infer import Predictive
from numpyro.infer.util import constrain_fn, initialize_model, potential_energy
from numpyro.infer.util import log_likelihood as _numpyro_log_likelihood
from numpyro.util import soft_vmap

from .._compile_cache import filter_jit_fast_compile, filter_jit_options, gradient_compile_options
from .._compile_cache import static_key as _static_key


def _split(model_args):
    return eqx.partition(model_args, eqx.is_array)


def _potential(model_fn, dynamic, static):
    args = eqx.combine(dynamic, static)
    return lambda z: potential_energy(model_fn, args, {}, z)


_LATENT_SITES: dict = {}


def _latent_sites(model_fn, dynamic, static) -> dict:
    """{name: distribution} of every latent sample site, from an abstract trace of the model
    (`jax.eval_shape`: no solve runs, nothing compiles); cached per model, static arguments and
    shapes."""
    shapes = jax.tree_util.tree_map(lambda x: (x.shape, x.dtype), dynamic)
    key = (model_fn, _static_key(static), _static_key(shapes))
    if key not in _LATENT_SITES:
        sites = {}

        def trace(dyn):
            tr = handlers.trace(handlers.seed(model_fn, rng_seed=0)).get_trace(*eqx.combine(dyn, static))
            sites.update({k: v["fn"] for k, v in tr.items() if v["type"] == "sample" and not v["is_observed"]})
            return 0.0

        jax.eval_shape(trace, dynamic)
        _LATENT_SITES[key] = sites
    return _LATENT_SITES[key]


def prior_median_z(model_fn, model_args, key) -> dict:
    """The unconstrained prior median of every latent site (numpyro's `init_to_median`: the median
    of 15 prior draws, mapped to the unconstrained space). Priors whose parameters depend on
    traced data fall back to numpyro's `initialize_model`, which runs the model eagerly."""
    dynamic, static = _split(model_args)
    try:
        sites = _latent_sites(model_fn, dynamic, static)
        z = {}
        for name, fn in sites.items():
            value = jnp.median(fn.sample(key, (15,)), axis=0)
            z[name] = biject_to(fn.support).inv(value)
        return z
    except jax.errors.UnexpectedTracerError:  # pragma: no cover - data-dependent priors
        from numpyro.infer import init_to_median

        return initialize_model(key, model_fn, model_args=model_args, init_strategy=init_to_median()).param_info.z


def prior_draws_z(model_fn, model_args, key, n: int) -> dict:
    """`n` independent draws of every latent site from its prior (the distribution the site is
    sampled with), unconstrained, leading axis = draw."""
    dynamic, static = _split(model_args)
    try:
        sites = _latent_sites(model_fn, dynamic, static)
        keys = jax.random.split(key, len(sites))
        return {name: biject_to(fn.support).inv(fn.sample(k, (n,))) for k, (name, fn) in zip(keys, sites.items())}
    except jax.errors.UnexpectedTracerError:  # pragma: no cover - data-dependent priors
        from numpyro.infer import init_to_sample

        zs = [initialize_model(k, model_fn, model_args=model_args, init_strategy=init_to_sample()).param_info.z
              for k in jax.random.split(key, n)]  # fmt: skip
        return jax.tree_util.tree_map(lambda *v: jnp.stack(v), *zs)


@eqx.filter_jit
def _potential_batch(model_fn, dynamic, static, zs):
    return jax.vmap(_potential(model_fn, dynamic, static))(zs)


def potential(model_fn, model_args, zs: dict, width: int | None = None):
    """Potential energy at each of the points `zs` (unconstrained, leading batch axis). Without
    `width`, a forward-only program; with it, `potential_and_grad`'s program in blocks of `width`
    (a fit's screen: no program of its own to compile, the gradients are dropped)."""
    if width is not None:
        return potential_and_grad(model_fn, model_args, zs, width)[0]
    dynamic, static = _split(model_args)
    return _potential_batch(model_fn, dynamic, static, zs)


@filter_jit_options(gradient_compile_options)  # XLA's options for this program: `GRADIENT_COMPILE_OPTIONS`
def _potential_and_grad(model_fn, dynamic, static, zs):
    return jax.vmap(jax.value_and_grad(_potential(model_fn, dynamic, static)))(zs)


def _leading(zs: dict) -> int:
    return int(jax.tree_util.tree_leaves(zs)[0].shape[0])


def potential_and_grad(model_fn, model_args, zs: dict, width: int | None = None):
    """Potential energy and its gradient at each of the points `zs` (unconstrained site values
    with a leading batch axis), evaluated `width` points at a time (default: all at once).

    A fit passes one `width` (its number of MAP starts) to every gradient it needs: the Adam
    steps, the Laplace differences, the screen of prior draws and the chains' starts. So one
    compiled program serves them all, rather than one per caller, each tracing and compiling the
    likelihood again. The last block is padded by repeating points."""
    dynamic, static = _split(model_args)
    n = _leading(zs)
    width = n if width is None else int(width)
    if width < 1:
        raise ValueError(f"`width` must be >= 1, got {width}")
    if n == width:  # one full block (every Adam step): no gathers or slices, ~0.4 ms each eagerly
        return _potential_and_grad(model_fn, dynamic, static, zs)
    values, grads = [], []
    for start in range(0, n, width):
        take = np.arange(start, start + width) % n
        block = jax.tree_util.tree_map(lambda v, take=take: v[take], zs)
        pe, g = _potential_and_grad(model_fn, dynamic, static, block)
        keep = min(width, n - start)
        values.append(pe[:keep])
        grads.append(jax.tree_util.tree_map(lambda v, keep=keep: v[:keep], g))
    if len(values) == 1:
        return values[0], grads[0]
    return jnp.concatenate(values), jax.tree_util.tree_map(lambda *v: jnp.concatenate(v), *grads)


@eqx.filter_jit
def _constrain(model_fn, dynamic, static, zs):
    args = eqx.combine(dynamic, static)
    return jax.vmap(lambda z: constrain_fn(model_fn, args, {}, z, return_deterministic=True))(zs)


def constrain(model_fn, model_args, zs: dict) -> dict:
    """Constrained values of every latent and deterministic site for the unconstrained points `zs`
    (leading batch axis)."""
    dynamic, static = _split(model_args)
    return _constrain(model_fn, dynamic, static, zs)


@filter_jit_fast_compile  # runs once per fit
def _predictive(model_fn, dynamic, static, samples, key):
    return Predictive(model_fn, posterior_samples=samples)(key, *eqx.combine(dynamic, static))


def predictive(model_fn, model_args, samples: dict, key) -> dict:
    """Draws of every site of `model_fn(*model_args)` given `samples` (constrained latent values,
    leading batch axis): the posterior predictive when `model_args` ask the model not to observe."""
    dynamic, static = _split(model_args)
    return _predictive(model_fn, dynamic, static, samples, key)


@filter_jit_fast_compile  # runs once per fit
def _predictive_log_likelihood(model_fn, dynamic, static, samples, key, observed):
    args = eqx.combine(dynamic, static)
    n = _leading(samples)
    keys = jax.random.split(key, n) if n > 1 else key[None]  # as `Predictive` splits it

    def one(val):
        # numpyro's `Predictive` (its `_predictive`, parallel=False, exclude_deterministic=True)
        # for one draw, the observed sites' log densities taken from the same trace
        k, s = val
        sub = handlers.substitute(
            model_fn, substitute_fn=lambda m: s.get(m["name"]) if m["type"] != "deterministic" else None
        )
        tr = handlers.trace(handlers.seed(sub, k)).get_trace(*args)
        pred = {name: site["value"] for name, site in tr.items()
                if (site["type"] == "sample" and name not in s) or site["type"] == "deterministic"}  # fmt: skip
        return pred, {name: tr[name]["fn"].log_prob(value) for name, value in observed.items()}

    return soft_vmap(one, (jax.random.key_data(keys), samples), 1, 1)


def predictive_log_likelihood(model_fn, model_args, samples: dict, key, observed: dict) -> tuple[dict, dict]:
    """`predictive`'s draws and, from the same trace of the model, the log density of each
    `observed` value ({site: array}, the data the fit was conditioned on) at its site: the
    posterior predictive and the pointwise log likelihood in one program, so the model (its
    trajectory solves) is traced, compiled and run once per fit, not once for each.

    `model_args` ask the model not to observe (`predictive`'s); the site's distribution is the
    one the observed model scores its data with, so the log likelihood is `log_likelihood`'s
    and the draws `predictive`'s with the same `key` (tested). Returns (draws, log likelihoods),
    each with a leading batch axis."""
    dynamic, static = _split(model_args)
    return _predictive_log_likelihood(model_fn, dynamic, static, samples, key, observed)


@filter_jit_fast_compile  # runs once per fit
def _log_likelihood(model_fn, dynamic, static, samples):
    args = eqx.combine(dynamic, static)
    return _numpyro_log_likelihood(model_fn, samples, *args)


def log_likelihood(model_fn, model_args, samples: dict) -> dict:
    """Log likelihood of every observed site at each of `samples` (constrained values, leading
    batch axis), shape (batch, *site batch shape)."""
    dynamic, static = _split(model_args)
    return _log_likelihood(model_fn, dynamic, static, samples)
