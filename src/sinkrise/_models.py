"""Sink-rise models as objects: each an `equinox.Module` with its per-stroke sink and rise (Eq. EoM)
and its own parameters, registered by name in `MODELS`.

Wherever the library takes a `variant` (simulate, phase diagram, calibrate, ppc, sensitivity,
the CLI's `--model`), it takes a registered name or a `Model` instance. The physical parameters
shared by all models stay in `Params`; a model's own parameters are its fields, with units,
ranges and calibration priors in its `EXTRA` table.

- `paper`: Eqs. Hsink, RiseHA and RiseHBC exactly as printed (`_sink.sink_paper`,
  `_rise.rise_B_after_paper`; BI where gamma < sin w tau).
- `derived`: re-derived from the paper's stated assumptions (docs/equations.md).
- `speed`: `derived` with a resistance slope that grows with the stroke's speed,
  C_eff = C (A w / v_ref)^n_speed, v_ref = 1 m/s (so C is the slope at 1 m/s). Physical argument:
  the resistance of a dense granular flow grows with its inertial number I ~ v d / (h sqrt(p/rho))
  (mu(I) rheology), and the lab DEM's peak force per depth grows with A w below fluidisation
  (per-run medians 1840 N/m at 1.26 m/s to 4820 N/m at 5.0 m/s, `data/dem/lab-ao.nc`;
  `dem.analysis.speed_exponent`: n = 0.63 +- 0.18, the prior of n_speed). C enters
  every closed form only through F_R = C h (...), so each stays exact with C_eff in place of C.
- `amplitude`: `derived` with a rise per stroke that grows with the stroke length: the jammed zone
  ahead of the AO spans the distance it sweeps, so the cone that turns the horizontal resistance
  into lift has a lever R + kappa A rather than R (Eq. LiftForce1 with R -> R + kappa A), and every
  rise closed form is multiplied by (1 + kappa A / R). In the paper's model the rise per stroke does
  not depend on A at all, against the DEM's 3.9, 11.0 and 13.1 cm/s at A = 0.05, 0.10, 0.15 m (4 Hz).
- `speed-amplitude`: both.
- `ratchet`: `derived` with the rise per stroke bounded by the stroke length: the AO climbs the
  jammed zone ahead of it, so over one rising window it cannot gain more height than a fixed
  fraction `climb` of its amplitude, whatever the force; Delta h_rise -> smooth minimum of the
  force-driven rise (the closed forms) and climb A (`RatchetRise`). The force-driven rise ~ 1/w^2
  is the smaller one at high frequency (the paper's regime), the geometric bound at low frequency,
  where the paper's rise per stroke, and its rise speed ~ 1/f, grow without limit.
- `speed-amplitude-ratchet`: `speed-amplitude` with the ratchet's bound.
- `ratchet-fill`: `ratchet` whose rise per stroke is kept only as far as grains falling under
  gravity refill the gap beneath the AO in half a period: Delta h_rise times
  1 - exp(-g / (8 f^2 fill)) (`RatchetFill`), the frequency scale of the void-filling mechanism.
- `speed-amplitude-ratchet-fill`: `speed-amplitude-ratchet` with the same factor.
- `persistent-lift`: `speed-amplitude-ratchet-fill` whose lift does not stop at v_c: the rise per
  stroke is regime A's in every regime, and fluidisation above v_c only adds the sinking
  (`PersistentLift`).
- `hybrid`: `derived` times a learned power-law correction of the sink and the rise per stroke in
  the dimensionless groups A/R, Gamma = w^2 A / g and h/R (`Hybrid`), with a shrinkage prior.
- `hybrid-ratchet`: `speed-amplitude-ratchet` times the same correction (`HybridRatchet`).
- `hybrid-persistent`: `persistent-lift` times the same correction (`HybridPersistent`).
- `hybrid-persistent-vc`: `hybrid-persistent` whose sink row has no log(h/R) weight, the sinking's
  depth dependence left to v_c(h) (`HybridPersistentVc`).

kappa = 0 and n_speed = 0 give `derived` exactly, climb -> infinity and fill -> 0 their limits (tested); `paper` and `derived` are unchanged.
"""

from __future__ import annotations

import math
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._params import ParameterError, Params
from ._resistance import lift_acceleration, resistance_force
from ._rise import rise_A, rise_B_after_derived, rise_B_after_paper, rise_B_before
from ._sink import sink_derived, sink_paper
from ._stroke import Stroke, stroke

