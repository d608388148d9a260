"""Exact trajectories by quadrature: h(t) as the inverse of t(h) = integral of dh / (dh/dt).

The EoM is autonomous and one-dimensional, so a trajectory from h0 is monotone and is fixed by
where it stops (`_stop` module docstring). With the stop known, the time to any depth on
the way is a one-dimensional integral, and h(t) is its inverse; no time stepping is needed. The
three kinds of stop are treated exactly:

- **Boundary** (surface h = R, bottom h = H - R): dh/dt keeps its sign up to the boundary, the
  integral is regular and its value is the event time.
- **Regular root** h* of dh/dt (slope k = d(dh/dt)/dh < 0 in the direction of travel): the time
  to reach h* is logarithmically infinite, h - h* ~ exp(k t). The path is parametrised by
  u = log(|h* - h0| / |h* - h|) / log(|h* - h0| / eq_tol), in which dt/du tends to the constant
  log(|h* - h0| / eq_tol) / |k|: the integrand is regular and the exponential approach is linear
  in u. The event time is the time to come within `eq_tol` of h*, as in the diffrax solver.
- **Sliding equilibrium** at a sign-changing jump of dh/dt (sharp model): dh/dt stays finite up to
  the switch, which is reached in finite time; the same parametrisation is used (harmless there).

Nodes. u in [0, 1] is cut into `n_nodes` panels placed by equidistribution: the cumulative
distribution u + sum |Delta log(dt/du)| over the equilibrium scan's cells (the scan `_stop._first_stop`
already evaluates, dh/dt at `n_grid` + 1 depths from h0 to the boundary) is inverted at equal
steps, so panels crowd where the integrand changes fast (a smooth regime switch a few mm wide)
and stay uniform where it is smooth. In the sharp model every jump of dh/dt on the way (a change
of `jump_code` between scan points, located by bisection) becomes a pair of nodes, so no panel
straddles a discontinuity. The scan weighs a whole cell at once, so a near-singularity of dt/dh
inside one is graded explicitly (`_graded_nodes`, a few of the `n_nodes` moved there): either side
of the first jump (past the A/B switch dh/dt goes as F0 + c sqrt(x), which may start near zero),
either side of a dip of |dh/dt| that nearly touches zero, and a node at the dip's minimum (often a
kink: the BII/BIII switch is an exact min), which keeps the bench grid's depth error within its
target (benchmarks/README.md). Each panel is integrated by `order`-point Gauss-Legendre.

Window. The scan runs to the stop, but the save times may end long before it (a lab run observed
for 8 s on its way to a surface it reaches in minutes): panels past the last save time only carry
the path on to a stop whose time is then not reported. `_window_cut` bounds from below the time to
each scan point (a cell's width over the larger of its two end rates) and the layout gives about
`_PAST` of its equidistributed panels to the path past the first scan point whose bound exceeds
`_CUT_MARGIN` times the last save time. A trajectory that stops inside its save times keeps the
layout it would have without the window (`window=False`), which puts the panels over the whole
path; on the likelihood's trajectories the window cuts the largest depth error several-fold at the
same cost (benchmarks/log.md).

Interpolation. At the save times, u(t) is a monotone (Fritsch-Carlson-limited) cubic Hermite
interpolant of the nodes (t_j, u_j) with the exact slopes du/dt = 1 / (dt/du) at the nodes; h
follows from u. Near a regular root u is linear in t, so the exponential approach is resolved
exactly up to the Hermite error of a nearly linear function. `n_newton` > 0 then corrects u by
Newton steps on t(u) = t inside the save time's panel, t(u) from the polynomial through the
panel's dt/du at its nodes and Gauss points, which are already evaluated (`_panel_newton`), and
at the few save times where that polynomial fits worst (`_FRESH`, a kink or the square-root onset
past the A/B jump inside the panel), by one step with new evaluations of dh/dt; on the bench
samples that is as accurate as a fresh step at every save time (`order` + 1 rates each), at a
fraction of the cost (`_FRESH`).

Gradients. By default (`adjoint=True`) every value is computed without a gradient and the
gradient comes from the exact sensitivities of t(h) = integral from h0 to h of dh' / F(h'): at
fixed t, dh/dtheta = F(h) S(h) with S(h) = integral of (dF/dtheta) / F^2 dh' (theta any parameter,
the amplitude or the frequency), dh/dh0 = F(h) / F(h0), dh/dt = F(h) (save times may carry a
gradient: the `rate` likelihood scales them), and the event time's from the same S and
its end depth (`_adjoint`). S is integrated on the same panels and interpolated inside one by a
cubic Hermite, so reverse mode costs one vector-Jacobian product of dh/dt at the Gauss points and
the nodes; the scan, the interpolation and the Newton steps carry no gradient. With
`adjoint=False` reverse mode runs through the discretisation instead (the node positions in u, a
choice of discretisation, carry no gradient; everything else does). The two agree to 1e-4 with the
soft switch; on the sharp model's trajectories that cross a jump the adjoint matches central
differences where reverse mode through either solver's steps does not (tests/test_quadrature.py).
The stop keeps its own gradient (the equilibrium depth with its implicit-function gradient, or
R and H - R), and values, the event time and the equilibrium depth are differentiable with the
conventions of the diffrax solver (in the sharp model neither solver differentiates the location
of a non-sign-changing jump that a trajectory crosses). The adjoint is a surrogate built with
`stop_gradient` (value + (linear part - its value)), not a custom VJP, so forward mode
(`jax.jvp`) gets the same exact sensitivities.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._eom import depth_rate
from ._params import Params
from ._solution import BOTTOM, EQUILIBRIUM, MOVING, SURFACE, Trajectory, finished
from ._stop import guarded_root
from ._stroke import is_sharp

__all__ = ["trajectory_quadrature", "quadrature_nodes"]


def _hermite_basis(s):
    """The cubic Hermite basis (h00, h10, h01, h11) at s in [0, 1]."""
    return (1 + 2 * s) * (1 - s) ** 2, s * (1 - s) ** 2, s * s * (3 - 2 * s), s * s * (s - 1)


def _hermite_monotone(x, xs, ys, slopes):
    """Monotone cubic Hermite interpolant of increasing data (xs, ys) with the given slopes, at x.
    Slopes are limited per interval (Fritsch & Carlson 1980: alpha^2 + beta^2 <= 9) and the result
    is clamped to the interval's values; intervals of zero width return their left value."""
    n = xs.shape[0]
    j = jnp.clip(jnp.searchsorted(xs, x, side="right") - 1, 0, n - 2)
    x0, x1, y0, y1 = xs[j], xs[j + 1], ys[j], ys[j + 1]
    dx = x1 - x0
    ok = dx > 0
    dx_safe = jnp.where(ok, dx, 1.0)  # double-where: zero-width intervals stay finite
    delta = (y1 - y0) / dx_safe
    delta_safe = jnp.where(delta > 0, delta, 1.0)
    a, b = slopes[j] / delta_safe, slopes[j + 1] / delta_safe
    norm2 = a * a + b * b
    scale = jnp.where(norm2 > 9.0, 3.0 * jax.lax.rsqrt(jnp.where(norm2 > 9.0, norm2, 1.0)), 1.0)
    m0 = jnp.where(delta > 0, a * scale * delta, 0.0)
    m1 = jnp.where(delta > 0, b * scale * delta, 0.0)
    s = jnp.clip((x - x0) / dx_safe, 0.0, 1.0)
    h00, h10, h01, h11 = _hermite_basis(s)
    y = h00 * y0 + h10 * dx * m0 + h01 * y1 + h11 * dx * m1
    return jnp.where(ok, jnp.clip(y, y0, y1), y0)


