"""numpyro's `MCMC(..., jit_model_args=True)` against the cached NUTS programs of
`sinkrise.calibration.programs`, on repeated fits of same-shaped data (what SBC replicates, leave-one-out
fits and repeated `calibrate` calls do).

    python benchmarks/bench_nuts_driver.py [--warmup 50 --draws 50 --chains 2] [--solver quadrature]

Both drive numpyro's own NUTS kernel (`hmc(..., algo="NUTS")`, dense mass matrix, vectorised
chains) from the same start on the same three synthetic runs (two noise seeds: the second fit
sees other data of the same shape). Prints, per fit, the wall time and JAX's backend compile time
and count (`jax.monitoring`), so the difference is attributed: numpyro re-initialises its kernel
eagerly on every `run` (`initialize_model` and the vectorised `init_kernel`), which compiles
again whenever the data change, while `programs.nuts_chains` compiles init and chunk once per shape.
"""

from __future__ import annotations

import argparse
import functools
import time

import jax
import jax.numpy as jnp
from jax import monitoring

jax.config.update("jax_enable_x64", True)

from numpyro.infer import MCMC, NUTS  # noqa: E402

from sinkrise import Params  # noqa: E402
from sinkrise.calibration import make_batch, model, programs  # noqa: E402
from sinkrise.synthetic import make_synthetic  # noqa: E402

RUNS = [(0.1, 3.0, 0.5), (0.1, 12.0, 0.5), (0.15, 6.0, 0.5)]
COMPILES: list = []


def _listener(event, duration, **kwargs):
    if event == "/jax/core/compile/backend_compile_duration":
        COMPILES.append(duration)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--warmup", type=int, default=50)
    ap.add_argument("--draws", type=int, default=50)
    ap.add_argument("--chains", type=int, default=2)
    ap.add_argument("--solver", default="quadrature", choices=["diffrax", "quadrature"])
    args = ap.parse_args()
    monitoring.register_event_duration_secs_listener(_listener)
    base = Params.paper()
    batches = [make_batch(make_synthetic(runs=RUNS, n_obs=11, seed=s), base) for s in (0, 1, 0)]
    static = ("derived", 0.02, True, args.solver)
    z0 = programs.prior_median_z(model, (batches[0], base, *static), jax.random.PRNGKey(0))
    init = jax.tree_util.tree_map(lambda v: jnp.stack([v] * args.chains), z0)

    bound = functools.partial(model, variant="derived", smooth=0.02, observed=True, solver=args.solver)

    def arrays_only(batch, base):  # jit_model_args needs array arguments only
        return bound(batch, base)

    mcmc = MCMC(NUTS(arrays_only, dense_mass=True, target_accept_prob=0.9, max_tree_depth=8), num_warmup=args.warmup,
                num_samples=args.draws, num_chains=args.chains, chain_method="vectorized", jit_model_args=True,
                progress_bar=False)  # fmt: skip

    def report(name, i, t0):
        print(f"{name:24s} fit {i}: {time.perf_counter() - t0:7.1f} s wall, compile {sum(COMPILES):6.1f} s "
              f"in {len(COMPILES)} programs", flush=True)  # fmt: skip
        COMPILES.clear()

    for i, b in enumerate(batches):
        t0 = time.perf_counter()
        mcmc.run(jax.random.PRNGKey(i), b, base, init_params=init)
        jax.block_until_ready(mcmc.get_samples())
        report("numpyro MCMC", i, t0)
    for i, b in enumerate(batches):
        t0 = time.perf_counter()
        programs.nuts_chains(model, (b, base, *static), init, None, jax.random.PRNGKey(i), warmup=args.warmup,
                             draws=args.draws, progress=False)  # fmt: skip
        report("sinkrise programs.nuts_chains", i, t0)


if __name__ == "__main__":
    main()