__all__ = ["Model", "Paper", "Derived", "SpeedResistance", "AmplitudeRise", "SpeedAmplitude", "RatchetRise",
           "SpeedAmplitudeRatchet", "RatchetFill", "SpeedAmplitudeRatchetFill", "PersistentLift", "Hybrid", "HybridRatchet", "HybridPersistent", "HybridPersistentVc", "MODELS", "MODEL_NAMES", "DEFAULT_MODEL", "DEFAULT_SWITCH", "resolve_model", "free_fall", "fill_factor"]  # fmt: skip


def _is_sharp(smooth) -> bool:
    return smooth is None or (isinstance(smooth, (int, float)) and smooth == 0)


# the smooth model's A/B switch unless a caller names one (`Model.switch`): "soft" since
# 2026-12-18 (the clipped form's cusp made the likelihood rough for NUTS; benchmarks/README.md,
# "Session 22"); fits record theirs (`smooth_switch`) and are read back with it
DEFAULT_SWITCH = "soft"


class Model(eqx.Module):
    """A sink-rise model. Subclasses set `name`, `forms` ("paper" or "derived": which closed forms
    of the sinking and the after-window rise) and, for parameters of their own, `EXTRA`:
    {field: (unit, low, high, prior)} with the allowed open interval (low, high).

    `switch` (static; the smooth model only, `smooth=w`): how the B branch behaves at the A/B
    switch A omega = v_c(h). `"soft"` (`DEFAULT_SWITCH`, the default since 2026-12-18): at a
    smooth minimum of r = v_c / (A omega) and 1 of width w (`sinkrise._stroke.stroke`), so dh/dt
    is smooth across the switch. `"clipped"` (the form of every fit made before 2026-12-18):
    evaluated at r clipped below 1, which leaves a square-root cusp in dh/dt at r = 1 (the smooth
    model's dh/dt is continuous there but its slope is not: the B branch's
    sin(omega tau) = sqrt(1 - r^2) is blended in with weight 1/2). The sharp model
    (`smooth=None`) is the same with either."""

    switch: str = eqx.field(static=True, default=DEFAULT_SWITCH, kw_only=True)
    name: ClassVar[str] = ""
    forms: ClassVar[str] = "derived"
    EXTRA: ClassVar[dict] = {}
    SITES: ClassVar[tuple] = ()  # sample sites a fit reports beyond EXTRA (e.g. a prior's scale)
    SWITCHES: ClassVar[tuple] = ("soft", "clipped")

    def __check_init__(self):
        # check_choice's message; not check_choice itself: _validate imports this module, and the
        # registry below builds models while it is being imported
        if self.switch not in self.SWITCHES:
            raise ValueError(f"`switch` must be one of {', '.join(self.SWITCHES)}; got {self.switch!r}")

    # hooks of the extensions (identity in the paper's models)
    def effective_params(self, params: Params, amplitude, omega) -> Params:
        """The parameters the stroke sees at amplitude A (m) and angular frequency w (rad/s)."""
        return params

    def rise_factor(self, st: Stroke, h, amplitude, params: Params):
        """Multiplier of every rise closed form (1 in the paper's models)."""
        return 1.0

    def sink_factor(self, st: Stroke, h, amplitude, params: Params):
        """Multiplier of the sinking closed form (1 in the paper's models)."""
        return 1.0

    # the model's rate, from the stroke geometry
    def per_stroke(self, st: Stroke, h, amplitude, params: Params, smooth=None):
        """(Delta h_sink, Delta h_rise) per stroke, m; `st` and `params` as from `effective_params`."""
        if self.forms == "paper":
            sink_b = sink_paper(h, amplitude, st, params)
            after = rise_B_after_paper(st, params)
            sink_switch = st.G - st.s * (1.0 - st.s)  # >= 0 <=> gamma >= sin(omega tau)
        else:
            sink_b = sink_derived(h, amplitude, st, params)
            after = rise_B_after_derived(st, params)
            sink_switch = None  # BI is empty in the derived forms
        rise_b = rise_B_before(st, params) + after
        if _is_sharp(smooth):
            w_b = st.is_B.astype(rise_b.dtype)
            w_sink = 1.0 if sink_switch is None else (sink_switch >= 0).astype(rise_b.dtype)
        else:
            w_b = jax.nn.sigmoid((1.0 - st.r) / smooth)
            w_sink = 1.0 if sink_switch is None else jax.nn.sigmoid(sink_switch / smooth)
        sink = w_b * w_sink * sink_b
        rise = w_b * rise_b + (1.0 - w_b) * rise_A(st, params)
        return sink * self.sink_factor(st, h, amplitude, params), rise * self.rise_factor(st, h, amplitude, params)

    def code(self, st: Stroke):
        """Label of the smooth piece of the sharp dh/dt (A/B; and BI/BII in the paper's forms)."""
        code = st.is_B.astype(jnp.int32)
        if self.forms == "paper":
            code = code + 2 * (st.paper_sinks & st.is_B).astype(jnp.int32)
        return code

    def regime(self, st: Stroke):
        """Regime index (0 A, 1 BI, 2 BII, 3 BIII)."""
        sinks = st.paper_sinks if self.forms == "paper" else jnp.ones_like(st.paper_sinks)
        b = jnp.where(~sinks, 1, jnp.where(st.is_BIII, 3, 2))
        return jnp.where(st.is_B, b, 0)

    # the integrands whose integrals the closed forms are (tests, docs)
    def resistance_force(self, t, h, amplitude, omega, params: Params):
        """Eq. ResForce with this model's parameters, N."""
        return resistance_force(t, h, amplitude, omega, self.effective_params(params, amplitude, omega))

    def lift_acceleration(self, t, h, amplitude, omega, params: Params):
        """F_z / M with this model's parameters and lever, m/s^2."""
        p = self.effective_params(params, amplitude, omega)
        st = stroke(h, amplitude, omega, p)
        return lift_acceleration(t, h, amplitude, omega, p) * self.rise_factor(st, h, amplitude, p)

    # parameters of its own
    def values(self) -> dict:
        return {k: getattr(self, k) for k in self.EXTRA}

    def with_values(self, values: dict) -> Model:
        """This model with its own parameters replaced by `values` (extra keys are ignored)."""
        keys = [k for k in self.EXTRA if k in values]
        if not keys:
            return self
        return eqx.tree_at(lambda m: [getattr(m, k) for k in keys], self, [values[k] for k in keys])

    def priors(self) -> dict:
        return {k: spec[3]() for k, spec in self.EXTRA.items()}

    def sample_own(self) -> dict:
        """Sample this model's own parameters in a numpyro model (their priors; a hierarchical
        prior overrides this)."""
        import numpyro

        return {k: numpyro.sample(k, prior) for k, prior in self.priors().items()}

    def checks(self):
        """(name, value, low, high, closed_high, unit) tuples, as `Params.checks`."""
        return [(k, getattr(self, k), lo, hi, False, unit) for k, (unit, lo, hi, _) in self.EXTRA.items()]


