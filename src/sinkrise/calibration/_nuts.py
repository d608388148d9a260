"""The NUTS driver: numpyro's `hmc(..., algo="NUTS")` kernel (its warm-up adaptation of step size
and mass matrix), one group of chains per device where JAX has several CPU devices
(`sinkrise.use_cpu_devices`), the chains of a group in turn, run in chunks with a progress bar;
compiled once per model, static arguments and shapes (`_nuts_programs`).

Why NUTS is driven here and not by numpyro's `MCMC(..., chain_method="vectorized",
jit_model_args=True)`: numpyro's `MCMC.run` re-initialises the kernel eagerly (`initialize_model`
and the vectorised `init_kernel`) whenever the data change, so it compiles again on every later fit
of same-shaped data, where `nuts_chains` compiles nothing (`benchmarks/bench_nuts_driver.py`; the
figures in benchmarks/log.md). Both run numpyro's kernel; only the driver differs.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from numpyro.infer.hmc import hmc
from numpyro.infer.util import ParamInfo

from .._compile_cache import static_key as _static_key
from ._chains import Chains
from ._density import _potential, _split, potential_and_grad


class NutsSpec(NamedTuple):
    """What the compiled NUTS programs depend on besides the shapes of their inputs."""

    num_warmup: int
    target_accept: float
    max_tree_depth: int
    dense_mass: bool
    chunk: int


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
