"""The diffrax solver: Tsit5 with terminating events for the surface, the bottom and the
equilibrium that the stop search (`sinkrise._stop`) located, the integrator of record.

The equilibrium event fires when h comes within `eq_tol` of the located depth; the state is held
there from then on, so the solver never steps across a sliding equilibrium's switch. Trajectory
values are differentiated through the solver (`RecursiveCheckpointAdjoint`), event times through
diffrax's event root-finding, the equilibrium depth by the implicit function theorem (`_stop`).
"""

from __future__ import annotations

import diffrax
import jax
import jax.numpy as jnp
import optimistix as optx

from ._eom import depth_rate
from ._params import Params
from ._solution import BOTTOM, EQUILIBRIUM, MOVING, SURFACE, Trajectory, finished
from ._stop import guarded_root

__all__ = ["trajectory_diffrax"]


def trajectory_diffrax(amplitude, frequency, h0, params: Params, variant, smooth, t1, n_save, save_times,
                       rtol: float, atol: float, eq_tol: float, max_steps: int, n_grid: int,
                       checkpoints: int | None) -> Trajectory:  # fmt: skip
    """h(t) of Eq. EoM from h(0) = `h0` by Tsit5 with events; arguments as `sinkrise.trajectory`
    (the options of `SolverOptions` that apply to it)."""
    dtype = jnp.result_type(float)
    (amplitude, frequency, h0, p), bad, (found, h_eq, d, _) = guarded_root(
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
    return finished(ts, h_out, fate, event_time, found, h_eq, v0, ok, sol.stats["num_accepted_steps"], bad)
