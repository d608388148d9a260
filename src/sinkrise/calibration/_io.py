"""Writing a fit: the posterior file (netCDF, atomic, never overwritten unasked) and the data
files' hashes recorded in its provenance."""

from __future__ import annotations

import hashlib
from pathlib import Path

import arviz as az

from .._atomic import atomic_path, refuse_overwrite

__all__ = ["save_idata", "file_sha256", "compact_fit", "COMPACT_GROUPS"]

# what a fit needs to be predicted from again and diagnosed: its draws with the provenance in
# their attrs, the sampler's statistics, and the run metadata
COMPACT_GROUPS = ("posterior", "sample_stats", "constant_data")


def file_sha256(path) -> str:
    h = hashlib.sha256()
    p = Path(path)
    files = sorted(p.rglob("*")) if p.is_dir() else [p]
    for f in files:
        if f.is_file():
            h.update(f.read_bytes())
    return h.hexdigest()


def save_idata(idata: az.InferenceData, path, force: bool = False) -> Path:
    """Write to netCDF atomically; refuses to overwrite unless `force`."""
    path = Path(path)
    refuse_overwrite(path, force)
    with atomic_path(path) as tmp:
        idata.to_netcdf(str(tmp), engine="h5netcdf")
    return path


def compact_fit(idata: az.InferenceData) -> az.InferenceData:
    """A fit without its posterior predictive, log-likelihood and observed data (`COMPACT_GROUPS`
    only): about 0.2 MB instead of 6 MB for the 12 DEM runs, small enough to keep in a repository.
    `predict_trajectories`, R-hat and the posterior tables work on it as on the full fit; LOO and
    LOO-PIT need the full one."""
    return az.InferenceData(**{g: getattr(idata, g) for g in COMPACT_GROUPS if g in idata.groups()})