class Paper(Model):
    """The paper's equations exactly as printed."""

    name: ClassVar[str] = "paper"
    forms: ClassVar[str] = "paper"


class Derived(Model):
    """Re-derived from the paper's stated assumptions (docs/equations.md)."""

    name: ClassVar[str] = "derived"


V_REF = 1.0  # m/s: the speed at which C_eff = C
N_SPEED_FORCE = (0.63, 0.18)  # n_speed and its standard error from the lab DEM's force data


def _speed_prior():
    import numpyro.distributions as dist  # numpyro only where a fit asks for priors

    # the lab DEM's 1 kHz force: `dem.analysis.speed_exponent` on data/dem/lab-ao.nc gives
    # n = 0.63 +- 0.18 over its 7 runs with A w <= 5.1 m/s (tested); truncated to the model's range
    return dist.TruncatedNormal(N_SPEED_FORCE[0], N_SPEED_FORCE[1], low=-1.0, high=2.0)


def _kappa_prior():
    import numpyro.distributions as dist

    # shrinks to the paper's lever R; kappa = 2 doubles it at A = R / 2
    return dist.HalfNormal(2.0)


class SpeedResistance(Derived):
    """`derived` with C_eff = C (A w / v_ref)^n_speed, v_ref = 1 m/s.

    **Fields:** `n_speed`: exponent of the resistance's speed dependence, 1 (0 = `derived`)."""

    n_speed: float = 0.63
    name: ClassVar[str] = "speed"
    EXTRA: ClassVar[dict] = {"n_speed": ("1", -1.0, 2.0, _speed_prior)}

    def effective_params(self, params, amplitude, omega):
        factor = (amplitude * omega / V_REF) ** self.n_speed
        return eqx.tree_at(lambda p: p.C, params, params.C * factor)


class AmplitudeRise(Derived):
    """`derived` with the lift's lever R + kappa A: every rise times (1 + kappa A / R).

    **Fields:** `kappa`: growth of the lever with the amplitude, 1 (0 = `derived`)."""

    kappa: float = 1.0
    name: ClassVar[str] = "amplitude"
    EXTRA: ClassVar[dict] = {"kappa": ("1", -0.2, math.inf, _kappa_prior)}  # 1 + kappa A / R > 0 to A = 0.3 m

    def rise_factor(self, st, h, amplitude, params):
        return 1.0 + self.kappa * amplitude / params.R


