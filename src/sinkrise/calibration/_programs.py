"""Compiled fitting programs that one compilation serves for every fit of the same shape.

A numpyro model closed over its data is a new program for every dataset: each fit compiled the
MAP optimiser, the Laplace gradient and the NUTS kernel afresh (about 1-2 min of a 2-core CPU, more
than the sampling itself in a short fit). Here the model's arguments are split with
`equinox.partition`: arrays (the data batch) are traced arguments, everything else (the fixed
parameters, the variant name, the smooth width, a claims dictionary) is static and part of the
cache key. So simulation-based-calibration replicates, leave-one-run-out fits and repeated
`calibrate` calls on datasets of the same shape compile once per process. Solver breakdowns in
them are NaN (a rejected point; `sinkrise._errors_mode`), and, having no host callbacks, they can
be kept in JAX's persistent compilation cache.

- `potential_and_grad` - the potential energy (negative log joint in the unconstrained space) and
  its gradient at a batch of points (compiled with `sinkrise._compile_cache.GRADIENT_COMPILE_OPTIONS`:
  half the compiling at the same evaluation time).
- `adam_map` - Adam from several starts, vectorised, stepping with `potential_and_grad`.
- `lbfgs_map` - L-BFGS from several starts in lockstep (optax's directions), on the same program.
- `nuts_chains` - NUTS (numpyro's `hmc(..., algo="NUTS")` kernel, its warm-up adaptation of step
  size and mass matrix), one group of chains per device where JAX has several CPU devices
  (`sinkrise.use_cpu_devices`), the chains of a group in turn, run in chunks with a progress bar.

Why NUTS is driven here and not by numpyro's `MCMC(..., chain_method="vectorized",
jit_model_args=True)`: measured with `benchmarks/bench_nuts_driver.py` (3 synthetic runs,
quadrature likelihood, 2 chains x (50 + 50), 2-core CPU with a DEM run on the other core),
numpyro's driver compiled 11 programs (53-71 s of compilation) on every later fit of same-shaped
data, because `MCMC.run` re-initialises the kernel eagerly (`initialize_model` and the vectorised
`init_kernel`) whenever the data change: later fits took 109 and 129 s, against 47 s and no
compilation at all for `nuts_chains` (first fits: 220 s and 146 s). Both run numpyro's kernel;
only the driver differs.
- `constrain` and `log_likelihood` - constrained values with deterministic sites, and the
  pointwise log likelihood of every observed site, for a batch of unconstrained draws.
- `predictive` and `predictive_log_likelihood` - posterior predictive draws, and those with the
  pointwise log likelihood from one trace (what a fit stores).
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
from numpyro import handlers
from numpyro.distributions import biject_to
from numpyro.infer import Predictive
from numpyro.infer.hmc import hmc
from numpyro.infer.util import ParamInfo, constrain_fn, initialize_model, potential_energy
from numpyro.infer.util import log_likelihood as _numpyro_log_likelihood
from numpyro.util import soft_vmap

from .._compile_cache import filter_jit_fast_compile, filter_jit_options, gradient_compile_options
from .._compile_cache import static_key as _static_key

__all__ = [
    "prior_median_z",
    "prior_draws_z",
    "potential",
    "potential_and_grad",
    "adam_map",
    "lbfgs_map",
    "predictive",
    "predictive_log_likelihood",
    "NutsSpec",
    "Chains",
    "nuts_chains",
    "chain_devices",
    "constrain",
    "log_likelihood",
]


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


@functools.cache
def _adam_update(steps: int, learning_rate: float):
    """(init, update) of Adam, vectorised over starts, for this schedule: the update takes the
    potential and gradient computed outside (by `potential_and_grad`), so it compiles no model."""
    # cosine decay to 1 % of the rate: at a fixed rate Adam rattles across valleys narrower than its
    # step (SBC replicates 10, 43, 88 on 3 runs, depth noise ~2e-4 m, 400 steps: final potential
    # -181, -164, -188 and rising again along the way; decayed: -203, -189, -223)
    opt = optax.adam(optax.cosine_decay_schedule(learning_rate, steps, alpha=0.01))

    def update(x, state, loss, g):
        # a non-finite gradient (a rare corner of parameter space) skips the update
        leaves = jax.tree_util.tree_leaves(g)
        ok = jnp.all(jnp.array([jnp.all(jnp.isfinite(v)) for v in leaves])) & jnp.isfinite(loss)
        updates, new_state = opt.update(g, state, x)
        new_x = optax.apply_updates(x, updates)
        x = jax.tree_util.tree_map(lambda a, b: jnp.where(ok, a, b), new_x, x)
        return x, new_state, jnp.where(jnp.isfinite(loss), loss, jnp.inf)

    return jax.jit(jax.vmap(opt.init)), jax.jit(jax.vmap(update))


def adam_map(model_fn, model_args, z0: dict, steps: int, learning_rate: float):
    """Adam on the potential from each start in `z0` (leading axis = start), the rate decaying from
    `learning_rate` to 1 % of it along a cosine over the `steps`. Returns (end points,
    potential per step (starts, steps), final potential per start; inf where not finite).

    The steps are a Python loop over `potential_and_grad` (one block of all the starts), not a
    compiled scan: the gradient program is then the one the Laplace step, the screen and the
    NUTS start use too, and the per-step dispatch (~0.1 ms) is small beside one gradient of a
    trajectory likelihood (ms)."""
    init, update = _adam_update(int(steps), float(learning_rate))
    x, state, losses = z0, init(z0), []
    for _ in range(int(steps)):
        loss, g = potential_and_grad(model_fn, model_args, x)
        x, state, loss = update(x, state, loss, g)
        losses.append(loss)
    final, _ = potential_and_grad(model_fn, model_args, x)
    final = jnp.where(jnp.isfinite(final), final, jnp.inf)
    losses = jnp.stack(losses, axis=1) if losses else jnp.zeros((_leading(z0), 0))
    return x, losses, final


def _rows(mask, leaf):
    return mask.reshape(mask.shape + (1,) * (leaf.ndim - mask.ndim))


def _pick(mask, a, b):
    """Per start (leading axis): `a` where `mask`, else `b`, leaf by leaf."""
    return jax.tree_util.tree_map(lambda u, v: jnp.where(_rows(mask, u), u, v), a, b)


def _finite_rows(f, g):
    ok = jnp.isfinite(f)
    for v in jax.tree_util.tree_leaves(g):
        ok = ok & jnp.all(jnp.isfinite(v.reshape(v.shape[0], -1)), axis=1)
    return ok


@functools.cache
def _lbfgs_programs(memory: int):
    """The L-BFGS bookkeeping of `lbfgs_map`, vectorised over starts and compiled (a few small
    programs per model's parameter structure; run eagerly, its ~100 distinct array operations
    compiled one by one, 8 s on a two-parameter toy model). `direction(x, state, g)`: optax's
    L-BFGS step -H g, the new state and g.p; where that is no descent direction (a curvature pair
    with s.y <= 0, taken without a Wolfe line search) the memory restarts and the step is the
    gradient scaled as optax scales its first one (1 / max(1, |g|))."""
    opt = optax.scale_by_lbfgs(memory_size=memory)
    neg = lambda t: jax.tree_util.tree_map(jnp.negative, t)  # noqa: E731

    def direction(x, state, g):
        p, new_state = opt.update(g, state, x)
        p0, fresh = opt.update(g, opt.init(x), x)
        p, p0 = neg(p), neg(p0)
        gp = optax.tree_utils.tree_vdot(g, p)
        descent = jnp.isfinite(gp) & (gp < 0)
        return (
            _pick(descent, p, p0),
            _pick(descent, new_state, fresh),
            jnp.where(descent, gp, optax.tree_utils.tree_vdot(g, p0)),
        )

    @jax.jit
    def start(f, g):
        ok = _finite_rows(f, g)
        return ok, jnp.where(ok, f, jnp.inf)

    @jax.jit
    def trial(x, p, step):
        return jax.tree_util.tree_map(lambda u, d: u + _rows(step, u) * d, x, p)

    @jax.jit
    def accept(best, candidate, f, gp, step, done):
        """Armijo's condition for each start not done yet; the accepted points replace `best`."""
        x_t, f_t, g_t = candidate
        ok = _finite_rows(f_t, g_t) & (f_t <= f + 1e-4 * step * gp) & ~done
        return ok, _pick(ok, candidate, best)

    @jax.jit
    def advance(moved, new, old):
        return _pick(moved, new, old)

    return jax.jit(jax.vmap(opt.init)), jax.jit(jax.vmap(direction)), start, trial, accept, advance


