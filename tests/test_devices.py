"""NUTS chains spread over several CPU devices (`sinkrise.use_cpu_devices`,
`calibration.nuts_chains`): the same draws as the chains on one device."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

# a fresh process (this one's backend has started with one device): `use_cpu_devices(n)`, then
# 4 NUTS chains on a correlated 2-d Gaussian, printed with the device count and the chain groups
_SCRIPT = """
import json, sys
import sinkrise as sr
n = sr.use_cpu_devices(int(sys.argv[1]))
import jax, jax.numpy as jnp, numpy as np
import numpyro, numpyro.distributions as dist
from sinkrise.calibration import programs
jax.config.update("jax_enable_x64", True)

traces = [0]

def model(scale):
    traces[0] += 1  # Python runs once per trace, not per evaluation
    cov = jnp.array([[1.0, 0.8], [0.8, 1.0]]) * scale
    numpyro.sample("x", dist.MultivariateNormal(jnp.zeros(2), cov))

z0 = {"x": jnp.array([[0.1, 0.2], [-0.3, 0.1], [0.5, -0.5], [0.0, 0.3]])}
ch = programs.nuts_chains(model, (jnp.asarray(2.0),), z0, None, jax.random.PRNGKey(3), warmup=60,
                          draws=60, progress=False)
print(json.dumps({"asked": n, "devices": jax.local_device_count(), "groups": programs.chain_devices(4),
                  "x": np.asarray(ch.z["x"]).tolist(), "steps": np.asarray(ch.num_steps).tolist(),
                  "traces": traces[0]}))
"""


def _run(n: int) -> dict:
    # the device count is the script's to choose: none from this process's environment (the test
    # session's own XLA flags, which compile faster and name no device count, are kept)
    env = {k: v for k, v in os.environ.items() if k != "JAX_NUM_CPU_DEVICES"}
    if "device_count" in env.get("XLA_FLAGS", ""):
        del env["XLA_FLAGS"]
    out = subprocess.run([sys.executable, "-c", _SCRIPT, str(n)], env=env, capture_output=True, text=True,
                         timeout=600)  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_chains_on_two_devices_match_the_chains_on_one_device():
    import numpy as np

    one, two = _run(1), _run(2)
    assert (one["devices"], one["groups"]) == (1, 1)
    assert (two["asked"], two["devices"], two["groups"]) == (2, 2, 2)
    x1, x2 = np.asarray(one["x"]), np.asarray(two["x"])
    assert x1.shape == x2.shape == (4, 60, 2)
    # each chain keeps its own key and its place in the output, so the draws are the same up to
    # rounding (a chain out of place, or the groups' draws interleaved, would differ by O(1))
    np.testing.assert_allclose(x2, x1, rtol=0, atol=1e-8)
    assert one["steps"] == two["steps"]
    assert np.std(x1[:, :, 0]) > 0.5  # the chains moved
    # the chunk program is traced once on two devices as on one: its first call used to get the
    # state on one device and every later one the chunk's own (sharded) output, and jit's cache
    # keys on the inputs' sharding, so it was traced and compiled twice (14-17 s per DEM fit)
    assert two["traces"] == one["traces"]


def test_use_cpu_devices_keeps_a_started_backend_and_the_callers_choice(monkeypatch):
    import jax

    from sinkrise import use_cpu_devices

    jax.numpy.zeros(1).block_until_ready()  # this process's backend has started
    monkeypatch.delenv("JAX_NUM_CPU_DEVICES", raising=False)
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    assert use_cpu_devices(3) == jax.local_device_count()
    monkeypatch.setenv("JAX_NUM_CPU_DEVICES", "5")
    assert use_cpu_devices(2) == 5
    monkeypatch.delenv("JAX_NUM_CPU_DEVICES")
    monkeypatch.setenv("XLA_FLAGS", "--xla_force_host_platform_device_count=4")
    assert use_cpu_devices() == 4
    for bad in (0, 1.5, "2"):
        with pytest.raises(ValueError, match="CPU devices"):
            use_cpu_devices(bad)
    monkeypatch.delenv("XLA_FLAGS")
    monkeypatch.setenv("JAX_NUM_CPU_DEVICES", "two")
    with pytest.raises(ValueError, match="JAX_NUM_CPU_DEVICES must be an integer >= 1, got 'two'"):
        use_cpu_devices()