class SpeedAmplitude(Derived):
    """Both extensions: C_eff = C (A w / v_ref)^n_speed and the lever R + kappa A."""

    n_speed: float = 0.63
    kappa: float = 1.0
    name: ClassVar[str] = "speed-amplitude"
    EXTRA: ClassVar[dict] = {**SpeedResistance.EXTRA, **AmplitudeRise.EXTRA}

    def effective_params(self, params, amplitude, omega):
        return SpeedResistance.effective_params(self, params, amplitude, omega)

    def rise_factor(self, st, h, amplitude, params):
        return AmplitudeRise.rise_factor(self, st, h, amplitude, params)


def _climb_prior():
    import numpyro.distributions as dist

    # climb = 2 tan(theta) for a face inclined at theta over the 2 A the AO travels in a rising
    # window: median 1 (theta = 27 deg), 95 % in [0.14, 7.1]; set before looking at any fit
    return dist.LogNormal(0.0, 1.0)


def _capped_rise(rise, climb, amplitude, order: int):
    """Smooth minimum of a force-driven rise per stroke and the geometric bound climb A (m):
    rise / (1 + (rise / (climb A))^order)^(1 / order). An even `order` keeps any sign of the rise
    safe; the result is within 2^(-1/order) of min(rise, climb A) and never above it."""
    x = rise / (climb * amplitude)
    return rise * (1.0 + x**order) ** (-1.0 / order)


class RatchetRise(Derived):
    """`derived` with the rise per stroke bounded by the stroke: Delta h_rise ->
    Delta h_rise / (1 + (Delta h_rise / (climb A))^ORDER)^(1 / ORDER), a smooth minimum of the
    force-driven rise (the closed forms, Eqs. RiseHA/RiseHBC as derived) and the geometric bound
    climb A. The sinking is `derived`'s. ORDER = 4 is fixed (a sharp but smooth minimum: 16 %
    below min(rise, climb A) where the two are equal, 1.5 % below it where they differ by 2x).

    Physical argument: the lift comes from the AO sliding up the face of the jammed zone ahead of
    it (Eq. LiftForce1); in one rising window it travels at most 2 A horizontally, so it cannot
    gain more height than 2 A tan(theta) for a face at angle theta, however large the force. The
    closed forms give a rise ~ C / w^2 with no such bound: at low frequency they predict a rise per
    stroke of many centimetres and a rise speed ~ 1/f, where the bound gives one ~ f A.

    **Fields:** `climb`: the bound per stroke as a fraction of the amplitude, 1 (infinity =
    `derived`)."""

    climb: float = 1.0
    ORDER: ClassVar[int] = 4
    name: ClassVar[str] = "ratchet"
    EXTRA: ClassVar[dict] = {"climb": ("1", 0.0, math.inf, _climb_prior)}

    def per_stroke(self, st, h, amplitude, params, smooth=None):
        sink, rise = Derived.per_stroke(self, st, h, amplitude, params, smooth)
        return sink, _capped_rise(rise, self.climb, amplitude, self.ORDER)

    def lift_acceleration(self, t, h, amplitude, omega, params):
        raise NotImplementedError("the ratchet's rise is a bound on the integral of the lift, not an integral of it")


class SpeedAmplitudeRatchet(SpeedAmplitude):
    """`speed-amplitude` with the ratchet's bound on the rise per stroke (`RatchetRise`): the
    resistance grows with the stroke's speed, the lever with its length, and the rise per stroke
    is at most about climb A."""

    climb: float = 1.0
    ORDER: ClassVar[int] = RatchetRise.ORDER
    name: ClassVar[str] = "speed-amplitude-ratchet"
    EXTRA: ClassVar[dict] = {**SpeedAmplitude.EXTRA, **RatchetRise.EXTRA}

    def per_stroke(self, st, h, amplitude, params, smooth=None):
        sink, rise = SpeedAmplitude.per_stroke(self, st, h, amplitude, params, smooth)
        return sink, _capped_rise(rise, self.climb, amplitude, self.ORDER)

    lift_acceleration = RatchetRise.lift_acceleration


FILL_PRIOR_MEDIAN = 0.02  # m: a grain diameter of the lab bed (grain radius 0.01 m, docs/dem.md)


def _fill_prior():
    import numpyro.distributions as dist

    # set before any fit from the bed's grain diameter; 95 % in [2.8 mm, 14 cm], so from a tenth of a
    # grain to more than the AO's radius
    return dist.LogNormal(math.log(FILL_PRIOR_MEDIAN), 1.0)