def lbfgs_map(model_fn, model_args, z0: dict, iterations: int, width: int | None = None,
              rtol: float = 1e-10, memory: int = 10, max_halvings: int = 30):  # fmt: skip
    """L-BFGS on the potential from each start in `z0` (leading axis = start), every start in
    lockstep: optax's `scale_by_lbfgs` gives the directions, and a backtracking (Armijo) line
    search halves each start's step until its potential falls enough, all starts' trial points
    evaluated together by `potential_and_grad` in blocks of `width`. A start stops when an
    iteration lowers its potential by less than `rtol` max(1, |U|), when its line search fails
    (`max_halvings`), or after `iterations`; a start where the potential or its gradient is not
    finite stays where it is. Returns (end points, potential per iteration (starts, iterations
    run), final potential per start; inf where not finite).

    Why not optax's own `lbfgs` with its zoom line search: that line search calls the potential
    inside the optimiser's update, so the optimiser becomes a program of its own that traces and
    compiles the likelihood again (7-11 s per fit shape on the 12 lab runs, `potential_and_grad`'s
    measured compile), where this loop reuses the fit's one gradient program."""
    init, direction, start, trial, accept, advance = _lbfgs_programs(int(memory))
    n = _leading(z0)
    x = z0
    f, g = potential_and_grad(model_fn, model_args, x, width)
    active, f = start(f, g)
    active = np.asarray(active)
    state, trace, last = init(x), [], np.ones(n)
    for _ in range(int(iterations)):
        if not active.any():
            break
        p, new_state, gp = direction(x, state, g)
        # each start's first trial: twice its last accepted step, at most the full L-BFGS step
        # (near a kink the accepted steps stay small, and the lockstep waits for the slowest start)
        alpha, done = np.minimum(1.0, 2.0 * last), ~active
        best = (x, f, g)
        for _ in range(int(max_halvings)):
            step = jnp.asarray(np.where(done, 0.0, alpha))
            x_t = trial(x, p, step)
            f_t, g_t = potential_and_grad(model_fn, model_args, x_t, width)
            ok, best = accept(best, (x_t, f_t, g_t), f, gp, step, jnp.asarray(done))
            done = done | np.asarray(ok)
            if done.all():
                break
            alpha = np.where(done, alpha, 0.5 * alpha)
        moved = done & active
        last = np.where(moved, alpha, last)
        f_old = np.asarray(f)
        x, f, g, state = advance(jnp.asarray(moved), (*best, new_state), (x, f, g, state))
        f_new = np.asarray(f)
        trace.append(f_new)
        was, now = np.where(moved, f_old, 0.0), np.where(moved, f_new, 0.0)  # no inf - inf
        active = moved & (was - now > rtol * np.maximum(1.0, np.abs(now)))
    # numpy, not jnp: a jnp.stack of as many arrays as iterations ran would compile a program for
    # every count (an SBC replicate after the first would compile again)
    trace = np.stack(trace, axis=1) if trace else np.zeros((n, 0))
    return x, trace, f


