"""Time-resolved forcing within one forward stroke (-T/4 <= t <= T/4): the resistance force
(Eq. ResForce), the work against it, the excess energy dE and the lift acceleration F_z / M.

These are the integrands whose integrals the closed forms in `_sink` and `_rise` evaluate; the
tests integrate them numerically and compare.
"""

from __future__ import annotations

import jax.numpy as jnp

from ._cone import lift_from_resistance
from ._params import Params
from ._stroke import stroke

__all__ = ["resistance_force", "work", "excess_energy", "lift_acceleration", "unjamming_phase"]


def resistance_force(t, h, amplitude, omega, params: Params):
    """Eq. ResForce: horizontal resistance F_R(t), in N, at time `t` (s) in the forward stroke.

    (C h / 2) x { 1 + sin wt                      case A, or t <= -tau
                { 1 - sin w tau                   -tau < t < tau (fluidised: constant)
                { 1 - 2 sin w tau + sin wt        t >= tau (the zone re-forms from the new level)
    """
    st = stroke(h, amplitude, omega, params)
    wt = omega * t
    half = params.C * h / 2.0
    linear = 1.0 + jnp.sin(wt)
    window = 1.0 - st.s
    after = 1.0 - 2.0 * st.s + jnp.sin(wt)
    b = jnp.where(wt <= -st.a, linear, jnp.where(wt < st.a, window, after))
    return half * jnp.where(st.is_B, b, linear)


def work(t, h, amplitude, omega, params: Params):
    """Work W(t) against the resistance from -tau to `t` (-tau <= t <= tau), in J:
    W = (C h / 2)(1 - sin w tau) A (sin wt + sin w tau).

    Counting W from -tau (not from the start of the stroke) is what the printed t_u (Eq. tu)
    implies; both variants use it.
    """
    st = stroke(h, amplitude, omega, params)
    return params.C * h / 2.0 * (1.0 - st.s) * amplitude * (jnp.sin(omega * t) + st.s)


def excess_energy(t, h, amplitude, omega, params: Params):
    """dE(t) = beta m v(t)^2 / 2 - W(t), in J, on the window -tau <= t <= tau."""
    v = amplitude * omega * jnp.cos(omega * t)
    return params.beta * params.mass * v**2 / 2.0 - work(t, h, amplitude, omega, params)


def unjamming_phase(h, amplitude, omega, params: Params):
    """omega t_u of Eq. tu: arcsin[(sqrt(1 + 4 gamma (gamma - sin w tau)) - 1) / (2 gamma)], rad.

    Evaluated in the cancellation-free form of `Stroke.u`; the root of `excess_energy`.
    """
    st = stroke(h, amplitude, omega, params)
    return jnp.arcsin(jnp.clip(st.u, -1.0, 1.0))


def lift_acceleration(t, h, amplitude, omega, params: Params):
    """F_z(t) / M in m/s^2: Eq. LiftForce1 applied to Eq. ResForce, over the lifted mass (Eq. LiftMass)."""
    st = stroke(h, amplitude, omega, params)
    return lift_from_resistance(resistance_force(t, h, amplitude, omega, params), h, params) / st.M
