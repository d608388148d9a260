"""Benchmark: the calibration likelihood's trajectories with each solver, side by side in one run.

    python benchmarks/bench_likelihood.py [--repeat 5]
    python benchmarks/bench_likelihood.py --fit inference/fits/prediction/persistent-lift-iid.nc

The 12 lab DEM runs (161 observation times each, smooth 0.02, the likelihood's settings
`sinkrise.calibration.SOLVER_SETTINGS`) at one parameter point: forward time of the summed squared
residual, its gradient with respect to the calibrated parameters, and the largest depth difference
of each solver from diffrax at tighter tolerances (rtol 1e-12, atol 1e-14). Best of `--repeat`.
The point is a fixed `derived` one, or with `--fit` an archived fit's model at its posterior
median (every calibrated parameter, the model's own included).
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

import sinkrise as sr  # noqa: E402
from sinkrise import data  # noqa: E402
from sinkrise.calibration import FIT_PARAMS, fitted_model, make_batch, predict_runs  # noqa: E402

THETA = {"C": 1700.0, "v_inf": 8.0, "vc_length": 0.3, "C_sink": 1e-4, "alpha": 0.65, "beta": 0.3}


def best(fn, repeat):
    jax.block_until_ready(fn())
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return min(times)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--data", default="data/dem/lab-trajectories.nc")
    ap.add_argument("--fit", default=None, help="an archived fit (.nc): its model at its posterior median")
    ap.add_argument("--switch", default=None, choices=sr.Model.SWITCHES,
                    help="the smooth model's A/B switch (default: the fit's, else sinkrise.DEFAULT_SWITCH)")  # fmt: skip
    args = ap.parse_args()
    model, point = "derived", dict(THETA)
    if args.fit:
        import arviz as az

        idata = az.from_netcdf(args.fit)
        model = fitted_model(idata)[0]
        names = FIT_PARAMS + tuple(model.own_fields())
        # per entry: the hybrid's correction is a (2, 3) array
        point = {k: idata.posterior[k].median(("chain", "draw")).values for k in names}
    model = sr.resolve_model(model)
    if args.switch:
        model = dataclasses.replace(model, switch=args.switch)
    ts = data.load(args.data)
    base = sr.Params.paper()
    batch = make_batch(ts, base)
    theta = {k: jnp.asarray(v) for k, v in point.items()}
    mask = batch.mask

    def tight(th):
        reference = {"rtol": 1e-12, "atol": 1e-14, "max_steps": 16384, "n_grid": 256}
        return predict_runs(th, batch, base, model, 0.02, solver="diffrax", solver_options=reference)

    ref = jax.jit(tight)(theta)
    print(f"# likelihood trajectories: {batch.A.shape[0]} runs x {batch.t.shape[1]} times, {model.name} "
          f"(switch {model.switch}), smooth 0.02")  # fmt: skip
    rows = {}
    # the quadrature's gradient as the likelihood takes it (through its discretisation,
    # `SOLVER_SETTINGS`) and from its exact sensitivities (`adjoint=True`), side by side; the
    # quadrature-adjoint pair runs twice in alternating order, since the first program timed in a
    # process was measured up to 30 % slower than an identical one after it
    for label, solver, extra in (("diffrax", "diffrax", None), ("quadrature", "quadrature", None),
                                 ("quad-adj", "quadrature", {"adjoint": True}),
                                 ("quad-adj", "quadrature", {"adjoint": True}),
                                 ("quadrature", "quadrature", None)):  # fmt: skip

        def loss(th, solver=solver, extra=extra):
            h = predict_runs(th, batch, base, model, 0.02, solver=solver, solver_options=extra)
            return jnp.sum(jnp.where(mask, (h - batch.h) ** 2, 0.0))

        fwd, grad = jax.jit(loss), jax.jit(jax.grad(loss))
        pred = jax.jit(lambda th, solver=solver: predict_runs(th, batch, base, model, 0.02, solver=solver))
        err = float(jnp.max(jnp.where(mask, jnp.abs(pred(theta) - ref), 0.0)))
        tf, tg = best(lambda f=fwd: f(theta), args.repeat), best(lambda g=grad: g(theta), args.repeat)
        prev = rows.get(label)
        if prev is not None:  # best of both passes
            tf, tg = min(tf, prev[0]), min(tg, prev[1])
        rows[label] = (tf, tg, grad(theta))
        print(f"{label:10s}: forward {1e3 * tf:7.2f} ms, gradient {1e3 * tg:7.2f} ms (ratio {tg / tf:.2f}); "
              f"max |h - tight diffrax| {err:.1e} m")  # fmt: skip
    (fd, gd, g_d), (fq, gq, g_q), (fa, ga, g_a) = rows["diffrax"], rows["quadrature"], rows["quad-adj"]
    print(f"SPEED-UP quadrature vs diffrax: forward {fd / fq:.2f}x, gradient {gd / gq:.2f}x")
    print(f"quadrature gradient, exact sensitivities (adjoint=True) vs the likelihood's: {gq / ga:.2f}x faster "
          f"(forward {fq / fa:.2f}x); best of two passes each")  # fmt: skip
    for name, other in (("diffrax", g_d), ("quad-adj", g_a)):
        diff = max(float(np.max(np.abs(np.asarray(g_q[k]) - np.asarray(other[k]))))
                   / max(float(np.max(np.abs(np.asarray(other[k])))), 1e-300) for k in g_q)  # fmt: skip
        print(f"largest relative difference of the likelihood's quadrature gradient from {name}'s: {diff:.1e}")


if __name__ == "__main__":
    main()