class NutsSpec(NamedTuple):
    """What the compiled NUTS programs depend on besides the shapes of their inputs."""

    num_warmup: int
    target_accept: float
    max_tree_depth: int
    dense_mass: bool
    chunk: int


class Chains(NamedTuple):
    """NUTS output, leading axes (chain, draw): `z` (unconstrained sites), `diverging`,
    `num_steps` (leapfrog steps per draw), `accept_prob`, `step_size`, `potential_energy`, `tree_depth`."""

    z: dict
    diverging: np.ndarray
    num_steps: np.ndarray
    accept_prob: np.ndarray
    step_size: np.ndarray
    potential_energy: np.ndarray

    @property
    def tree_depth(self) -> np.ndarray:
        return np.floor(np.log2(np.maximum(self.num_steps, 1))).astype(int) + 1


_NUTS_PROGRAMS: dict = {}


def _nuts_programs(model_fn, static, spec: NutsSpec):
    """(init, chunk) for this model, static arguments and settings, built once: numpyro's kernel
    keeps its warm-up settings in closures set when `init` is traced, so both programs come from
    one `hmc()` call and are cached together."""
    key = (model_fn, _static_key(static), spec)
    if key not in _NUTS_PROGRAMS:
        init_kernel, sample_kernel = hmc(potential_fn_gen=lambda dyn: _potential(model_fn, dyn, static), algo="NUTS")

        def init(z0, pe0, grad0, inverse_mass, keys, dynamic):
            # the potential and gradient at the starts come in (`ParamInfo`), computed by
            # `potential_and_grad`: numpyro's init then differentiates nothing, so this program
            # holds no copy of the model's gradient
            dense = [tuple(sorted(z0))] if spec.dense_mass else []
            imm = {tuple(sorted(z0)): inverse_mass} if spec.dense_mass else None

            def one(z, pe, g, k):
                return init_kernel(ParamInfo(z, pe, g), spec.num_warmup, inverse_mass_matrix=imm, dense_mass=dense,
                                   target_accept_prob=spec.target_accept, max_tree_depth=spec.max_tree_depth,
                                   model_args=(dynamic,), rng_key=k)  # fmt: skip

            return jax.vmap(one)(z0, pe0, grad0, keys)

        def chunk(state, dynamic):
            # the chains one after the other (`lax.map`), each its `spec.chunk` iterations: a
            # trajectory likelihood's gradient costs in proportion to the points it is taken at,
            # so vectorised chains cost every iteration the longest tree among them times their
            # number, and chains in turn only the sum of their own trees
            def one_chain(s):
                def body(s, _):
                    s = sample_kernel(s, model_args=(dynamic,))
                    return s, (s.z, s.diverging, s.num_steps, s.accept_prob, s.adapt_state.step_size,
                               s.potential_energy)  # fmt: skip

                return jax.lax.scan(body, s, None, length=spec.chunk)

            state, out = jax.lax.map(one_chain, state)
            return state, jax.tree_util.tree_map(lambda x: jnp.swapaxes(x, 0, 1), out)  # (iteration, chain, ...)

        _NUTS_PROGRAMS[key] = (jax.jit(init), jax.jit(chunk), jax.pmap(chunk, in_axes=(0, None)))
    return _NUTS_PROGRAMS[key]


