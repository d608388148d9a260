"""The result of a trajectory solve, shared by every solver: `Trajectory`, the fates and the
report of a rejected point.

A trajectory ends at its fate: the surface (h <= R), the bottom (h >= H - R), a stable
equilibrium, or still moving at the last save time (`FATES`, indices `SURFACE`, `BOTTOM`,
`EQUILIBRIUM`, `MOVING`).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

__all__ = ["FATES", "SURFACE", "BOTTOM", "EQUILIBRIUM", "MOVING", "Trajectory", "rejected", "finished"]

FATES = ("surface", "bottom", "equilibrium", "moving")
SURFACE, BOTTOM, EQUILIBRIUM, MOVING = range(4)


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


def rejected(tr: Trajectory, bad) -> Trajectory:
    """`tr` with a guarded point (`sinkrise._stop.guarded_root`) reported as one: NaN depths, event time and
    initial velocity, solver_ok False."""
    nan = lambda x: jnp.where(bad, jnp.nan, x)  # noqa: E731
    return eqx.tree_at(lambda r: (r.h, r.event_time, r.initial_velocity, r.solver_ok), tr,
                       (nan(tr.h), nan(tr.event_time), nan(tr.initial_velocity), tr.solver_ok & ~bad))  # fmt: skip


def finished(t, h, fate, event_time, found, h_eq, initial_velocity, solver_ok, num_steps, bad) -> Trajectory:
    """A solver's `Trajectory`: the equilibrium depth where `found` (NaN elsewhere), and a point the
    stop search guarded (`bad`) reported as rejected."""
    tr = Trajectory(
        t=t,
        h=h,
        fate=fate,
        event_time=event_time,
        equilibrium_depth=jnp.where(found, h_eq, jnp.nan),
        has_equilibrium=found,
        initial_velocity=initial_velocity,
        solver_ok=solver_ok,
        num_steps=num_steps,
    )
    return rejected(tr, bad)