def free_fall(omega, g):
    """Distance a grain falls from rest in half a period, g (pi / w)^2 / 2 = g / (8 f^2), m."""
    return 0.5 * g * (jnp.pi / omega) ** 2


def fill_factor(omega, g, fill):
    """Share of the rise per stroke that the bed keeps, 1 - exp(-free_fall / fill), dimensionless."""
    return -jnp.expm1(-free_fall(omega, g) / fill)


class RatchetFill(RatchetRise):
    """`ratchet` whose rise per stroke is kept only as far as grains refill the gap beneath the AO
    within the stroke: Delta h_rise -> Delta h_rise (1 - exp(-l_fall / fill)), l_fall = g / (8 f^2)
    the distance a grain falls from rest in half a period (`fill_factor`). The sinking is
    `derived`'s.

    Physical argument: a rise is the height the AO gains while lifted, less what it loses when the
    lift stops, and it keeps only what the grains that flow into the space opened beneath it hold
    up (the void-filling mechanism of the Brazil-nut effect, Rosato et al. 1987). Those grains fall
    under gravity, so in half a period they cover at most g (T/2)^2 / 2: 7.7 cm at 4 Hz, 1.2 cm at
    10 Hz, 4.8 mm at 16 Hz, against grains of 2 cm. Below a few hertz the gap fills and the factor
    is 1 (the parent model); at high frequency the bed cannot follow the stroke and the lift is
    given back. This is a frequency scale that none of the other models has: in the lab DEM the
    rise speed at A = 0.1 m falls tenfold from 6 to 10 Hz (7.8 to 0.8 cm/s), while the closed
    forms' force-driven rise speed (~ 1/f) falls 1.7-fold, so the other fits can only make it fall
    by putting v_c(h) near 6 m/s, which then stops every larger-amplitude stroke from rising at all
    (A = 0.2 m at 6 Hz rises 12 cm/s in the DEM). `fill_factor` multiplies the closed forms from
    outside their integrals, so they stay exact.

    **Fields:** `climb` as in `RatchetRise`; `fill`: the free fall at which the gap is filled to
    1 - 1/e, m (fill -> 0 gives `ratchet`, fill -> infinity no rise).
    """

    fill: float = FILL_PRIOR_MEDIAN
    name: ClassVar[str] = "ratchet-fill"
    EXTRA: ClassVar[dict] = {**RatchetRise.EXTRA, "fill": ("m", 0.0, math.inf, _fill_prior)}

    def per_stroke(self, st, h, amplitude, params, smooth=None):
        sink, rise = RatchetRise.per_stroke(self, st, h, amplitude, params, smooth)
        return sink, rise * fill_factor(st.omega, params.g, self.fill)


class SpeedAmplitudeRatchetFill(SpeedAmplitudeRatchet):
    """`speed-amplitude-ratchet` with the void-filling factor of `RatchetFill` on its rise per
    stroke (after the bound): Delta h_rise -> Delta h_rise (1 - exp(-g / (8 f^2 fill))).

    **Fields:** `n_speed`, `kappa`, `climb` as in `SpeedAmplitudeRatchet`; `fill` as in
    `RatchetFill`, m."""

    fill: float = FILL_PRIOR_MEDIAN
    name: ClassVar[str] = "speed-amplitude-ratchet-fill"
    EXTRA: ClassVar[dict] = {**SpeedAmplitudeRatchet.EXTRA, "fill": RatchetFill.EXTRA["fill"]}

    def per_stroke(self, st, h, amplitude, params, smooth=None):
        sink, rise = SpeedAmplitudeRatchet.per_stroke(self, st, h, amplitude, params, smooth)
        return sink, rise * fill_factor(st.omega, params.g, self.fill)


class PersistentLift(SpeedAmplitudeRatchetFill):
    """`speed-amplitude-ratchet-fill` whose lift does not stop at v_c: the rise per stroke is the
    regime-A closed form (Eq. RiseHA, the lift integrated over the whole stroke, with this model's
    C_eff and lever) in every regime, bounded and kept as in the parent; fluidisation above v_c(h)
    only adds the sinking (Eq. Hsink, as derived).

    Physical argument: the paper lets the stroke unjam the material ahead of the AO above v_c, so
    that the lift of the jammed zone stops after t = tau and the rise of a B stroke is only the part
    of the lift before it (Eq. RiseHBC). The lab DEM's training runs say otherwise: their peak
    resistance reaches a plateau above 1.5-4 m/s (`dem.analysis.force_estimates`), the paper's
    sign of fluidisation, yet A = 0.15 m at 10 Hz (A w = 9.4 m/s) rises at 2.7 cm/s and A = 0.1 m
    at 10 Hz (6.3 m/s) at 0.8 cm/s; the parent models can only fit that by moving v_c(h) above
    every training stroke, and then any faster stroke falls into a regime B that no run
    constrained. Here the zone ahead re-forms in each stroke and keeps lifting, while the layer
    around the AO is fluidised: v_c decides where the AO can also sink, not where it stops rising.
    The closed form is Eq. RiseHA's, tested against its integral.

    **Fields:** as `SpeedAmplitudeRatchetFill`."""

    name: ClassVar[str] = "persistent-lift"

    def per_stroke(self, st, h, amplitude, params, smooth=None):
        sink, _ = SpeedAmplitude.per_stroke(self, st, h, amplitude, params, smooth)
        rise = rise_A(st, params) * self.rise_factor(st, h, amplitude, params)
        rise = _capped_rise(rise, self.climb, amplitude, self.ORDER)
        return sink, rise * fill_factor(st.omega, params.g, self.fill)