# the identity over devices: its output is sharded as a pmapped program's output is
_spread = jax.pmap(lambda tree: tree)


def chain_devices(n_chains: int) -> int:
    """Devices the chains are spread over: the largest divisor of `n_chains` not above
    `jax.local_device_count()` (1 on a CPU unless `sinkrise.use_cpu_devices` gave JAX several)."""
    most = min(int(n_chains), jax.local_device_count())
    return max(d for d in range(1, most + 1) if n_chains % d == 0)


def chunk_length(warmup: int, draws: int, most: int = 50) -> int:
    """The largest divisor of gcd(warmup, draws) not above `most`: iterations per compiled chunk
    (so one program covers warm-up and sampling, and the progress bar moves every chunk)."""
    g = math.gcd(int(warmup), int(draws)) or max(int(warmup), int(draws), 1)
    return max(d for d in range(1, min(g, most) + 1) if g % d == 0)


def nuts_chains(model_fn, model_args, z_init: dict, inverse_mass, key, *, warmup: int, draws: int,
                target_accept: float = 0.9, max_tree_depth: int = 8, dense_mass: bool = True,
                progress: bool = True, desc: str = "NUTS", z_fallback: dict | None = None,
                width: int | None = None) -> Chains:  # fmt: skip
    """NUTS chains from `z_init` (unconstrained, leading axis = chain), warm-up
    adaptation starting from `inverse_mass` (dense: a (d, d) matrix over the sites' sorted,
    ravelled coordinates; ignored when `dense_mass` is False). A chain whose start has a
    non-finite potential or gradient starts from `z_fallback` (one point, no chain axis) instead,
    when given. The starts' potential and gradient come from `potential_and_grad` in blocks of
    `width` (a fit passes its MAP's, so that program is not compiled again). Returns the `draws`
    post-warm-up iterations of every chain.

    Where JAX has several devices (`sinkrise.use_cpu_devices`), the chains are spread over them
    (`chain_devices`), each device running its group's chains in turn (`lax.map`, chunk by
    chunk); the draws are those of the one-device run up to rounding."""
    dynamic, static = _split(model_args)
    spec = NutsSpec(int(warmup), float(target_accept), int(max_tree_depth), bool(dense_mass),
                    chunk_length(warmup, draws))  # fmt: skip
    init, chunk_one, chunk_spread = _nuts_programs(model_fn, static, spec)
    n_chains = jax.tree_util.tree_leaves(z_init)[0].shape[0]
    n_dev = chain_devices(n_chains)
    d = sum(int(np.prod(v.shape[1:])) for v in jax.tree_util.tree_leaves(z_init))
    inverse_mass = jnp.eye(d) if inverse_mass is None else jnp.asarray(inverse_mass)
    keys = jax.random.split(key, n_chains)
    pe0, grad0 = potential_and_grad(model_fn, model_args, z_init, width)
    if z_fallback is not None:
        grads_ok = [jnp.all(jnp.isfinite(g.reshape(n_chains, -1)), axis=1) for g in jax.tree_util.tree_leaves(grad0)]
        ok = jnp.isfinite(pe0) & jnp.all(jnp.stack(grads_ok), axis=0)
        if not bool(jnp.all(ok)):
            z_init = {k: jnp.where(ok.reshape(-1, *([1] * (v.ndim - 1))), v, z_fallback[k]) for k, v in z_init.items()}
            pe0, grad0 = potential_and_grad(model_fn, model_args, z_init, width)
    state = init(z_init, pe0, grad0, inverse_mass, keys, dynamic)
    if n_dev > 1:
        # chains in groups of n_chains / n_dev, one group per device (`jax.pmap`): each device runs
        # its own trees, so a chain never waits for a longer tree of another group's
        state = jax.tree_util.tree_map(lambda x: x.reshape(n_dev, -1, *x.shape[1:]), state)
        # laid out over the devices as the chunk's own output is: a first call on the reshaped
        # (one-device) state traced and compiled the chunk a second time (jit's cache keys on
        # the inputs' sharding)
        state = _spread(state)

        def chunk(state, dynamic):
            state, out = chunk_spread(state, dynamic)
            # (device, iteration, chain in group, ...) -> (iteration, chain, ...)
            out = jax.tree_util.tree_map(lambda x: jnp.swapaxes(x, 0, 1).reshape(x.shape[1], -1, *x.shape[3:]), out)
            return state, out
    else:
        chunk = chunk_one
    n_chunks = (warmup + draws) // spec.chunk
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=warmup + draws, desc=f"{desc} warmup", unit="it")
    kept = []
    for c in range(n_chunks):
        state, out = chunk(state, dynamic)
        if (c + 1) * spec.chunk > warmup:
            kept.append(out)
        if bar is not None:
            if (c + 1) * spec.chunk >= warmup:
                bar.set_description(f"{desc} sample")
            steps = np.asarray(out[2])
            bar.set_postfix(steps=f"{steps.mean():.0f}", step_size=f"{float(np.mean(out[4][-1])):.2e}",
                            accept=f"{float(np.mean(out[3])):.2f}")  # fmt: skip
            bar.update(spec.chunk)
    if bar is not None:
        bar.close()
    # concatenate over chunks (axis 0 = iteration), drop warm-up, then (iteration, chain) -> (chain, draw)
    cat = jax.tree_util.tree_map(lambda *xs: np.concatenate([np.asarray(x) for x in xs]), *kept)
    n_first = len(kept) * spec.chunk - draws
    cat = jax.tree_util.tree_map(lambda x: np.swapaxes(x[n_first:], 0, 1), cat)
    z, div, steps, acc, ss, pe = cat
    return Chains(z, div, steps, acc, ss, pe)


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
