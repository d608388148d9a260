"""Ratchet bound: the rise per stroke is at most about a fraction `climb` of the amplitude.

Why: the lift comes from the AO sliding up the face of the jammed zone ahead of it (Eq.
LiftForce1); in one rising window it travels at most 2 A horizontally, so it cannot gain more
height than 2 A tan(theta) for a face at angle theta, however large the force. The closed forms
give a rise ~ C / w^2 with no such bound: at low frequency they predict a rise per stroke of many
centimetres and a rise speed ~ 1 / f, where the bound gives one ~ f A.
"""

from __future__ import annotations

import math
from typing import ClassVar

from ._base import Mechanism

__all__ = ["RatchetCap", "capped_rise"]


def capped_rise(rise, climb, amplitude, order: int):
    """Smooth minimum of a force-driven rise per stroke and the geometric bound climb A (m):
    rise / (1 + (rise / (climb A))^order)^(1 / order). An even `order` keeps any sign of the rise
    safe; the result is within 2^(-1/order) of min(rise, climb A) and never above it."""
    x = rise / (climb * amplitude)
    return rise * (1.0 + x**order) ** (-1.0 / order)


class RatchetCap(Mechanism):
    """Delta h_rise -> Delta h_rise / (1 + (Delta h_rise / (climb A))^ORDER)^(1 / ORDER): a smooth
    minimum of the force-driven rise and the bound climb A. ORDER = 4 is fixed (a sharp but smooth
    minimum: 16 % below min(rise, climb A) where the two are equal, 1.5 % below it where they differ
    by 2x). A bound on the integral of the lift, not an integral of it: no lift integrand.

    **Fields:** `climb`: the bound per stroke as a fraction of the amplitude, 1 (infinity: no
    effect)."""

    climb: float = 1.0
    ORDER: ClassVar[int] = 4
    NAME: ClassVar[str] = "ratchet"
    FIELDS: ClassVar[dict] = {"climb": ("1", 0.0, math.inf)}

    def apply(self, sink, rise, st, h, amplitude, params):
        return sink, capped_rise(rise, self.climb, amplitude, self.ORDER)

    def lift_factor(self, st, h, amplitude, params):
        raise NotImplementedError("the ratchet's rise is a bound on the integral of the lift, not an integral of it")