def _panel_coefficients(order: int) -> np.ndarray:
    """The matrix taking the values of a polynomial of degree `order` + 1 at s = -1, the
    `order` Gauss-Legendre points and s = 1 to its monomial coefficients (increasing powers)."""
    x, _ = np.polynomial.legendre.leggauss(order)
    return np.linalg.inv(np.vander(np.concatenate([[-1.0], x, [1.0]]), increasing=True))


def _panel_polynomials(g, half, dt, r_ends, order):
    """Per panel (rows of `g`, shape (n_panels, `order` + 2): dt/du at its left node, its `order`
    Gauss points and its right node), the time from its left node as a polynomial in s in
    [-1, 1] (u = left node + half (1 + s); coefficients in increasing powers): the integral of the
    polynomial through `g`, plus a term linear in s that makes it the panel's Gauss-Legendre time
    `dt` at s = 1, so that t(u) is continuous across nodes; for `_panel_newton`. And the panel's
    misfit in depth: the difference of `dt` from the panel time of a second interpolant of the same
    values (the polynomial through du/dt = 1 / g, its reciprocal integrated by `order` + 1 Gauss
    points), times the larger |dh/dt| at its nodes (`r_ends`). It is large where dt/du is not
    polynomial-like on the panel (a kink, or the square-root onset past the A/B jump). (Differences
    at s = -1/2, 0, 1/2 inside the panel gave the same depths on the bench samples at 10x the cost;
    the polynomial of dt/du itself integrates to nearly `dt` even there, sharing its Gauss points,
    so it cannot be the check.) Returns (time coefficients, misfit)."""
    V = _panel_coefficients(order)
    c = _apply(V, g)  # dt/du = sum_k c_k s^k
    a = c / jnp.arange(1, V.shape[0] + 1, dtype=g.dtype)  # antiderivative sum_k a_k s^(k+1)
    a_left = _horner(a, -1.0)  # minus the antiderivative at s = -1
    corr = dt - half * (_horner(a, 1.0) + a_left)
    c_rate = _apply(V, jnp.where(g > 0, 1.0 / jnp.where(g > 0, g, 1.0), 0.0))
    x, w = (jnp.asarray(v, g.dtype) for v in np.polynomial.legendre.leggauss(order + 1))

    def time_b(s):  # the second interpolant's time from the left node to s
        m = 0.5 * (s + 1.0)
        rate = _horner(c_rate[:, None, :], (-1.0 + m * (1.0 + x))[None, :])
        return half * m * jnp.sum(w / jnp.where(rate > 0, rate, jnp.inf), axis=1)

    misfit = jnp.where(half > 0, jnp.abs(time_b(1.0) - dt) * r_ends, 0.0)
    # t(s) - t(-1) = half (s sum_k a_k s^k + sum_k a_k (-1)^k) + corr (1 + s) / 2, in powers of s
    low = jnp.stack([half * a_left + 0.5 * corr, half * a[..., 0] + 0.5 * corr], axis=-1)
    return jnp.concatenate([low, half[..., None] * a[..., 1:]], axis=-1), misfit


