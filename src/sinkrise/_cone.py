"""The cone model of the stagnant zone (Eqs. ResForce1, LiftForce, LiftForce1) and the lifted
mass (Eq. LiftMass).

The AO and its stagnant zone are a half-sphere joined to a cone of half-angle alpha; the granular
resistance is proportional to the hydrostatic-like pressure K rho_b g z.
"""

from __future__ import annotations

import jax.numpy as jnp

from ._params import Params

__all__ = ["cone_resistance", "cone_lift", "lift_from_resistance", "lifted_mass", "pressure_coefficient"]


def cone_resistance(h, K, params: Params):
    """Eq. ResForce1: F_R = pi K rho_b g h R^2 sin(alpha), in N, at depth `h` (m) for the
    dimensionless pressure coefficient `K`."""
    p = params
    return jnp.pi * K * p.rho_b * p.g * h * p.R**2 * jnp.sin(p.alpha)


def cone_lift(K, params: Params):
    """Eq. LiftForce: F_z = pi R^3 K rho_b g cos(alpha) sin^2(alpha) / 3, in N (depth independent)."""
    p = params
    return jnp.pi * p.R**3 * K * p.rho_b * p.g * jnp.cos(p.alpha) * jnp.sin(p.alpha) ** 2 / 3.0


def lift_from_resistance(resistance, h, params: Params):
    """Eq. LiftForce1: |F_z| = (sin 2 alpha / 6) (R / h) |F_R|, in N."""
    return params.sin2alpha / 6.0 * (params.R / h) * jnp.abs(resistance)


def pressure_coefficient(params: Params):
    """K such that Eq. ResForce1 gives F_R,max = C h: K = C / (pi rho_b g R^2 sin alpha), 1."""
    p = params
    return p.C / (jnp.pi * p.rho_b * p.g * p.R**2 * jnp.sin(p.alpha))


def lifted_mass(h, params: Params):
    """Eq. LiftMass: M = (2 pi R^3 rho_b / 3) [ (3 h / 2R - 1) eta + 2 chi ], chi = rho_m / rho_b, in kg.

    The AO's own mass plus a fraction eta of the bed column of radius R above its centre (less the
    upper half-sphere). Positive for h >= R (at h = R the column term is eta/2).
    """
    p = params
    chi = p.rho_m / p.rho_b
    return 2.0 * jnp.pi * p.R**3 * p.rho_b / 3.0 * ((1.5 * h / p.R - 1.0) * p.eta + 2.0 * chi)
