"""Run metadata of a fit, stored in InferenceData's `constant_data` group as arrays with dims
and units, so that any arviz or xarray user can read what was fitted:

- per run (dim `run`, coordinate = run id): `A` (m), `f` (Hz), `h0` (m), `R` (m), `rho_m`
  (kg/m^3), `H` (m);
- per observation (dims `run`, `obs`, padded to the longest run): `t` (s), `sigma` (m, the data's
  own depth standard deviation, 0 where none was given), `mask` (1 = observed, 0 = padding);
- the fixed parameters of the fit, `base_R` (m), `base_rho_m` (kg/m^3), `base_rho_b` (kg/m^3),
  `base_H` (m), `base_g` (m/s^2), `base_eta` (1).

Files written before this group existed carry the same facts as JSON attributes (`runs_meta`,
`obs_times`, `mask`, `base_params`); the readers accept both."""

from __future__ import annotations

import dataclasses
import json

import arviz as az
import numpy as np
import xarray as xr

from .._params import FIELD_UNITS, Params
from .._registry import resolve_model
from ..data import RUN_FIELDS

# the A/B switch of a fit that records none (`smooth_switch`): fits made before the switch was a choice
UNRECORDED_SWITCH = "clipped"
# the likelihood's solver of a fit that records none: diffrax, the only one before the quadrature
UNRECORDED_SOLVER = "diffrax"

__all__ = ["RUN_UNITS", "BASE_UNITS", "constant_data", "runs_of", "observation_times", "base_from", "is_posterior",
           "fitted_model"]  # fmt: skip

RUN_UNITS = {k: RUN_FIELDS[k][0] for k in ("A", "f", "h0", "R", "rho_m", "H")}  # as in the data format
BASE_UNITS = {k: FIELD_UNITS[k] for k in ("R", "rho_m", "rho_b", "H", "g", "eta")}  # fixed in every fit


def constant_data(base: Params, batch=None, run_ids=()) -> xr.Dataset:
    """The `constant_data` group of a fit: the fixed parameters `base` and, for a fit to
    trajectories, the runs of `batch` (a `_model.Batch`) labelled by `run_ids`."""
    data = {f"base_{k}": ((), float(getattr(base, k)), {"units": u}) for k, u in BASE_UNITS.items()}
    coords = {}
    if batch is not None:
        data |= {k: ("run", np.asarray(getattr(batch, k), float), {"units": u}) for k, u in RUN_UNITS.items()}
        data |= {
            "t": (("run", "obs"), np.asarray(batch.t, float), {"units": "s"}),
            "sigma": (("run", "obs"), np.asarray(batch.sigma, float),
                      {"units": "m", "long_name": "the data's own depth sd (0: none given)"}),
            "mask": (("run", "obs"), np.asarray(batch.mask).astype(np.int8),
                     {"long_name": "1 = observed, 0 = padding to the longest run"}),
        }  # fmt: skip
        coords["run"] = np.asarray(list(run_ids), dtype=str)
    return xr.Dataset(data, coords=coords)


def _cd(idata: az.InferenceData):
    return idata.constant_data if "constant_data" in idata.groups() else None


def runs_of(idata: az.InferenceData) -> list[dict]:
    """[{"run_id", "A", "f", "h0", "R", "rho_m", "H"}] of the fitted runs (empty for a claims fit)."""
    cd = _cd(idata)
    if cd is not None and "run" in cd.dims:
        ids = [str(x) for x in cd["run"].values]
        return [{"run_id": rid, **{k: float(cd[k].values[i]) for k in RUN_UNITS}} for i, rid in enumerate(ids)]
    return json.loads(idata.posterior.attrs.get("runs_meta", "[]"))


def observation_times(idata: az.InferenceData) -> tuple[np.ndarray, np.ndarray]:
    """(t (run, obs) s, mask (run, obs) bool) of the fitted runs."""
    cd = _cd(idata)
    if cd is not None and "t" in cd:
        return np.asarray(cd["t"].values, float), np.asarray(cd["mask"].values).astype(bool)
    at = idata.posterior.attrs
    return np.array(json.loads(at["obs_times"]), float), np.array(json.loads(at["mask"]), bool)


def fitted_model(idata: az.InferenceData) -> tuple:
    """(model, smooth width or None, likelihood name) recorded by the fit. The model is the
    registered `Model` of the recorded name with the fit's `switch` (`Model`): `"clipped"` for a
    fit that does not record one (made before the switch was a choice), so that every
    fit is predicted with the model it was fitted with."""
    at = idata.posterior.attrs
    sm = at.get("smooth", "none")
    model = dataclasses.replace(
        resolve_model(at.get("variant", "derived")), switch=at.get("smooth_switch", UNRECORDED_SWITCH)
    )
    return model, (None if sm == "none" else float(sm)), at.get("likelihood", "iid")


def base_from(idata: az.InferenceData) -> Params:
    """The fixed parameters of the fit (`Params.paper()` with the recorded fields)."""
    cd = _cd(idata)
    if cd is not None and "base_R" in cd:
        return Params.paper(**{k: float(cd[f"base_{k}"].values) for k in BASE_UNITS})
    return Params.paper(**json.loads(idata.posterior.attrs.get("base_params", "{}")))


def is_posterior(idata: az.InferenceData) -> bool:
    """Whether `idata` is a sinkrise fit (it records its fixed parameters)."""
    cd = _cd(idata)
    return (cd is not None and "base_R" in cd) or "runs_meta" in idata.posterior.attrs
