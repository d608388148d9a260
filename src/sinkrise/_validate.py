"""Input checks at the API boundary: clear errors that name the parameter and its allowed range.

Checks run on concrete values only; inside `jit`/`grad`/numpyro tracing they are skipped (the
kernels are NaN-free on the valid domain, which these checks enforce at the entry points).
"""

from __future__ import annotations

import math

import jax
import numpy as np

from ._model import Model
from ._params import ParameterError, Params
from ._registry import MODEL_NAMES, MODELS

__all__ = ["check_range", "check_params", "check_inputs", "check_choice", "VARIANTS"]

# the built-in models' names; checks take every registered one (`sinkrise.MODELS`)
VARIANTS = MODEL_NAMES


def _concrete(value):
    if isinstance(value, jax.core.Tracer):
        return None
    return np.asarray(value, dtype=float)


def check_range(name: str, value, low: float, high: float, closed_high: bool = False, unit: str = "") -> None:
    """Raise `ParameterError` unless every element of `value` is finite and in (low, high)
    (or (low, high] with `closed_high`)."""
    arr = _concrete(value)
    if arr is None:
        return
    u = f" {unit}" if unit else ""
    interval = f"({low:g}, {high:g}{']' if closed_high else ')'}{u}"
    if arr.size == 0:
        raise ParameterError(f"`{name}` is empty; it must be a number in {interval}")
    if not np.all(np.isfinite(arr)) and not (high == math.inf and np.all(arr[~np.isfinite(arr)] == math.inf)):
        raise ParameterError(
            f"`{name}` must be finite and in {interval}, got {arr.ravel()[~np.isfinite(arr.ravel())][0]}"
        )
    upper_bad = arr > high if closed_high else arr >= high
    bad = (arr <= low) | upper_bad | ~np.isfinite(arr)
    if np.any(bad):
        raise ParameterError(f"`{name}` must be in {interval}, got {arr.ravel()[bad.ravel()][0]:g}")


def check_params(params: Params) -> None:
    """Validate every field of `params` (see `Params.checks`)."""
    if not isinstance(params, Params):
        raise ParameterError(f"`params` must be a sinkrise.Params, got {type(params).__name__}")
    for name, value, low, high, closed_high, unit in params.checks():
        check_range(name, value, low, high, closed_high=closed_high, unit=unit)
    if _concrete(params.H) is not None and _concrete(params.R) is not None:
        if np.any(_concrete(params.H) <= 2 * _concrete(params.R)):
            raise ParameterError(
                f"`H` must exceed 2 R = {2 * float(np.max(params.R)):g} m, got {float(np.min(params.H)):g}"
            )


def check_choice(name: str, value, allowed, error: type[Exception] = ParameterError) -> None:
    """Raise `error` naming `name` and the allowed values unless `value` is one of `allowed`:
    the one check behind every named option (variant, solver, sampler)."""
    if value not in tuple(allowed):
        raise error(f"`{name}` must be one of {', '.join(allowed)}; got {value!r}")


def check_variant(variant) -> None:
    """A registered model name, or a `Model` whose own parameters are in range."""
    if isinstance(variant, Model):
        for name, value, lo, hi, closed, unit in variant.checks():
            check_range(f"{variant.name}.{name}", value, lo, hi, closed_high=closed, unit=unit)
        return
    check_choice("variant", variant, tuple(MODELS))


def check_inputs(amplitude, frequency, h0, params: Params, variant: str, smooth=None) -> None:
    """Validate a simulation request: 0 < A < H m, f > 0 Hz, R < h0 < H - R, parameters, variant.

    The amplitude's bound is the bed depth H: the model's bed is described by its depth alone, and
    a stroke longer than the bed is deep leaves every set-up the theory and its DEM describe (the
    paper's and the lab's boxes are about as wide as they are deep)."""
    check_variant(variant)
    check_params(params)
    H = _concrete(params.H)
    try:
        check_range("amplitude", amplitude, 0.0, math.inf if H is None else float(np.min(H)), unit="m")
    except ParameterError as e:
        raise ParameterError(f"{e} (below the bed depth H)") from None
    check_range("frequency", frequency, 0.0, math.inf, unit="Hz")
    if h0 is not None:
        R, H = _concrete(params.R), _concrete(params.H)
        if R is not None and H is not None:
            check_range("h0", h0, float(np.max(R)), float(np.min(H - R)), unit="m")
    if smooth is not None:
        check_range("smooth", smooth, 0.0, math.inf)
