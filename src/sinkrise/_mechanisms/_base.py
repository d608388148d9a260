"""The abstract mechanism: one physical effect on the per-stroke sink and rise of Eq. EoM.

A model (`sinkrise.Model`) is a base EoM (the paper's closed forms as printed, or as re-derived)
plus a tuple of mechanisms. Each mechanism changes the model through up to four hooks, which the
model applies in this order, every mechanism in the order of the tuple:

1. `effective_params`: the parameters the stroke sees (a resistance slope that grows with speed);
2. `select_rise`: the force-driven rise per stroke the model starts from (the base's blend of the
   regime-A and regime-B closed forms, or regime A's everywhere);
3. `apply`: the per-stroke (sink, rise), m, after the base closed forms (a lever, a bound, a share
   kept, a learned correction);
4. `lift_factor`: the factor `apply` puts on the rise where it is the integral of the lift
   F_z / M times that factor (constant within the stroke); a mechanism whose rise is no such
   integral raises `NotImplementedError`, and the model then has no lift integrand.

A mechanism's own parameters are its fields, listed with their units and allowed open intervals in
`FIELDS`; their calibration priors live in `sinkrise.calibration` (`register_prior`), keyed by the
mechanism's class, so that the physics knows nothing of inference.
"""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx

from .._params import Params
from .._stroke import Stroke

__all__ = ["Mechanism"]


class Mechanism(eqx.Module):
    """One physical effect on Eq. EoM's per-stroke sink and rise (module docstring).

    Subclasses set `NAME` (a short label, used in a composed model's default name) and `FIELDS`
    ({field: (unit, low, high)}: the allowed open interval of each own parameter), declare the
    fields themselves with their defaults, and override the hooks they need; every hook's default
    leaves the model unchanged."""

    NAME: ClassVar[str] = ""
    FIELDS: ClassVar[dict] = {}
    SITES: ClassVar[tuple] = ()  # sample sites a fit reports beyond FIELDS (e.g. a prior's scale)

    def effective_params(self, params: Params, amplitude, omega) -> Params:
        """The parameters the stroke sees at amplitude A (m) and angular frequency w (rad/s)."""
        del amplitude, omega  # unused
        return params

    def select_rise(self, rise, rise_a):
        """The force-driven rise per stroke, m: `rise` (the base's A/B blend of the closed forms)
        or `rise_a` (regime A's closed form, Eq. RiseHA, at the same stroke)."""
        del rise_a  # unused
        return rise

    def apply(self, sink, rise, st: Stroke, h, amplitude, params: Params):
        """The per-stroke (Delta h_sink, Delta h_rise), m, after this mechanism."""
        del st, h, amplitude, params  # unused
        return sink, rise

    def lift_factor(self, st: Stroke, h, amplitude, params: Params):
        """The factor `apply` puts on a rise that is the integral of F_z / M (1: none)."""
        del st, h, amplitude, params  # unused
        return 1.0

    # own parameters
    def values(self) -> dict:
        """{site: value} of this mechanism's own parameters."""
        return {k: getattr(self, k) for k in self.FIELDS}

    def with_values(self, values: dict) -> Mechanism:
        """This mechanism with the own parameters named in `values` replaced (others ignored)."""
        keys = [k for k in self.FIELDS if k in values]
        if not keys:
            return self
        return eqx.tree_at(lambda m: [getattr(m, k) for k in keys], self, [values[k] for k in keys])

    def checks(self, owner: str = "this model") -> list:
        """(name, value, low, high, closed_high, unit) tuples, as `Params.checks`; a check of more
        than a range raises `ParameterError` itself, naming the model `owner`."""
        del owner  # unused: ranges only
        return [(k, getattr(self, k), lo, hi, False, unit) for k, (unit, lo, hi) in self.FIELDS.items()]

    def fixed_sites(self) -> tuple[str, ...]:
        """Posterior entries this mechanism holds constant rather than learns, as arviz names them."""
        return ()
