"""The MAP's optimisers on the fit's one gradient program (`_density.potential_and_grad`): Adam
from several starts, vectorised (`adam_map`), then L-BFGS from its ends in lockstep with optax's
directions and a backtracking Armijo line search (`lbfgs_map`). Neither compiles the model again:
their own programs take the potential and gradient computed outside.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import optax

from ._density import _leading, potential_and_grad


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
