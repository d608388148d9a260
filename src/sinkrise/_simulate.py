"""User-facing simulation entry points: validated, jit-compiled, and batched over (A, f) grids."""

from __future__ import annotations

import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._options import SolverOptions
from ._params import Params
from ._trajectory import Trajectory, trajectory
from ._validate import check_inputs, check_range

__all__ = ["simulate", "simulate_grid", "enable_x64", "require_x64"]


def enable_x64() -> None:
    """Switch JAX to float64 (`jax.config.update("jax_enable_x64", True)`).

    sinkrise never flips this global setting on import; the CLI and the inference scripts call
    this, and notebook users should call it before creating arrays.
    """
    jax.config.update("jax_enable_x64", True)


def require_x64() -> None:
    """Warn once when float64 is disabled: the solver tolerances and root finding assume it."""
    if not jax.config.jax_enable_x64:
        warnings.warn(
            "sinkrise solves the EoM in float64 but JAX is in float32 mode; call "
            "sinkrise.enable_x64() (or jax.config.update('jax_enable_x64', True)) first.",
            UserWarning,
            stacklevel=3,
        )


# equinox's filter_jit: arrays are traced, everything else (the options, a model's Python-float
# fields) is static; a model with array fields (the hybrid's weights) is traced too
@eqx.filter_jit
def _solve(amplitude, frequency, h0, params, **options) -> Trajectory:
    return trajectory(amplitude, frequency, h0, params, **options)


@eqx.filter_jit
def _solve_batch(amplitude, frequency, h0, params, **options) -> Trajectory:
    def one(a, f, h):
        return trajectory(a, f, h, params, **options)

    return jax.vmap(one)(amplitude, frequency, h0)


def _as_array_params(params: Params) -> Params:
    # Python floats would be baked into the compiled code; arrays keep one compilation.
    return jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype=float), params)


def trajectory_batch(amplitudes, frequencies, h0s, params: Params, **options) -> Trajectory:
    """`trajectory` at every (A_i, f_i, h0_i) of three 1-d arrays, in one compiled, vmapped solve
    (the core of `simulate_grid`), with no input validation: for inner loops, gradients and
    benchmarks that have checked their inputs. Keyword options as `trajectory` (static: each
    new combination compiles once); leading axis of every field = point."""
    return _solve_batch(jnp.asarray(amplitudes, float), jnp.asarray(frequencies, float), jnp.asarray(h0s, float),
                        _as_array_params(params), **options)  # fmt: skip


def af_grid(amplitudes, frequencies):
    """The (A, f) plane as flat point arrays: (A (n_A n_f,), f (n_A n_f,), shape (n_A, n_f)), A
    varying slowest (`indexing="ij"`), so `x.reshape(shape)` puts amplitude on axis 0. The one
    grid behind the phase diagram, `simulate_grid`, the PPC maps and the sensitivity maps."""
    A = np.atleast_1d(np.asarray(amplitudes, float))
    f = np.atleast_1d(np.asarray(frequencies, float))
    AA, FF = np.meshgrid(A, f, indexing="ij")
    return AA.ravel(), FF.ravel(), AA.shape


def simulate(
    amplitude: float,
    frequency: float,
    h0: float,
    params: Params | None = None,
    variant: str = "derived",
    smooth: float | None = None,
    t1: float = 30.0,
    n_save: int = 301,
    **options,
) -> Trajectory:
    """Simulate one trajectory h(t) of Eq. EoM, validating the inputs first.

    **Arguments:** as `sinkrise.trajectory`; `params` defaults to `Params.paper()`. The solver's
    options are `options` (a `SolverOptions`) or any of its fields by name (`solver`, `rtol`, ...).

    **Returns:** a `Trajectory`.

    **Raises:** `ParameterError` naming the parameter and its allowed range.
    """
    params, opts = _prepare(amplitude, frequency, h0, params, variant, smooth, t1, n_save, options)
    a, f, h = (jnp.asarray(x, float) for x in (amplitude, frequency, h0))
    return _solve(a, f, h, params, **opts)


def _prepare(amplitude, frequency, h0, params, variant, smooth, t1, n_save, options):
    """Validate a request and return (array params, solver options) for the jitted kernels."""
    params = Params.paper() if params is None else params
    check_inputs(amplitude, frequency, h0, params, variant, smooth)
    check_range("t1", t1, 0.0, np.inf, unit="s")
    require_x64()
    opts = SolverOptions.of(options.pop("options", None), **options)  # validated; an unknown name is refused
    opts = dict(variant=variant, smooth=smooth, t1=float(t1), n_save=int(n_save), options=opts)
    return _as_array_params(params), opts


def simulate_grid(
    amplitudes,
    frequencies,
    h0: float,
    params: Params | None = None,
    variant: str = "derived",
    smooth: float | None = None,
    t1: float = 30.0,
    n_save: int = 301,
    **options,
) -> Trajectory:
    """Simulate every (A, f) pair of the outer product `amplitudes` x `frequencies` from `h0`.

    One vmapped solve (the solver of the options, diffrax by default). Fields of the returned `Trajectory` have leading shape
    (len(amplitudes), len(frequencies)).
    """
    A = np.atleast_1d(np.asarray(amplitudes, float))
    f = np.atleast_1d(np.asarray(frequencies, float))
    params, opts = _prepare(A, f, h0, params, variant, smooth, t1, n_save, options)
    AA, FF, shape = af_grid(A, f)
    out = _solve_batch(jnp.asarray(AA), jnp.asarray(FF), jnp.full(AA.size, float(h0)), params, **opts)
    return jax.tree_util.tree_map(lambda x: x.reshape(shape + x.shape[1:]), out)
