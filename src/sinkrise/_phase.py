"""The phase diagram over the amplitude-frequency plane (the paper's Figs. 2 and 3) as an
xarray Dataset."""

from __future__ import annotations

import numpy as np
import xarray as xr

from ._eom import regime
from ._params import Params
from ._simulate import af_grid, simulate_grid
from ._stroke import REGIMES
from ._trajectory import FATES

__all__ = ["phase_diagram", "DEFAULT_AMPLITUDES", "DEFAULT_FREQUENCIES"]

DEFAULT_AMPLITUDES = np.linspace(0.05, 0.25, 41)
DEFAULT_FREQUENCIES = np.linspace(1.0, 20.0, 39)


def phase_diagram(
    params: Params | None = None,
    variant: str = "derived",
    amplitudes=DEFAULT_AMPLITUDES,
    frequencies=DEFAULT_FREQUENCIES,
    h0: float = 0.5,
    t1: float = 60.0,
    smooth: float | None = None,
) -> xr.Dataset:
    """Initial vertical velocity, regime at h0 and fate over an (A, f) grid.

    **Returns:** an `xarray.Dataset` on coordinates `amplitude` (m) and `frequency` (Hz) with
    `initial_velocity` (m/s, positive = sinking), `fate` (index into the `fates` attribute),
    `event_time` (s, inf when none), `equilibrium_depth` (m, nan when none), `regime` (index into
    the `regimes` attribute) and the inputs as attributes.
    """
    params = Params.paper() if params is None else params
    A = np.asarray(amplitudes, float)
    f = np.asarray(frequencies, float)
    tr = simulate_grid(A, f, h0, params, variant=variant, smooth=smooth, t1=t1, n_save=2)
    AA, FF, shape = af_grid(A, f)
    reg = np.asarray(regime(h0, AA, FF, params, variant)).reshape(shape)
    dims = ("amplitude", "frequency")
    ds = xr.Dataset(
        {
            "initial_velocity": (dims, np.asarray(tr.initial_velocity), {"units": "m/s", "long_name": "dh/dt at h0 (positive = sinking)"}),
            "fate": (dims, np.asarray(tr.fate, dtype=np.int8), {"long_name": "fate index into attrs['fates']"}),
            "event_time": (dims, np.asarray(tr.event_time), {"units": "s"}),
            "equilibrium_depth": (dims, np.asarray(tr.equilibrium_depth), {"units": "m"}),
            "regime": (dims, reg.astype(np.int8), {"long_name": "regime at h0, index into attrs['regimes']"}),
            "solver_ok": (dims, np.asarray(tr.solver_ok, dtype=np.int8)),
        },
        coords={
            "amplitude": ("amplitude", A, {"units": "m"}),
            "frequency": ("frequency", f, {"units": "Hz"}),
        },
        attrs={
            "fates": ",".join(FATES),
            "regimes": ",".join(REGIMES),
            "variant": variant,
            "h0": h0,
            "t1": t1,
            "smooth": "none" if smooth is None else smooth,
            "params": repr(params),
        },
    )  # fmt: skip
    return ds
