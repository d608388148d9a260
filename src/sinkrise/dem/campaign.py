"""DEM campaigns: many runs from one spec, resumable, within a core budget.

A spec (JSON) names a preset, overrides, and the runs:

    {"preset": "lab", "overrides": {}, "duration": 8.0, "nprocs": 1, "chunk_time": 0.5,
     "runs": [{"A": 0.1, "f": 2}, {"A": 0.1, "f": 4, "duration": 4.0}]}

Every run shares one settled bed per (preset, overrides). Finished runs are recorded as
`records/<run_id>.npz` + `.json` (written atomically) and skipped when the campaign is run again;
an interrupted run resumes from its last restart chunk.

Engines (`sinkrise.dem.engine`): serially in this process (`client=None`, a thread pool of
`cores // nprocs`), or one Dask task per run on any `distributed.Client` (a LocalCluster, a running
scheduler, a SLURM/PBS cluster through dask-jobqueue). Each run holds a lock
(`records/<run_id>.lock`) while it runs, so two campaigns pointed at the same records never run
the same run at once; a task that dies (worker killed, node lost) is resubmitted (`retries`) and
continues from its last restart chunk; finished runs are never redone. A run that still fails
leaves `records/<run_id>.failed` with the reason (`sinkrise dem status`).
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
from .engine import RunLock, RunLocked, worker_identity

__all__ = ["load_spec", "run_id", "run_one", "run_campaign", "read_records", "campaign_status", "CampaignFailed"]


class CampaignFailed(RuntimeError):
    """Some runs of a campaign failed (reasons in `records/<run_id>.failed`) or were skipped
    because another campaign holds them; the others finished."""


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
    """`<preset>-A<A>-f<f>`, with `-s<seed>` after the preset's name when the bed is poured from
    another seed than the preset's (a replicate of the same (A, f) in another grain packing)."""
    base = presets.PRESETS.get(cfg.name)
    seed = f"-s{cfg.seed}" if base is not None and cfg.seed != base.seed else ""
    return f"{cfg.name}{seed}-A{amplitude:.3f}-f{frequency:g}"


def _save_record(records: Path, rid: str, result: runner.DEMRun, made_by: dict | None = None) -> None:
    with atomic_path(records / f"{rid}.npz") as tmp:
        np.savez_compressed(tmp, **result.series)
    meta = dict(result.meta, run_id=rid, end=result.end, **({"made_by": made_by} if made_by else {}))
    write_text(records / f"{rid}.json", json.dumps(meta, indent=1))
    (records / f"{rid}.failed").unlink(missing_ok=True)


def campaign_task(cfg, bed, rid, amplitude, frequency, duration, workdir, records, nprocs=1, chunk_time=0.5,
                  log=None) -> str:  # fmt: skip
    """One run of a campaign as a self-contained task (what a Dask worker executes): take the
    run's lock, run or resume it, write its record (naming the host and worker), release the lock."""
    records = Path(records)
    if (records / f"{rid}.json").exists():
        return rid  # finished meanwhile (another campaign): never redone
    lock = RunLock(records, rid)
    with lock:
        t0 = time.perf_counter()

        def progress(t, tmax):
            lock.beat()
            if log is not None:
                print(f"  {rid}: {t:.2f}/{tmax:g} s simulated ({time.perf_counter() - t0:.0f} s wall)", file=log,
                      flush=True)  # fmt: skip

        result = run_one(cfg, bed, amplitude, frequency, duration, workdir, nprocs=nprocs, chunk_time=chunk_time,
                         progress=progress)  # fmt: skip
        _save_record(records, rid, result, made_by=worker_identity())
    return rid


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


