"""Run LIGGGHTS: settle a bed once, then oscillate the AO in restartable chunks.

A run directory holds `state.json` (what has finished), one deck/log/AO-series per chunk and the
latest restart file only. Re-running the same call resumes after the last finished chunk; a chunk
that failed or was interrupted is redone from the restart before it.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import shutil
import subprocess
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .._atomic import write_text
from . import decks, parse
from .presets import DEMConfig

__all__ = [
    "LiggghtsNotFoundError",
    "DEMRunError",
    "SettledBed",
    "DEMRun",
    "find_liggghts",
    "liggghts_version",
    "settle",
    "run",
]

INSTALL_HINT = (
    "LIGGGHTS was not found on PATH. Install it with `apt-get update && apt-get install -y liggghts` "
    "(Debian/Ubuntu; provides `liggghts` 3.8.0 and `mpirun`), or pass the executable's path."
)


class LiggghtsNotFoundError(RuntimeError):
    """The LIGGGHTS executable is not installed or not on PATH."""


class DEMRunError(RuntimeError):
    """LIGGGHTS exited with an error; the message carries the tail of its log."""


def find_liggghts(executable: str | None = None) -> str:
    """Path of the LIGGGHTS executable (`liggghts`, or `lmp_auto` as built from source)."""
    candidates = [executable] if executable else ["liggghts", "lmp_auto"]
    for c in candidates:
        path = shutil.which(c) if c else None
        if path:
            return path
    raise LiggghtsNotFoundError(INSTALL_HINT)


def liggghts_version(executable: str) -> str:
    """The version string LIGGGHTS prints, e.g. `LIGGGHTS-PUBLIC 3.8.0`. LIGGGHTS writes
    `log.liggghts` into its working directory even for `-h`, so it runs in a temporary one."""
    import tempfile

    with tempfile.TemporaryDirectory(prefix="sinkrise-liggghts-") as tmp:
        out = subprocess.run([executable, "-h"], capture_output=True, text=True, errors="replace", timeout=60,
                             cwd=tmp).stdout  # fmt: skip
    m = re.search(r"Version\s+([^,\)]+)", out)
    return m.group(1).strip() if m else "unknown"


def _launch(executable: str, deck: Path, log: Path, nprocs: int) -> float:
    # `-screen none` makes LIGGGHTS 3.8.0 segfault in fix insert/pack (it prints to a NULL
    # screen), so the screen output is captured and discarded instead.
    cmd = [executable, "-in", deck.name, "-log", log.name, "-echo", "log"]
    if nprocs > 1:
        mpirun = shutil.which("mpirun")
        if mpirun is None:
            raise LiggghtsNotFoundError("`mpirun` was not found; install openmpi-bin or run with nprocs=1")
        cmd = [mpirun, "--allow-run-as-root", "--oversubscribe", "-np", str(nprocs), *cmd]
    t0 = time.perf_counter()
    # LIGGGHTS 3.8.0 can print stray non-UTF-8 bytes after an error message (seen on CI), so the
    # captured output is decoded with replacement rather than strictly.
    proc = subprocess.run(cmd, cwd=deck.parent, capture_output=True, text=True, errors="replace")
    wall = time.perf_counter() - t0
    err = parse.log_error(log)
    if proc.returncode != 0 or err:
        tail = parse.log_tail(log) or (proc.stdout + proc.stderr)[-2000:]
        raise DEMRunError(f"LIGGGHTS failed on {deck} (exit {proc.returncode}): {err or ''}\n--- log tail ---\n{tail}")
    return wall


@dataclasses.dataclass(frozen=True)
class SettledBed:
    """A poured and settled bed with the AO frozen in it.

    `surface` is the measured free-surface height above the floor (m), `z_ao` the AO centre
    height (m) and `h0 = surface - z_ao` the actual initial depth (m).
    """

    restart: str
    surface: float
    z_ao: float
    h0: float
    n_grains: int
    deck_hash: str
    wall_time: float
    liggghts_version: str


def settle(cfg: DEMConfig, workdir: str | os.PathLike, nprocs: int = 1, executable: str | None = None) -> SettledBed:
    """Pour and settle the bed of `cfg` in `workdir` (reused when already done there).

    The bed is settled on one MPI rank whatever `nprocs` says: the AO sits on the x = 0 plane, a
    subdomain boundary for 2 ranks, where the frozen AO and renumbered grains went wrong under MPI.
    """
    del nprocs  # settling is serial on purpose, see above
    exe = find_liggghts(executable)
    work = Path(workdir)
    work.mkdir(parents=True, exist_ok=True)
    info = work / "bed.json"
    if info.exists():
        return SettledBed(**json.loads(info.read_text()))
    deck = decks.settle_deck(cfg, restart_file="bed.restart", dump_file="bed.dump", processors=1)
    (work / "settle.in").write_text(deck)
    wall = _launch(exe, work / "settle.in", work / "settle.log", nprocs=1)
    types, z, radius = parse.read_dump_z(work / "bed.dump")
    grains = types == 1
    surface = parse.measure_surface(z[grains], radius[grains], cfg.box_x * cfg.box_y)
    z_ao = float(z[~grains][0])
    bed = SettledBed(
        restart=str((work / "bed.restart").resolve()),
        surface=surface,
        z_ao=z_ao,
        h0=surface - z_ao,
        n_grains=int(grains.sum()),
        deck_hash=decks.deck_hash(deck),
        wall_time=wall,
        liggghts_version=liggghts_version(exe),
    )
    (work / "bed.dump").unlink()  # grain dumps are large and never shipped
    write_text(info, json.dumps(dataclasses.asdict(bed), indent=1))
    return bed


@dataclasses.dataclass
class DEMRun:
    """A finished (or stopped) DEM run: AO series at the output rate plus metadata.

    `series` holds `t` (s from the start of the oscillation), `x`, `y`, `z` (m), `vx`, `vy`, `vz`
    (m/s), `fx`, `fy`, `fz` (N, total force on the AO including gravity in z) and `depth` (m below
    the measured settled surface). `end` is `surface`, `bottom` or `duration`.
    """

    series: dict[str, np.ndarray]
    end: str
    meta: dict


def _fate(depth: np.ndarray, cfg: DEMConfig, bed: SettledBed) -> tuple[str, int | None]:
    """Where the run stops: first sample at the surface (depth <= R) or in the floor region (the
    AO's bottom within two grain diameters of the floor)."""
    at_surface = depth <= cfg.ao_radius
    at_floor = depth >= bed.surface - cfg.ao_radius - 4 * cfg.grain_radius
    for name, mask in (("surface", at_surface), ("bottom", at_floor)):
        if mask.any():
            return name, int(np.argmax(mask))
    return "duration", None


def run(
    cfg: DEMConfig,
    amplitude: float,
    frequency: float,
    duration: float,
    workdir: str | os.PathLike,
    bed: SettledBed | None = None,
    nprocs: int = 1,
    chunk_time: float = 0.5,
    executable: str | None = None,
    progress: Callable[[float, float], None] | None = None,
) -> DEMRun:
    """Oscillate the AO, x(t) = A sin(2π f t), for `duration` s or until it reaches the surface or
    the floor region, in restart chunks of `chunk_time` s. Resumes a run already started in
    `workdir`. `bed` defaults to settling one in `workdir/bed`.
    """
    for name, value in (("amplitude", amplitude), ("frequency", frequency), ("duration", duration),
                        ("chunk_time", chunk_time)):  # fmt: skip
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"DEM run parameter `{name}` must be a finite number > 0, got {value!r}")
    if amplitude >= cfg.box_x / 2 - cfg.ao_radius:
        raise ValueError(f"`amplitude` must be < box_x/2 - R = {cfg.box_x / 2 - cfg.ao_radius:g} m, got {amplitude}")
    exe = find_liggghts(executable)
    work = Path(workdir)
    work.mkdir(parents=True, exist_ok=True)
    if bed is None:
        bed = settle(cfg, work / "bed", executable=exe)
    state_file = work / "state.json"
    state = json.loads(state_file.read_text()) if state_file.exists() else {"chunks": [], "end": None}
    total_steps = int(round(duration / cfg.dt))
    chunk_steps = max(cfg.print_every, int(round(chunk_time / cfg.dt)) // cfg.print_every * cfg.print_every)
    version = bed.liggghts_version
    while state["end"] is None:
        k = len(state["chunks"])
        step_start = sum(c["steps"] for c in state["chunks"])
        if step_start >= total_steps:
            state["end"] = "duration"
            break
        n = min(chunk_steps, total_steps - step_start)
        restart_in = bed.restart if k == 0 else str((work / f"chunk{k - 1}.restart").resolve())
        deck = decks.oscillate_deck(
            cfg, amplitude, frequency, restart_in=restart_in, restart_out=f"chunk{k}.restart",
            ao_file=f"ao{k}.txt", step_start=step_start, n_steps=n, chunk=k, processors=nprocs,
        )  # fmt: skip
        (work / f"chunk{k}.in").write_text(deck)
        (work / f"ao{k}.txt").unlink(missing_ok=True)
        wall = _launch(exe, work / f"chunk{k}.in", work / f"chunk{k}.log", nprocs)
        ao = parse.read_ao_file(work / f"ao{k}.txt")
        end, _ = _fate(bed.surface - ao["z"], cfg, bed)
        state["chunks"].append({"steps": n, "wall": wall, "deck_hash": decks.deck_hash(deck)})
        if end != "duration":
            state["end"] = end
        write_text(state_file, json.dumps(state, indent=1))
        if k > 0:  # keep only the newest restart
            (work / f"chunk{k - 1}.restart").unlink(missing_ok=True)
        if progress is not None:
            progress((step_start + n) * cfg.dt, duration)
    write_text(state_file, json.dumps(state, indent=1))
    parts = [parse.read_ao_file(work / f"ao{k}.txt") for k in range(len(state["chunks"]))]
    series = {c: np.concatenate([p[c] for p in parts]) for c in parse.AO_COLUMNS}
    _, uniq = np.unique(series["t"], return_index=True)
    series = {c: v[uniq] for c, v in series.items()}
    series["depth"] = bed.surface - series["z"]
    end, idx = _fate(series["depth"], cfg, bed)
    if idx is not None:  # the run is kept up to the first sample at the boundary
        series = {c: v[: idx + 1] for c, v in series.items()}
    meta = {
        "A": float(amplitude),
        "f": float(frequency),
        "h0": bed.h0,
        "R": cfg.ao_radius,
        "rho_m": cfg.ao_density,
        "mu": cfg.friction,
        "H": bed.surface,
        "preset": cfg.name,
        "config": dataclasses.asdict(cfg),
        "liggghts_version": version,
        "deck_hash": decks.deck_hash(*(c["deck_hash"] for c in state["chunks"]), bed.deck_hash),
        "seed": cfg.seed,
        "wall_time_s": bed.wall_time + sum(c["wall"] for c in state["chunks"]),
        "nprocs": nprocs,
        "n_grains": bed.n_grains,
        "duration_requested": duration,
    }
    return DEMRun(series=series, end=end, meta=meta)
