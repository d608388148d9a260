"""Calibrate both variants to the shipped LIGGGHTS runs and write docs/dem-calibration.md.

    python inference/fit_dem.py [--data data/dem/lab-trajectories.nc] [--chains 4 --warmup 300 --draws 300]
                                [--loro] [--reuse] [--out results]

Generated report (do not edit it by hand): the posterior of each variant with its diagnostics,
posterior predictive bands against every run (docs/figures/dem-bands-{variant}.png), the DEM's own
resistance-force estimates of C and v_c(h) (`sinkrise.dem.analysis` on data/dem/lab-ao.nc) beside
the posterior, and with `--loro` a leave-one-run-out check of the `derived` fit: each run is left
out in turn, the model is fitted to the others and predicts it (RMSE of the posterior predictive
median, and the share of its observations inside the 90 % predictive band).
Posteriors are saved under --out (`--reuse` reads existing ones instead of refitting).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)
if __name__ == "__main__":
    from sinkrise import use_cpu_devices

    use_cpu_devices()  # NUTS chains spread over this process's cores

import matplotlib  # noqa: E402

matplotlib.use("Agg")

from sinkrise import DEFAULT_SWITCH, Model, Params, source_commit  # noqa: E402
from sinkrise.calibration import (  # noqa: E402
    DEFAULT_SOLVER,
    SOLVER_SETTINGS,
    FitSettings,
    calibrate,
    diagnostics,
    fit_header,
    loo_table,
    posterior_table,
    predict_trajectories,
    reusable_fit,
    run_scores,
    save_idata,
    vc_at,
)
from sinkrise.data import TrajectorySet, load, write_text  # noqa: E402
from sinkrise.dem.analysis import force_estimates  # noqa: E402
from sinkrise.plotting import plot_run_bands  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
VC_BINS = (0.0, 0.15, 0.25, 0.35, 0.6)  # depth bins (m) of the DEM's v_c estimates; the lab bed is 0.6 m deep


def predictive_check(idata, ts: TrajectorySet, base: Params, n_draws: int = 100):
    """Per run of `ts`: RMSE of the posterior predictive median and the share of observations
    inside the 90 % predictive band (noise included). Returns a list of (rmse, coverage)."""
    scores = run_scores(predict_trajectories(idata, ts, n_draws=n_draws, base=base))
    return [(s["rmse"], s["in90"]) for s in scores]


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", default=str(ROOT / "data" / "dem" / "lab-trajectories.nc"))
    ap.add_argument("--ao", default=str(ROOT / "data" / "dem" / "lab-ao.nc"))
    ap.add_argument("--chains", type=int, default=4)
    ap.add_argument("--warmup", type=int, default=300)
    ap.add_argument("--draws", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--solver", default=DEFAULT_SOLVER, choices=tuple(SOLVER_SETTINGS),
                    help="the likelihood's trajectory solver (default: calibration.DEFAULT_SOLVER)")  # fmt: skip
    ap.add_argument("--switch", default=DEFAULT_SWITCH, choices=Model.SWITCHES,
                    help="the smooth model's A/B switch (sinkrise.Model; default sinkrise.DEFAULT_SWITCH)")  # fmt: skip
    ap.add_argument("--loro", action="store_true", help="leave-one-run-out check (one fit per run)")
    ap.add_argument("--loro-runs", default="", help="comma-separated run ids to leave out (default: every run)")
    ap.add_argument("--loro-chains", type=int, default=2)
    ap.add_argument("--loro-warmup", type=int, default=200)
    ap.add_argument("--loro-draws", type=int, default=200)
    ap.add_argument("--out", default=str(ROOT / "results"))
    ap.add_argument("--doc", default=str(ROOT / "docs" / "dem-calibration.md"))
    ap.add_argument("--reuse", action="store_true")
    ap.add_argument("--force", action="store_true")
    args = ap.parse_args(argv)
    commit = source_commit()  # the code that runs, before anything is written into the checkout
    ts = load(args.data)
    base = Params.paper()
    out = Path(args.out)

    def fit(runs, variant, name, loro=False):
        path = out / f"{name}.nc"
        chains, warmup, draws = (
            (args.loro_chains, args.loro_warmup, args.loro_draws) if loro else (args.chains, args.warmup, args.draws)
        )
        settings = FitSettings(variant=variant, chains=chains, warmup=warmup, draws=draws, seed=args.seed,
                               map_starts=8 if loro else FitSettings.map_starts, progress=False,
                               solver=args.solver, switch=args.switch)  # fmt: skip
        saved = reusable_fit(path, settings, [r.run_id for r in runs], [args.data], args.force) if args.reuse else None
        if saved is not None:
            return saved
        # every fit padded to the longest run: leave-one-run-out fits share compiled programs
        idata = calibrate(TrajectorySet(runs, ts.attrs).validate(), settings, base, data_files=[args.data],
                          pad_to=max(len(r.t) for r in ts.runs))  # fmt: skip
        save_idata(idata, path, force=args.force)
        print("fitted", name, flush=True)
        return idata

    fits = {v: fit(ts.runs, v, f"dem-{v}") for v in ("derived", "paper")}
    C_dem, C_se, vc_rows, n_strokes = force_estimates(Path(args.ao), bins=VC_BINS)
    ids = ", ".join(f"{r.run_id}" for r in ts.runs)
    lines = ["# Calibration against the LIGGGHTS DEM runs", "",
             f"Generated by `python inference/fit_dem.py` at commit {commit} (do not edit).", "",
             f"Data: `{Path(args.data).name}`, {len(ts.runs)} runs ({ids}); depths downsampled to 0.05 s with "
             "per-point σ from the DEM series; the AO's R, ρ_m and the bed depth H are each run's own.",
             "Other fixed parameters are the paper's (`Params.paper()`).", ""]  # fmt: skip
    table, cmp = loo_table(fits)
    for variant, idata in fits.items():
        fig = plot_run_bands(idata)
        fig_path = Path(args.doc).parent / "figures" / f"dem-bands-{variant}.png"  # beside the report
        fig_path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(fig_path, dpi=100)
        v3 = vc_at(idata, 0.3)
        C = idata.posterior["C"].values.ravel()
        lines += [f"## Variant `{variant}`", "", fit_header(idata), "", posterior_table(idata), "",
                  f"Posterior C = {np.median(C):.0f} N/m [{np.quantile(C, 0.03):.0f}, {np.quantile(C, 0.97):.0f}]; "
                  f"v_c(0.3 m) = {v3[0]:.3g} m/s [{v3[1]:.3g}, {v3[2]:.3g}].", "",
                  f"![posterior predictive bands, {variant}](figures/dem-bands-{variant}.png)", ""]  # fmt: skip
    checks = {v: predictive_check(idata, ts, base) for v, idata in fits.items()}
    lines += ["## In-sample fit per run", "",
              "RMSE of the posterior predictive median and the share of observations inside the 90 % predictive "
              "band (noise included), each variant fitted to all runs.", "",
              "| run | " + " | ".join(f"RMSE `{v}` (m) | inside 90 % `{v}`" for v in fits) + " |",
              "|---|" + "---|---|" * len(fits)]  # fmt: skip
    for k, r in enumerate(ts.runs):
        lines.append(
            f"| {r.run_id} | " + " | ".join(f"{checks[v][k][0]:.4f} | {checks[v][k][1]:.2f}" for v in fits) + " |"
        )
    lines += [""]
    lines += ["## DEM-measured resistance beside the posterior", "",
              f"From the 1 kHz contact force ({n_strokes} strokes, `sinkrise.dem.analysis`): "
              f"C = {C_dem:.0f} ± {C_se:.0f} N/m (peak force per stroke / depth over the strokes below v_c).", "",
              "Posterior v_c at the bin centre: median [94 % interval] of each variant.", "",
              "| depth bin (m) | DEM median v_c from the force plateau (m/s) | strokes | "
              + " | ".join(f"posterior v_c, `{v}` (m/s)" for v in fits) + " |",
              "|---|---|---|" + "---|" * len(fits)]  # fmt: skip
    for lo, hi, m, n in vc_rows:
        post = [vc_at(idata, 0.5 * (lo + hi)) for idata in fits.values()]
        lines.append(f"| {lo:.2f}–{hi:.2f} | {m:.3g} | {n} | "
                     + " | ".join(f"{q[0]:.3g} [{q[1]:.3g}, {q[2]:.3g}]" for q in post) + " |")  # fmt: skip
    lines += ["", "## `paper` vs `derived` (PSIS-LOO, one run = one observation)", "", table, ""]
    if args.loro:
        chosen = [x for x in args.loro_runs.split(",") if x] or [r.run_id for r in ts.runs]
        unknown = sorted(set(chosen) - {r.run_id for r in ts.runs})
        if unknown:
            raise SystemExit(f"--loro-runs: unknown run ids {unknown}")
        note = []
        if len(chosen) < len(ts.runs):
            note = [f"Left out in turn: {len(chosen)} of the {len(ts.runs)} runs (`--loro-runs`); the others were "
                      "not run for lack of CPU time.", ""]  # fmt: skip
        lines += ["## Leave one run out (`derived`)", "", *note,
                  "Each fit uses the other runs, with shorter settings than the main fits (one fit per run; "
                  "listed per fit with its R-hat and divergences).",
                  "",
                  "| left-out run | RMSE of predictive median (m) | share inside 90 % band | MAP starts, chains × (warmup + draws) "
                  "| max R-hat | divergences |",
                  "|---|---|---|---|---|---|"]  # fmt: skip
        for k, r in enumerate(ts.runs):
            if r.run_id not in chosen:
                continue
            others = [x for j, x in enumerate(ts.runs) if j != k]
            idata_k = fit(others, "derived", f"dem-derived-without-{r.run_id}", loro=True)
            ((rmse, cover),) = predictive_check(idata_k, TrajectorySet([r], ts.attrs).validate(), base)
            _, _, summ = diagnostics(idata_k)
            div = int(np.asarray(idata_k.sample_stats["diverging"]).sum())
            st = json.loads(idata_k.posterior.attrs["sampler"])
            how = f"{st['map_starts']}, {st['chains']} × ({st['warmup']} + {st['draws']})"
            lines.append(
                f"| {r.run_id} | {rmse:.4f} | {cover:.2f} | {how} | {float(summ['r_hat'].max()):.3f} | {div} |"
            )
            print("left out", r.run_id, rmse, cover, flush=True)
        lines.append("")
    else:
        lines += ["Leave-one-run-out was not run for this report (`--loro`); `docs/dem-prediction.md` gives it, "
                  "with stacking weights, for every model whose 12 leave-one-run-out fits are archived.", ""]  # fmt: skip
    lines += ["Settings: " + json.dumps({"chains": args.chains, "warmup": args.warmup, "draws": args.draws,
                                         "seed": args.seed}), ""]  # fmt: skip
    write_text(args.doc, "\n".join(lines))
    print("wrote", args.doc)


if __name__ == "__main__":
    main()
