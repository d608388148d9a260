"""Amplitude lever: the jammed zone ahead of the AO spans the distance it sweeps, so the cone that
turns the horizontal resistance into lift has a lever R + kappa A rather than R (Eq. LiftForce1
with R -> R + kappa A): every rise closed form, and the lift F_z / M, times 1 + kappa A / R.

Why: in the paper's model the rise per stroke does not depend on A at all, against a DEM rise that
grows with the amplitude at fixed frequency (docs/equations.md).
"""

from __future__ import annotations

import math
from typing import ClassVar

from ._base import Mechanism

__all__ = ["AmplitudeLever"]


class AmplitudeLever(Mechanism):
    """Delta h_rise -> Delta h_rise (1 + kappa A / R).

    **Fields:** `kappa`: growth of the lever with the amplitude, 1 (0: no effect; above -0.2 so that
    1 + kappa A / R > 0 to A = 0.3 m)."""

    kappa: float = 1.0
    NAME: ClassVar[str] = "amplitude"
    FIELDS: ClassVar[dict] = {"kappa": ("1", -0.2, math.inf)}

    def lift_factor(self, st, h, amplitude, params):
        del st, h  # unused
        return 1.0 + self.kappa * amplitude / params.R

    def apply(self, sink, rise, st, h, amplitude, params):
        return sink, rise * self.lift_factor(st, h, amplitude, params)
