"""Where independent tasks run: serially in this process, or on a Dask cluster.

`connect(scheduler, cluster, config)` returns a `distributed.Client` (or None for `"none"`):
`"local"` starts a `LocalCluster` sized to the machine (single-threaded worker processes), an
address (`tcp://host:8786`) connects to a running scheduler, and `cluster="slurm"`/`"pbs"` starts
one through dask-jobqueue from a TOML config file (docs/dem.md, "Cluster"). `fan_out(func, items,
client)` maps a function over items on it, in order, with a progress bar. DEM campaigns
(`sinkrise.dem.campaign`) and fit fan-outs (`inference/predict_dem.py`) both run on it.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["EngineError", "CLUSTER_KINDS", "SCHEDULER_HELP", "connect", "fan_out"]

CLUSTER_KINDS = ("slurm", "pbs")
SCHEDULER_HELP = ("local (default: a Dask LocalCluster sized to the machine), none (serial, in this process), or "
                  "the address of a running Dask scheduler (tcp://host:8786)")  # fmt: skip


class EngineError(ValueError):
    """The execution engine cannot be reached or set up (one line, names what is wrong)."""


def _cluster_from_config(kind: str, config: str | os.PathLike | None):
    if kind not in CLUSTER_KINDS:
        raise EngineError(f"`--cluster` must be one of {', '.join(CLUSTER_KINDS)}; got {kind!r}")
    if config is None:
        raise EngineError(f"`--cluster {kind}` needs `--cluster-config FILE` (a TOML file; docs/dem.md, Cluster)")
    path = Path(config)
    if not path.exists():
        raise EngineError(f"cluster config {path}: file not found")
    import tomllib

    try:
        cfg = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise EngineError(f"cluster config {path}: invalid TOML ({e})") from None
    need = ("queue", "cores", "memory", "walltime")
    missing = [k for k in need if k not in cfg]
    if missing:
        raise EngineError(f"cluster config {path}: missing {', '.join(missing)} (needs {', '.join(need)})")
    import dask_jobqueue

    cls = dask_jobqueue.SLURMCluster if kind == "slurm" else dask_jobqueue.PBSCluster
    cores, ranks = int(cfg["cores"]), int(cfg.get("ranks_per_run", 1))
    if ranks < 1 or cores < ranks:
        raise EngineError(f"cluster config {path}: `ranks_per_run` must be in [1, cores = {cores}], got {ranks}")
    slots = cores // ranks  # DEM runs at once per job: one single-threaded worker process each
    cluster = cls(queue=cfg["queue"], cores=slots, processes=slots, job_cpu=cores, memory=str(cfg["memory"]),
                  walltime=str(cfg["walltime"]), job_script_prologue=list(cfg.get("prologue", [])),
                  job_extra_directives=list(cfg.get("extra", [])))  # fmt: skip
    cluster.scale(jobs=int(cfg.get("jobs", 1)))
    return cluster


def connect(scheduler: str = "local", cluster: str | None = None, config=None, n_workers: int | None = None):
    """(client, close) for `scheduler` (`"none"`: (None, no-op)). See the module docstring."""
    if cluster is not None:
        cl = _cluster_from_config(cluster, config)
        from distributed import Client

        client = Client(cl)
        return client, lambda: (client.close(), cl.close())
    if scheduler == "none":
        return None, lambda: None
    from distributed import Client, LocalCluster

    if scheduler == "local":
        n = max(1, int(n_workers or os.cpu_count() or 1))
        cl = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0")
        client = Client(cl)
        return client, lambda: (client.close(), cl.close())
    try:
        client = Client(scheduler, timeout="5s")
    except (OSError, TimeoutError) as e:
        raise EngineError(f"cannot reach the Dask scheduler at {scheduler} ({type(e).__name__}: {e})") from None
    return client, client.close


def fan_out(func, items, client=None, progress: bool = True, desc: str = "tasks", retries: int = 1,
            on_done=None) -> list:  # fmt: skip
    """[func(item) for item in items], serially (`client=None`) or as one Dask task per item on
    `client` (resubmitted `retries` times if its worker dies), in the order of `items`, with a
    progress bar over finished tasks. `on_done(index, result)` is called as each task finishes
    (in completion order on a cluster), e.g. to save results as they come."""
    from tqdm.auto import tqdm

    items = list(items)
    bar = tqdm(total=len(items), desc=desc, unit="task", disable=not progress)
    try:
        if client is None:
            out = []
            for i, item in enumerate(items):
                out.append(func(item))
                if on_done is not None:
                    on_done(i, out[-1])
                bar.update(1)
            return out
        from distributed import as_completed

        futures = [client.submit(func, item, pure=False, retries=retries) for item in items]
        index = {f.key: i for i, f in enumerate(futures)}
        for fut in as_completed(futures):
            if on_done is not None:
                on_done(index[fut.key], fut.result())
            bar.update(1)
        return client.gather(futures)
    finally:
        bar.close()
