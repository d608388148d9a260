"""Learned correction: a power law in the dimensionless groups on each half of Eq. EoM,

    Delta h_sink -> Delta h_sink exp(w_sink . phi),   Delta h_rise -> Delta h_rise exp(w_rise . phi),

phi = (log(A/R), log Gamma, log(h/R)) minus their values at the lab design's centre (A = 0.1 m,
f = 6 Hz, h = 0.3 m), Gamma = w^2 A / g. It keeps each half's sign (a rise stays a rise), vanishes
at w = 0, and its weights read as exponents (w_rise . phi = 0.5 log Gamma: the rise grows as
sqrt(Gamma) beyond the physics). Placed last in a model, it multiplies the halves as the physics
before it gives them (after any bound). Its calibration prior shrinks the weights to zero
(`sinkrise.calibration`): the data must ask for a correction.
"""

from __future__ import annotations

import math
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._params import ParameterError
from ._base import Mechanism

__all__ = ["LearnedCorrection", "CORRECTION_FEATURES"]

# the design centre of the lab runs, where the features are 0
_CENTRE = {"A_R": 0.1 / 0.06, "gamma": (2 * math.pi * 6.0) ** 2 * 0.1 / 9.81, "h_R": 0.3 / 0.06}
CORRECTION_FEATURES = ("log(A/R)", "log(Gamma), Gamma = w^2 A / g", "log(h/R)")


class LearnedCorrection(Mechanism):
    """Each half of Eq. EoM times exp(w . phi) (module docstring).

    **Fields:** `weights`: (2, 3) exponents, rows (sink, rise), columns `CORRECTION_FEATURES`, 1;
    `mask` (static): which weights are learned, (2, 3) of 0/1, or None for all six. A 0 entry is
    fixed at 0: not sampled in a fit, and a `weights` that sets it otherwise is rejected."""

    weights: object = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    mask: tuple | None = eqx.field(static=True, default=None)
    NAME: ClassVar[str] = "correction"
    FIELDS: ClassVar[dict] = {"correction": ("1", -10.0, 10.0)}
    SITES: ClassVar[tuple] = ("correction_scale",)

    def free(self) -> np.ndarray:
        """The learned weights' (2, 3) mask, as booleans (all True without a `mask`)."""
        return np.ones((2, 3), bool) if self.mask is None else np.asarray(self.mask, bool)

    def features(self, st, h, amplitude, params):
        """phi at the stroke: (..., 3), columns `CORRECTION_FEATURES`."""
        c = _CENTRE
        groups = jnp.broadcast_arrays(jnp.log(amplitude / params.R / c["A_R"]),
                                      jnp.log(st.omega**2 * amplitude / params.g / c["gamma"]),
                                      jnp.log(h / params.R / c["h_R"]))  # fmt: skip
        return jnp.stack(groups, axis=-1)

    def _log_factor(self, row, st, h, amplitude, params):
        w = jnp.asarray(self.weights)[row] * self.free()[row]  # a fixed weight is 0, whatever it holds
        return jnp.sum(self.features(st, h, amplitude, params) * w, axis=-1)

    def factors(self, st, h, amplitude, params):
        """(sink factor, rise factor): exp(w_sink . phi), exp(w_rise . phi)."""
        return (jnp.exp(self._log_factor(0, st, h, amplitude, params)),
                jnp.exp(self._log_factor(1, st, h, amplitude, params)))  # fmt: skip

    def apply(self, sink, rise, st, h, amplitude, params):
        sink_factor, rise_factor = self.factors(st, h, amplitude, params)
        return sink * sink_factor, rise * rise_factor

    def lift_factor(self, st, h, amplitude, params):
        return jnp.exp(self._log_factor(1, st, h, amplitude, params))

    def values(self) -> dict:
        return {"correction": jnp.asarray(self.weights)}

    def with_values(self, values: dict) -> Mechanism:
        if "correction" not in values:
            return self
        return eqx.tree_at(lambda m: m.weights, self, values["correction"])

    def fixed_sites(self) -> tuple[str, ...]:
        return tuple(f"correction[{i}, {j}]" for i, j in zip(*np.nonzero(~self.free())))

    def checks(self, owner: str = "this model") -> list:
        w = jnp.asarray(self.weights)
        fixed = ~self.free()
        if fixed.any() and not isinstance(w, jax.core.Tracer):
            bad = [(int(i), int(j)) for i, j in zip(*np.nonzero(fixed & (np.asarray(w) != 0.0)))]
            if bad:
                names = ", ".join(f"weights[{i}, {j}] ({('sink', 'rise')[i]} x {CORRECTION_FEATURES[j]})"
                                  for i, j in bad)  # fmt: skip
                got = [float(np.asarray(w)[i, j]) for i, j in bad]
                raise ParameterError(f"{names} must be 0 in {owner}, which does not learn it; got {got}")
        return [("correction", w, -10.0, 10.0, False, "")]
