"""Writing a fit: the posterior file (netCDF, atomic, never overwritten unasked) and the data
files' hashes recorded in its provenance."""

from __future__ import annotations

import hashlib
from pathlib import Path

import arviz as az

from .._atomic import atomic_path, refuse_overwrite

__all__ = ["save_idata", "file_sha256"]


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
