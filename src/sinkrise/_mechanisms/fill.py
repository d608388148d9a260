"""Gravity fill: the rise per stroke is kept only as far as grains falling under gravity refill the
gap beneath the AO in half a period, Delta h_rise (1 - exp(-l_fall / fill)), l_fall = g / (8 f^2).

Why: a rise is the height the AO gains while lifted, less what it loses when the lift stops, and it
keeps only what the grains that flow into the space opened beneath it hold up (the void-filling
mechanism of the Brazil-nut effect, Rosato et al. 1987). Those grains fall under gravity, so in
half a period they cover at most g (T/2)^2 / 2; below a few hertz the gap fills and the factor is
1, at high frequency the bed cannot follow the stroke and the lift is given back: a frequency scale
that no other mechanism has (docs/equations.md). The factor multiplies the closed forms from outside
their integrals, so they stay exact.
"""

from __future__ import annotations

import math
from typing import ClassVar

import jax.numpy as jnp

from ._base import Mechanism

__all__ = ["GravityFill", "free_fall", "fill_factor", "FILL_DEFAULT"]

FILL_DEFAULT = 0.02  # m: a grain diameter of the lab bed (grain radius 0.01 m, docs/dem.md)


def free_fall(omega, g):
    """Distance a grain falls from rest in half a period, g (pi / w)^2 / 2 = g / (8 f^2), m."""
    return 0.5 * g * (jnp.pi / omega) ** 2


def fill_factor(omega, g, fill):
    """Share of the rise per stroke that the bed keeps, 1 - exp(-free_fall / fill), dimensionless."""
    return -jnp.expm1(-free_fall(omega, g) / fill)


class GravityFill(Mechanism):
    """Delta h_rise -> Delta h_rise (1 - exp(-g / (8 f^2 fill))) (`fill_factor`).

    **Fields:** `fill`: the free fall at which the gap is filled to 1 - 1/e, m (fill -> 0: no
    effect; fill -> infinity: no rise)."""

    fill: float = FILL_DEFAULT
    NAME: ClassVar[str] = "fill"
    FIELDS: ClassVar[dict] = {"fill": ("m", 0.0, math.inf)}

    def lift_factor(self, st, h, amplitude, params):
        del h, amplitude  # unused
        return fill_factor(st.omega, params.g, self.fill)

    def apply(self, sink, rise, st, h, amplitude, params):
        return sink, rise * self.lift_factor(st, h, amplitude, params)