def _panel_newton(u, tau, u_left, half, time_coef, steps, slope):
    """Newton steps on t(u) = `tau` (the time since the panel's left node) inside each save time's
    panel, from `u`, on the panel's polynomial t(s) (`_panel_polynomials`' `time_coef`, gathered
    per save time), with no new evaluation of dh/dt. Steps stay inside the panel. Returns (u,
    du/dt at u); du/dt is `slope` where a panel has zero width."""
    wide = half > 0
    half_safe = jnp.where(wide, half, 1.0)  # double-where: a zero-width panel keeps its u
    slope_coef = time_coef[..., 1:] * jnp.arange(1, time_coef.shape[-1], dtype=time_coef.dtype)
    s = jnp.clip((u - (u_left + half)) / half_safe, -1.0, 1.0)
    for _ in range(steps):
        t_s, dts = _horner(time_coef, s), _horner(slope_coef, s)
        ok = wide & (dts > 0)
        s = jnp.where(ok, jnp.clip(s - (t_s - tau) / jnp.where(ok, dts, 1.0), -1.0, 1.0), s)
    dts = _horner(slope_coef, s)
    ok = wide & (dts > 0)
    return jnp.where(wide, u_left + half * (1.0 + s), u), jnp.where(ok, half_safe / jnp.where(ok, dts, 1.0), slope)


def _apply(V, values):
    """values @ V.T for a small constant matrix V, as sums of scaled columns: under vmap a
    matrix product of this size is a batched dot, several times slower than these fused
    multiply-adds."""
    cols = [sum(float(V[k, i]) * values[..., i] for i in range(V.shape[1])) for k in range(V.shape[0])]
    return jnp.stack(cols, axis=-1)


def _horner(coef, s):
    """sum_k coef[..., k] s^k by Horner's rule (`coef` in increasing powers)."""
    out = coef[..., -1]
    for k in range(coef.shape[-1] - 2, -1, -1):
        out = out * s + coef[..., k]
    return out


# save times per trajectory (those before the stop with the largest `_panel_newton` misfit, in
# depth) whose Newton step evaluates dh/dt afresh: the fewest that give the bench grid's samples
# the depth errors of a fresh step at every save time (benchmarks/log.md)
_FRESH = 4


def _node_layout(u_scan, weights, n_nodes, graded=None, u_cut=None):
    """u in [0, 1] at the `n_nodes` + 1 nodes: equidistributed by the density 1 + weights (weights
    per scan cell [u_scan[k], u_scan[k + 1]], spread uniformly over it), less the `graded` nodes
    (an array, 1.0 where unused; `_graded_nodes`), which take the places of as many of them.
    Beyond `u_cut` (a scan point; `_window_cut`) the density is scaled down so that about `_PAST`
    of the equidistributed panels lie there, and no graded node."""
    if graded is not None and u_cut is not None:
        graded = jnp.where(graded > u_cut, 1.0, graded)
    breaks = jnp.concatenate([jnp.zeros(1), u_scan, jnp.ones(1)])
    # every cell of the scan carries its weight; the end cells (0 to the first scan point, the last
    # to 1) carry none
    w = jnp.concatenate([jnp.zeros(1), weights, jnp.zeros(1)])
    mass = jnp.diff(breaks) + w
    count = n_nodes if graded is None else jnp.maximum(n_nodes - jnp.sum(graded < 1.0), 1)
    if u_cut is not None:
        past = breaks[:-1] >= u_cut
        m_in, m_out = jnp.sum(jnp.where(past, 0.0, mass)), jnp.sum(jnp.where(past, mass, 0.0))
        want = m_in * _PAST / jnp.maximum(count - _PAST, 1)
        scale = jnp.clip(want / jnp.where(m_out > 0, m_out, 1.0), 1e-6, 1.0)
        mass = jnp.where(past, scale * mass, mass)
    cdf = jnp.concatenate([jnp.zeros(1), jnp.cumsum(mass)])
    if graded is None:
        targets = jnp.linspace(0.0, 1.0, n_nodes + 1) * cdf[-1]
    else:  # n_nodes - (graded nodes in use) equidistributed panels; the spare nodes sit at 1
        targets = jnp.minimum(jnp.arange(n_nodes + 1) / count, 1.0) * cdf[-1]
    u = jnp.interp(targets, cdf, breaks).at[0].set(0.0).at[-1].set(1.0)
    if graded is None:
        return u
    # (with fewer nodes than graded ones, the graded nodes nearest 1 give way to the end node)
    return jnp.sort(jnp.concatenate([u, graded]))[: n_nodes + 1].at[-1].set(1.0)