# the design centre of the lab runs, where the hybrid's correction features are 0
_CENTRE = {"A_R": 0.1 / 0.06, "gamma": (2 * math.pi * 6.0) ** 2 * 0.1 / 9.81, "h_R": 0.3 / 0.06}
CORRECTION_FEATURES = ("log(A/R)", "log(Gamma), Gamma = w^2 A / g", "log(h/R)")


def _correction_scale_prior():
    import numpyro.distributions as dist

    return dist.HalfNormal(0.5)


class Hybrid(Derived):
    """`derived` times a learned correction of the per-stroke sink and rise:

        Delta h_sink -> Delta h_sink exp(w_sink . phi),   Delta h_rise -> Delta h_rise exp(w_rise . phi),

    phi = (log(A/R), log Gamma, log(h/R)) - their values at the lab design's centre (A = 0.1 m,
    f = 6 Hz, h = 0.3 m), Gamma = w^2 A / g. The correction is a power law in the three
    dimensionless groups, one for each half of Eq. EoM: it keeps each half's sign (a rise stays a
    rise), vanishes at w = 0, and its weights are read as exponents (w_rise . phi = 0.5 log Gamma:
    the rise grows as sqrt(Gamma) beyond the physics). In calibration the weights have a
    shrinkage prior, w = lambda z, z ~ N(0, 1), lambda = `correction_scale` ~ HalfNormal(0.5): the
    data must ask for a correction for lambda to leave zero.

    **Fields:** `weights`: (2, 3) exponents, rows (sink, rise), columns `CORRECTION_FEATURES`, 1.
    """

    weights: object = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    name: ClassVar[str] = "hybrid"
    EXTRA: ClassVar[dict] = {"correction": ("1", -10.0, 10.0, None)}
    SITES: ClassVar[tuple] = ("correction_scale",)
    # which weights the model learns, (2, 3) of 0/1; None: all six. A 0 entry is fixed at 0: not
    # sampled, and a model whose weights set it otherwise is rejected (`checks`)
    MASK: ClassVar[tuple | None] = None

    def values(self) -> dict:
        return {"correction": jnp.asarray(self.weights)}

    def with_values(self, values: dict) -> Model:
        if "correction" not in values:
            return self
        return Hybrid(weights=values["correction"], switch=self.switch)

    def features(self, st, h, amplitude, params):
        c = _CENTRE
        groups = jnp.broadcast_arrays(jnp.log(amplitude / params.R / c["A_R"]),
                                      jnp.log(st.omega**2 * amplitude / params.g / c["gamma"]),
                                      jnp.log(h / params.R / c["h_R"]))  # fmt: skip
        return jnp.stack(groups, axis=-1)

    def _log_factor(self, row, st, h, amplitude, params):
        w = jnp.asarray(self.weights)[row] * Hybrid._free(self)[row]  # a fixed weight is 0, whatever it holds
        return jnp.sum(self.features(st, h, amplitude, params) * w, axis=-1)

    def _free(self):
        """The learned weights' (2, 3) mask, as booleans (all True without a `MASK`)."""
        return np.ones((2, 3), bool) if self.MASK is None else np.asarray(self.MASK, bool)

    def fixed_weights(self) -> tuple[str, ...]:
        """The posterior entries this model holds at 0 rather than learns, as arviz names them
        (`"correction[0, 2]"`): constants in a fit, with no R-hat or ESS."""
        return tuple(f"correction[{i}, {j}]" for i, j in zip(*np.nonzero(~Hybrid._free(self))))

    def sink_factor(self, st, h, amplitude, params):
        return jnp.exp(self._log_factor(0, st, h, amplitude, params))

    def rise_factor(self, st, h, amplitude, params):
        return jnp.exp(self._log_factor(1, st, h, amplitude, params))

    def priors(self) -> dict:
        raise NotImplementedError("the hybrid's prior is hierarchical: use `sample_own`")

    def sample_own(self) -> dict:
        import numpyro
        import numpyro.distributions as dist

        lam = numpyro.sample("correction_scale", _correction_scale_prior())
        free = Hybrid._free(self)
        if free.all():
            z = numpyro.sample("correction_z", dist.Normal(0.0, 1.0).expand((2, 3)).to_event(2))
        else:  # only the learned weights are sampled; the fixed ones stay exactly 0
            z_free = numpyro.sample("correction_z", dist.Normal(0.0, 1.0).expand((int(free.sum()),)).to_event(1))
            z = jnp.zeros((2, 3), z_free.dtype).at[free].set(z_free)
        return {"correction": numpyro.deterministic("correction", lam * z)}

    def checks(self):
        w = jnp.asarray(self.weights)
        fixed = ~Hybrid._free(self)
        if fixed.any() and not isinstance(w, jax.core.Tracer):
            bad = [(int(i), int(j)) for i, j in zip(*np.nonzero(fixed & (np.asarray(w) != 0.0)))]
            if bad:
                names = ", ".join(f"weights[{i}, {j}] ({('sink', 'rise')[i]} x {CORRECTION_FEATURES[j]})"
                                  for i, j in bad)  # fmt: skip
                got = [float(np.asarray(w)[i, j]) for i, j in bad]
                raise ParameterError(f"{names} must be 0 in `{self.name}`, which does not learn it; got {got}")
        return [("correction", w, -10.0, 10.0, False, "")]


