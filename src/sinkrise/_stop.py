"""Where a trajectory stops: the stop search shared by both solvers.

The EoM is autonomous and one-dimensional, so h(t) is monotone: from h0 it moves in the direction
of sign(dh/dt(h0)) until the first zero crossing of dh/dt in that direction (a stable equilibrium
as seen from h0), or until it reaches the surface (h <= R) or the bottom (h >= H - R).

Sliding equilibria. With sharp regime switches, dh/dt changes sign *discontinuously* at some
switch depths (e.g. A = 0.1 m, f = 6 Hz: sinking just above h = 0.494 m, rising just below).
A plain adaptive solver then chatters across the switch forever. The search locates the
equilibrium directly (a scan of sign(dh/dt) from h0 towards the boundary, then bisection to
1e-12 m, which converges to a root or to a sign-changing jump alike); the solvers then stop there
(`sinkrise._diffrax`, `sinkrise._quadrature`) and never step across the switch.

Gradients. The equilibrium depth carries the implicit-function gradient
d h*/d theta = -(d f/d theta)/(d f/d h) of the smoothed right-hand side at h*: exact for the
smooth model and for regular roots, and the w -> 0 limit (the gradient of the switch location)
for a sliding equilibrium of the sharp model.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp

from ._eom import depth_rate, rate_and_code
from ._params import Params
from ._stroke import is_sharp

__all__ = ["equilibrium_depth", "guarded_root"]

# Width used only for the implicit gradient of a root of the sharp model (see module docstring).
_IMPLICIT_WIDTH = 1e-8


# the stop search's refinement (`_first_stop`): at most `_HALVINGS` halvings per bracket (a scan
# cell of a few cm reaches `_ROOT_TOL` in about 35), the width in m at which a bracket is done,
# golden-section steps of the dip search, and refinement passes (sharp model)
_HALVINGS, _GOLDEN, _PASSES = 50, 12, 4
_ROOT_TOL = 1e-12


def _first_stop(probe, h0, lo, hi, n_grid: int, n_passes: int = _PASSES):
    """Where a trajectory from h0 stops: the first zero crossing of dh/dt in the direction of
    sign(dh/dt(h0)), before lo/hi, whether at a regular root or at a jump of dh/dt that changes
    its sign (a sliding equilibrium).

    `probe(h)` returns (dh/dt, label), the label numbering the smooth pieces of dh/dt (see
    `jump_code`). Every evaluation goes through it at one of three call sites (the scan, the dip
    search, the refinement), so the compiled program holds three copies of the right-hand side.

    1. **Scan**: both at `n_grid` + 1 points from h0 to the boundary. A cell is *flagged* where
       d * dh/dt is <= 0 at its end or the label changes inside it (d = sign(dh/dt(h0))).
    2. **Dips**: a pair of regular roots closer than the scan spacing leaves no sign change
       between scan points; it shows as a dip of d * dh/dt on the scan, so the two cells around
       the first dip are searched (golden section) and, where d * dh/dt reaches zero there, the
       cell is flagged with its end moved to the minimum (smooth paper variant, A = 0.076 m,
       f = 4.90 Hz).
    3. **Refinement**, in path order from the first flagged cell, up to `n_passes` passes, each
       bisecting a bracket to `_ROOT_TOL` (at most `_HALVINGS` halvings): the first point after
       `a` where the label leaves a's or d * dh/dt stops being positive. Bisection rather than a
       superlinear bracketing method: ITP steps on regular roots changed the likelihood's and the
       grid's times by less than 10 %, either way (benchmarks/log.md); bisection is also what locates a jump. Without a label change that is a regular root;
       with one, a jump: a sliding equilibrium where d * dh/dt is <= 0 after it, otherwise the
       trajectory crosses the jump and the next pass starts just after it (in the same cell if
       its end still fails, else in the next flagged cell). A cell holding two jumps (labels a,
       c, b; sharp paper variant, A = 0.158 m, f = 1.49 Hz) takes two passes. The smooth model
       (no labels) needs one pass; more jumps on a path than `n_passes` - 1 leave the stop to the
       trajectory's own sign-change event, the backstop for whatever this misses.

    Returns (found, root, direction, scan): `scan` = (depths, d * dh/dt, labels) at the scan's
    points from h0 towards the boundary, then the brackets (a, b) of the jumps the passes crossed
    or stopped at and whether each is one, then the first dip's minimum and whether it stays
    above zero: used by the quadrature solver for its nodes.
    """
    dtype = jnp.result_type(h0, float)
    f0, _ = probe(h0)
    d = jnp.sign(f0)
    end = jnp.where(d > 0, hi, lo)
    hs = h0 + (end - h0) * (jnp.arange(0, n_grid + 1, dtype=dtype) / n_grid)
    rates, labels = jax.vmap(probe)(hs)
    F = d * rates
    flagged = (F[1:] <= 0) | (labels[1:] != labels[:-1])
    cell_end, F_end, label_end = hs[1:], F[1:], labels[1:]

    # dips: falling into a scan point, then rising or changing sign
    dip = (F[1:-1] > 0) & (F[1:-1] < F[:-2]) & ((F[1:-1] <= F[2:]) | (F[2:] <= 0))
    # the first dip by argmax (jnp.nonzero(size=1) does the same but costs a third of the scan)
    k_dip = jnp.where(jnp.any(dip), jnp.argmax(dip), n_grid - 1) + 1
    kk = jnp.clip(k_dip, 1, n_grid - 1)
    cells = jnp.stack([kk - 1, kk])  # the left cell comes first along the path
    inv_phi = (math.sqrt(5.0) - 1.0) / 2.0

    def golden(state):
        j, a, b, h_min, F_min, l_min = state
        c, e = b - inv_phi * (b - a), a + inv_phi * (b - a)
        r, lab = jax.vmap(probe)(jnp.concatenate([c, e]))
        Fc, Fe = d * r[:2], d * r[2:]
        left = Fc < Fe
        h_new, F_new, l_new = jnp.where(left, c, e), jnp.minimum(Fc, Fe), jnp.where(left, lab[:2], lab[2:])
        better = F_new < F_min
        return (j + 1, jnp.where(left, a, c), jnp.where(left, e, b), jnp.where(better, h_new, h_min),
                jnp.where(better, F_new, F_min), jnp.where(better, l_new, l_min))  # fmt: skip

    # a while loop: a batch (vmap) runs these steps only while some member has a dip
    has_dip = k_dip < n_grid
    init = (0, hs[cells], hs[cells + 1], hs[cells], F[cells], labels[cells])
    _, _, _, h_min, F_min, l_min = jax.lax.while_loop(lambda state: (state[0] < _GOLDEN) & has_dip, golden, init)
    dip_hit = has_dip & (F_min <= 0)
    # the first dip's minimum (the lower of its two cells'), where it does not reach zero: a
    # near-tangency that the quadrature solver grades its nodes towards
    lane_min = jnp.argmin(F_min)
    dip_min, dip_open = h_min[lane_min], has_dip & ~jnp.any(dip_hit)
    index = jnp.arange(n_grid)
    for lane in range(2):  # flag a dip cell that reaches zero, ending it at the minimum
        at = (index == cells[lane]) & dip_hit[lane]  # a dense select: cheaper than a batched scatter
        cell_end = jnp.where(at, h_min[lane], cell_end)
        F_end = jnp.where(at, F_min[lane], F_end)
        label_end = jnp.where(at, l_min[lane], label_end)
        flagged = flagged | at

    def next_cell(k):  # first flagged cell after k (n_grid when none)
        return jnp.min(jnp.where(flagged & (index > k), index, n_grid))

    def start(k):  # state of a pass over cell k: (a, label at a, b, d * rate at b, label at b)
        kc = jnp.minimum(k, n_grid - 1)
        return hs[kc], labels[kc], cell_end[kc], F_end[kc], label_end[kc]

    def shrink(bracket, active):
        """The bracket (a, la, b, Fb, lb) bisected to `_ROOT_TOL`: the first point after a where
        the label leaves la or d * dh/dt stops being positive lies in the result. A while loop, so
        a batch runs only as many halvings as its widest active bracket needs."""

        def cond(state):
            j, a, _, b, _, _ = state
            return active & (j < _HALVINGS) & (jnp.abs(b - a) > _ROOT_TOL)

        def body(state):
            j, a, la, b, Fb, lb = state
            mid = 0.5 * (a + b)
            r, lab = probe(mid)
            Fm = d * r
            keep = (lab == la) & (Fm > 0)
            return (j + 1, jnp.where(keep, mid, a), la, jnp.where(keep, b, mid), jnp.where(keep, Fb, Fm),
                    jnp.where(keep, lb, lab))  # fmt: skip

        return jax.lax.while_loop(cond, body, (0, *bracket))[1:]

    def refine(state):
        i, k, bracket, done, found, root, jump_a, jump_b, jumps = state
        active = ~done
        a, la, b, Fb, lb = shrink(bracket, active)
        jump = lb != la
        stop = active & (~jump | (Fb <= 0))  # a regular root, or a sign-changing jump
        root = jnp.where(stop, 0.5 * (a + b), root)
        jump_a, jump_b = jump_a.at[i].set(a), jump_b.at[i].set(b)
        jumps = jumps.at[i].set(active & jump)
        # crossing a jump: go on from just after it, in this cell while its end still fails
        kc = jnp.minimum(k, n_grid - 1)
        same = (label_end[kc] != lb) | (F_end[kc] <= 0)
        k_next = jnp.where(same, k, next_cell(k))
        after = (b, lb, cell_end[kc], F_end[kc], label_end[kc])
        bracket = jax.tree_util.tree_map(lambda x, y: jnp.where(same, x, y), after, start(k_next))
        exhausted = active & ~stop & (k_next >= n_grid)
        return i + 1, k_next, bracket, done | stop | exhausted, found | stop, root, jump_a, jump_b, jumps

    k0 = next_cell(-1)
    n = n_passes
    init = (0, k0, start(k0), (d == 0) | (k0 >= n_grid), d == 0, h0,
            jnp.zeros(n, dtype), jnp.zeros(n, dtype), jnp.zeros(n, bool))  # fmt: skip
    # passes while some member of a batch is not done
    _, _, _, _, found, root, jump_a, jump_b, jumps = jax.lax.while_loop(
        lambda state: (state[0] < n) & ~state[3], refine, init
    )
    return found, root, d, (hs, F, labels, jump_a, jump_b, jumps, dip_min, dip_open)


def _implicit(root, rate):
    """`root` with the implicit-function gradient of `rate(h)` (a closure over the parameters)."""
    root = jax.lax.stop_gradient(root)
    value, slope = jax.jvp(rate, (root,), (jnp.ones_like(root),))
    slope = jax.lax.stop_gradient(slope)
    # guarded divide: slope is nonzero at a simple or sliding root; the guard only keeps the
    # (zero-weight) gradient finite at a tangential root
    safe = jnp.where(slope == 0, 1.0, slope)
    return root - (value - jax.lax.stop_gradient(value)) / safe


def equilibrium_depth(
    amplitude, frequency, h0, params: Params, variant: str = "derived", smooth=None, n_grid: int = 256
):
    """The stable equilibrium depth reached from `h0` (m), and whether one exists before the
    surface/bottom. Returns (found, h_eq); h_eq is `nan` where not found. Differentiable.
    """
    found, root, _, _ = _root_from(amplitude, frequency, h0, params, variant, smooth, n_grid)
    return found, jnp.where(found, root, jnp.nan)


def _root_from(amplitude, frequency, h0, params, variant, smooth, n_grid):
    p = params

    # the search carries no gradient (its root gets the implicit one below; the quadrature solver
    # uses the scan for its node layout only), so reverse mode never traces its loops
    A_, f_, h0_, p_ = jax.lax.stop_gradient((amplitude, frequency, h0, p))

    def probe(h):
        return rate_and_code(h, A_, f_, p_, variant, smooth)

    sharp = is_sharp(smooth)
    found, root, d, scan = _first_stop(probe, h0_, p_.R, p_.H - p_.R, n_grid, _PASSES if sharp else 1)
    width = _IMPLICIT_WIDTH if sharp else smooth

    def rate_smooth(h):
        return depth_rate(h, amplitude, frequency, p, variant, width)

    # the implicit gradient is taken where a root exists; elsewhere h0 keeps it finite
    root = _implicit(jnp.where(found, root, h0), rate_smooth)
    return found, root, d, scan


def guarded_root(amplitude, frequency, h0, params, variant, smooth, n_grid):
    """`_root_from` behind a guard shared by both solvers. Non-finite inputs (a sampler's step
    into an overflowing tail) would reach diffrax's event root-finder, whose linear solve raises
    rather than returning NaN; such a point is solved with harmless stand-ins (double-`where`: no
    NaN reaches the gradient either) and the caller reports NaN depths with solver_ok False; so
    is one whose scan of dh/dt is not finite. Returns ((A, f, h0, params) to solve with, bad,
    (found, root, direction, scan))."""
    dtype = jnp.result_type(float)
    inputs = tuple(jnp.asarray(x, dtype) for x in (amplitude, frequency, h0))
    leaves = (*inputs, *jax.tree_util.tree_leaves(params))
    bad = ~jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves]))
    # the paper's values, with the caller's kind of v_c (any module) at 4.3 m/s in every leaf
    vc = jax.tree_util.tree_map(lambda x: jnp.full(jnp.shape(x), 4.3, dtype), params.vc)
    stand_in = (jnp.asarray(0.1, dtype), jnp.asarray(4.0, dtype), jnp.asarray(0.3, dtype),
                eqx.tree_at(lambda q: q.vc, Params.paper(), vc))  # fmt: skip

    def swap(flag, values):
        return jax.tree_util.tree_map(lambda x, y: jnp.where(flag, y, x), values, stand_in)

    values = swap(bad, (*inputs, params))
    found, root, d, scan = _root_from(*values, variant, smooth, n_grid)
    bad_scan = ~bad & ~jnp.all(jnp.isfinite(scan[1]))
    values = swap(bad_scan, values)
    bad = bad | bad_scan
    return values, bad, (found & ~bad, jnp.where(bad, values[2], root), jnp.where(bad, 1.0, d), scan)
