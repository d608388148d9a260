"""CPU devices for parallel NUTS chains.

On a CPU, JAX has one device unless told otherwise, and NUTS chains then run on it in turn, on
one core. Given several CPU devices (`jax_num_cpu_devices`, JAX's public setting for this),
`sinkrise.calibration`'s NUTS driver spreads the chains over them
(`calibration._programs.nuts_chains`), one group of chains per device, each device on a core.
JAX reads the setting when it starts its backend (the first computation), so a program sets it
at its start: `sinkrise calibrate` and the scripts in `inference/` do, a notebook calls
`use_cpu_devices()` right after its imports. Measured in benchmarks/log.md ("NUTS chains on
several CPU cores").
"""

from __future__ import annotations

import os
import re

import jax

__all__ = ["use_cpu_devices"]


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # no affinity on this platform
        return os.cpu_count() or 1


def _chosen() -> int | None:
    """The CPU device count the environment chose, if any."""
    value = os.environ.get("JAX_NUM_CPU_DEVICES", "")
    if value:
        if not (value.isdigit() and int(value) >= 1):
            raise ValueError(f"JAX_NUM_CPU_DEVICES must be an integer >= 1, got {value!r}")
        return int(value)
    m = re.search(r"--xla_force_host_platform_device_count=(\d+)", os.environ.get("XLA_FLAGS", ""))
    return int(m.group(1)) if m else None


def use_cpu_devices(n: int | None = None) -> int:
    """Ask JAX for `n` CPU devices (default: the cores this process may run on) and return the
    number it will use. Run it before anything is computed in the process (it starts nothing
    itself, so `use_fast_compile` may come before or after it): once JAX has started its backend
    the count is left as it is, and a count the environment chose (`JAX_NUM_CPU_DEVICES`, or XLA's
    `--xla_force_host_platform_device_count`) is kept. Nothing else changes: computations outside
    the NUTS chains run on the first device."""
    n = _cores() if n is None else n
    if not (isinstance(n, int) and n >= 1):
        raise ValueError(f"`n` (CPU devices) must be an integer >= 1, got {n!r}")
    chosen = _chosen()
    if chosen is not None:
        return chosen
    try:
        jax.config.update("jax_num_cpu_devices", n)
    except RuntimeError:  # the backend has started: its devices stay
        return jax.local_device_count()
    return n
