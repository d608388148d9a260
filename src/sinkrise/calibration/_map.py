"""The MAP point estimate and the Laplace approximation at it: multi-start Adam on the
potential (starts screened from prior draws), each end polished by L-BFGS, the inverse Hessian by
central differences of the autodiff gradient, and chain starts drawn from that approximation."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from . import _density as density
from ._optimise import adam_map, lbfgs_map

__all__ = ["MapResult", "map_fit", "laplace_covariance", "chain_starts", "LBFGS_ITERATIONS"]

# L-BFGS iterations after Adam (at most; each start stops when its potential stops falling)
LBFGS_ITERATIONS = 300


class MapResult(NamedTuple):
    """A MAP fit: `values` (every site, constrained), `z` (the winning unconstrained point),
    `losses` (its potential per Adam step, then per L-BFGS iteration), `start_losses` (final
    potential of every start), `ends` (every start's end point, unconstrained, leading axis =
    start)."""

    values: dict
    z: dict
    losses: np.ndarray
    start_losses: np.ndarray
    ends: dict | None = None


def map_fit(model_fn, model_args, key, steps: int = 400, learning_rate: float = 0.05, n_starts: int = 8,
            n_screen: int = 256, polish: int = LBFGS_ITERATIONS) -> MapResult:  # fmt: skip
    """Maximum a posteriori of `model_fn(*model_args)` by Adam on the unconstrained parameters,
    from `n_starts` starts run in parallel: the prior median and the `n_starts - 1` best (lowest
    potential) of `n_screen` independent prior draws; then up to `polish` L-BFGS iterations from
    every Adam end (`_optimise.lbfgs_map`). The best end point wins.

    Adam finds basins; it does not reach their floor: on the lab DEM runs its best end lies tens
    of nats above the optimum that L-BFGS then reaches, for about twice the gradient evaluations
    (benchmarks/log.md). An optimum can be a kink: the `paper` posterior's highest one balances one
    run on an unstable equilibrium at its start depth, where NUTS's step size collapses; the
    diagnostics then fail, as they should.
    `polish = 0` keeps Adam's ends.

    The posterior can be multimodal, and on sparse designs the global mode can lie far from the
    prior median (simulation-based calibration on 3 runs: in about half the replicates whose
    C_sink and beta ranks fell at the ends, Adam from the true parameters reached a potential 6 to
    133 lower than the MAP from starts within +-1 of the prior median). Screening prior draws by
    their potential costs one batched evaluation, about `n_screen / n_starts` Adam steps, and
    found lower optima in all nine of those (benchmarks/log.md, SBC v5). `steps = 0` skips
    Adam and L-BFGS: the best start is then the point estimate (enough for SMC, which starts from
    the prior and uses the MAP only for the multimodality check). It does not make the chains
    visit every mode: `optima_outside_draws` reports the ones they miss. The compiled
    programs are shared by every fit of the same shape (`_density`)."""
    k_med, k_draw = jax.random.split(key)
    z_med = density.prior_median_z(model_fn, model_args, k_med)
    starts = jax.tree_util.tree_map(lambda v: v[None], z_med)
    if n_starts > 1:
        draws = density.prior_draws_z(model_fn, model_args, k_draw, max(int(n_screen), n_starts - 1))
        # in blocks of n_starts through the gradient program that Adam steps with: no program of its own
        pe = np.asarray(density.potential(model_fn, model_args, draws, width=n_starts))
        best = np.argsort(np.where(np.isfinite(pe), pe, np.inf), kind="stable")[: n_starts - 1]
        picked = jax.tree_util.tree_map(lambda v: v[best], draws)
        starts = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b]), starts, picked)
    if steps > 0:
        xs, losses, final = adam_map(model_fn, model_args, starts, steps, learning_rate)
        if polish > 0:
            xs, more, final = lbfgs_map(model_fn, model_args, xs, polish, width=n_starts)
            losses = np.concatenate([np.asarray(losses), more], axis=1)  # numpy: no program per length
    else:  # no optimisation (e.g. before SMC, which needs no MAP): the best start is the point estimate
        final = density.potential(model_fn, model_args, starts, width=n_starts)
        final = jnp.where(jnp.isfinite(final), final, jnp.inf)
        xs, losses = starts, final[:, None]
    best = int(jnp.argmin(final))
    z = jax.tree_util.tree_map(lambda x: x[best], xs)
    values = jax.tree_util.tree_map(
        lambda x: x[0], density.constrain(model_fn, model_args, {k: v[None] for k, v in z.items()})
    )

    return MapResult(dict(values), z, np.asarray(losses[best]), np.asarray(final), dict(xs))


def laplace_covariance(model_fn, model_args, z: dict, eps: float = 1e-3, width: int | None = None):
    """Inverse Hessian of the potential at `z` (unconstrained, ravelled in sorted-site order), from
    central differences of its autodiff gradient at the 2 d points z +- eps e_i, evaluated in one
    batch (the solver's adjoint supports reverse mode only; `eps` is large against the adaptive
    solver's gradient noise, small against posterior widths). Eigenvalues are floored at 1e-3 of
    the largest, so a nearly flat or slightly non-convex direction gets a wide but finite scale.
    Returns None when the Hessian is not finite (then NUTS starts from the identity). `width`: the
    gradient program's block size (a fit passes its number of MAP starts, so the program is shared)."""
    flat, unravel = ravel_pytree(z)
    d = flat.size
    steps = jnp.concatenate([jnp.eye(d), -jnp.eye(d)]) * eps
    points = jax.vmap(unravel)(flat + steps)
    _, grads = density.potential_and_grad(model_fn, model_args, points, width)
    g = np.asarray(jax.vmap(lambda gi: ravel_pytree(gi)[0])(grads))
    H = (g[:d] - g[d:]) / (2 * eps)
    H = 0.5 * (H + H.T)
    if not np.all(np.isfinite(H)):
        return None
    lam, vec = np.linalg.eigh(H)
    lam = np.maximum(lam, 1e-3 * lam.max())
    return (vec / lam) @ vec.T


def chain_starts(z: dict, cov, key, n_chains: int, spread: float = 1.0, jitter: float = 0.1) -> dict:
    """Dispersed starting points for `n_chains` chains (leading axis = chain): independent draws
    from the Laplace approximation N(z, spread^2 cov) at the MAP point `z` (ravelled in
    sorted-site order, as `laplace_covariance` returns it), or, without a covariance, `z` plus
    uniform noise of +-`spread` `jitter` in every unconstrained coordinate; `spread = 0` starts
    every chain at `z`. Starting every chain at the MAP would let R-hat miss a chain that cannot
    leave its start; Laplace-dispersed starts cover the posterior's bulk (NUTS falls back to `z`
    for a draw that lands where the potential is not finite)."""
    flat, unravel = ravel_pytree(z)
    d = flat.size
    if cov is None:
        step = jax.random.uniform(key, (n_chains, d), minval=-jitter, maxval=jitter) * spread
    else:
        lam, vec = np.linalg.eigh(np.asarray(cov))
        root = vec * np.sqrt(np.maximum(lam, 0.0)) * spread
        step = jax.random.normal(key, (n_chains, d)) @ jnp.asarray(root).T
    return jax.vmap(unravel)(flat + step)
