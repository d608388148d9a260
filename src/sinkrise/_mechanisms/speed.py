"""Speed-dependent resistance: C_eff = C (A w / v_ref)^n_speed, v_ref = 1 m/s (so C is the slope at
1 m/s).

Why: the resistance of a dense granular flow grows with its inertial number I ~ v d / (h sqrt(p / rho))
(mu(I) rheology), and the lab DEM's peak force per depth grows with A w below fluidisation
(`sinkrise.dem.analysis.speed_exponent` measures n from `data/dem/lab-ao.nc`; docs/equations.md).
C enters every closed form only through F_R = C h (...) (Eq. ResForce), so each stays exact with
C_eff in place of C.
"""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx

from ._base import Mechanism

__all__ = ["SpeedResistance", "V_REF"]

V_REF = 1.0  # m/s: the speed at which C_eff = C


class SpeedResistance(Mechanism):
    """C -> C (A w / v_ref)^n_speed in every closed form (Eq. ResForce's slope).

    **Fields:** `n_speed`: exponent of the resistance's speed dependence, 1 (0: no effect)."""

    n_speed: float = 0.63
    NAME: ClassVar[str] = "speed"
    FIELDS: ClassVar[dict] = {"n_speed": ("1", -1.0, 2.0)}

    def effective_params(self, params, amplitude, omega):
        factor = (amplitude * omega / V_REF) ** self.n_speed
        return eqx.tree_at(lambda p: p.C, params, params.C * factor)
