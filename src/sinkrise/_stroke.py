"""Per-stroke geometry: the fluidised window -tau < t < tau, gamma, t_u and the regimes.

Time is measured within the forward stroke, -T/4 <= t <= T/4, with x = A sin(omega t) and
v = A omega cos(omega t) >= 0. All angles below are phases omega t (rad).

Regimes (the paper's names):

- `A`   (0): A omega <= v_c, the stagnant zone never breaks.
- `BI`  (1): A omega > v_c but no sinking (paper: gamma < sin omega tau).
- `BII` (2): sinking on [-tau, t_u], t_u <= tau.
- `BIII`(3): sinking on the whole window [-tau, tau] (t_u > tau).

In the `derived` variant BI is empty: with W counted from -tau (the origin the printed t_u
implies), dE(-tau) = beta m v_c^2 / 2 > 0, so there is always a sinking interval. See
docs/equations.md, items (a)-(b).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from ._cone import lifted_mass
from ._params import Params

__all__ = ["Stroke", "stroke", "REGIMES", "is_sharp"]

REGIMES = ("A", "BI", "BII", "BIII")

# r = v_c / (A omega) is clipped below 1 inside the B branch: sqrt(1 - r^2) has an infinite slope
# at r = 1, and the branch is evaluated (then discarded by `where`) even where r >= 1. With this
# margin the largest slope is ~1e5 and the value error at the switch ~1e-5 of a phase.
_R_MARGIN = 1e-10


def is_sharp(smooth) -> bool:
    """Whether `smooth` asks for the sharp model (None or 0): jumps at the regime switches."""
    return smooth is None or (isinstance(smooth, (int, float)) and smooth == 0)


class Stroke(NamedTuple):
    """Quantities of one forward stroke at depth `h` (all scalars or broadcast arrays).

    - `omega`: angular frequency, rad/s. `vc`: v_c(h), m/s. `m`: AO mass, kg. `M`: lifted mass, kg.
    - `r`: v_c / (A omega); the B regimes have r < 1. `is_B`: A omega > v_c.
    - `a`, `s`, `c`: omega tau and its sine and cosine (cos omega tau = v_c / A omega), evaluated
      at r clipped into [0, 1) so that the B branch is finite everywhere.
    - `G`: beta m A omega^2 / (C h) = gamma (1 - sin omega tau), finite even at v_c = 0.
    - `q`: 1 / gamma = (1 - s) / G.
    - `u`: sin(omega t_u), the root of dE = 0 (Eq. tu), in the stable form
      u = 2 (1 - s q) / (sqrt(q^2 + 4 (1 - s q)) + q).
    - `is_BIII`: t_u >= tau (u >= s). `theta`: omega * min(t_u, tau), the end of the sinking window.
    - `paper_sinks`: gamma >= sin omega tau (the paper's condition for sinking, i.e. not BI).
    """

    omega: jax.Array
    vc: jax.Array
    m: jax.Array
    M: jax.Array
    r: jax.Array
    is_B: jax.Array
    a: jax.Array
    s: jax.Array
    c: jax.Array
    G: jax.Array
    q: jax.Array
    u: jax.Array
    is_BIII: jax.Array
    theta: jax.Array
    paper_sinks: jax.Array


def stroke(h, amplitude, omega, params: Params, soft=None) -> Stroke:
    """Evaluate the stroke geometry at depth `h` (m) for x = `amplitude` sin(`omega` t).

    `soft`: None (the B branch at r clipped into [0, 1), exact) or a width w > 0: the B branch at
    r_b = 1 - w softplus((1 - r) / w), a smooth minimum of r and 1 that the smooth model's
    logistic A/B blend of the same width uses (`Model.switch`). With the clip, sin(omega tau) =
    sqrt(1 - r^2) has an infinite slope at r = 1 and is frozen beyond it, so the smooth model's
    dh/dt, which blends the B branch with weight 1/2 at r = 1, has a square-root cusp there."""
    p = params
    vc = p.vc(h)
    m = p.mass
    r = vc / (amplitude * omega)
    is_B = r < 1.0
    if soft is None:
        r_b = jnp.clip(r, 0.0, 1.0 - _R_MARGIN)
    else:  # still clipped at 1 - margin: far into A (r > 1 + 19 w) where the blend weight is < 1e-8
        r_b = jnp.clip(1.0 - soft * jax.nn.softplus((1.0 - r) / soft), 0.0, 1.0 - _R_MARGIN)
    s = jnp.sqrt(1.0 - r_b**2)
    c = r_b
    a = jnp.arctan2(s, c)
    G = p.beta * m * amplitude * omega**2 / (p.C * h)
    q = (1.0 - s) / G
    disc = jnp.maximum(q**2 + 4.0 * (1.0 - s * q), 1e-300)
    u = 2.0 * (1.0 - s * q) / (jnp.sqrt(disc) + q)
    is_BIII = u >= s
    # double where: arcsin is only evaluated where |u| < s <= 1, so its gradient stays finite
    u_safe = jnp.where(is_BIII, 0.0, u)
    theta = jnp.where(is_BIII, a, jnp.arcsin(u_safe))
    paper_sinks = G >= s * (1.0 - s)  # gamma >= sin(omega tau), since gamma = G / (1 - s)
    return Stroke(omega, vc, m, lifted_mass(h, p), r, is_B, a, s, c, G, q, u, is_BIII, theta, paper_sinks)
