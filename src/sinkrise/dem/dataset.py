"""Package finished DEM runs into shipped files.

- `<name>-ao.nc`: the full-rate (1 kHz) AO series of every run (t, x, y, z, vx, vy, vz, fx, fy, fz,
  depth) with its metadata and provenance; no grain data.
- `<name>-trajectories.nc`: the depth trajectories in the sinkrise trajectory format
  (`sinkrise.data`), downsampled by averaging over `window` s, with σ the standard error of the
  window mean plus the sub-grain floor (the AO's depth is only defined to a fraction of a grain).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from .. import data
from .._atomic import atomic_path
from .campaign import read_records
from .parse import AO_COLUMNS

__all__ = ["build_dataset", "downsample", "trajectory_run"]


def downsample(t, h, window: float, floor: float):
    """Window means of h over consecutive `window`-s bins of t, with standard errors + `floor`."""
    edges = np.arange(0.0, t[-1] + window, window)
    idx = np.digitize(t, edges) - 1
    out_t, out_h, out_s = [0.0], [float(h[0])], [floor]
    for k in range(idx.max() + 1):
        sel = idx == k
        if sel.sum() < 2:
            continue
        out_t.append(float(t[sel].mean()))
        out_h.append(float(h[sel].mean()))
        out_s.append(float(h[sel].std(ddof=1) / np.sqrt(sel.sum())) + floor)
    return np.array(out_t), np.array(out_h), np.array(out_s)


def trajectory_run(meta: dict, series: dict, window: float = 0.05, floor: float = 1e-3) -> data.Run:
    """One DEM run (its metadata as recorded by the campaign, and its AO series) as a `data.Run`
    of window-mean depths; the provenance keeps the simulator, deck hash, seeds and wall time."""
    keys = ("preset", "liggghts_version", "deck_hash", "seed", "wall_time_s", "nprocs", "n_grains",
            "duration_requested", "end", "config")  # fmt: skip
    prov = {k: meta[k] for k in keys if k in meta}
    t, h, sig = downsample(series["t"], series["depth"], window, floor)
    t[0], h[0] = 0.0, float(meta["h0"])  # the settled initial depth
    return data.Run(
        run_id=meta["run_id"], A=meta["A"], f=meta["f"], h0=meta["h0"], R=meta["R"], rho_m=meta["rho_m"], mu=meta["mu"],
        H=meta["H"], source="dem", provenance=json.dumps(prov), t=t, h=h, sigma=sig,
    )  # fmt: skip


def build_dataset(records: str | os.PathLike, out_dir: str | os.PathLike, name: str = "lab", window: float = 0.05,
                  floor: float = 1e-3) -> tuple[Path, Path]:  # fmt: skip
    """Write `<name>-ao.nc` and `<name>-trajectories.nc` into `out_dir` from campaign records."""
    import xarray as xr

    recs = read_records(records)
    if not recs:
        raise ValueError(f"{records}: no finished runs")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    runs = []
    series_sets = []
    for meta, s in recs:
        runs.append(trajectory_run(meta, s, window, floor))
        rid = meta["run_id"]
        series_sets.append((rid, meta, s))
    traj = data.TrajectorySet(runs, {"source": "LIGGGHTS DEM campaign", "window_s": window, "sigma_floor_m": floor})
    traj_path = data.save(traj, out / f"{name}-trajectories.nc", overwrite=True)
    ao_path = out / f"{name}-ao.nc"
    units = ("s", "m", "m", "m", "m/s", "m/s", "m/s", "N", "N", "N", "m")
    names = (*AO_COLUMNS, "depth")
    run_index = np.concatenate([np.full(len(sr["t"]), k) for k, (_, _, sr) in enumerate(series_sets)])
    merged = xr.Dataset(
        {c: ("sample", np.concatenate([sr[c] for _, _, sr in series_sets]), {"units": u}) for c, u in zip(names, units)}
        | {"run": ("sample", run_index)},
        coords={"run_id": ("run_index", np.array([rid for rid, _, _ in series_sets], dtype=str))},
        attrs={"meta": json.dumps({rid: m for rid, m, _ in series_sets}),
               "description": "AO series at the DEM output rate; `run` indexes `run_id`; fz includes gravity"},
    )  # fmt: skip
    enc = {v: {"compression": "gzip", "compression_opts": 4} for v in merged.data_vars}
    with atomic_path(ao_path) as tmp:
        merged.to_netcdf(tmp, engine="h5netcdf", encoding=enc)
    return traj_path, ao_path
