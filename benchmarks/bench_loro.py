"""Benchmark: leave-one-run-out by tempering each run away from the full fit's draws
(`sinkrise.calibration.fit_loro`) against independent refits without the run (`calibrate` on the
other runs with the full fit's settings), and PSIS-LOO from the full fit, side by side in one run.

    python benchmarks/bench_loro.py FIT.nc [--data data/dem/lab-trajectories.nc] [--runs ID,ID]
                                    [--refits] [--steps 25] [--kernel rw] [--out loro.json]

Per left-out run: the tempered density (the SMC evidence, its Monte Carlo error over the
populations, and the mean of p(y_i | theta) over the tempered draws), the number of tempering
stages and its wall time; with `--refits`, the refit's density as a report computes it (the mean
of p(y_i | theta) over every draw of the refit), its wall time and the potential of the run-less
posterior at both sets of draws (median), which says whether the two sit in one mode; PSIS's
density and Pareto k from the full fit's draws. Then the sums (elpd) and the wall-time ratio.

The full fit must be in the posterior's highest mode: tempering moves its draws, it does not
search. The figures go to benchmarks/README.md (latest) and benchmarks/log.md (history);
`--out` writes them as JSON, and a run stopped part-way resumes from it.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import arviz as az  # noqa: E402
import numpy as np  # noqa: E402

from sinkrise.calibration import (  # noqa: E402
    base_from,
    calibrate,
    fit_loro,
    fit_model_args,
    log_predictive_density,
    model,
    observation_times,
    predict_trajectories,
    programs,
    psis_loo_by_run,
    recorded_settings,
    run_log_likelihood,
    runs_of,
    unconstrained_draws,
)
from sinkrise.data import TrajectorySet, load  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def _flat(z: dict) -> dict:  # (chain, draw, ...) -> (chain * draw, ...)
    return {k: np.reshape(np.asarray(v), (-1, *np.shape(v)[2:])) for k, v in z.items()}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("fit")
    ap.add_argument("--data", default=str(ROOT / "data" / "dem" / "lab-trajectories.nc"))
    ap.add_argument("--runs", default="", help="left-out runs (default: every fitted run)")
    ap.add_argument("--refits", action="store_true", help="refit without each run too (the reference)")
    ap.add_argument("--steps", type=int, default=25, help="moves per particle and tempering stage")
    ap.add_argument("--kernel", default="rw", choices=("rw", "hmc"))
    ap.add_argument("--out", default="", help="JSON of the figures (resumed from when it exists)")
    args = ap.parse_args()

    full = az.from_netcdf(args.fit)
    data = load(args.data)
    fitted = [r["run_id"] for r in runs_of(full)]
    runs = [r for r in args.runs.split(",") if r] or fitted
    rows = json.loads(Path(args.out).read_text()) if args.out and Path(args.out).exists() else {}
    base = base_from(full)
    pad = observation_times(full)[0].shape[1]
    settings = recorded_settings(full, progress=False)
    by_id = {r.run_id: r for r in data.runs}
    train = TrajectorySet([by_id[r] for r in fitted], data.attrs).validate()

    # PSIS from the full fit's every draw (per-draw log likelihood of each whole run)
    n_draws = full.posterior.sizes["chain"] * full.posterior.sizes["draw"]
    t0 = time.perf_counter()
    ll = run_log_likelihood(predict_trajectories(full, train, n_draws=n_draws))
    psis = psis_loo_by_run(ll, chains=full.posterior.sizes["chain"])
    t_psis = time.perf_counter() - t0
    print(f"PSIS from {n_draws} draws: {t_psis:.0f} s; good k <= {psis['good_k']:.2f}", flush=True)

    for rid in runs:
        row = rows.get(rid, {})
        i = fitted.index(rid)
        row.update(psis_lpd=float(psis["lpd"][i]), psis_k=float(psis["k"][i]))
        if "tempered_lpd" not in row:
            t0 = time.perf_counter()
            out = fit_loro(full, data, jax.random.PRNGKey(0), run_ids=[rid], num_mcmc_steps=args.steps,
                           kernel=args.kernel)[rid]  # fmt: skip
            row.update(tempered_lpd=out.lpd, tempered_se=out.lpd_se, tempered_draws_lpd=out.lpd_draws,
                       stages=out.smc.stages.tolist(), tempered_s=time.perf_counter() - t0)  # fmt: skip
            row["_z"] = {k: np.asarray(v).tolist() for k, v in out.smc.chains.z.items()}
        if args.refits and "refit_lpd" not in row:
            rest = TrajectorySet([r for r in train.runs if r.run_id != rid], data.attrs).validate()
            t0 = time.perf_counter()
            refit = calibrate(rest, settings, base=base, pad_to=pad)
            row["refit_s"] = time.perf_counter() - t0
            n = refit.posterior.sizes["chain"] * refit.posterior.sizes["draw"]
            one = TrajectorySet([by_id[rid]], data.attrs).validate()
            row["refit_lpd"] = float(log_predictive_density(predict_trajectories(refit, one, n_draws=n))[0])
            # the run-less posterior's potential at both draws: one mode or two
            rest_args = fit_model_args(full, rest.runs, data)
            zr = unconstrained_draws(
                model, rest_args, {k: refit.posterior[k].values for k in refit.posterior.data_vars}
            )
            zt = {k: np.asarray(v) for k, v in row["_z"].items()}
            pot = {name: float(np.median(programs.potential(model, rest_args, _flat(z))))
                   for name, z in (("refit", zr), ("tempered", zt))}  # fmt: skip
            row.update(refit_potential=pot["refit"], tempered_potential=pot["tempered"])
        rows[rid] = row
        show = {k: (round(v, 2) if isinstance(v, float) else v) for k, v in row.items() if k != "_z"}
        print(rid, json.dumps(show), flush=True)
        if args.out:
            Path(args.out).write_text(json.dumps(rows))
    done = [rows[r] for r in runs]
    t_temper = sum(r["tempered_s"] for r in done)
    print(f"\nelpd: tempered {sum(r['tempered_lpd'] for r in done):.1f} "
          f"(mean over its draws {sum(r['tempered_draws_lpd'] for r in done):.1f}), "
          f"PSIS {sum(r['psis_lpd'] for r in done):.1f}; {len(done)} runs tempered in {t_temper:.0f} s "
          f"(+ PSIS {t_psis:.0f} s)")  # fmt: skip
    if all("refit_lpd" in r for r in done):
        t_refit = sum(r["refit_s"] for r in done)
        print(f"refits: elpd {sum(r['refit_lpd'] for r in done):.1f} in {t_refit:.0f} s; "
              f"wall-time ratio refits / tempered = {t_refit / t_temper:.2f}")  # fmt: skip


if __name__ == "__main__":
    main()
