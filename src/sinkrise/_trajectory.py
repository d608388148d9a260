"""Trajectories h(t) of the depth EoM with diffrax, their fates and equilibrium depths.

The EoM is autonomous and one-dimensional, so h(t) is monotone: from h0 it moves in the direction
of sign(dh/dt(h0)) until the first zero crossing of dh/dt in that direction (a stable equilibrium
as seen from h0), or until it reaches the surface (h <= R) or the bottom (h >= H - R).

Sliding equilibria. With sharp regime switches, dh/dt changes sign *discontinuously* at some
switch depths (e.g. A = 0.1 m, f = 6 Hz: sinking just above h = 0.494 m, rising just below).
A plain adaptive solver then chatters across the switch forever. sinkrise handles this
deliberately: it first locates the equilibrium directly (a scan of sign(dh/dt) from h0 towards the
boundary, then bisection, which converges to a root or to a sign-changing jump alike), and then
integrates with a terminating `diffrax.Event` that fires when h comes within `eq_tol` of it; the
state is held at the equilibrium depth from then on. The solver never steps across the switch.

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

from ._eom import _is_sharp, depth_rate, jump_code
from ._params import Params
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


# bisection halvings (a scan cell of up to ~1 cm to below float64 spacing) and golden-section steps
_HALVINGS, _GOLDEN = 50, 12


def _bisect(pred, a, b, n):
    """Bisection in `n` halvings; invariant: pred(a) is True and pred(b) is False."""

    def body(_, ab):
        a, b = ab
        mid = 0.5 * (a + b)
        keep = pred(mid)
        return jnp.where(keep, mid, a), jnp.where(keep, b, mid)

    return jax.lax.fori_loop(0, n, body, (a, b))


def _golden_min(fn, a, b, n):
    """Golden-section search for a minimum of `fn` on [a, b] (either order) in `n` steps; returns
    the midpoint of the last bracket."""
    inv_phi = (math.sqrt(5.0) - 1.0) / 2.0

    def body(_, ab):
        a, b = ab
        c, e = b - inv_phi * (b - a), a + inv_phi * (b - a)
        left = fn(c) < fn(e)
        return jnp.where(left, a, c), jnp.where(left, e, b)

    a, b = jax.lax.fori_loop(0, n, body, (a, b))
    return 0.5 * (a + b)


def _first_stop(rate, code, h0, lo, hi, n_grid: int, n_candidates: int = 4, has_jumps: bool = True):
    """Where a trajectory from h0 stops: the first zero crossing of `rate` in the direction of
    sign(rate(h0)), before lo/hi, whether at a regular root or at a jump of `rate` that changes
    its sign (a sliding equilibrium).

    `code(h)` labels the smooth pieces of `rate` (see `jump_code`). The scan evaluates both on
    `n_grid` points from h0 to the boundary; the first `n_candidates` intervals that contain a
    sign change or a jump are examined in order: a jump is located by bisection on the label,
    then the sign of `rate` just before and just after it decides between a regular root before
    it (bisected), a sliding equilibrium at it, or a regular root after it (bisected). A pair of
    regular roots closer than the scan spacing |hi - lo| / n_grid leaves no sign change between
    scan points; it shows as a dip of d * rate on the scan, so the two cells around the first dip
    are searched (golden section) and, where d * rate reaches zero there, the first root is
    bisected (smooth paper variant, A = 0.076 m, f = 4.90 Hz). A cell holding two jumps (labels
    a, c, b) is checked for a root before the second one (sharp paper variant, A = 0.158 m,
    f = 1.49 Hz). Of all roots found, the first along the path is taken; the trajectory's own
    sign-change event remains the backstop for what this misses.

    With `has_jumps=False` (the smooth model: `code` is constant) the first sign change is always
    a regular root, so one candidate and no jump bisection are needed.

    Returns (found, root, direction, scan): `scan` = (depths, d * rate, labels) at the scan's
    n_grid + 1 points from h0 towards the boundary, then the brackets (a, b) of the jumps located
    in the candidate cells and whether each is one, reused by the quadrature solver.
    """
    f0 = rate(h0)
    d = jnp.sign(f0)
    end = jnp.where(d > 0, hi, lo)
    frac = jnp.arange(0, n_grid + 1, dtype=jnp.result_type(h0, float)) / n_grid
    hs = h0 + (end - h0) * frac
    F = d * jax.vmap(rate)(hs)
    labels = jax.vmap(code)(hs)
    flagged = (F[1:] <= 0) | (labels[1:] != labels[:-1])
    (cand,) = jnp.nonzero(flagged, size=n_candidates, fill_value=n_grid)

    def positive(h):
        return d * rate(h) > 0

    def examine(k):
        # one candidate cell [hs[k], hs[k + 1]]; the candidates are examined side by side (vmap)
        valid = k < n_grid
        kk = jnp.minimum(k, n_grid - 1)
        a, b = hs[kk], hs[kk + 1]
        label_a = labels[kk]
        changed = labels[kk + 1] != label_a
        if has_jumps:
            sa, sb = _bisect(lambda h: code(h) == label_a, a, b, _HALVINGS)
        else:
            sa, sb = b, b
        sa, sb = jnp.where(changed, sa, b), jnp.where(changed, sb, b)
        pre = ~positive(sa)
        slide = ~pre & changed & ~positive(sb)
        # after the jump: a root where d * rate is <= 0 at the cell's end, or before a second jump
        # inside the cell (labels a, c, b), where d * rate is <= 0 just before it
        end_bad = F[kk + 1] <= 0
        if has_jumps:
            label_c = code(sb)
            second = changed & (label_c != labels[kk + 1])
            ta, _ = _bisect(lambda h: code(h) == label_c, sb, b, _HALVINGS)
            before_second = second & ~positive(ta)
            post = ~pre & ~slide & (end_bad | before_second)
            b_post = jnp.where(before_second, ta, b)
        else:
            post = ~pre & ~slide & end_bad
            b_post = b
        ra, rb = _bisect(positive, jnp.where(pre, a, sb), jnp.where(pre, sa, b_post), _HALVINGS)
        here = jnp.where(slide, 0.5 * (sa + sb), 0.5 * (ra + rb))
        return valid & (pre | slide | post), here, sa, sb, valid & changed

    hits, roots, jump_a, jump_b, jumps = jax.vmap(examine)(cand)

    # dips of d * rate on the scan (falling into a scan point, then rising or changing sign): a
    # pair of roots inside one scan cell touches zero there without a sign change between points
    dip = (F[1:-1] > 0) & (F[1:-1] < F[:-2]) & ((F[1:-1] <= F[2:]) | (F[2:] <= 0))
    k_dip = jnp.nonzero(dip, size=1, fill_value=n_grid)[0][0] + 1

    def dip_side(lo, hi):  # lo has d * rate > 0
        h_min = _golden_min(lambda h: d * rate(h), lo, hi, _GOLDEN)
        ra, rb = _bisect(positive, lo, h_min, _HALVINGS)
        return (k_dip < n_grid) & ~positive(h_min), 0.5 * (ra + rb)

    kk = jnp.clip(k_dip, 1, n_grid - 1)
    # the left cell's root comes first along the path, so it is listed first
    dip_hit, dip_root = jax.vmap(dip_side)(jnp.stack([hs[kk - 1], hs[kk]]), jnp.stack([hs[kk], hs[kk + 1]]))
    hits, roots = jnp.concatenate([hits, dip_hit]), jnp.concatenate([roots, dip_root])
    dist = jnp.where(hits, d * (roots - h0), jnp.inf)
    best = jnp.argmin(dist)
    found = (d == 0) | hits[best]
    root = jnp.where(d == 0, h0, jnp.where(hits[best], roots[best], h0))
    return found, root, d, (hs, F, labels, jump_a, jump_b, jumps)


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

    def rate(h):
        return depth_rate(h, amplitude, frequency, p, variant, smooth)

    def code(h):
        return jump_code(h, amplitude, frequency, p, variant, smooth)

    sharp = _is_sharp(smooth)
    found, root, d, scan = _first_stop(rate, code, h0, p.R, p.H - p.R, n_grid, 4 if sharp else 1, has_jumps=sharp)
    width = _IMPLICIT_WIDTH if _is_sharp(smooth) else smooth

    def rate_smooth(h):
        return depth_rate(h, amplitude, frequency, p, variant, width)

    # the implicit gradient is taken where a root exists; elsewhere h0 keeps it finite
    root = _implicit(jnp.where(found, root, h0), rate_smooth)
    return found, root, d, scan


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
      depth at each save time (`solver="quadrature"` only; 0 keeps the monotone Hermite
      interpolant, accurate to ~1e-4 m, which the calibration likelihood uses).

    **Returns:** a `Trajectory`. Pure JAX: vmap over any of the numeric arguments for grids
    (see `simulate_grid`), `jax.grad` through `h`, `event_time` and `equilibrium_depth`.
    """
    if solver == "quadrature":
        from ._quadrature import trajectory_quadrature

        del rtol, atol, max_steps, checkpoints  # time stepping only
        return trajectory_quadrature(amplitude, frequency, h0, params, variant, smooth, t1=t1, n_save=n_save,
                                     eq_tol=eq_tol, n_grid=n_grid, save_times=save_times, n_nodes=n_nodes,
                                     n_newton=n_newton)  # fmt: skip
    check_choice("solver", solver, SOLVERS, ValueError)
    p = params
    dtype = jnp.result_type(float)
    amplitude, frequency, h0 = (jnp.asarray(x, dtype) for x in (amplitude, frequency, h0))

    def rate(h):
        return depth_rate(h, amplitude, frequency, p, variant, smooth)

    found, h_eq, d, _ = _root_from(amplitude, frequency, h0, p, variant, smooth, n_grid)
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
    return Trajectory(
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
