"""The locks that keep two campaigns off the same run, and who made a record. Where runs
execute is `sinkrise.engine` (`connect`, re-exported here): serially, on a Dask LocalCluster of
`cores // nprocs` workers, a running scheduler, or a SLURM/PBS cluster.

- `RunLock`: a run's lock file `records/<run_id>.lock` (host, pid, heartbeat). Taking it fails
  with a clear message while another live process holds it; a lock whose process is gone (same
  host) or whose heartbeat is older than `stale_after` s (another host) is taken over, which is
  how a task resubmitted after its worker died continues the run.

A run's restart chunks and records stay the source of truth (`runner.run` resumes from the last
chunk), so a task that dies is simply run again.
"""

from __future__ import annotations

import json
import os
import socket
import time
from pathlib import Path

from ..engine import CLUSTER_KINDS, EngineError, connect

__all__ = ["EngineError", "RunLocked", "RunLock", "connect", "CLUSTER_KINDS", "worker_identity"]


class RunLocked(RuntimeError):
    """Another live campaign holds this run's lock."""


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class RunLock:
    """The lock file of one run (see the module docstring). Use as a context manager; `beat()`
    refreshes the heartbeat (call it after every chunk)."""

    def __init__(self, records: str | os.PathLike, run_id: str, stale_after: float = 6 * 3600.0):
        self.path = Path(records) / f"{run_id}.lock"
        self.run_id = run_id
        self.stale_after = float(stale_after)

    def _mine(self) -> dict:
        return {"host": socket.gethostname(), "pid": os.getpid(), "started": time.time(), "heartbeat": time.time()}

    def holder(self) -> dict | None:
        try:
            return json.loads(self.path.read_text())
        except (FileNotFoundError, json.JSONDecodeError):
            return None

    def is_stale(self, info: dict) -> bool:
        if info.get("host") == socket.gethostname() and not _pid_alive(int(info.get("pid", -1))):
            return True
        return time.time() - float(info.get("heartbeat", 0.0)) > self.stale_after

    def acquire(self) -> RunLock:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        mine = json.dumps(self._mine())
        try:
            fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            info = self.holder() or {}
            if info and not self.is_stale(info):
                raise RunLocked(
                    f"run {self.run_id} is being run by {info.get('host')} pid {info.get('pid')} (lock {self.path}, "
                    f"heartbeat {time.time() - float(info.get('heartbeat', 0)):.0f} s ago); if that campaign is gone, "
                    "delete the lock file"
                ) from None
            tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}")
            tmp.write_text(mine)
            os.replace(tmp, self.path)  # a stale lock: take it over
            return self
        with os.fdopen(fd, "w") as fh:
            fh.write(mine)
        return self

    def beat(self) -> None:
        info = self.holder()
        if info and info.get("pid") == os.getpid() and info.get("host") == socket.gethostname():
            info["heartbeat"] = time.time()
            tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}")
            tmp.write_text(json.dumps(info))
            os.replace(tmp, self.path)

    def release(self) -> None:
        info = self.holder()
        if info and info.get("pid") == os.getpid() and info.get("host") == socket.gethostname():
            self.path.unlink(missing_ok=True)

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()
        return False


def worker_identity() -> dict:
    """Host, process and (inside a Dask task) worker that is running this code."""
    out = {"host": socket.gethostname(), "pid": os.getpid()}
    try:
        from distributed import get_worker

        out["worker"] = str(get_worker().name)
    except (ImportError, ValueError):
        out["worker"] = "serial"
    return out
