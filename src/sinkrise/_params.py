"""Model parameters as a PyTree, with the paper's values as a named constructor.

Units are SI throughout. Two typos of the paper are corrected here: its densities are kg/m^3
(printed "Kg/cm^3"), and its bed grain size 0.01 m is a radius.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import ArrayLike

__all__ = ["SaturatingVc", "ConstantVc", "Params", "ParameterError", "FIELD_UNITS"]

# The scalar fields of `Params` and their SI units (the one list the CLI, the fit's metadata and
# the reports read; `vc` is a model of its own)
FIELD_UNITS = {"R": "m", "rho_m": "kg/m^3", "rho_b": "kg/m^3", "H": "m", "g": "m/s^2", "C": "N/m",
               "C_sink": "s^2/kg", "alpha": "rad", "beta": "1", "eta": "1"}  # fmt: skip


class ParameterError(ValueError):
    """A parameter is missing, non-finite or outside its physical range.

    The message names the parameter and the allowed range.
    """


class SaturatingVc(eqx.Module):
    """Critical speed v_c(h) = v_inf (1 - exp(-h / length)), in m/s.

    The paper reports v_c = 3.1 ± 0.1 m/s at h = 0.3 m, a plateau of 4.2 ± 0.5 m/s by h = 0.7 m
    (observation 4), and v_c -> 0 at the free surface (lizard discussion). The saturating
    exponential is the simplest monotone form with all three properties and two parameters that
    the two stated values pin down: v_inf = 4.3 m/s, length = 0.236 m give 3.09 m/s at 0.3 m and
    4.08 m/s at 0.7 m. It is smooth in h, so it adds no regime boundary of its own.

    **Fields:**

    - `v_inf`: plateau speed deep in the bed, m/s.
    - `length`: depth over which v_c approaches the plateau, m.
    """

    v_inf: ArrayLike = 4.3
    length: ArrayLike = 0.236

    def __call__(self, h):
        return self.v_inf * -jnp.expm1(-h / self.length)

    def checks(self):
        return [
            ("vc.v_inf", self.v_inf, 0.0, math.inf, False, "m/s"),
            ("vc.length", self.length, 0.0, math.inf, False, "m"),
        ]


class ConstantVc(eqx.Module):
    """Depth-independent critical speed v_c(h) = v, in m/s (e.g. for sensitivity studies).

    **Fields:**

    - `v`: critical speed, m/s.
    """

    v: ArrayLike = 4.2

    def __call__(self, h):
        return self.v * jnp.ones_like(h)

    def checks(self):
        return [("vc.v", self.v, 0.0, math.inf, False, "m/s")]


class Params(eqx.Module):
    """Physical parameters of the sink-rise model. A PyTree: every field is a leaf that `jax.grad`
    and numpyro can see; swap `vc` for any `eqx.Module` with `__call__(h) -> v_c` (m/s) and a
    `checks()` method returning (name, value, low, high, closed_high, unit) tuples.

    **Fields:**

    - `R`: AO radius, m.
    - `rho_m`: AO density, kg/m^3.
    - `rho_b`: effective bed density (packing fraction x grain density), kg/m^3.
    - `H`: bed depth (surface to floor), m.
    - `g`: gravitational acceleration, m/s^2.
    - `C`: resistance slope, F_R,max = C h (observation 3), N/m.
    - `C_sink`: sinking coefficient, dh_sink = C_sink dE / h, s^2/kg.
    - `alpha`: stagnant-zone cone half-angle, rad (pi/6 < alpha <= pi/4 in the paper).
    - `beta`: fraction of kinetic energy that fluidises the support layer, 1.
    - `eta`: fraction of the column above the AO that is lifted, 1 (Eq. LiftMass).
    - `vc`: critical-speed model v_c(h), m/s.
    """

    R: ArrayLike = 0.06
    rho_m: ArrayLike = 5000.0
    rho_b: ArrayLike = 1725.0
    H: ArrayLike = 1.0
    g: ArrayLike = 9.81
    C: ArrayLike = 1770.0
    C_sink: ArrayLike = 1e-4
    alpha: ArrayLike = 0.5 * math.asin(0.93)
    beta: ArrayLike = 0.25
    eta: ArrayLike = 1.0
    vc: eqx.Module = SaturatingVc()

    @classmethod
    def paper(cls, **overrides) -> Params:
        """The paper's values: R = 0.06 m, rho_m = 5000 kg/m^3, rho_b = 0.69 x 2500 = 1725 kg/m^3,
        H = 1.0 m, C = 1770 N/m, C_sink = 1e-4 s^2/kg, sin 2 alpha = 0.93, beta = 1/4, eta = 1, and
        v_c(h) = 4.3 (1 - exp(-h / 0.236)) m/s. Any field can be overridden by keyword.
        """
        return cls(**overrides)

    @property
    def mass(self):
        """AO mass m = (4/3) pi R^3 rho_m, kg."""
        return 4.0 / 3.0 * jnp.pi * self.R**3 * self.rho_m

    @property
    def sin2alpha(self):
        """sin 2 alpha (the paper approximates it as 0.93 ± 0.07)."""
        return jnp.sin(2.0 * self.alpha)

    def checks(self):
        """(name, value, low, high, closed_high, unit) for every range check: the interval
        (low, high), or (low, high] when closed_high."""
        return [
            ("R", self.R, 0.0, math.inf, False, "m"),
            ("rho_m", self.rho_m, 0.0, math.inf, False, "kg/m^3"),
            ("rho_b", self.rho_b, 0.0, math.inf, False, "kg/m^3"),
            ("H", self.H, 0.0, math.inf, False, "m"),
            ("g", self.g, 0.0, math.inf, False, "m/s^2"),
            ("C", self.C, 0.0, math.inf, False, "N/m"),
            ("C_sink", self.C_sink, 0.0, math.inf, False, "s^2/kg"),
            ("alpha", self.alpha, 0.0, math.pi / 2, False, "rad"),
            ("beta", self.beta, 0.0, 1.0, True, ""),
            ("eta", self.eta, 0.0, 1.0, True, ""),
            *self.vc.checks(),
        ]
