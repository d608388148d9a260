"""A sink-rise model: a base EoM and a tuple of mechanisms (Eq. EoM, dh/dt = (w / pi)(Delta h_sink -
Delta h_rise)).

The base is one of the paper's two sets of closed forms: `"paper"` (Eqs. Hsink, RiseHA and RiseHBC
exactly as printed, with the paper's BI rule gamma < sin w tau: no sinking; `_sink.sink_paper`,
`_rise.rise_B_after_paper`) or `"derived"` (re-derived from the paper's stated assumptions,
docs/equations.md). Each mechanism (`sinkrise.Mechanism`, one file each under
`sinkrise._mechanisms`) changes the stroke's parameters, the force-driven rise, or the per-stroke
sink and rise, in the order of the tuple. The named models (`sinkrise.MODELS`) are such
compositions; any other combination is a valid model too.
"""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp

from ._mechanisms import Mechanism
from ._params import Params
from ._resistance import lift_acceleration, resistance_force
from ._rise import rise_A, rise_B_after_derived, rise_B_after_paper, rise_B_before
from ._sink import sink_derived, sink_paper
from ._stroke import Stroke, is_sharp, stroke

__all__ = ["Model", "DEFAULT_SWITCH", "BASES"]

# the smooth model's A/B switch unless a caller names one (`Model.switch`); fits record theirs
# (`smooth_switch`) and are read back with it
DEFAULT_SWITCH = "soft"
BASES = ("paper", "derived")


