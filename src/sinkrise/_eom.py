"""The depth equation of motion, Eq. EoM: dh/dt = (omega / pi)(Delta h_sink - Delta h_rise).

dh/dt > 0 is sinking (h is the depth of the AO centre below the free surface). There are two
strokes per period, hence omega / pi strokes per second.

Two variants, chosen by name:

- `"paper"`: Eqs. Hsink, RiseHA and RiseHBC exactly as printed, with the paper's BI rule
  (gamma < sin omega tau: no sinking).
- `"derived"`: re-derived from the paper's stated assumptions: Delta h_sink = C_sink <dE> / h with
  <dE> the exact mean of dE over the sinking window, and each rise the double integral of F_z / M
  from rest over its window. See docs/equations.md.

Regime switches are sharp by default. `smooth=w` (w > 0, dimensionless) replaces every jump of the
right-hand side by a logistic blend of width w in the switching variable: 1 - v_c / (A omega) for
A/B, and gamma (1 - s) - s (1 - s) for the paper's BI/BII. The BII/BIII switch is continuous in
value (theta = tau on both sides) and stays an exact min. As w -> 0 the smooth model converges to
the sharp one at every h off the switches.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ._params import Params
from ._rise import rise_A, rise_B_after_derived, rise_B_after_paper, rise_B_before
from ._sink import sink_derived, sink_paper
from ._stroke import stroke

__all__ = ["per_stroke", "depth_rate", "jump_code"]


def _is_sharp(smooth) -> bool:
    return smooth is None or (isinstance(smooth, (int, float)) and smooth == 0)


def per_stroke(h, amplitude, frequency, params: Params, variant: str = "derived", smooth=None):
    """(Delta h_sink, Delta h_rise) per stroke, in m, at depth `h` (m) for x = A sin(2 pi f t)
    with `amplitude` A (m) and `frequency` f (Hz)."""
    return _per_stroke(stroke(h, amplitude, 2.0 * jnp.pi * frequency, params), h, amplitude, params, variant, smooth)


def _per_stroke(st, h, amplitude, params, variant, smooth):
    if variant == "paper":
        sink_b = sink_paper(h, amplitude, st, params)
        after = rise_B_after_paper(st, params)
        sink_switch = st.G - st.s * (1.0 - st.s)  # >= 0 <=> gamma >= sin(omega tau)
    elif variant == "derived":
        sink_b = sink_derived(h, amplitude, st, params)
        after = rise_B_after_derived(st, params)
        sink_switch = None  # BI is empty in the derived variant
    else:
        raise ValueError(f"`variant` must be 'paper' or 'derived', got {variant!r}")
    rise_b = rise_B_before(st, params) + after
    if _is_sharp(smooth):
        w_b = st.is_B.astype(rise_b.dtype)
        w_sink = 1.0 if sink_switch is None else (sink_switch >= 0).astype(rise_b.dtype)
    else:
        w_b = jax.nn.sigmoid((1.0 - st.r) / smooth)
        w_sink = 1.0 if sink_switch is None else jax.nn.sigmoid(sink_switch / smooth)
    sink = w_b * w_sink * sink_b
    rise = w_b * rise_b + (1.0 - w_b) * rise_A(st, params)
    return sink, rise


def depth_rate(h, amplitude, frequency, params: Params, variant: str = "derived", smooth=None):
    """Eq. EoM: dh/dt in m/s (positive = sinking) at depth `h` (m), amplitude A (m), frequency f (Hz).

    **Arguments:**

    - `h`: depth of the AO centre below the surface, m (valid R <= h <= H - R).
    - `amplitude`, `frequency`: the oscillation x = A sin(2 pi f t), m and Hz.
    - `params`: a `Params`.
    - `variant`: `"paper"` or `"derived"`.
    - `smooth`: `None` (sharp regime switches) or the logistic width w > 0.

    **Returns:** dh/dt, m/s. Pure JAX: jit-, vmap- and grad-compatible, NaN-free on the valid domain.
    """
    sink, rise = per_stroke(h, amplitude, frequency, params, variant, smooth)
    return 2.0 * frequency * (sink - rise)  # omega / pi = 2 f


def jump_code(h, amplitude, frequency, params: Params, variant: str = "derived", smooth=None):
    """Integer label of the smooth piece of dh/dt that contains `h`: dh/dt is smooth in h wherever
    this label is constant and may jump where it changes (A/B switch; the paper's BI/BII switch).
    Constant 0 for the smooth model, whose right-hand side has no jumps."""
    if not _is_sharp(smooth):
        return jnp.zeros(jnp.shape(h), dtype=jnp.int32)
    return _code(stroke(h, amplitude, 2.0 * jnp.pi * frequency, params), variant)


def _code(st, variant):
    code = st.is_B.astype(jnp.int32)
    if variant == "paper":
        code = code + 2 * (st.paper_sinks & st.is_B).astype(jnp.int32)
    return code


def rate_and_code(h, amplitude, frequency, params: Params, variant: str = "derived", smooth=None):
    """(`depth_rate`, `jump_code`) at `h` from one evaluation of the stroke quantities: the probe
    of the stop search (`sinkrise._trajectory`), which needs both at every point it visits."""
    st = stroke(h, amplitude, 2.0 * jnp.pi * frequency, params)
    sink, rise = _per_stroke(st, h, amplitude, params, variant, smooth)
    code = _code(st, variant) if _is_sharp(smooth) else jnp.zeros(jnp.shape(h), dtype=jnp.int32)
    return 2.0 * frequency * (sink - rise), code
