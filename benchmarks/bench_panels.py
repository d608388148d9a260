"""Benchmark: the likelihood's quadrature panel count, in accuracy and in a real fit.

    python benchmarks/bench_panels.py accuracy [--fits a.nc b.nc ...] [--panels 16,32,48,96] [--whole-path]
    python benchmarks/bench_panels.py fit [--panels 32,96] [--model persistent-lift] [--likelihood iid]

`accuracy`: at 16 posterior draws of each archived fit, every observation time of the 12 lab DEM
runs solved with the quadrature at each panel count (`SOLVER_SETTINGS["quadrature"]` otherwise)
against diffrax at rtol 1e-12, atol 1e-14; prints the largest and the median over the draws of each
draw's worst depth error. `--whole-path` adds each panel count with the panels spread over the
whole path to its stop (`window=False`, the earlier layout) beside the save window's.

`fit`: the fit of `inference/predict_dem.py` (12 lab runs, 2 chains x (300 + 300), seed 0, MAP 8
starts) once per panel count, one after the other in fresh processes (pin them with `taskset`), and
prints MAP and NUTS wall time, step sizes, leapfrog steps per draw, divergences, R-hat and two
posterior medians: whether fewer panels keep the log density smooth enough for NUTS.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "data" / "dem" / "lab-trajectories.nc"
ARCHIVE = ROOT / "inference" / "fits" / "prediction"


def accuracy(fits, panels, windows=(True,)):
    import jax

    jax.config.update("jax_enable_x64", True)
    import arviz as az
    import jax.numpy as jnp
    import numpy as np

    import sinkrise as sr
    from sinkrise import data
    from sinkrise.calibration import FIT_PARAMS, fitted_model, make_batch, predict_runs

    base = sr.Params.paper()
    batch = make_batch(data.load(DATA), base)
    mask = np.asarray(batch.mask)
    tight = {"rtol": 1e-12, "atol": 1e-14, "max_steps": 16384, "n_grid": 256}
    print(f"# worst depth error per draw (m), 16 draws: max, median; panels {panels}")
    for fit in fits:
        idata = az.from_netcdf(fit)
        model = sr.resolve_model(fitted_model(idata)[0])
        post = idata.posterior.stack(s=("chain", "draw"))
        names = FIT_PARAMS + tuple(model.own_fields())
        ref = jax.jit(
            lambda th, m=model: predict_runs(th, batch, base, m, 0.02, solver="diffrax", solver_options=tight)
        )
        cases = [(n, w) for n in panels for w in windows]
        quad = {(n, w): jax.jit(lambda th, n=n, w=w, m=model: predict_runs(
            th, batch, base, m, 0.02, solver="quadrature", solver_options={"n_nodes": n, "window": w}))
            for n, w in cases}  # fmt: skip
        err = {c: [] for c in cases}
        for i in np.linspace(0, post.sizes["s"] - 1, 16).astype(int):
            th = {k: jnp.asarray(post[k].isel(s=i).values) for k in names}
            r = np.asarray(ref(th))
            for c in cases:
                err[c].append(float(np.abs(np.where(mask, np.asarray(quad[c](th)) - r, 0.0)).max()))
        label = {True: "", False: " whole path"}
        cells = ", ".join(f"{n}{label[w]}: {max(e):.1e} / {np.median(e):.1e}" for (n, w), e in err.items())
        print(f"{Path(fit).name} ({model.name}, {model.switch} switch): {cells}", flush=True)


def one_fit(n, model, likelihood, out):
    """One fit with `n` panels (run in its own process by `fit`); prints a JSON line."""
    import time

    import jax

    jax.config.update("jax_enable_x64", True)
    import arviz as az

    from sinkrise.calibration import SOLVER_SETTINGS, FitJob, FitSettings, max_rhat, run_fit_job

    SOLVER_SETTINGS["quadrature"]["n_nodes"] = n
    s = FitSettings(variant=model, likelihood=likelihood, chains=2, warmup=300, draws=300, seed=0, map_starts=8,
                    progress=False)  # fmt: skip
    t0 = time.perf_counter()
    run_fit_job(FitJob(data=str(DATA), out=out, settings=s))
    d = az.from_netcdf(out)
    at, ss = d.posterior.attrs, d.sample_stats
    print(json.dumps({
        "panels": n, "wall_s": time.perf_counter() - t0, "map_s": float(at["wall_time_map_s"]),
        "nuts_s": float(at["wall_time_nuts_s"]), "step": [float(x) for x in ss.step_size.mean("draw").values],
        "leapfrog": float(ss.n_steps.mean()), "divergences": int(ss.diverging.sum()),
        "rhat": max_rhat(d), "C": float(d.posterior.C.median()),
        "sigma_model": float(d.posterior.sigma_model.median()),
    }))  # fmt: skip


def fit(panels, model, likelihood):
    print(f"# {model} / {likelihood}, 12 lab runs, 2 x (300 + 300), seed 0: one fresh process per panel count")
    print("| panels | MAP (s) | NUTS (s) | step sizes | leapfrog steps per draw | divergences | R-hat max | C (N/m) "
          "| sigma_model (m) |\n|---|---|---|---|---|---|---|---|---|")  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        for n in panels:
            out = str(Path(tmp) / f"fit-{n}.nc")
            code = f"import sys; sys.path.insert(0, {str(Path(__file__).parent)!r}); import bench_panels as b; " \
                   f"b.one_fit({n}, {model!r}, {likelihood!r}, {out!r})"  # fmt: skip
            res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
            r = json.loads(res.stdout.strip().splitlines()[-1])
            print(f"| {n} | {r['map_s']:.0f} | {r['nuts_s']:.0f} | {r['step'][0]:.3f}, {r['step'][1]:.3f} | "
                  f"{r['leapfrog']:.1f} | {r['divergences']} | {r['rhat']:.3f} | {r['C']:.1f} | {r['sigma_model']:.4f} |",
                  flush=True)  # fmt: skip


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("what", choices=("accuracy", "fit"))
    ap.add_argument("--panels", default=None, help="comma-separated panel counts")
    ap.add_argument("--fits", nargs="*", default=None, help="archived fits (accuracy)")
    ap.add_argument("--model", default="persistent-lift")
    ap.add_argument("--likelihood", default="iid")
    ap.add_argument("--whole-path", action="store_true", help="also the whole-path layout (accuracy)")
    args = ap.parse_args()
    if args.what == "accuracy":
        panels = [int(x) for x in (args.panels or "16,32,48,96").split(",")]
        fits = args.fits or [str(ARCHIVE / f"{n}.nc") for n in ("persistent-lift-iid", "persistent-lift-ou")]
        accuracy(fits, panels, (True, False) if args.whole_path else (True,))
    else:
        fit([int(x) for x in (args.panels or "32,96").split(",")], args.model, args.likelihood)


if __name__ == "__main__":
    main()