# the save window's cut (`_window_cut`): the scan point whose lower bound on the time to reach it
# is this many times the last save time, and the equidistributed panels left past it
_CUT_MARGIN, _PAST = 1.1, 2


def _window_cut(hs, F, u_scan, t_last):
    """The path coordinate u past which no save time can fall: the first scan point (after h0)
    whose time from h0 is at least `_CUT_MARGIN` times `t_last`, by a lower bound on each scan
    cell's time, its width over the larger of d * dh/dt at its ends (a cell where d * dh/dt is not
    positive at both ends takes forever); 1 where there is none. Panels past it only carry the
    path on to its stop, whose time then lies past the save times and is not reported (`event_time`
    is inf), so the layout gives them few nodes (`_node_layout`)."""
    ok = (F[1:] > 0) & (F[:-1] > 0)
    fmax = jnp.where(ok, jnp.maximum(F[1:], F[:-1]), 1.0)
    cell_t = jnp.where(ok, jnp.abs(hs[1:] - hs[:-1]) / fmax, jnp.inf)
    t_low = jnp.concatenate([jnp.zeros(1, cell_t.dtype), jnp.cumsum(cell_t)])
    past = (t_low >= _CUT_MARGIN * t_last) & (jnp.arange(t_low.shape[0]) > 0)
    return jnp.min(jnp.where(past, u_scan, 1.0))


# nodes per graded side (`_graded_nodes`), and the smallest graded spacing as a fraction of its range
# (fewer per side where `n_nodes` is small: the graded nodes take at most half of them)
_GRADED, _GRADED_MIN = 6, 1e-6


def _graded_nodes(rate, anchors, sides, reach, u_of_h, d, per_side=_GRADED):
    """Nodes graded geometrically towards near-singular points of dt/dh = 1 / (dh/dt) that lie
    inside a scan cell, where the equidistribution (one weight per cell) spreads its nodes evenly:
    just past a jump of dh/dt where its magnitude starts near zero (sharp model), and a dip of
    |dh/dt| towards zero (a near-tangency). `anchors` (depths), `sides` (+1 in the direction of
    travel, -1 against it) and `reach` (the largest distance, m, that is still on the path and in
    the anchor's cell) give each side, the dip's two first. With F = d dh/dt at the anchor and F'
    at its reach, dt/dh varies on a scale eps = reach sqrt(F / (F' - F)) on a dip's side
    (F + c x^2) and eps = reach (F / (F' - F))^2 on a jump's side (F + c sqrt(x): sin(omega tau)
    = sqrt(1 - r^2) as r -> 1, the A/B switch); a jump's side where F' <= F is a square-root cusp
    and is graded to the smallest spacing. `per_side` nodes at distances eps (reach /
    eps)^(i / `per_side`), eps at least `_GRADED_MIN` reach, are put on each side where eps <
    reach / 4, and one node at the dip's minimum. Returns their u values, 1.0 where unused."""
    far = anchors + d * sides * reach
    F = d * jax.vmap(rate)(jnp.concatenate([anchors, far]))
    F0, F1 = F[: anchors.shape[0]], F[anchors.shape[0] :]
    rising = (F0 > 0) & (F1 > F0) & (reach > 0)
    ratio = jnp.where(rising, F0 / jnp.where(rising, F1 - F0, 1.0), 1.0)
    dip = jnp.arange(anchors.shape[0]) < 2
    frac = jnp.where(dip, jnp.sqrt(ratio), jnp.where(rising, ratio * ratio, _GRADED_MIN))
    ok = (reach > 0) & (F0 > 0) & (frac < 0.25)
    frac = jnp.maximum(frac, _GRADED_MIN)
    i = jnp.arange(per_side) / per_side
    dist = reach[:, None] * frac[:, None] ** (1.0 - i[None, :])  # eps .. reach, geometric
    h = anchors[:, None] + d * sides[:, None] * dist
    u = u_of_h(h)
    u = jnp.where(ok[:, None] & (u < 1.0) & (u > 0.0), u, 1.0).reshape(-1)
    # and a node at the dip's minimum itself, often a kink of dh/dt (the BII/BIII switch)
    u_dip = u_of_h(anchors[0])
    at_dip = ((reach[0] > 0) | (reach[1] > 0)) & (u_dip < 1.0) & (u_dip > 0.0)
    return jnp.append(u, jnp.where(at_dip, u_dip, 1.0))


