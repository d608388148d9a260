"""Rising per stroke, Delta h_rise (Eqs. RiseHA, RiseHBC), as printed and as derived.

The rise is the double time integral of F_z / M from rest over each rising window, with
F_z / M = (C R sin 2 alpha / 12 M) g(t) and g the bracket of Eq. ResForce. In phase units,
Delta h = (C R sin 2 alpha / 12 M w^2) * integral (phi_end - phi) g(phi) dphi. Writing
K = C R sin 2 alpha / (24 M w^2) and L = pi/2 - w tau:

- case A, window [-T/4, T/4], g = 1 + sin:            K (pi^2 - 4)           (= RiseHA)
- window [-T/4, -tau], g = 1 + sin:                   K [L^2 - 2(1 - s)]     (= RiseHBC, lambda = 1)
- window [tau, T/4],  g = 1 - 2s + sin, from rest:    K [(1 - 2s) L^2 + 2 c L - 2(1 - s)]

The printed RiseHBC uses K [(1 - s) L^2 - 2(1 - s)] for the last window, which is not the integral
of its own F_R and is negative when w tau > pi/2 - sqrt 2.
"""

from __future__ import annotations

import jax.numpy as jnp

from ._params import Params
from ._stroke import Stroke

__all__ = ["rise_scale", "rise_A", "rise_B_before", "rise_B_after_paper", "rise_B_after_derived"]


def rise_scale(st: Stroke, params: Params):
    """K = C R sin(2 alpha) / (24 M omega^2), in m."""
    p = params
    return p.C * p.R * p.sin2alpha / (24.0 * st.M * st.omega**2)


def rise_A(st: Stroke, params: Params):
    """Eq. RiseHA: K (pi^2 - 4), in m (both variants; it is the exact integral)."""
    return rise_scale(st, params) * (jnp.pi**2 - 4.0)


def rise_B_before(st: Stroke, params: Params):
    """Eq. RiseHBC with lambda = 1, rise on [-T/4, -tau]: K [L^2 - 2(1 - s)], in m (both variants)."""
    L = jnp.pi / 2.0 - st.a
    return rise_scale(st, params) * (L**2 - 2.0 * (1.0 - st.s))


def rise_B_after_paper(st: Stroke, params: Params):
    """Eq. RiseHBC with lambda = 1 - sin w tau, as printed: K (1 - s)[L^2 - 2], in m."""
    L = jnp.pi / 2.0 - st.a
    return rise_scale(st, params) * ((1.0 - st.s) * L**2 - 2.0 * (1.0 - st.s))


def rise_B_after_derived(st: Stroke, params: Params):
    """Derived rise on [tau, T/4] from rest under F_R of Eq. ResForce: K [(1-2s) L^2 + 2cL - 2(1-s)], in m."""
    L = jnp.pi / 2.0 - st.a
    return rise_scale(st, params) * ((1.0 - 2.0 * st.s) * L**2 + 2.0 * st.c * L - 2.0 * (1.0 - st.s))