class _Corrected(Model):
    """The hybrid's learned correction (`Hybrid`) on top of a physics model `PHYSICS`: each half of
    Eq. EoM, as `PHYSICS` gives it (after any bound), times exp(w . phi), with the same shrinkage
    prior. Listed first among a model's bases, so that its `per_stroke` wraps the physics' one;
    the physics' own `rise_factor` (a lever) is left as it is."""

    weights: object = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    PHYSICS: ClassVar[type] = Model  # the model the correction multiplies
    SITES: ClassVar[tuple] = Hybrid.SITES
    MASK: ClassVar[tuple | None] = None  # as in `Hybrid`
    features = Hybrid.features
    _log_factor = Hybrid._log_factor
    fixed_weights = Hybrid.fixed_weights

    def per_stroke(self, st, h, amplitude, params, smooth=None):
        sink, rise = self.PHYSICS.per_stroke(self, st, h, amplitude, params, smooth)
        return (sink * Hybrid.sink_factor(self, st, h, amplitude, params),
                rise * Hybrid.rise_factor(self, st, h, amplitude, params))  # fmt: skip

    def values(self) -> dict:
        return {**{k: getattr(self, k) for k in self.PHYSICS.EXTRA}, "correction": jnp.asarray(self.weights)}

    def with_values(self, values: dict) -> Model:
        own = {k: values.get(k, getattr(self, k)) for k in self.PHYSICS.EXTRA}
        return type(self)(**own, weights=values.get("correction", self.weights), switch=self.switch)

    def priors(self) -> dict:
        return {k: spec[3]() for k, spec in self.PHYSICS.EXTRA.items()}

    def sample_own(self) -> dict:
        import numpyro

        own = {k: numpyro.sample(k, prior) for k, prior in self.priors().items()}
        return {**own, **Hybrid.sample_own(self)}

    def checks(self):
        own = [(k, getattr(self, k), lo, hi, False, unit) for k, (unit, lo, hi, _) in self.PHYSICS.EXTRA.items()]
        return [*own, *Hybrid.checks(self)]


class HybridRatchet(_Corrected, SpeedAmplitudeRatchet):
    """`speed-amplitude-ratchet` times the hybrid's learned correction (`Hybrid`): the same
    power law exp(w . phi) in A/R, Gamma and h/R on each half of Eq. EoM, with the same shrinkage
    prior, applied after the ratchet's bound. Its physics is the best-predicting extension's, so
    the correction has less to learn than on `derived`.

    **Fields:** `n_speed`, `kappa`, `climb` as in `SpeedAmplitudeRatchet`; `weights` as in `Hybrid`."""

    name: ClassVar[str] = "hybrid-ratchet"
    PHYSICS: ClassVar[type] = SpeedAmplitudeRatchet
    EXTRA: ClassVar[dict] = {**SpeedAmplitudeRatchet.EXTRA, **Hybrid.EXTRA}