class _Path(NamedTuple):
    """The parametrised path of one trajectory (`trajectory_quadrature`'s set-up): the guarded
    inputs, the stop, the path coordinate u and its maps, and the panel nodes in u."""

    amplitude: object
    frequency: object
    h0: object
    p: Params
    bad: object
    found: object
    h_eq: object
    d: object
    at_eq0: object
    boundary: object
    rate: Callable
    h_of_u: Callable
    dh_du: Callable
    u_nodes: object
    u_layout: object


def _adjoint(h_path, t_end, ts, u_t, j, f_t, half, w, dhdu_g, rg_live, rg, u_nodes, dhdu_n, r_nodes_live, r_nodes,
             ok_n, h0, h_nodes_live):  # fmt: skip
    """The depths at the save times and the end time, with their values unchanged and their
    gradients from the exact sensitivities of t(h) = integral from h0 to h of dh' / F(h'):

        dh(t)/dtheta = F(h) S(h),  S(h) = integral from h0 to h of (dF/dtheta)(h') / F(h')^2 dh',
        dh(t)/dh0 = F(h) / F(h0),  dh(t)/dt = F(h),
        dt_end = -S(h_end) dtheta + d(h_end) / F(h_end) - d(h0) / F(h0)

    for theta any of the parameters, the amplitude and the frequency (module docstring,
    "Gradients"). S is integrated on the quadrature's own panels (Gauss points `rg_live`, the rate
    with a gradient at depths without one) and interpolated inside a panel by the cubic Hermite
    of its values and slopes at the nodes, so that a reverse pass costs one vector-Jacobian product
    of dh/dt at the Gauss points and the nodes. The result is a surrogate: value + (linear part -
    its value), whose gradient is the sensitivity."""
    sg = jax.lax.stop_gradient
    # S at the nodes and its slope dS/du there, linear in the live rates
    s_panel = half * jnp.sum(w[None, :] * dhdu_g * rg_live / (rg * rg), axis=1)
    s_nodes = jnp.concatenate([jnp.zeros(1, s_panel.dtype), jnp.cumsum(s_panel)])
    rn_safe = jnp.where(ok_n, r_nodes, 1.0)
    ds_du = jnp.where(ok_n, dhdu_n * r_nodes_live / (rn_safe * rn_safe), 0.0)
    # S at each save time: cubic Hermite on its panel [u_j, u_j+1]
    u0, u1 = u_nodes[j], u_nodes[j + 1]
    du = u1 - u0
    s = jnp.clip((u_t - u0) / jnp.where(du > 0, du, 1.0), 0.0, 1.0)
    h00, h10, h01, h11 = _hermite_basis(s)
    s_t = h00 * s_nodes[j] + h10 * du * ds_du[j] + h01 * s_nodes[j + 1] + h11 * du * ds_du[j + 1]
    f0 = rn_safe[0]
    lin_h = f_t * (s_t + h0 / f0 + ts)  # dh/dt_k = F(h_k): the save times may carry a gradient too
    # the end: its own depth moves with the stop (the equilibrium's implicit gradient, or R, H - R)
    lin_t = -s_nodes[-1] - h0 / f0 + h_nodes_live[-1] / rn_safe[-1]
    return sg(h_path) + lin_h - sg(lin_h), sg(t_end) + lin_t - sg(lin_t)


