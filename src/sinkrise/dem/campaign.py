"""DEM campaigns: many runs from one spec, resumable, within a core budget.

A spec (JSON) names a preset, overrides, and the runs:

    {"preset": "lab", "overrides": {}, "duration": 8.0, "nprocs": 1, "chunk_time": 0.5,
     "runs": [{"A": 0.1, "f": 2}, {"A": 0.1, "f": 4, "duration": 4.0}]}

Every run shares one settled bed per (preset, overrides). Finished runs are recorded as
`records/<run_id>.npz` + `.json` (written atomically) and skipped when the campaign is run again;
an interrupted run resumes from its last restart chunk.

For more than one machine, submit `run_one` calls to an existing cluster engine instead, e.g.
with submitit on SLURM (`executor.map_array(run_one, ...)`) or `dask.distributed`
(`client.map(run_one, ...)`): each call is independent given the settled bed on a shared file
system. Only the local path is implemented and tested here.
"""

from __future__ import annotations

import concurrent.futures as cf
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from .._atomic import atomic_path, write_text
from . import presets, runner

__all__ = ["load_spec", "run_id", "run_one", "run_campaign", "read_records"]


def load_spec(path: str | os.PathLike) -> dict:
    """Read and validate a campaign spec (see module docstring)."""
    try:
        spec = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise ValueError(f"campaign spec {path}: file not found") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"campaign spec {path}: invalid JSON ({e})") from None
    if not isinstance(spec, dict) or not isinstance(spec.get("runs"), list) or not spec["runs"]:
        raise ValueError(f"campaign spec {path}: needs a non-empty list `runs`")
    presets.preset(spec.get("preset", "lab"), **spec.get("overrides", {}))  # validates
    for i, r in enumerate(spec["runs"]):
        for key in ("A", "f"):
            if not isinstance(r.get(key), (int, float)) or not r[key] > 0:
                raise ValueError(f"campaign spec {path}: runs[{i}].{key} must be a number > 0")
    return spec


def run_id(cfg: presets.DEMConfig, amplitude: float, frequency: float) -> str:
    return f"{cfg.name}-A{amplitude:.3f}-f{frequency:g}"


def _save_record(records: Path, rid: str, result: runner.DEMRun) -> None:
    with atomic_path(records / f"{rid}.npz") as tmp:
        np.savez_compressed(tmp, **result.series)
    meta = dict(result.meta, run_id=rid, end=result.end)
    write_text(records / f"{rid}.json", json.dumps(meta, indent=1))


def read_records(records: str | os.PathLike) -> list[tuple[dict, dict[str, np.ndarray]]]:
    """All finished runs of a campaign: (metadata, series) pairs sorted by run id."""
    out = []
    for meta_file in sorted(Path(records).glob("*.json")):
        meta = json.loads(meta_file.read_text())
        with np.load(meta_file.with_suffix(".npz")) as z:
            out.append((meta, {k: z[k] for k in z.files}))
    return out


def run_one(cfg, bed, amplitude, frequency, duration, workdir, nprocs=1, chunk_time=0.5, progress=None):
    """One run of a campaign (the unit to hand to a cluster engine)."""
    return runner.run(
        cfg, amplitude, frequency, duration, workdir, bed=bed, nprocs=nprocs, chunk_time=chunk_time,
        progress=progress,
    )  # fmt: skip


def run_campaign(spec_path, workdir, cores: int = 2, log=sys.stderr, on_record=None, records=None) -> list[str]:
    """Run every unfinished run of the spec in `workdir`, at most `cores` LIGGGHTS processes at
    once. Returns the ids of all finished runs. `records` (default `workdir/records`) is where
    finished runs are kept; point it into the repository to keep them with the data.
    `on_record(records_dir)` is called after each run (e.g. to rebuild the dataset files)."""
    spec = load_spec(spec_path)
    cfg = presets.preset(spec.get("preset", "lab"), **spec.get("overrides", {}))
    work = Path(workdir)
    records = work / "records" if records is None else Path(records)
    nprocs = int(spec.get("nprocs", 1))
    if nprocs < 1 or nprocs > max(1, cores):
        raise ValueError(f"campaign `nprocs` must be in [1, cores={cores}], got {nprocs}")
    todo = []
    for r in spec["runs"]:
        rid = run_id(cfg, r["A"], r["f"])
        if not (records / f"{rid}.json").exists():
            todo.append((rid, r))
    total = len(spec["runs"])
    print(f"campaign {spec_path}: {total - len(todo)}/{total} runs done, {len(todo)} to go", file=log, flush=True)
    if not todo:  # a finished campaign needs no bed: do not pour and settle one again
        return sorted(p.stem for p in records.glob("*.json"))
    bed = runner.settle(cfg, work / "bed")

    def job(item):
        rid, r = item
        t0 = time.perf_counter()
        duration = float(r.get("duration", spec.get("duration", 8.0)))

        def progress(t, tmax):
            print(
                f"  {rid}: {t:.2f}/{tmax:g} s simulated ({time.perf_counter() - t0:.0f} s wall)", file=log, flush=True
            )

        result = run_one(
            cfg, bed, r["A"], r["f"], duration, work / "runs" / rid, nprocs=nprocs,
            chunk_time=float(spec.get("chunk_time", 0.5)), progress=progress,
        )  # fmt: skip
        _save_record(records, rid, result)
        print(f"finished {rid}: {result.end} after {result.series['t'][-1]:.2f} s", file=log, flush=True)
        return rid

    workers = max(1, cores // nprocs)
    with cf.ThreadPoolExecutor(max_workers=workers) as pool:
        for fut in cf.as_completed([pool.submit(job, item) for item in todo]):
            fut.result()
            if on_record is not None:
                on_record(records)
    return sorted(p.stem for p in records.glob("*.json"))