class HybridPersistent(_Corrected, PersistentLift):
    """`persistent-lift` times the hybrid's learned correction (`Hybrid`), applied after its bound
    and fill factor as in `HybridRatchet`: the learned power law on the best-predicting physics.
    Zero weights give `persistent-lift` exactly.

    Why: on the 12 training runs `persistent-lift`'s residuals drift (lag-1 0.85): the DEM sits
    1-2 cm deeper than the model early in most runs and then rises faster than it, so the rise
    per stroke grows faster as the AO gets shallower than its closed form gives. The correction's
    log(h/R) exponent can say so, and A/R and Gamma can reshape the sinking. MAP on the 12 training
    runs (iid, 8 starts, seed 0; 2026-12-21): -3922 in log posterior against -3389 for
    `persistent-lift` (sigma 2.07 -> 1.41 cm), rise row (0.24, -0.04, -0.77), sink row
    (-0.72, -1.19, -0.65) in (log A/R, log Gamma, log h/R); C 1076 N/m. Out of sample:
    docs/dem-prediction.md.

    **Fields:** as `PersistentLift`; `weights` as in `Hybrid`."""

    name: ClassVar[str] = "hybrid-persistent"
    PHYSICS: ClassVar[type] = PersistentLift
    EXTRA: ClassVar[dict] = {**PersistentLift.EXTRA, **Hybrid.EXTRA}


class HybridPersistentVc(HybridPersistent):
    """`hybrid-persistent` without the log(h/R) weight of the sink row: the depth dependence of the
    sinking is left to the physics' v_c(h) (Eq. vc), and the correction reshapes the sinking only in
    A/R and Gamma; the rise row keeps all three groups. Zero weights give `persistent-lift` exactly.

    Why: `hybrid-persistent`'s fits do not converge (R-hat 1.77 with iid errors, 2.17 with OU on
    the 12 training runs), and its two chains sit in two modes that carry the sinking's depth
    dependence differently: one with v_c growing over the bed (v_inf 2.66 m/s, vc_length 0.66 m)
    and a sink depth exponent 0.05, the other with v_c constant below 0.2 m (1.17 m/s, 0.09 m) and
    an exponent -1.25 (posterior correlations 0.87-0.99 among these, the rise's depth exponent and
    `climb`). Both say the same thing about depth, so one of them must go: v_c(h) is the paper's,
    constrained by the DEM's force plateau, the correction's weight is not. Fitted to the 12
    training runs with iid errors (2 x (200 + 200), seed 0; docs/dem-prediction.md): max R-hat
    1.075 against 1.77 for `hybrid-persistent`, validation CRPS 1.27 against 1.25 cm; with OU
    errors its chains still disagree (2.17).

    **Fields:** as `HybridPersistent`; `weights[0, 2]` is 0."""

    name: ClassVar[str] = "hybrid-persistent-vc"
    MASK: ClassVar[tuple | None] = ((1, 1, 0), (1, 1, 1))


MODELS: dict[str, Model] = {m.name: m for m in (Paper(), Derived(), SpeedResistance(), AmplitudeRise(),
                                                 SpeedAmplitude(), RatchetRise(), SpeedAmplitudeRatchet(),
                                                 RatchetFill(), SpeedAmplitudeRatchetFill(), PersistentLift(),
                                                 Hybrid(), HybridRatchet(), HybridPersistent(),
                                                 HybridPersistentVc())}  # fmt: skip
MODEL_NAMES = tuple(MODELS)

# The model `sinkrise calibrate` and `sinkrise demo` fit when none is named: the best by mean CRPS
# on the validation DEM runs no fit sees, among the model x likelihood pairs fitted so far, and its
# fit converges (two seeds agree; docs/dem-prediction.md); it also leads exact leave-one-run-out on
# the 12 training runs among the pairs with all 12 fits (elpd 2770 against 1733 for derived/iid).
# Its OU-likelihood fit scores about the same on the validation runs (CRPS 1.55 against 1.53 cm)
# and converges since the soft switch (R-hat 1.009 over two seeds); calibrate's default likelihood
# stays iid, the better of the two by the report's criterion (README).
# The Python API (`calibration.FitSettings`) keeps `derived`, the paper's closed forms re-derived.
DEFAULT_MODEL = "persistent-lift"


def resolve_model(variant) -> Model:
    """A `Model` from a registered name (`MODEL_NAMES`) or a `Model` instance."""
    if isinstance(variant, Model):
        return variant
    if isinstance(variant, str) and variant in MODELS:
        return MODELS[variant]
    raise ValueError(f"`model` must be one of {', '.join(MODEL_NAMES)} or a sinkrise.Model; got {variant!r}")
