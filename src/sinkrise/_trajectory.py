"""Trajectories h(t) of the depth EoM with diffrax, their fates and equilibrium depths.

The EoM is autonomous and one-dimensional, so h(t) is monotone: from h0 it moves in the direction
of sign(dh/dt(h0)) until the first zero crossing of dh/dt in that direction (a stable equilibrium
as seen from h0), or until it reaches the surface (h <= R) or the bottom (h >= H - R).

Sliding equilibria. With sharp regime switches, dh/dt changes sign *discontinuously* at some
switch depths (e.g. A = 0.1 m, f = 6 Hz: sinking just above h = 0.494 m, rising just below).
A plain adaptive solver then chatters across the switch forever. sinkrise handles this
deliberately: it first locates the equilibrium directly (a scan of sign(dh/dt) from h0 towards the
boundary, then bisection to 1e-12 m, which converges to a root or to a sign-changing jump alike),
and then integrates with a terminating `diffrax.Event` that fires when h comes within `eq_tol` of
it; the state is held at the equilibrium depth from then on. The solver never steps across the switch.

Gradients. The equilibrium depth carries the implicit-function gradient
d h*/d theta = -(d f/d theta)/(d f/d h) of the smoothed right-hand side at h*: exact for the
smooth model and for regular roots, and the w -> 0 limit (the gradient of the switch location)
for a sliding equilibrium of the sharp model. Trajectory values are differentiated through the
solver (`RecursiveCheckpointAdjoint`), event times through diffrax's event root-finding.

Precision: solves and root finding need float64; enable it with
`jax.config.update("jax_enable_x64", True)` (the CLI and inference entry points do).
"""

from __future__ import annotations

import math

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import optimistix as optx

from ._eom import depth_rate, rate_and_code
from ._params import Params
from ._stroke import is_sharp
from ._validate import check_choice

__all__ = ["FATES", "SOLVERS", "Trajectory", "trajectory", "equilibrium_depth"]

FATES = ("surface", "bottom", "equilibrium", "moving")
SOLVERS = ("diffrax", "quadrature")
SURFACE, BOTTOM, EQUILIBRIUM, MOVING = range(4)

# Width used only for the implicit gradient of a root of the sharp model (see module docstring).
_IMPLICIT_WIDTH = 1e-8


class Trajectory(eqx.Module):
    """The result of `trajectory` and `simulate` (batched along leading axes when vmapped).

    - `t`: save times, s. `h`: depth at `t`, m (held at the boundary or equilibrium after the event).
    - `fate`: index into `FATES` (`surface`, `bottom`, `equilibrium`, `moving` when t1 came first).
    - `event_time`: time the surface, bottom or equilibrium was reached, s (`inf` when none).
    - `equilibrium_depth`: the stable root of dh/dt reached from h0, m (`nan` when the AO reaches a
      boundary instead); located directly, whether or not t1 was long enough to get there.
    - `has_equilibrium`: whether such a root exists.
    - `initial_velocity`: dh/dt at h0, m/s (positive = sinking).
    - `solver_ok`: the ODE solve succeeded (did not run out of steps).
    - `num_steps`: accepted solver steps.
    """

    t: jax.Array
    h: jax.Array
    fate: jax.Array
    event_time: jax.Array
    equilibrium_depth: jax.Array
    has_equilibrium: jax.Array
    initial_velocity: jax.Array
    solver_ok: jax.Array
    num_steps: jax.Array

    @property
    def fate_name(self) -> str:
        """Fate as a string (unbatched results only)."""
        return FATES[int(self.fate)]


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
       superlinear bracketing method: ITP steps on regular roots were tried (benchmarks/README.md,
       session 39) and changed the likelihood's and the grid's times by less than 10 %, either
       way; bisection is also what locates a jump. Without a label change that is a regular root;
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


def _guarded_root(amplitude, frequency, h0, params, variant, smooth, n_grid):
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