class Model(eqx.Module):
    """A sink-rise model: `base` closed forms plus `mechanisms`, applied in order.

    **Arguments:**

    - `base`: `"paper"` (the closed forms as printed) or `"derived"` (re-derived, docs/equations.md).
    - `mechanisms`: a tuple of `sinkrise.Mechanism` (empty: the base alone). Their own parameters'
      names must differ.
    - `name`: the model's name (`sinkrise.MODELS` keys); by default the base and the mechanisms'
      `NAME`s joined by "+".
    - `switch` (static, keyword): how the smooth model's (`smooth=w`) B branch behaves at the A/B
      switch A w = v_c(h). `"soft"` (`DEFAULT_SWITCH`): at a smooth minimum of r = v_c / (A w) and
      1 of width w (`sinkrise._stroke.stroke`), so dh/dt is smooth across the switch. `"clipped"`
      (the form of older fits, which record it): at r clipped below 1, which leaves a square-root
      cusp in dh/dt at r = 1. The sharp model (`smooth=None`) is the same with either.
    """

    base: str = eqx.field(static=True)
    mechanisms: tuple = eqx.field(default=(), converter=tuple)
    name: str = eqx.field(static=True, default="")
    switch: str = eqx.field(static=True, default=DEFAULT_SWITCH, kw_only=True)
    SWITCHES: ClassVar[tuple] = ("soft", "clipped")

    def __post_init__(self):
        if not self.name:
            labels = (getattr(m, "NAME", "") or type(m).__name__ for m in self.mechanisms)
            self.name = "+".join([self.base, *labels])  # a non-mechanism is refused by the check below

    def __check_init__(self):
        # check_choice's message; not check_choice itself (`_validate` imports this module)
        if self.base not in BASES:
            raise ValueError(f"`base` must be one of {', '.join(BASES)}; got {self.base!r}")
        if self.switch not in self.SWITCHES:
            raise ValueError(f"`switch` must be one of {', '.join(self.SWITCHES)}; got {self.switch!r}")
        seen = {}
        for m in self.mechanisms:
            if not isinstance(m, Mechanism):
                raise ValueError(f"`mechanisms` must hold sinkrise.Mechanism instances; got {type(m).__name__}")
            for k in (*m.FIELDS, *m.SITES):
                if k in seen:
                    raise ValueError(f"`{k}` is a parameter of both {seen[k]} and {type(m).__name__}")
                seen[k] = type(m).__name__

    @property
    def forms(self) -> str:
        """The base closed forms, `"paper"` or `"derived"`."""
        return self.base

    # the stroke
    def effective_params(self, params: Params, amplitude, omega) -> Params:
        """The parameters the stroke sees at amplitude A (m) and angular frequency w (rad/s)."""
        for m in self.mechanisms:
            params = m.effective_params(params, amplitude, omega)
        return params

    def _base(self, st: Stroke, h, amplitude, params: Params, smooth):
        """The base's (Delta h_sink, A/B blend of the rise, regime A's rise), m."""
        if self.base == "paper":
            sink_b = sink_paper(h, amplitude, st, params)
            after = rise_B_after_paper(st, params)
            sink_switch = st.G - st.s * (1.0 - st.s)  # >= 0 <=> gamma >= sin(omega tau)
        else:
            sink_b = sink_derived(h, amplitude, st, params)
            after = rise_B_after_derived(st, params)
            sink_switch = None  # BI is empty in the derived forms
        rise_b = rise_B_before(st, params) + after
        if is_sharp(smooth):
            w_b = st.is_B.astype(rise_b.dtype)
            w_sink = 1.0 if sink_switch is None else (sink_switch >= 0).astype(rise_b.dtype)
        else:
            w_b = jax.nn.sigmoid((1.0 - st.r) / smooth)
            w_sink = 1.0 if sink_switch is None else jax.nn.sigmoid(sink_switch / smooth)
        sink = w_b * w_sink * sink_b
        rise_a = rise_A(st, params)
        return sink, w_b * rise_b + (1.0 - w_b) * rise_a, rise_a

    def per_stroke(self, st: Stroke, h, amplitude, params: Params, smooth=None):
        """(Delta h_sink, Delta h_rise) per stroke, m; `st` and `params` as from `effective_params`."""
        sink, rise, rise_a = self._base(st, h, amplitude, params, smooth)
        for m in self.mechanisms:
            rise = m.select_rise(rise, rise_a)
        for m in self.mechanisms:
            sink, rise = m.apply(sink, rise, st, h, amplitude, params)
        return sink, rise

    def code(self, st: Stroke):
        """Label of the smooth piece of the sharp dh/dt (A/B; and BI/BII in the paper's forms)."""
        code = st.is_B.astype(jnp.int32)
        if self.base == "paper":
            code = code + 2 * (st.paper_sinks & st.is_B).astype(jnp.int32)
        return code

    def regime(self, st: Stroke):
        """Regime index (0 A, 1 BI, 2 BII, 3 BIII)."""
        sinks = st.paper_sinks if self.base == "paper" else jnp.ones_like(st.paper_sinks)
        b = jnp.where(~sinks, 1, jnp.where(st.is_BIII, 3, 2))
        return jnp.where(st.is_B, b, 0)

    # the integrands whose integrals the closed forms are (tests, docs)
    def resistance_force(self, t, h, amplitude, omega, params: Params):
        """Eq. ResForce with this model's parameters, N."""
        return resistance_force(t, h, amplitude, omega, self.effective_params(params, amplitude, omega))

    def lift_acceleration(self, t, h, amplitude, omega, params: Params):
        """F_z / M with this model's parameters and factors, m/s^2 (`NotImplementedError` where a
        mechanism's rise is no integral of it)."""
        p = self.effective_params(params, amplitude, omega)
        st = stroke(h, amplitude, omega, p)
        acc = lift_acceleration(t, h, amplitude, omega, p)
        for m in self.mechanisms:
            acc = acc * m.lift_factor(st, h, amplitude, p)
        return acc

    # the mechanisms
    def find(self, kind: type) -> Mechanism | None:
        """The first mechanism of class `kind` (or a subclass), or None."""
        return next((m for m in self.mechanisms if isinstance(m, kind)), None)

    def without(self, kind: type, name: str = "") -> Model:
        """This model without its mechanisms of class `kind`."""
        kept = tuple(m for m in self.mechanisms if not isinstance(m, kind))
        return Model(self.base, kept, name=name, switch=self.switch)

    # own parameters
    def own_fields(self) -> dict:
        """{parameter: (unit, low, high)} of every mechanism's own parameters, in order."""
        return {k: spec for m in self.mechanisms for k, spec in m.FIELDS.items()}

    def sites(self) -> tuple[str, ...]:
        """Sample sites a fit reports beyond `own_fields` (e.g. a prior's scale)."""
        return tuple(s for m in self.mechanisms for s in m.SITES)

    def values(self) -> dict:
        """{parameter: value} of every mechanism's own parameters."""
        return {k: v for m in self.mechanisms for k, v in m.values().items()}

    def with_values(self, values: dict) -> Model:
        """This model with its own parameters replaced by `values` (extra keys are ignored)."""
        new = tuple(m.with_values(values) for m in self.mechanisms)
        if all(a is b for a, b in zip(new, self.mechanisms)):
            return self
        return eqx.tree_at(lambda model: model.mechanisms, self, new)

    def fixed_sites(self) -> tuple[str, ...]:
        """Posterior entries the model holds constant rather than learns (`"correction[0, 2]"`)."""
        return tuple(s for m in self.mechanisms for s in m.fixed_sites())

    def checks(self):
        """(name, value, low, high, closed_high, unit) tuples, as `Params.checks`."""
        return [c for m in self.mechanisms for c in m.checks(owner=f"`{self.name}`")]
