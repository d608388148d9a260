"""Writing a fit: the posterior file (netCDF, atomic, never overwritten unasked), the data
files' hashes recorded in its provenance, and whether a saved fit can stand for a new one
(`reuse_mismatch`, what the scripts' `--reuse` asks)."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import arviz as az

from .._atomic import atomic_path, refuse_overwrite
from ._meta import UNRECORDED_SOLVER, UNRECORDED_SWITCH, runs_of

__all__ = ["save_idata", "file_sha256", "compact_fit", "COMPACT_GROUPS", "reuse_mismatch", "reusable_fit",
           "FIT_ENGINE", "ENGINES"]  # fmt: skip

# The fitting engine's version, recorded in every fit (`fit_engine`). It is raised when a change to
# the MAP, the samplers or the likelihood moves fits of the same settings to other posterior regions,
# so that a fit made before it does not stand for one made today (`reuse_mismatch`), unless a caller
# allows stale fits explicitly. A fit that records none was made by engine 1.
ENGINES = {1: "Adam-only MAP", 2: "the L-BFGS-polished MAP"}
FIT_ENGINE = max(ENGINES)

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


# settings a saved fit may exceed and still stand for the asked one (longer chains, more MAP
# starts); those that do not change the posterior are not compared; every other one must be equal
_AT_LEAST = ("chains", "warmup", "draws", "map_steps", "map_starts")
_NOT_COMPARED = ("progress", "ppc_draws")
# what a fit made before a setting was recorded used: the A/B switch and the solver (`_meta`)
# and SMC's random walk
_UNRECORDED = {"switch": UNRECORDED_SWITCH, "solver": UNRECORDED_SOLVER, "smc_kernel": "rw"}


def reuse_mismatch(idata: az.InferenceData, settings, run_ids=None, data_files=(),
                   allow_stale: bool = False) -> str | None:  # fmt: skip
    """Why the saved fit `idata` cannot stand for a fit of `run_ids` (None: not compared) of
    `data_files` with `settings` (a `FitSettings`), or None when it can: every recorded setting
    that shapes the posterior equal to the asked one, the chains, warmup, draws and MAP starts at
    least as many, the same runs, and data files with the same content (SHA-256) as those the fit
    read. A setting the fit does not record counts as the value the code used before it was
    recorded (`_UNRECORDED`), or as a difference where there was none. The solver's own options
    (`SOLVER_SETTINGS`: its panels, scan and window, recorded as `solver_settings`) are not
    compared: they are its discretisation, each change of which was measured to move the
    likelihood's depths by about 1e-4 m at most (`SOLVER_SETTINGS`' comment; benchmarks/log.md,
    the solver entries), so a fit made before one still stands for the fit asked
    (docs/dem-prediction.md lists each reused fit's). A fit made by an earlier fitting engine
    (`FIT_ENGINE`) is a difference unless `allow_stale`."""
    attrs = idata.posterior.attrs
    try:
        saved = json.loads(attrs["sampler"])
    except (KeyError, TypeError, ValueError):
        return "it records no sampler settings"
    saved.setdefault("switch", attrs.get("smooth_switch", _UNRECORDED["switch"]))
    for name in ("solver", "smc_kernel"):
        saved.setdefault(name, _UNRECORDED[name])
    why = []
    engine = int(attrs.get("fit_engine", 1))
    if engine != FIT_ENGINE and not allow_stale:
        why.append(f"made by fit engine {engine} ({ENGINES.get(engine, 'unknown')}), today's is {FIT_ENGINE} "
                   f"({ENGINES[FIT_ENGINE]}): a stale fit")  # fmt: skip
    for name, want in dataclasses.asdict(settings).items():
        if name in _NOT_COMPARED:
            continue
        if name not in saved:
            why.append(f"{name} not recorded (asked {want})")
        elif name in _AT_LEAST:
            if saved[name] < want:
                why.append(f"{name} {saved[name]} < {want} asked")
        elif saved[name] != want:
            why.append(f"{name} {saved[name]!r}, asked {want!r}")
    if run_ids is not None:
        fitted = sorted(r["run_id"] for r in runs_of(idata))
        if fitted != sorted(run_ids):
            why.append(f"runs {', '.join(fitted) or 'none'}, asked {', '.join(sorted(run_ids))}")
    if data_files:
        try:
            read = sorted(json.loads(attrs["data_sha256"]).values())
        except (KeyError, TypeError, ValueError):
            read = None
        if read != sorted(file_sha256(f) for f in data_files):
            why.append("its data files differ from " + ", ".join(str(f) for f in data_files))
    return "; ".join(why) or None


def reusable_fit(path, settings, run_ids=None, data_files=(), force: bool = False,
                 allow_stale: bool = False) -> az.InferenceData | None:  # fmt: skip
    """The fit saved at `path` when it stands for the asked one (`reuse_mismatch`), None when
    there is none or, with `force`, when it was made otherwise (the caller refits and replaces it).
    Without `force` such a fit raises FileExistsError naming the difference: what `--reuse` reads
    is never a fit of other settings, and no result file is overwritten unasked."""
    path = Path(path)
    if not path.exists():
        return None
    idata = az.from_netcdf(path)
    why = reuse_mismatch(idata, settings, run_ids, data_files, allow_stale)
    if why is None:
        return idata
    if force:
        return None
    raise FileExistsError(f"{path} was made otherwise than asked ({why}): not reused; --force refits and "
                          "replaces it, or choose another --out")  # fmt: skip
