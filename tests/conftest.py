"""Shared fixtures. The whole suite runs in float64 (as the library's entry points do).

JAX's persistent compilation cache lives in a folder of this test session (shared by the xdist
workers and by the CLI subprocesses the tests start, through the environment), so a program that
one process compiled is loaded, not compiled again, by the others; it starts empty in every
session, so no test depends on an earlier run. JAX does not persist programs with host callbacks;
sinkrise runs equinox's runtime checks in their NaN mode (`sinkrise._errors_mode`), which has
none, so the diffrax solves' programs are persisted too."""

import os
import tempfile
from pathlib import Path

# Compile fast, run a little slower: the suite's time is XLA compiling many small fitting programs
# once each (a tiny fit of one DEM run spends ~100 of its ~140 s compiling). With LLVM's backend
# optimisation off, one such fit compiled 2.5-3x faster and a likelihood gradient ran 1.6x slower
# (/tmp measurements quoted in benchmarks/log.md). Results do not depend on it (no
# fast-math either way). XLA's CPU fusion emitters off and codegen in one piece: on the 5-run
# synthetic likelihood (one core) compiling its gradient took 3.3 s against 16.6 s with
# the optimisation flags alone (diffrax: 7.7 s against 25.5 s), at about the same run time; the two
# fit tests `test_sbc_replicates_tiny` and the SMC calibrate test together took 237 s against 314 s
# (side by side, serial). Set only where the caller has not chosen XLA flags; inherited by the CLI
# subprocesses and the notebook kernels.
from sinkrise import FAST_COMPILE_FLAGS as FAST_COMPILE  # noqa: E402 (importing computes nothing yet)
from sinkrise import use_fast_compile  # noqa: E402

use_fast_compile()


def full_optimisation_env() -> dict:
    """The environment for a subprocess whose time is running compiled code, not compiling it
    (the shared recovery fit: 2 x 1300 NUTS draws took 541 s with FAST_COMPILE, ~300 s without)."""
    env = dict(os.environ)
    if env.get("XLA_FLAGS") == FAST_COMPILE:
        del env["XLA_FLAGS"]
    return env


import jax  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402


def _compilation_cache_dir() -> Path:
    """One folder per test session: xdist workers share PYTEST_XDIST_TESTRUNUID; a serial run
    uses its process id."""
    run = os.environ.get("PYTEST_XDIST_TESTRUNUID") or f"pid{os.getpid()}"
    path = Path(tempfile.gettempdir()) / f"sinkrise-test-jax-cache-{run}"
    path.mkdir(parents=True, exist_ok=True)
    return path


_CACHE = str(_compilation_cache_dir())
os.environ["JAX_COMPILATION_CACHE_DIR"] = _CACHE  # inherited by the CLI subprocesses
os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0.1"
jax.config.update("jax_compilation_cache_dir", _CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.1)
jax.config.update("jax_enable_x64", True)

import sinkrise as sr  # noqa: E402


@pytest.fixture
def paper():
    return sr.Params.paper()


@pytest.fixture
def rng():
    return np.random.default_rng(20261213)


def random_points(rng, n, params):
    """(h, A, f) drawn across the paper's plane A in [0.05, 0.25] m, f in [1, 20] Hz, R < h < H - R."""
    h = rng.uniform(float(params.R) + 1e-3, float(params.H - params.R) - 1e-3, n)
    A = rng.uniform(0.05, 0.25, n)
    f = rng.uniform(1.0, 20.0, n)
    return h, A, f


@pytest.fixture
def points_by_regime(rng, paper):
    """Random points grouped by regime of the derived variant: {0: [...], 2: [...], 3: [...]}, each (h, A, f)."""
    h, A, f = random_points(rng, 4000, paper)
    reg = np.asarray(sr.regime(h, A, f, paper, "derived"))
    out = {}
    for k in (0, 2, 3):
        idx = np.nonzero(reg == k)[0][:25]
        out[k] = [(h[i], A[i], f[i]) for i in idx]
    return out


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    """Say what the default run left out, so that it is never a silent skip."""
    expr = config.getoption("markexpr") or ""
    if "not extended" in expr:
        terminalreporter.write_line(
            "the `extended` tests (fits, notebooks, finite-difference sweeps) were not run: "
            "`python -m pytest -m extended` (`.ci/run` runs them after the default run)"
        )
