"""Shared fixtures. The whole suite runs in float64 (as the library's entry points do)."""

import jax
import numpy as np
import pytest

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
