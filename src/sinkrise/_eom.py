"""The depth equation of motion, Eq. EoM: dh/dt = (omega / pi)(Delta h_sink - Delta h_rise).

dh/dt > 0 is sinking (h is the depth of the AO centre below the free surface). There are two
strokes per period, hence omega / pi strokes per second.

The model is chosen by `variant`: a registered name or a `Model` (`sinkrise._registry`):

- `"paper"`: Eqs. Hsink, RiseHA and RiseHBC exactly as printed, with the paper's BI rule
  (gamma < sin omega tau: no sinking).
- `"derived"`: re-derived from the paper's stated assumptions: Delta h_sink = C_sink <dE> / h with
  <dE> the exact mean of dE over the sinking window, and each rise the double integral of F_z / M
  from rest over its window. See docs/equations.md.
- either with mechanisms (`sinkrise.Mechanism`): the named extensions of `sinkrise.MODELS`, or
  any other `sinkrise.Model(base, mechanisms)`.

Regime switches are sharp by default. `smooth=w` (w > 0, dimensionless) replaces every jump of the
right-hand side by a logistic blend of width w in the switching variable: 1 - v_c / (A omega) for
A/B, and gamma (1 - s) - s (1 - s) for the paper's BI/BII. The BII/BIII switch is continuous in
value (theta = tau on both sides) and stays an exact min. The B branch is evaluated at
a smooth minimum of v_c / (A omega) and 1 of the same width w (the model's `switch`, `"soft"` by
default), or with `switch="clipped"` at v_c / (A omega) clipped below 1, which leaves a
square-root cusp in dh/dt at the A/B switch (the form of older fits, which record it). As
w -> 0 the smooth model converges to the sharp one at every h off the switches.
"""

from __future__ import annotations

import jax.numpy as jnp

from ._params import Params
from ._registry import resolve_model
from ._stroke import is_sharp, stroke

__all__ = ["per_stroke", "depth_rate", "jump_code", "rate_and_code", "regime"]


def _stroke_of(model, h, amplitude, frequency, params, smooth=None):
    omega = 2.0 * jnp.pi * frequency
    p = model.effective_params(params, amplitude, omega)
    soft = None if (is_sharp(smooth) or model.switch == "clipped") else smooth
    return stroke(h, amplitude, omega, p, soft=soft), p


def per_stroke(h, amplitude, frequency, params: Params, variant="derived", smooth=None):
    """(Delta h_sink, Delta h_rise) per stroke, in m, at depth `h` (m) for x = A sin(2 pi f t)
    with `amplitude` A (m) and `frequency` f (Hz)."""
    m = resolve_model(variant)
    st, p = _stroke_of(m, h, amplitude, frequency, params, smooth)
    return m.per_stroke(st, h, amplitude, p, smooth)


def depth_rate(h, amplitude, frequency, params: Params, variant="derived", smooth=None):
    """Eq. EoM: dh/dt in m/s (positive = sinking) at depth `h` (m), amplitude A (m), frequency f (Hz).

    **Arguments:**

    - `h`: depth of the AO centre below the surface, m (valid R <= h <= H - R).
    - `amplitude`, `frequency`: the oscillation x = A sin(2 pi f t), m and Hz.
    - `params`: a `Params`.
    - `variant`: the model, a name in `sinkrise.MODEL_NAMES` or a `sinkrise.Model`.
    - `smooth`: `None` (sharp regime switches) or the logistic width w > 0.

    **Returns:** dh/dt, m/s. Pure JAX: jit-, vmap- and grad-compatible, NaN-free on the valid domain.
    """
    sink, rise = per_stroke(h, amplitude, frequency, params, variant, smooth)
    return 2.0 * frequency * (sink - rise)  # omega / pi = 2 f


def jump_code(h, amplitude, frequency, params: Params, variant="derived", smooth=None):
    """Integer label of the smooth piece of dh/dt that contains `h`: dh/dt is smooth in h wherever
    this label is constant and may jump where it changes (A/B switch; the paper's BI/BII switch).
    Constant 0 for the smooth model, whose right-hand side has no jumps."""
    if not is_sharp(smooth):
        return jnp.zeros(jnp.shape(h), dtype=jnp.int32)
    m = resolve_model(variant)
    return m.code(_stroke_of(m, h, amplitude, frequency, params)[0])


def rate_and_code(h, amplitude, frequency, params: Params, variant="derived", smooth=None):
    """(`depth_rate`, `jump_code`) at `h` from one evaluation of the stroke quantities: the probe
    of the stop search (`sinkrise._trajectory`), which needs both at every point it visits."""
    m = resolve_model(variant)
    st, p = _stroke_of(m, h, amplitude, frequency, params, smooth)
    sink, rise = m.per_stroke(st, h, amplitude, p, smooth)
    code = m.code(st) if is_sharp(smooth) else jnp.zeros(jnp.shape(h), dtype=jnp.int32)
    return 2.0 * frequency * (sink - rise), code


def regime(h, amplitude, frequency, params: Params, variant="derived"):
    """Regime index (0 = A, 1 = BI, 2 = BII, 3 = BIII; names in `sinkrise.REGIMES`) at depth `h`
    under the model `variant` (a name or a `Model`)."""
    m = resolve_model(variant)
    return m.regime(_stroke_of(m, h, amplitude, frequency, params)[0])
