"""JAX's persistent compilation cache for the command line: a second `sinkrise` command on data
of the same shape loads its compiled programs from disk instead of compiling them again.

Most of a short fit is XLA compiling the trajectory likelihood's programs (MAP gradient, NUTS,
log-likelihood, predictive). Every program can be cached, since solver errors are NaN rather
than host callbacks (`sinkrise._errors_mode`); a second run of the same fit then spends about half
the time (benchmarks/log.md).
"""

from __future__ import annotations

import functools
import os
from pathlib import Path

import equinox as eqx
import jax

__all__ = [
    "CACHE_LIMIT_BYTES",
    "FAST_COMPILE_FLAGS",
    "FAST_COMPILE_OPTIONS",
    "GRADIENT_COMPILE_OPTIONS",
    "default_cache_dir",
    "enable_compilation_cache",
    "filter_jit_fast_compile",
    "filter_jit_options",
    "gradient_compile_options",
    "static_key",
    "use_fast_compile",
]

CACHE_LIMIT_BYTES = 2 * 1024**3  # JAX evicts the least recently used programs beyond this

# XLA flags for a process whose time is compiling programs that each run a few times (the test
# session, a report made from saved fits): LLVM's backend optimisation off, XLA's CPU fusion
# emitters off, codegen in one piece. Compiling a 5-run likelihood's gradient took 3.3 s against
# 25.6 s with XLA's defaults, at 1.5x its run time (benchmarks/log.md, "XLA flags"); no
# fast-math either way, so results agree to rounding. Not for fits: NUTS runs its programs
# thousands of times (the shared recovery fit: 541 s with these flags, ~300 s without).
FAST_COMPILE_OPTIONS = {
    "xla_backend_optimization_level": 0,
    "xla_llvm_disable_expensive_passes": True,
    "xla_cpu_use_fusion_emitters": False,
    "xla_cpu_parallel_codegen_split_count": 1,
}
FAST_COMPILE_FLAGS = " ".join(f"--{k}={str(v).lower()}" for k, v in FAST_COMPILE_OPTIONS.items())


# XLA options for the fit's gradient program (`calibration.programs.potential_and_grad`: the MAP's
# Adam steps and L-BFGS line searches, its Laplace differences, the screen and the chains' starts,
# several hundred calls per fit): XLA's CPU fusion emitters off and LLVM's backend at optimisation
# level 1: it compiles in about half the time and evaluates as fast, with the same potential to
# rounding (benchmarks/log.md). Not for NUTS's programs, which take thousands of gradients and
# are slower per leapfrog step with the emitters off.
GRADIENT_COMPILE_OPTIONS = {"xla_cpu_use_fusion_emitters": False, "xla_backend_optimization_level": 1}


@functools.cache
def _accepted(items: tuple) -> dict | None:
    """The options `items` where this jaxlib's XLA takes them (checked once, on a one-op program),
    else None (XLA's defaults): a later XLA that drops an option would otherwise fail every fit."""
    options = dict(items)
    try:
        jax.jit(lambda x: x + 1, compiler_options=options).lower(1.0).compile()
    except Exception:  # noqa: BLE001 - XLA reports an unknown option as one of several error types
        return None
    return options


def _fast_options() -> dict | None:
    """`FAST_COMPILE_OPTIONS` where this XLA takes them, else None."""
    return _accepted(tuple(FAST_COMPILE_OPTIONS.items()))


def gradient_compile_options() -> dict | None:
    """`GRADIENT_COMPILE_OPTIONS` where this XLA takes them, else None; None too where the process
    runs with XLA flags of its caller's (`XLA_FLAGS`: the test session's `FAST_COMPILE_FLAGS`, a
    user's own), which then hold for this program as for every other."""
    if "XLA_FLAGS" in os.environ:
        return None
    return _accepted(tuple(GRADIENT_COMPILE_OPTIONS.items()))


def static_key(static):
    """A hashable key for a pytree of static (non-array) values: its structure and leaves. The
    compiled-program caches key on it (`filter_jit_fast_compile`, `calibration._programs`)."""
    leaves, treedef = jax.tree_util.tree_flatten(static)
    return treedef, tuple(leaves)


def filter_jit_options(options):
    """`equinox.filter_jit` with XLA compiler options: `options()` (a dict, or None for XLA's
    defaults), asked when a program is first compiled, is passed as `jax.jit`'s
    `compiler_options`, this program only. Array leaves of the arguments are traced, everything
    else is static and part of the cache key (so it must be hashable), as with
    `equinox.filter_jit`."""

    def decorate(fun):
        programs = {}

        @functools.wraps(fun)
        def call(*args, **kwargs):
            dynamic, static = eqx.partition((args, kwargs), eqx.is_array)
            key = static_key(static)
            if key not in programs:

                def program(dyn, static=static):
                    a, kw = eqx.combine(dyn, static)
                    return fun(*a, **kw)

                program.__name__ = program.__qualname__ = fun.__name__  # JAX names the program after it
                programs[key] = jax.jit(program, compiler_options=options())
            return programs[key](dynamic)

        return call

    return decorate


def filter_jit_fast_compile(fun):
    """`filter_jit_options` with `FAST_COMPILE_OPTIONS`, whatever the process's XLA flags: for a
    program that runs once or a few times per fit (the posterior predictive with the pointwise
    log-likelihood, the predicted depths of the draws), whose compiling with XLA's defaults would
    dominate their running."""
    return filter_jit_options(_fast_options)(fun)


_OFF = ("off", "0", "none")


def default_cache_dir() -> Path | None:
    """`$SINKRISE_CACHE_DIR`, else `$XDG_CACHE_HOME/sinkrise/jax` (`~/.cache/sinkrise/jax`); None
    where `SINKRISE_CACHE_DIR` turns the cache off (`off`, `0` or `none`)."""
    chosen = os.environ.get("SINKRISE_CACHE_DIR", "")
    if chosen.lower() in _OFF:
        return None
    if chosen:
        return Path(chosen).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base).expanduser() / "sinkrise" / "jax"


def use_fast_compile() -> bool:
    """Set `XLA_FLAGS` to `FAST_COMPILE_FLAGS` unless the caller has set XLA flags; True if set.
    XLA reads them when JAX starts its backend (the first computation, not `import jax`), so this
    must run before anything is computed in the process."""
    if "XLA_FLAGS" in os.environ:
        return False
    os.environ["XLA_FLAGS"] = FAST_COMPILE_FLAGS
    return True


def enable_compilation_cache(path: str | os.PathLike | None = None) -> Path | None:
    """Turn on JAX's persistent compilation cache in `path` (default `default_cache_dir()`) and
    return the folder in use. A cache the caller already chose (`jax_compilation_cache_dir`, or the
    `JAX_COMPILATION_CACHE_DIR` environment variable) is kept. `SINKRISE_CACHE_DIR=off` (or an
    unwritable folder) leaves the cache off and returns None. Programs from an older JAX or other
    XLA flags are never reused (they are part of JAX's cache key)."""
    current = jax.config.jax_compilation_cache_dir
    if current:
        return Path(current)
    if path is None:
        path = default_cache_dir()
        if path is None:
            return None
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    if not os.access(path, os.W_OK):
        return None
    jax.config.update("jax_compilation_cache_dir", str(path))
    if jax.config.jax_compilation_cache_max_size == -1:
        jax.config.update("jax_compilation_cache_max_size", CACHE_LIMIT_BYTES)
    return path
