"""DEM set-ups: the `lab` preset that runs on a workstation and the paper's `paper` box.

All values are SI. The bed grains are *radius* 0.01 m (the paper's "diameter R0 = 0.01 m" is a typo:
its stated number density and packing fraction only agree for a radius), density 2500 kg/m^3.
"""

from __future__ import annotations

import dataclasses
import math

__all__ = ["DEMConfig", "PRESETS", "preset"]


@dataclasses.dataclass(frozen=True)
class DEMConfig:
    """One DEM set-up. Every physical value can be overridden with `dataclasses.replace` or
    `preset(name, **overrides)`.

    **Fields** (SI units):

    - `box_x`, `box_y`: periodic box size in x (oscillation direction) and y, m.
    - `bed_depth`: target depth of the settled bed, m (the settled surface is measured, not assumed).
    - `grain_radius`, `grain_density`: bed grains, m and kg/m^3.
    - `packing_estimate`: packing fraction used only to choose the number of grains.
    - `n_grains`: number of grains to pour; `None` derives it from the three values above.
    - `ao_radius`, `ao_density`: the active object (AO), m and kg/m^3.
    - `h0`: target initial depth of the AO centre below the free surface, m.
    - `youngs`, `poisson`, `restitution`, `friction`: Hertz contact with tangential history.
    - `dt`: time step, s. `print_every`: output interval in steps (20 steps at 5e-5 s = 1 kHz).
    - `settle_time`: simulated pouring/settling time before the kinetic-energy check, s.
    - `ke_threshold`: grains' kinetic energy (J) below which the bed counts as settled.
    - `seed`: base seed; LIGGGHTS needs primes > 10000, derived deterministically from it.
    """

    name: str = "custom"
    box_x: float = 0.8
    box_y: float = 0.25
    bed_depth: float = 0.6
    grain_radius: float = 0.01
    grain_density: float = 2500.0
    packing_estimate: float = 0.60
    n_grains: int | None = None
    ao_radius: float = 0.06
    ao_density: float = 5000.0
    h0: float = 0.3
    youngs: float = 5e7
    poisson: float = 0.3
    restitution: float = 0.5
    friction: float = 0.5
    dt: float = 5e-5
    print_every: int = 20
    settle_time: float = 1.5
    ke_threshold: float = 1e-3
    seed: int = 1

    def __post_init__(self):
        positive = [
            "box_x", "box_y", "bed_depth", "grain_radius", "grain_density", "packing_estimate",
            "ao_radius", "ao_density", "h0", "youngs", "dt", "settle_time", "ke_threshold",
        ]  # fmt: skip
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"DEM parameter `{name}` must be a finite number > 0, got {value!r}")
        for name, lo, hi in [("poisson", 0.0, 0.5), ("restitution", 0.0, 1.0), ("friction", 0.0, 10.0),
                             ("packing_estimate", 0.0, 0.74)]:  # fmt: skip
            value = getattr(self, name)
            if not lo < value < hi:
                raise ValueError(f"DEM parameter `{name}` must lie in ({lo}, {hi}), got {value!r}")
        if not self.ao_radius < self.h0 < self.bed_depth - self.ao_radius:
            raise ValueError(
                f"DEM parameter `h0` must lie in (ao_radius, bed_depth - ao_radius) = "
                f"({self.ao_radius}, {self.bed_depth - self.ao_radius}), got {self.h0}"
            )
        if self.print_every < 1:
            raise ValueError(f"DEM parameter `print_every` must be >= 1, got {self.print_every}")

    @property
    def grains(self) -> int:
        """Number of grains poured."""
        if self.n_grains is not None:
            return int(self.n_grains)
        v_grain = 4.0 / 3.0 * math.pi * self.grain_radius**3
        return int(round(self.packing_estimate * self.box_x * self.box_y * self.bed_depth / v_grain))

    @property
    def output_rate(self) -> float:
        """AO output rate, Hz."""
        return 1.0 / (self.dt * self.print_every)


PRESETS = {
    # Runs here: ~18k grains; about 2 min of wall time per simulated second on 2 MPI ranks.
    "lab": DEMConfig(name="lab"),
    # The paper's box, for users with a cluster: 1 x 0.5 m, 1.0 m deep bed, 82,340 grains.
    "paper": DEMConfig(name="paper", box_x=1.0, box_y=0.5, bed_depth=1.0, n_grains=82340, h0=0.5),
    # A few hundred grains for a fraction of a second: CI's end-to-end smoke test.
    "smoke": DEMConfig(
        name="smoke",
        box_x=0.2,
        box_y=0.12,
        bed_depth=0.2,
        ao_radius=0.03,
        h0=0.08,
        settle_time=0.3,
        ke_threshold=1e-2,
    ),  # fmt: skip
}


def preset(name: str, **overrides) -> DEMConfig:
    """The named preset (`lab`, `paper`, `smoke`) with any field overridden."""
    if name not in PRESETS:
        raise ValueError(f"unknown DEM preset {name!r}; choose one of {sorted(PRESETS)}")
    return dataclasses.replace(PRESETS[name], **overrides)