def _rejected(tr: Trajectory, bad) -> Trajectory:
    """`tr` with a guarded point (`_guarded_root`) reported as one: NaN depths, event time and
    initial velocity, solver_ok False."""
    nan = lambda x: jnp.where(bad, jnp.nan, x)  # noqa: E731
    return eqx.tree_at(lambda r: (r.h, r.event_time, r.initial_velocity, r.solver_ok), tr,
                       (nan(tr.h), nan(tr.event_time), nan(tr.initial_velocity), tr.solver_ok & ~bad))  # fmt: skip


def trajectory(
    amplitude,
    frequency,
    h0,
    params: Params,
    variant: str = "derived",
    smooth=None,
    t1: float = 30.0,
    n_save: int = 301,
    rtol: float = 1e-8,
    atol: float = 1e-10,
    eq_tol: float = 1e-4,
    max_steps: int = 4096,
    n_grid: int = 256,
    save_times=None,
    checkpoints: int | None = None,
    solver: str = "diffrax",
    n_nodes: int = 64,
    n_newton: int = 1,
    adjoint: bool = True,
    window: bool = True,
) -> Trajectory:
    """Integrate dh/dt (Eq. EoM) from h(0) = `h0` to `t1` or the first event.

    **Arguments:**

    - `amplitude`, `frequency`: A (m) and f (Hz) of x = A sin(2 pi f t).
    - `h0`: initial depth, m, with R < h0 < H - R.
    - `params`, `variant`, `smooth`: as for `depth_rate`.
    - `t1`: end time, s. `n_save`: number of equally spaced save times on [0, t1].
    - `rtol`, `atol`: step-size control of the Tsit5 solver (atol in m).
    - `eq_tol`: distance to the equilibrium depth at which it counts as reached, m.
    - `max_steps`: solver step limit (`solver_ok` is False when it is hit).
    - `n_grid`: points of the sign scan that locates the equilibrium.
    - `checkpoints`: checkpoints of diffrax's `RecursiveCheckpointAdjoint` for reverse-mode
      gradients (None: diffrax's default for `max_steps`; at least the number of steps taken
      means no recomputation, at the cost of memory).
    - `save_times`: optional non-decreasing array of save times (s) starting at >= 0; replaces
      `t1`/`n_save` (t1 becomes its last element). Used to evaluate the model at observed times.
    - `solver`: `"diffrax"` (the integrator of record: Tsit5 with events) or `"quadrature"`
      (h(t) as the inverse of t(h) = integral of dh / (dh/dt), `sinkrise._quadrature`; `rtol`,
      `atol`, `max_steps` and `checkpoints` do not apply to it).
    - `n_nodes`, `n_newton`: quadrature panels, and Newton corrections of the interpolated
      depth at each save time, on each panel's polynomial of dt/du, with new evaluations of
      dh/dt at four save times only (`solver="quadrature"` only; 0 keeps the monotone Hermite
      interpolant, which the calibration likelihood uses: within 1.4e-5 m of a tight diffrax
      solve at its fits' posterior draws with the window, 8.9e-5 m without; `calibration.SOLVER_SETTINGS`).
    - `adjoint`: the quadrature's reverse-mode gradient from the exact sensitivities of
      t(h) (True, one pass through dh/dt at its points) or through its discretisation (False);
      `solver="quadrature"` only (`sinkrise._quadrature`).
    - `window`: the quadrature's panels over the part of the path the save times can reach, few
      past it (True), or spread over the whole path to its stop (False); `solver="quadrature"`
      only (`sinkrise._quadrature`).

    **Returns:** a `Trajectory`. Pure JAX: vmap over any of the numeric arguments for grids
    (see `simulate_grid`), `jax.grad` through `h`, `event_time` and `equilibrium_depth`.
    """
    if solver == "quadrature":
        from ._quadrature import trajectory_quadrature

        del rtol, atol, max_steps, checkpoints  # time stepping only
        return trajectory_quadrature(amplitude, frequency, h0, params, variant, smooth, t1=t1, n_save=n_save,
                                     eq_tol=eq_tol, n_grid=n_grid, save_times=save_times, n_nodes=n_nodes,
                                     n_newton=n_newton, adjoint=adjoint, window=window)  # fmt: skip
    check_choice("solver", solver, SOLVERS, ValueError)
    dtype = jnp.result_type(float)
    (amplitude, frequency, h0, p), bad, (found, h_eq, d, _) = _guarded_root(
        amplitude, frequency, h0, params, variant, smooth, n_grid
    )

    def rate(h):
        return depth_rate(h, amplitude, frequency, p, variant, smooth)

    v0 = rate(h0)
    at_eq0 = found & (jnp.abs(h0 - h_eq) <= eq_tol)
    # the equilibrium event fires eq_tol before h_eq; without a root it can never fire
    target = jnp.where(found, jax.lax.stop_gradient(h_eq), jnp.where(d > 0, p.H, 0.0) + d)

    def vector_field(t, y, args):
        del t, args  # autonomous
        return jnp.where(at_eq0, 0.0, rate(y))

    def hit_surface(t, y, args, **kwargs):
        return y - p.R

    def hit_bottom(t, y, args, **kwargs):
        return (p.H - p.R) - y

    def hit_equilibrium(t, y, args, **kwargs):
        return d * (target - y) - eq_tol

    def stalled(t, y, args, **kwargs):
        # backstop for an equilibrium the scan missed: the velocity has changed sign
        return d * rate(y) <= 0

    event = diffrax.Event(
        [hit_surface, hit_bottom, hit_equilibrium, stalled], root_finder=optx.Newton(rtol=1e-10, atol=1e-12)
    )
    if save_times is None:
        ts = jnp.linspace(0.0, t1, n_save, dtype=dtype)
    else:
        ts = jnp.asarray(save_times, dtype)
        t1 = ts[-1]
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(vector_field),
        diffrax.Tsit5(),
        t0=0.0,
        t1=t1,
        dt0=None,
        y0=h0,
        saveat=diffrax.SaveAt(ts=ts, t1=True),
        stepsize_controller=diffrax.PIDController(rtol=rtol, atol=atol),
        event=event,
        max_steps=max_steps,
        adjoint=diffrax.RecursiveCheckpointAdjoint(checkpoints=checkpoints),
        throw=False,
    )
    # With a terminating event diffrax compacts the output: the save times before the event,
    # then the t1 slot holding the event, then inf padding.
    finite = jnp.isfinite(sol.ts)
    last = jnp.sum(finite) - 1
    t_end = sol.ts[last]
    y_end = sol.ys[last]
    m_surface, m_bottom, m_eq, m_stall = sol.event_mask
    # a stall means the scan missed the root the trajectory found: report where it stopped
    h_eq = jnp.where(m_stall & ~m_eq, y_end, h_eq)
    found = found | m_stall
    fate = jnp.where(
        at_eq0 | m_eq | m_stall, EQUILIBRIUM, jnp.where(m_surface, SURFACE, jnp.where(m_bottom, BOTTOM, MOVING))
    )
    has_event = fate != MOVING
    event_time = jnp.where(at_eq0, 0.0, jnp.where(has_event, t_end, jnp.inf))
    hold = jnp.where(fate == EQUILIBRIUM, h_eq, y_end)
    before = (ts < t_end) | ~has_event
    h_out = jnp.where(before, sol.ys[:-1], hold)
    ok = (sol.result == diffrax.RESULTS.successful) | (sol.result == diffrax.RESULTS.event_occurred)
    tr = Trajectory(
        t=ts,
        h=h_out,
        fate=fate,
        event_time=event_time,
        equilibrium_depth=jnp.where(found, h_eq, jnp.nan),
        has_equilibrium=found,
        initial_velocity=v0,
        solver_ok=ok,
        num_steps=sol.stats["num_accepted_steps"],
    )
    return _rejected(tr, bad)
