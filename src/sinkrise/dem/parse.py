"""Parsers for LIGGGHTS output: the AO time series (`fix print`), grain dumps, log tails."""

from __future__ import annotations

import os

import numpy as np

__all__ = ["AO_COLUMNS", "read_ao_file", "read_dump_z", "measure_surface", "log_tail", "log_error"]

AO_COLUMNS = ("t", "x", "y", "z", "vx", "vy", "vz", "fx", "fy", "fz")


def read_ao_file(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read the AO series written by the `fix print` of `oscillate.in`.

    Lines are `t x y z vx vy vz fx fy fz` (SI); `#` lines are comments. A truncated last line (a
    chunk killed mid-write) is dropped. Raises `ValueError` naming the file and line when a
    complete line is malformed.
    """
    rows = []
    with open(path, errors="replace") as fh:
        lines = fh.readlines()
    for i, line in enumerate(lines, start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        last = i == len(lines)
        if len(parts) != len(AO_COLUMNS):
            if last:
                continue
            raise ValueError(f"{path}: line {i}: expected {len(AO_COLUMNS)} columns, got {len(parts)}")
        try:
            values = [float(p) for p in parts]
        except ValueError:
            if last:
                continue
            raise ValueError(f"{path}: line {i}: non-numeric value in {line!r}") from None
        rows.append(values)
    arr = np.asarray(rows, dtype=float).reshape(-1, len(AO_COLUMNS))
    return {name: arr[:, k] for k, name in enumerate(AO_COLUMNS)}


def read_dump_z(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read `type`, `z` and `radius` of every atom from a LIGGGHTS `custom id type x y z radius` dump."""
    with open(path) as fh:
        lines = fh.readlines()
    try:
        start = next(i for i, ln in enumerate(lines) if ln.startswith("ITEM: ATOMS")) + 1
    except StopIteration:
        raise ValueError(f"{path}: no 'ITEM: ATOMS' section") from None
    header = lines[start - 1].split()[2:]
    data = np.loadtxt(lines[start:], ndmin=2)
    col = {name: k for k, name in enumerate(header)}
    return data[:, col["type"]].astype(int), data[:, col["z"]], data[:, col["radius"]]


def measure_surface(z: np.ndarray, radius: np.ndarray, area: float, slab: float | None = None) -> float:
    """Height of the free surface of a settled bed, m.

    The bed is cut into horizontal slabs (two grain diameters thick by default); the packing
    fraction of each slab is the grain volume whose centre lies in it over the slab volume. The
    surface is where the packing fraction falls to half its bulk value (the median of the lower
    half of the bed), linearly interpolated between slab centres. A single loose grain on top
    therefore does not move the surface.
    """
    r = float(np.median(radius))
    slab = 4 * r if slab is None else slab
    top = float(z.max()) + 2 * r
    edges = np.arange(0.0, top + slab, slab)
    vol, _ = np.histogram(z, bins=edges, weights=4.0 / 3.0 * np.pi * radius**3)
    phi = vol / (area * slab)
    centres = 0.5 * (edges[1:] + edges[:-1])
    filled = phi > 0
    bulk = float(np.median(phi[: max(1, np.count_nonzero(filled) // 2)]))
    half = 0.5 * bulk
    above = np.nonzero(phi >= half)[0]
    k = int(above.max())
    if k + 1 >= len(phi):
        return float(centres[k])
    # interpolate between slab k (>= half) and k+1 (< half)
    p0, p1 = phi[k], phi[k + 1]
    return float(centres[k] + (p0 - half) / (p0 - p1) * slab)


def log_tail(path: str | os.PathLike, n: int = 20) -> str:
    """The last `n` lines of a log file ('' when it does not exist)."""
    try:
        with open(path, errors="replace") as fh:
            return "".join(fh.readlines()[-n:])
    except FileNotFoundError:
        return ""


def log_error(path: str | os.PathLike) -> str | None:
    """The first `ERROR` line of a LIGGGHTS log, or `None`."""
    try:
        with open(path, errors="replace") as fh:
            for line in fh:
                if line.startswith("ERROR"):
                    return line.strip()
    except FileNotFoundError:
        return None
    return None