def _path(
    amplitude, frequency, h0, params, variant, smooth, eq_tol, n_grid, n_nodes, u_nodes=None, t_last=None
) -> _Path:
    dtype = jnp.result_type(float)
    sharp = is_sharp(smooth)
    # non-finite inputs or scan: solved with stand-ins, reported as NaN (`_stop.guarded_root`)
    (amplitude, frequency, h0, p), bad, (found, h_eq, d, scan) = guarded_root(
        amplitude, frequency, h0, params, variant, smooth, n_grid
    )
    hs, F, _, jump_a, jump_b, jumps, dip_min, dip_open = scan

    def rate(h):
        return depth_rate(h, amplitude, frequency, p, variant, smooth)

    sigma0 = d * (h_eq - h0)  # distance to the equilibrium along the direction of travel
    at_eq0 = found & (sigma0 <= eq_tol)
    boundary = jnp.where(d > 0, p.H - p.R, p.R)
    span = boundary - h0
    # path coordinate u in [0, 1]: geometric in the distance to h_eq (equilibrium), linear (boundary)
    eq_path = found & ~at_eq0
    sigma0_safe = jnp.where(eq_path, sigma0, 2.0 * eq_tol)  # double-where: log of a positive ratio
    log_ratio = jnp.log(sigma0_safe / eq_tol)

    def sigma_of_u(u):  # distance to h_eq on the equilibrium path
        return sigma0_safe * jnp.exp(-u * log_ratio)

    def h_of_u(u):
        return jnp.where(eq_path, h_eq - d * sigma_of_u(u), h0 + span * u)

    def dh_du(u):
        return jnp.where(eq_path, d * sigma_of_u(u) * log_ratio, span)

    def u_of_h(h):  # inverse of h_of_u, clipped to [0, 1]
        sig = jnp.maximum(d * (h_eq - h), eq_tol)
        u_eq = jnp.log(sigma0_safe / sig) / log_ratio
        span_safe = jnp.where(span == 0, 1.0, span)
        return jnp.clip(jnp.where(eq_path, u_eq, (h - h0) / span_safe), 0.0, 1.0)

    # node layout from the scan (no gradient: the nodes are a choice of discretisation)
    hs_, F_ = jax.lax.stop_gradient(hs), jax.lax.stop_gradient(F)
    u_scan = jax.lax.stop_gradient(u_of_h(hs_))
    before = u_scan[:-1] < 1.0  # scan cells that start before the stop
    g_scan = jnp.abs(jax.lax.stop_gradient(dh_du(u_scan))) / jnp.where(F_ > 0, F_, 1.0)
    log_g = jnp.log(jnp.where((F_ > 0) & (g_scan > 0), g_scan, 1.0))
    weights = jnp.where(before & (F_[1:] > 0) & (F_[:-1] > 0), jnp.abs(jnp.diff(log_g)), 0.0)
    weights = jnp.where(jnp.isfinite(weights), weights, 0.0)
    if u_nodes is None:
        # graded sides: before and after the first jump (sharp model), either side of a dip
        sg = jax.lax.stop_gradient
        spacing = jnp.abs(sg(boundary) - sg(h0)) / n_grid
        stop = sg(jnp.where(found, h_eq, boundary))
        to_start = lambda h: jnp.clip(d * (h - sg(h0)), 0.0, spacing)  # noqa: E731
        to_stop = lambda h: jnp.clip(d * (stop - h), 0.0, spacing)  # noqa: E731
        anchors, sides = [dip_min, dip_min], [-1.0, 1.0]
        reach = [to_start(dip_min) * dip_open, to_stop(dip_min) * dip_open]
        if sharp:  # (the smooth model has no jumps)
            a0, b0 = sg(jump_a[0]), sg(jump_b[0])
            anchors, sides = anchors + [a0, b0], sides + [-1.0, 1.0]
            reach = reach + [to_start(a0) * jumps[0], to_stop(b0) * jumps[0]]
        anchors, sides, reach = jnp.stack(anchors), jnp.asarray(sides, dtype), jnp.stack(reach)
        per_side = min(_GRADED, (n_nodes // 2 - 1) // len(sides))  # at most half of the nodes
        graded = None
        if per_side > 0:
            graded = _graded_nodes(lambda h: sg(rate(h)), anchors, sides, reach, lambda h: sg(u_of_h(h)), d,
                                   per_side)  # fmt: skip
        # past the last save time's reach the path needs few panels (`_window_cut`)
        u_cut = None if t_last is None else _window_cut(hs_, F_, u_scan, sg(t_last))
        u_nodes = _node_layout(u_scan, weights, n_nodes, graded, u_cut)
    u_layout = u_nodes = jax.lax.stop_gradient(jnp.asarray(u_nodes, dtype))
    if sharp:
        # every jump of dh/dt that the stop search located before the stop becomes a pair of nodes
        ua = jnp.where(jumps, u_of_h(jax.lax.stop_gradient(jump_a)), 1.0)
        ub = jnp.where(jumps, u_of_h(jax.lax.stop_gradient(jump_b)), 1.0)
        u_nodes = jax.lax.stop_gradient(jnp.sort(jnp.concatenate([u_nodes, ua, ub])))
    return _Path(amplitude, frequency, h0, p, bad, found, h_eq, d, at_eq0, boundary, rate, h_of_u, dh_du, u_nodes,
                 u_layout)  # fmt: skip


def quadrature_nodes(amplitude, frequency, h0, params: Params, variant: str = "derived", smooth=None,
                     eq_tol: float = 1e-4, n_grid: int = 256, n_nodes: int = 64, t1: float = 30.0,
                     save_times=None, window: bool = True):  # fmt: skip
    """The nodes in the path coordinate u (`n_nodes` + 1 values from 0 to 1, module docstring) that
    `trajectory_quadrature` lays out from its scan at these arguments, without a gradient (the
    sharp model's jumps, which it adds as node pairs, are not among them). Passed back as its
    `u_nodes`, they fix the discretisation: the result is then a smooth function of the parameters
    (the adaptive layout moves with them, continuously but not smoothly, which a sampler sees as
    roughness where the quadrature's error is not small)."""
    t_last = _last_save(t1, save_times) if window else None
    return _path(amplitude, frequency, h0, params, variant, smooth, eq_tol, n_grid, n_nodes, t_last=t_last).u_layout


def _last_save(t1, save_times):
    """The last save time: `t1`, or the largest of `save_times`."""
    dtype = jnp.result_type(float)
    return jnp.asarray(t1, dtype) if save_times is None else jnp.max(jnp.asarray(save_times, dtype))


def trajectory_quadrature(
    amplitude,
    frequency,
    h0,
    params: Params,
    variant: str = "derived",
    smooth=None,
    t1: float = 30.0,
    n_save: int = 301,
    eq_tol: float = 1e-4,
    n_grid: int = 256,
    save_times=None,
    n_nodes: int = 64,
    order: int = 4,
    n_newton: int = 1,
    u_nodes=None,
    adjoint: bool = True,
    window: bool = True,
) -> Trajectory:
    """h(t) of Eq. EoM from h(0) = `h0` by quadrature of t(h) (module docstring); the same
    arguments and result as `sinkrise.trajectory`, which calls it for `solver="quadrature"`.

    **Arguments** (besides those of `trajectory`):

    - `n_nodes`: panels of the quadrature in the path coordinate u.
    - `order`: Gauss-Legendre points per panel.
    - `u_nodes`: optional fixed panel nodes in u (increasing, from 0 to 1; `quadrature_nodes`)
      instead of the layout from the scan; the sharp model's jumps are still added to them.
    - `window`: lay the panels out over the part of the path that the save times can reach
      (`_window_cut`, module docstring), with few past it; False spreads them over the whole path
      to its stop. Values past the save times are not reported
      either way (a stop after the last save time has `event_time` inf).
    - `adjoint`: gradients from the exact sensitivities of t(h) (module docstring), one
      reverse pass through dh/dt at the quadrature's points; False differentiates through the
      discretisation instead (the reference the tests and `benchmarks/bench_grid.py` compare).

    **Returns:** a `Trajectory`; `num_steps` is the number of panels, and `solver_ok` is False
    where dh/dt was not of one sign along the path (a pair of roots closer than the scan spacing).
    """
    t_last = _last_save(t1, save_times) if window else None
    (amplitude, frequency, h0, p, bad, found, h_eq, d, at_eq0, boundary, rate, h_of_u, dh_du, u_nodes, _) = _path(
        amplitude, frequency, h0, params, variant, smooth, eq_tol, n_grid, n_nodes, u_nodes, t_last
    )
    dtype = jnp.result_type(float)
    # `adjoint`: every value below is computed without a gradient, and the gradient comes from the
    # exact sensitivities of t(h) (module docstring, "Gradients"); otherwise reverse mode runs
    # through the discretisation itself
    sg = jax.lax.stop_gradient if adjoint else (lambda v: v)

    # Gauss-Legendre on every panel of dt/du = (dh/du) / (dh/dt)
    x, w = (jnp.asarray(v, dtype) for v in np.polynomial.legendre.leggauss(order))
    lo, hi = u_nodes[:-1], u_nodes[1:]
    half = 0.5 * (hi - lo)
    ug = (0.5 * (hi + lo))[:, None] + half[:, None] * x[None, :]
    hg = sg(h_of_u(ug))
    h_nodes_live = h_of_u(u_nodes)
    h_nodes = sg(h_nodes_live)
    # dh/dt at h0, the Gauss points and the nodes through one call site (a smaller program to
    # compile than three); the rates depend on the parameters, amplitude and frequency only
    r_all = jax.vmap(rate)(jnp.concatenate([jnp.reshape(h0, (1,)), hg.reshape(-1), h_nodes]))
    v0, rg_live, r_nodes_live = r_all[0], r_all[1 : 1 + hg.size].reshape(hg.shape), r_all[1 + hg.size :]
    rg = sg(rg_live)
    ok_g = d * rg > 0
    rg_safe = jnp.where(ok_g, rg, 1.0)  # double-where: a wrong-signed rate is flagged below
    dhdu_g = sg(dh_du(ug))
    dt_du = dhdu_g / rg_safe
    dt = half * jnp.sum(w[None, :] * dt_du, axis=1)
    t_nodes = jnp.concatenate([jnp.zeros(1, dtype), jnp.cumsum(dt)])
    r_nodes = sg(r_nodes_live)
    ok_n = d * r_nodes > 0
    dhdu_n = sg(dh_du(u_nodes))
    du_dt = jnp.where(ok_n, r_nodes / jnp.where(ok_n, dhdu_n, 1.0), 0.0)
    solver_ok = at_eq0 | (jnp.all(ok_g) & jnp.all(ok_n) & jnp.isfinite(t_nodes[-1]))

    if save_times is None:
        ts = jnp.linspace(0.0, t1, n_save, dtype=dtype)
    else:
        ts = jnp.asarray(save_times, dtype)
    t_end = t_nodes[-1]
    interp = jax.vmap(lambda tau: _hermite_monotone(tau, t_nodes, u_nodes, du_dt))
    if adjoint:  # its slope du/dt at the save times gives dh/dt there (`_adjoint`)
        u_t, du_dt_t = jax.jvp(interp, (ts,), (jnp.ones_like(ts),))
    else:
        u_t = interp(ts)
    # Newton on t(u) = tau inside each save time's panel, from the Hermite value, on the panel's
    # own interpolant of dt/du: the polynomial through its two nodes and `order` Gauss points,
    # whose rates are already known, so a step costs no evaluation of dh/dt (`_panel_newton`)
    j = jnp.clip(jnp.searchsorted(t_nodes, ts, side="right") - 1, 0, t_nodes.shape[0] - 2)
    if n_newton > 0:
        g_nodes = jnp.where(ok_n, dhdu_n / jnp.where(ok_n, r_nodes, 1.0), 1.0)
        g_panel = jnp.concatenate([g_nodes[:-1, None], dt_du, g_nodes[1:, None]], axis=1)
        r_ends = jnp.maximum(jnp.abs(r_nodes[:-1]), jnp.abs(r_nodes[1:]))
        # the polynomials of the save times' panels, from those panels alone where there are fewer
        # save times than panels (a smaller computation), else of every panel, then gathered
        per_save = ts.shape[0] < half.shape[0]
        rows = (lambda v: v[j]) if per_save else (lambda v: v)
        polys = _panel_polynomials(rows(g_panel), rows(half), rows(dt), rows(r_ends), order)
        time_coef, misfit = polys if per_save else (v[j] for v in polys)
        u_t, du_dt_t = _panel_newton(u_t, ts - t_nodes[j], lo[j], half[j], time_coef, n_newton,
                                     du_dt_t if adjoint else 0.0)  # fmt: skip
        # then one Newton step with new rates (t(u) by Gauss-Legendre from the panel's left node,
        # dt/du at u) at the `_FRESH` save times before the stop in the worst-fitted panels
        score = jnp.where(ts < t_end, misfit, -1.0)
        i = jax.lax.top_k(score, min(_FRESH, ts.shape[0]))[1]
        u_i, j_i = u_t[i], j[i]
        u_left = u_nodes[j_i]
        half_i = 0.5 * (u_i - u_left)
        u_gl = (0.5 * (u_i + u_left))[:, None] + half_i[:, None] * x[None, :]
        u_new = jnp.concatenate([u_gl.reshape(-1), u_i])
        r_new = jax.vmap(rate)(sg(h_of_u(u_new)))  # one call site
        g_new = sg(dh_du(u_new)) / jnp.where(d * r_new > 0, r_new, d)
        t_u = t_nodes[j_i] + half_i * jnp.sum(w[None, :] * g_new[: u_gl.size].reshape(u_gl.shape), axis=1)
        g_i = g_new[u_gl.size :]
        u_t = u_t.at[i].set(jnp.clip(u_i - (t_u - ts[i]) / g_i, u_left, u_nodes[j_i + 1]))
        du_dt_t = du_dt_t.at[i].set(1.0 / g_i)  # one step behind, as its depth's rate
    u_t = sg(u_t)
    h_path = h_of_u(u_t)
    if adjoint:
        # dh/dt at the save depths: du/dt (the Hermite interpolant's slope, or the last Newton
        # step's) times dh/du, as accurate as the depths themselves
        f_t = sg(du_dt_t * dh_du(u_t))
        h_path, t_end = _adjoint(h_path, t_end, ts, u_t, j, f_t, half, w, dhdu_g, rg_live, rg_safe, u_nodes, dhdu_n,
                                 r_nodes_live, r_nodes, ok_n, h0, h_nodes_live)  # fmt: skip
    has_event = at_eq0 | (t_end <= ts[-1])
    # where the path ends; `moving` when the save times end first
    fate = jnp.where(has_event, jnp.where(found, EQUILIBRIUM, jnp.where(d > 0, BOTTOM, SURFACE)), MOVING)
    event_time = jnp.where(at_eq0, 0.0, jnp.where(has_event, t_end, jnp.inf))
    hold = jnp.where(found, h_eq, boundary)
    h_out = jnp.where(at_eq0 | (has_event & (ts >= t_end)), hold, h_path)
    return finished(ts, h_out, fate, event_time, found, h_eq, v0, solver_ok, jnp.asarray(u_nodes.shape[0] - 1), bad)
