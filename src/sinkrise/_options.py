"""`SolverOptions`: every option of the trajectory solvers in one object, validated once, and
used alike by `trajectory`, `simulate`, the grids, calibration and the CLI."""

from __future__ import annotations

import dataclasses
import math

from ._params import ParameterError
from ._validate import check_choice, check_range

__all__ = ["SolverOptions", "SOLVERS"]

SOLVERS = ("diffrax", "quadrature")


def _integer(name: str, value, low: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int | float) or value != int(value) or value < low:
        raise ParameterError(f"`{name}` must be an integer >= {low}, got {value!r}")


@dataclasses.dataclass(frozen=True)
class SolverOptions:
    """How a trajectory is solved (hashable: static in compiled programs).

    **Fields:**

    - `solver`: `"diffrax"` (the integrator of record: Tsit5 with events, `sinkrise._diffrax`) or
      `"quadrature"` (h(t) as the inverse of t(h) = integral of dh / (dh/dt), `sinkrise._quadrature`).
    - `eq_tol`: distance to the equilibrium depth at which it counts as reached, m.
    - `n_grid`: points of the sign scan that locates the equilibrium (`sinkrise._stop`).
    - diffrax only: `rtol`, `atol` (step-size control, atol in m); `max_steps` (the step limit:
      `solver_ok` is False when it is hit); `checkpoints` of diffrax's
      `RecursiveCheckpointAdjoint` for reverse-mode gradients (None: diffrax's default for
      `max_steps`; at least the number of steps taken means no recomputation, at the cost of memory).
    - quadrature only: `n_nodes` (panels), `n_newton` (Newton corrections of the interpolated depth
      at each save time, on each panel's polynomial of dt/du; 0 keeps the monotone Hermite
      interpolant, which the calibration likelihood uses), `adjoint` (the reverse-mode gradient
      from the exact sensitivities of t(h), True, or through the discretisation, False), `window`
      (the panels over the part of the path the save times can reach, True, or over the whole
      path to its stop, False).
    """

    solver: str = "diffrax"
    rtol: float = 1e-8
    atol: float = 1e-10
    eq_tol: float = 1e-4
    max_steps: int = 4096
    n_grid: int = 256
    checkpoints: int | None = None
    n_nodes: int = 64
    n_newton: int = 1
    adjoint: bool = True
    window: bool = True

    def __post_init__(self):
        check_choice("solver", self.solver, SOLVERS)
        for name in ("rtol", "atol", "eq_tol"):
            check_range(name, getattr(self, name), 0.0, math.inf, unit="m" if name != "rtol" else "")
        _integer("max_steps", self.max_steps, 1)
        _integer("n_grid", self.n_grid, 2)
        if self.checkpoints is not None:
            _integer("checkpoints", self.checkpoints, 1)
        _integer("n_nodes", self.n_nodes, 1)
        _integer("n_newton", self.n_newton, 0)
        for name in ("adjoint", "window"):
            if not isinstance(getattr(self, name), bool):
                raise ParameterError(f"`{name}` must be True or False, got {getattr(self, name)!r}")

    @classmethod
    def of(cls, options: SolverOptions | None = None, **changes) -> SolverOptions:
        """`options` (default: the defaults) with the fields in `changes` replaced; an unknown
        name is a `TypeError` that lists the allowed ones."""
        names = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(changes) - set(names))
        if unknown:
            raise TypeError(f"unknown solver option(s) {unknown}; allowed: {sorted(names)}")
        return dataclasses.replace(options or cls(), **changes)

    def diffrax_options(self) -> dict:
        return {k: getattr(self, k) for k in ("rtol", "atol", "eq_tol", "max_steps", "n_grid", "checkpoints")}

    def quadrature_options(self) -> dict:
        return {k: getattr(self, k) for k in ("eq_tol", "n_grid", "n_nodes", "n_newton", "adjoint", "window")}