def run_campaign(spec_path, workdir, cores: int = 2, log=sys.stderr, on_record=None, records=None, client=None,
                 retries: int = 3, progress_bar: bool = False) -> list[str]:  # fmt: skip
    """Run every unfinished run of the spec in `workdir`, at most `cores` LIGGGHTS processes at
    once (serially) or one task per run on the Dask `client`. Returns the ids of all finished
    runs. `records` (default `workdir/records`) is where finished runs are kept; point it into
    the repository to keep them with the data. `on_record(records_dir)` is called after each run
    (e.g. to rebuild the dataset files). `workdir` must be on a file system every worker sees."""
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

    chunk = float(spec.get("chunk_time", 0.5))

    def args_of(item):
        rid, r = item
        duration = float(r.get("duration", spec.get("duration", 8.0)))
        return (cfg, bed, rid, r["A"], r["f"], duration, str(work / "runs" / rid), str(records), nprocs, chunk)

    failures = {}
    if client is None:

        def job(item):
            rid = campaign_task(*args_of(item), log=log)
            print(f"finished {rid}", file=log, flush=True)
            return rid

        workers = max(1, cores // nprocs)
        with cf.ThreadPoolExecutor(max_workers=workers) as pool:
            futures = {pool.submit(job, item): item[0] for item in todo}
            for fut in cf.as_completed(futures):
                _settle(fut, futures[fut], records, failures, log, on_record)
    else:
        from distributed import as_completed

        print(f"Dask dashboard: {client.dashboard_link}", file=log, flush=True)
        futures = {client.submit(campaign_task, *args_of(item), key=f"dem-{item[0]}", retries=retries, pure=False):
                   item[0] for item in todo}  # fmt: skip
        bar = _bar(len(futures), progress_bar)
        for fut in as_completed(list(futures)):
            _settle(fut, futures[fut], records, failures, log, on_record)
            bar.update(1)
        bar.close()
    if failures:
        raise CampaignFailed(
            f"{len(failures)} run(s) not finished: " + "; ".join(f"{k}: {v}" for k, v in failures.items())
        )
    return sorted(p.stem for p in records.glob("*.json"))


def _bar(total, enabled):
    from tqdm.auto import tqdm

    return tqdm(total=total, desc="DEM runs", unit="run", disable=not enabled)


def _settle(fut, rid, records, failures, log, on_record):
    """Collect one finished task: a failure is recorded in `records/<rid>.failed` with its reason."""
    try:
        fut.result()
    except RunLocked as e:  # another campaign runs it: not a failure of the run
        failures[rid] = f"skipped ({e})"
        print(f"skipped {rid}: {e}", file=log, flush=True)
        return
    except Exception as e:  # noqa: BLE001 -- every failure is reported, not raised mid-campaign
        reason = f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}"
        failures[rid] = reason
        write_text(records / f"{rid}.failed", reason + "\n")
        print(f"failed {rid}: {reason}", file=log, flush=True)
        return
    if on_record is not None:
        on_record(records)


def campaign_status(records, spec_path=None) -> dict:
    """{"done": [...], "running": [(run id, holder)], "failed": [(run id, reason)], "pending": [...]}
    of a campaign's records folder (pending only when the spec is given)."""
    records = Path(records)
    done = sorted(p.stem for p in records.glob("*.json"))
    running = []
    for p in sorted(records.glob("*.lock")):
        lock = RunLock(records, p.stem)
        info = lock.holder() or {}
        if p.stem not in done:
            running.append((p.stem, dict(info, stale=lock.is_stale(info) if info else True)))
    failed = [(p.stem, p.read_text().strip()) for p in sorted(records.glob("*.failed")) if p.stem not in done]
    pending = []
    if spec_path is not None:
        spec = load_spec(spec_path)
        cfg = presets.preset(spec.get("preset", "lab"), **spec.get("overrides", {}))
        busy = set(done) | {k for k, _ in running} | {k for k, _ in failed}
        pending = [rid for rid in (run_id(cfg, r["A"], r["f"]) for r in spec["runs"]) if rid not in busy]
    return {"done": done, "running": running, "failed": failed, "pending": pending}
