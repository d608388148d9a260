"""Sinking per stroke, Delta h_sink (Eq. Hsink), as printed and as derived.

Both variants take the sinking window [-tau, theta], theta = min(t_u, tau), and
Delta h_sink = C_sink <dE> / h with dE = beta m v^2 / 2 - W and W counted from -tau.
With X = w(theta + tau), Y = w(theta - tau), the window means are exactly

    <cos^2 wt> = 1/2 + sinc(X) cos(Y) / 2,          <sin wt> = sinc(X/2) sin(Y/2),

(sinc x = sin x / x), which removes the 0/0 of the printed form as tau -> 0.
"""

from __future__ import annotations

import jax.numpy as jnp

from ._params import Params
from ._stroke import Stroke

__all__ = ["sink_paper", "sink_derived"]


def _sinc(x):
    return jnp.sinc(x / jnp.pi)  # jnp.sinc is the normalised sinc, with a finite gradient at 0


def _window_means(st: Stroke):
    X = st.theta + st.a
    Y = st.theta - st.a
    mean_cos2 = 0.5 + 0.5 * _sinc(X) * jnp.cos(Y)
    mean_sin = _sinc(X / 2.0) * jnp.sin(Y / 2.0)
    return mean_cos2, mean_sin, X, Y


def sink_derived(h, amplitude, st: Stroke, params: Params):
    """Derived Delta h_sink = C_sink <dE> / h, in m (B regimes; always > 0 there).

    <dE> = (beta m A^2 w^2 / 2) <cos^2 wt> - (C h A (1 - s) / 2)(s + <sin wt>), the exact mean of
    dE over [-tau, theta].
    """
    p = params
    mean_cos2, mean_sin, _, _ = _window_means(st)
    mean_ke = p.beta * st.m * (amplitude * st.omega) ** 2 / 2.0 * mean_cos2
    mean_w = p.C * h * amplitude * (1.0 - st.s) / 2.0 * (st.s + mean_sin)
    return p.C_sink * (mean_ke - mean_w) / h


def sink_paper(h, amplitude, st: Stroke, params: Params):
    """Eq. Hsink exactly as printed, in m (B regimes; the paper's BI gives 0, applied by the caller):

    (C_sink C A (1 - s) / 2) [ gamma/2 - s + (sin 2w theta + sin 2w tau) / (4 w (theta + tau))
                                            - (cos w theta - cos w tau) / (w (theta + tau)) ].

    The bracket is multiplied through by (1 - s) so that gamma (1 - s) = G stays finite as v_c -> 0.
    As printed, the sin-2w term lacks a factor gamma and the cos term has the opposite sign of the
    mean of dE; it can be negative in BII.
    """
    p = params
    del h  # the printed form depends on h only through gamma and tau
    mean_cos2, mean_sin, _, _ = _window_means(st)
    # (sin 2w theta + sin 2w tau) / (4 w (theta + tau)) = mean_cos2 - 1/2
    # -(cos w theta - cos w tau) / (w (theta + tau)) = + mean_sin
    bracket_times_1ms = st.G / 2.0 + (1.0 - st.s) * (-st.s + (mean_cos2 - 0.5) + mean_sin)
    return p.C_sink * p.C * amplitude / 2.0 * bracket_times_1ms
