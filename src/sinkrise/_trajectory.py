"""`trajectory`: h(t) of the depth EoM by the solver its options name, diffrax or quadrature.

Both solvers stand on the same ground: the stop search (`sinkrise._stop`: where the trajectory
stops, the equilibrium depth with its implicit gradient) and the result (`sinkrise._solution`:
`Trajectory`, the fates). `sinkrise._diffrax` integrates in time with events; `sinkrise._quadrature`
integrates t(h) = integral of dh / (dh/dt) and inverts it. Their options are one `SolverOptions`.

Precision: solves and root finding need float64; enable it with
`jax.config.update("jax_enable_x64", True)` (the CLI and inference entry points do).
"""

from __future__ import annotations

from ._diffrax import trajectory_diffrax
from ._options import SOLVERS, SolverOptions
from ._params import Params
from ._quadrature import trajectory_quadrature
from ._solution import FATES, Trajectory
from ._stop import equilibrium_depth

__all__ = ["FATES", "SOLVERS", "SolverOptions", "Trajectory", "trajectory", "equilibrium_depth"]


def trajectory(
    amplitude,
    frequency,
    h0,
    params: Params,
    variant: str = "derived",
    smooth=None,
    t1: float = 30.0,
    n_save: int = 301,
    save_times=None,
    options: SolverOptions | None = None,
    **option_changes,
) -> Trajectory:
    """Integrate dh/dt (Eq. EoM) from h(0) = `h0` to `t1` or the first event.

    **Arguments:**

    - `amplitude`, `frequency`: A (m) and f (Hz) of x = A sin(2 pi f t).
    - `h0`: initial depth, m, with R < h0 < H - R.
    - `params`, `variant`, `smooth`: as for `depth_rate`.
    - `t1`: end time, s. `n_save`: number of equally spaced save times on [0, t1].
    - `save_times`: optional non-decreasing array of save times (s) starting at >= 0; replaces
      `t1`/`n_save` (t1 becomes its last element). Used to evaluate the model at observed times.
    - `options`: a `SolverOptions` (default: its defaults, the diffrax solver); any of its fields
      may also be given by name (`solver="quadrature"`, `rtol=1e-10`, ...), replacing `options`'.

    **Returns:** a `Trajectory`. Pure JAX: vmap over any of the numeric arguments for grids
    (see `simulate_grid`), `jax.grad` through `h`, `event_time` and `equilibrium_depth`.
    """
    opts = SolverOptions.of(options, **option_changes)
    if opts.solver == "quadrature":
        return trajectory_quadrature(amplitude, frequency, h0, params, variant, smooth, t1=t1, n_save=n_save,
                                     save_times=save_times, **opts.quadrature_options())  # fmt: skip
    return trajectory_diffrax(amplitude, frequency, h0, params, variant, smooth, t1, n_save, save_times,
                              **opts.diffrax_options())  # fmt: skip
