"""Predict DEM runs that no fit has seen, for every model and likelihood; write docs/dem-prediction.md.

    python inference/predict_dem.py [--models paper,derived,speed,amplitude,speed-amplitude,ratchet,...]
                                    [--likelihoods iid,ou,rate] [--chains 2 --warmup 200 --draws 200]
                                    [--loro] [--seeds 0,1] [--out results/prediction] [--reuse]

This is the validation step, the one place that reads the validation runs
(data/dem/lab-validation-trajectories.nc, never fitted; tests/test_validation_data.py checks that
nothing else reads them) and the finite-size control runs (data/dem/paper-finite-size-trajectories.nc,
the paper's box), and the replicate runs (data/dem/lab-replicates-trajectories.nc: training points
in a bed poured from another seed, the DEM's own run-to-run spread). Every fit sees the 12 training
runs (data/dem/lab-trajectories.nc) only.

Per model x likelihood: a fit to all 12 training runs (NUTS; `sinkrise.calibration.calibrate`),
its prediction of every validation and finite-size run (RMSE of the predictive median, shares
inside the 50 % and 90 % bands, the 90 % band's mean width, CRPS, `calibration.run_scores`), the
posterior physical parameters beside the DEM-measured C and v_c, and with `--loro` exact
leave-one-run-out on the 12 training runs (one fit per run left out) with stacking weights from
the leave-one-run-out predictive densities, and PSIS-LOO from the fits to all 12 beside them (a
pair without its exact refits joins the stacking only where every run's Pareto k allows).
`--seeds 0,1` refits the best model with a second seed and reports R-hat over the chains of both.
Fits are saved under --out and reused with --reuse (the script resumes: a fit already on disk is
read, not redone, when it stands for the one asked: the same settings and runs, at least as many
chains and draws, `calibration.reuse_mismatch`; any other is refitted, and the script says why).

Every fit is also kept, compact, in the repository: `inference/fits/prediction/NAME.nc` (the
leave-one-run-out fits under `loro/`; `--loro-pairs` chooses which pairs get them) holds its
posterior, sample statistics, run metadata and provenance (about 0.2 MB; the predictive and the
log-likelihood, 6 MB, are left out because the report recomputes predictions from the posterior).
`--reuse` reads a fit from --out and, where it is not there, from that archive, so the report can
be regenerated on a fresh checkout without the hours of fitting; each fit's provenance records the
commit that made it.
"""

from __future__ import annotations

import argparse
import gc
import itertools
import json
import os
import sys
import time
from pathlib import Path

from sinkrise import FAST_COMPILE_FLAGS, use_fast_compile

# --fast-compile acts before JAX starts its backend, which importing sinkrise.calibration does
# (blackjax computes at import); XLA reads its flags then
if __name__ == "__main__" and "--fast-compile" in sys.argv[1:]:
    use_fast_compile()

import arviz as az  # noqa: E402
import jax  # noqa: E402
import numpy as np  # noqa: E402

jax.config.update("jax_enable_x64", True)
if __name__ == "__main__":
    from sinkrise import use_cpu_devices

    use_cpu_devices()  # NUTS chains of the fits made in this process spread over its cores

import matplotlib  # noqa: E402

matplotlib.use("Agg")

from sinkrise import MODELS, LearnedCorrection, Params, name_of, source_commit  # noqa: E402
from sinkrise.calibration import (  # noqa: E402
    LIKELIHOODS,
    FitJob,
    FitSettings,
    compact_fit,
    fitted_model,
    log_predictive_density,
    max_rhat,
    predict_trajectories,
    psis_loo_by_run,
    reuse_mismatch,
    run_fit_job,
    run_log_likelihood,
    run_scores,
    stacking_weights,
    vc_at,
)
from sinkrise.data import TrajectorySet, atomic_path, load, write_text  # noqa: E402
from sinkrise.dem.analysis import force_estimates  # noqa: E402
from sinkrise.dem.reproducibility import replicate_pairs, rise_speed  # noqa: E402
from sinkrise.engine import SCHEDULER_HELP, connect, fan_out  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DEM = ROOT / "data" / "dem"
TRAIN = DEM / "lab-trajectories.nc"
VALIDATION = DEM / "lab-validation-trajectories.nc"  # read here and nowhere else
FINITE_SIZE = DEM / "paper-finite-size-trajectories.nc"
REPLICATES = DEM / "lab-replicates-trajectories.nc"  # training (A, f) points in a bed poured from another seed
ARCHIVE = ROOT / "inference" / "fits" / "prediction"  # compact copies of the main fits (committed)
VC_BINS = (0.0, 0.15, 0.25, 0.35, 0.6)
TARGETS = {"in90_min": 0.8, "in50_pooled": (0.4, 0.6), "rmse_median": 0.015, "width90_mean": 0.05, "noise": 0.01,
           "C_factor": 1.5, "rhat": 1.01}  # fmt: skip


def release_compiled():
    """Drop JAX's compiled programs between models. Each XLA executable holds memory maps, and a
    report over 25 fits (and their leave-one-run-out fits) passed the kernel's `vm.max_map_count`
    (65530 by default) after 16-19 min: LLVM "Cannot allocate memory" and a segfault with 18 GiB
    free (session 26); 300 small programs take 1400 maps here, and this call gives back all but 80.
    Called as the report starts each model's predictions (the likelihoods of one model share their
    trajectory programs) and before each pair's leave-one-run-out predictions; with it the full
    report's process peaked at 11621 maps (session 27)."""
    jax.clear_caches()
    gc.collect()


def archived(out: Path) -> Path:
    """Where a fit's compact copy is kept: the main fits in ARCHIVE, leave-one-run-out fits in ARCHIVE/loro."""
    return ARCHIVE / ("loro" if "-without-" in out.name else "") / out.name


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--models", default=",".join(MODELS))
    ap.add_argument("--likelihoods", default=",".join(LIKELIHOODS))
    ap.add_argument("--chains", type=int, default=2)
    ap.add_argument("--warmup", type=int, default=200)
    ap.add_argument("--draws", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--seeds", default="", help="e.g. 0,1: refit the best model with these seeds (R-hat over both)")
    ap.add_argument("--loro", action="store_true", help="exact leave-one-run-out on the training runs")
    ap.add_argument("--loro-pairs", default="",
                    help="with --loro, only these model/likelihood pairs, e.g. derived/iid,ratchet/ou (default: all)")  # fmt: skip
    ap.add_argument("--loro-warmup", type=int, default=150, help="NUTS warmup of each leave-one-run-out fit")
    ap.add_argument("--loro-draws", type=int, default=150, help="NUTS draws of each leave-one-run-out fit")
    ap.add_argument("--n-pred", type=int, default=200, help="posterior draws per prediction")
    ap.add_argument("--out", default=str(ROOT / "results" / "prediction"))
    ap.add_argument("--doc", default=str(ROOT / "docs" / "dem-prediction.md"))
    ap.add_argument("--figures", default=str(ROOT / "docs" / "figures"))
    ap.add_argument("--reuse", action="store_true", help="read fits already saved under --out")
    ap.add_argument("--fits-only", action="store_true", help="make the fits, write no report")
    ap.add_argument(
        "--available",
        action="store_true",
        help="report only the model x likelihood fits already saved under --out (implies --reuse)",
    )
    ap.add_argument(
        "--fast-compile",
        action="store_true",
        help="XLA's fast-compile flags (sinkrise.FAST_COMPILE_FLAGS), for a report whose fits are "
        "all on disk: compiling the predictions' programs is ~90 %% of such a run, and these flags made it 2.4x "
        "faster with the same report; a fit still to be made would run about 1.5x slower",
    )
    ap.add_argument("--scheduler", default="local", help="where the fits run: " + SCHEDULER_HELP)
    ap.add_argument("--workers", type=int, default=None, help="LocalCluster workers (default: the CPU count)")
    args = ap.parse_args(argv)
    if args.fast_compile and os.environ.get("XLA_FLAGS") != FAST_COMPILE_FLAGS:
        why = (
            "the caller's XLA_FLAGS are kept"
            if "XLA_FLAGS" in os.environ
            else "it acts only in a script run as a program"
        )
        print(f"--fast-compile: not applied ({why})", flush=True)
    args.commit = source_commit()  # the code that runs, before anything is written into the checkout
    args.reuse = args.reuse or args.available
    args.missing, args.loro_missing, args.loro_partial = [], [], {}
    models = [m for m in args.models.split(",") if m]
    liks = [x for x in args.likelihoods.split(",") if x]
    for m in models:
        if m not in MODELS:
            raise SystemExit(f"--models: unknown model {m!r}; known: {', '.join(MODELS)}")
    for x in liks:
        if x not in LIKELIHOODS:
            raise SystemExit(f"--likelihoods: unknown likelihood {x!r}; known: {', '.join(LIKELIHOODS)}")
    train = load(TRAIN)
    base = Params.paper()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    pad = max(len(r.t) for r in train.runs)

    def job(model, lik, name, seed=args.seed, leave_out=None):
        loro = leave_out is not None
        warmup, draws = (args.loro_warmup, args.loro_draws) if loro else (args.warmup, args.draws)
        settings = FitSettings(variant=model, likelihood=lik, chains=args.chains, warmup=warmup, draws=draws,
                               seed=seed, map_starts=8, progress=False)  # fmt: skip
        ids = tuple(r.run_id for r in train.runs if r.run_id != leave_out)
        return FitJob(data=str(TRAIN), out=str(out / f"{name}.nc"), settings=settings, run_ids=ids, pad_to=pad)

    saved_at, told = {}, set()

    def saved(j):
        """The saved fit that stands for job `j` (under --out, else in the archive), or None: a fit
        made with other settings, fewer chains or draws, or other runs or data is not reused
        (`reuse_mismatch`), and the first time one is passed over the script says why."""
        if j.out not in saved_at:
            saved_at[j.out] = None
            for path in (Path(j.out), archived(Path(j.out))):
                if not path.exists():
                    continue
                why = reuse_mismatch(az.from_netcdf(path), j.settings, j.run_ids, [j.data])
                if why is None:
                    saved_at[j.out] = path
                    break
                if path not in told:
                    told.add(path)
                    print(f"{path.name}: the saved fit is not reused ({why})", flush=True)
        return saved_at[j.out]

    def on_disk(j):
        return saved(j) is not None

    def fit_all(jobs: dict):
        """Every job not on disk (all of them without --reuse), fanned out on the engine; each fit is
        copied, compact, into the archive (`archived`) and read from there when --out lacks it."""
        todo = [j for j in jobs.values() if not (args.reuse and on_disk(j))]
        for j in todo:
            Path(j.out).unlink(missing_ok=True)
            saved_at.pop(j.out, None)

        def keep(j, fresh):  # the compact copy of a fit just made (fresh), or of one the archive lacks
            out, arch = Path(j.out), archived(Path(j.out))
            if not out.exists():
                return
            if not fresh:  # a fit under --out that stands for the job, the archive's copy does not
                if saved(j) != out or (arch.exists() and reuse_mismatch(az.from_netcdf(arch), j.settings,
                                                                         j.run_ids, [j.data]) is None):  # fmt: skip
                    return
            arch.parent.mkdir(parents=True, exist_ok=True)
            with atomic_path(arch) as tmp:
                compact_fit(az.from_netcdf(out)).to_netcdf(tmp)

        t0 = time.perf_counter()
        # each fit archived as it ends (in this process or on the cluster), so that a run stopped
        # part-way (hours of leave-one-run-out) resumes from the archive on any machine
        fan_out(run_fit_job, todo, client, progress=True, desc="fits", on_done=lambda i, _: keep(todo[i], fresh=True))
        if todo:
            print(f"{len(todo)} fits in {time.perf_counter() - t0:.0f} s", flush=True)
        fits = {}
        for k, j in jobs.items():
            keep(j, fresh=False)
            fits[k] = az.from_netcdf(saved(j))
        return fits

    def fit(runs, model, lik, name, seed=args.seed):  # one more fit (the second seed of the best model)
        return fit_all({0: job(model, lik, name, seed)})[0]

    client, close = connect(args.scheduler, n_workers=args.workers)
    try:
        grid = {(m, x): job(m, x, f"{m}-{x}") for m in models for x in liks}
        if args.available:
            missing = [f"{m}/{x}" for (m, x), j in grid.items() if not on_disk(j)]
            grid = {k: j for k, j in grid.items() if on_disk(j)}
            if missing:
                print(
                    f"--available: reporting without {', '.join(missing)} (not fitted with these settings)", flush=True
                )
            args.missing = missing
        fits = fit_all(grid)
        loro = {}
        if args.loro:
            pairs = [tuple(p.split("/")) for p in args.loro_pairs.split(",") if p] or list(fits)
            unknown = [f"{m}/{x}" for m, x in pairs if (m, x) not in fits]
            if unknown:
                raise SystemExit(f"--loro-pairs: not among the fitted pairs: {', '.join(unknown)}")
            jobs = {(m, x, r.run_id): job(m, x, f"{m}-{x}-without-{r.run_id}", leave_out=r.run_id)
                    for m, x in pairs for r in train.runs}  # fmt: skip
            if args.available:  # only the pairs whose twelve leave-one-run-out fits are all on disk
                n_on_disk = {k: sum(on_disk(jobs[(*k, r.run_id)]) for r in train.runs) for k in pairs}
                done = [k for k in pairs if n_on_disk[k] == len(train.runs)]
                args.loro_partial = {k: n for k, n in n_on_disk.items() if k not in done}
                args.loro_missing = [f"{m}/{x}" for m, x in pairs if (m, x) not in done]
                pairs, jobs = done, {k: j for k, j in jobs.items() if k[:2] in done}
            held = fit_all(jobs)
            if args.fits_only:  # the scores below are the report's
                return
            for m, x in pairs:
                release_compiled()
                lpd, scores, rhats = [], [], []
                for r in train.runs:
                    pred = predict_trajectories(held[m, x, r.run_id], TrajectorySet([r], train.attrs).validate(),
                                                n_draws=args.n_pred)  # fmt: skip
                    lpd.append(float(log_predictive_density(pred)[0]))
                    scores.append(run_scores(pred)[0])
                    rhats.append(max_rhat(held[m, x, r.run_id]))
                loro[(m, x)] = {"lpd": lpd, "scores": scores, "rhat": rhats}
        if args.fits_only:
            return
        write_report(args, fits, loro, train, base, fit)
    finally:
        close()


def _pooled(scores):
    n = np.array([s["n"] for s in scores], float)
    return {k: float(np.sum(n * [s[k] for s in scores]) / n.sum()) for k in ("in50", "in90", "width90", "crps")}


def write_report(args, fits, loro, train, base, fit):
    from sinkrise.plotting import plt

    val = load(VALIDATION)
    finite = load(FINITE_SIZE) if FINITE_SIZE.exists() else None
    reps = load(REPLICATES) if REPLICATES.exists() else None
    sets = {"validation": val, **({"finite-size": finite} if finite is not None else {}),
            **({"replicates": reps} if reps is not None else {}), "training": train}  # fmt: skip
    preds = {}
    for _, of_model in itertools.groupby(fits.items(), key=lambda item: item[0][0]):
        release_compiled()
        for key, idata in of_model:
            for name, ts in sets.items():
                # the training runs with their own fitted rates under `"rate"` (a new run draws one)
                preds[key, name] = predict_trajectories(idata, ts, n_draws=args.n_pred,
                                                        rates="fitted" if name == "training" else "new")  # fmt: skip
    scores = {k: run_scores(p) for k, p in preds.items()}
    C_dem, C_se, vc_rows, n_strokes = force_estimates(DEM / "lab-ao.nc", bins=VC_BINS)
    label = {k: f"{k[0]} / {k[1]}" for k in fits}
    L = ["# Predicting DEM runs that no fit has seen", "",
         f"Generated by `python inference/predict_dem.py` at commit {args.commit} (do not edit).", "",
         f"Every fit sees the {len(train.runs)} training runs of `{TRAIN.name}` only; the {len(val.runs)} validation "
         f"runs of `{VALIDATION.name}` (lab box, new (A, f) points) and the finite-size control runs of "
         f"`{FINITE_SIZE.name}` (the paper's box, {len(finite.runs) if finite else 0} runs) are predicted, never "
         "fitted. Settings asked for (with `--reuse` an archived fit with at least as many chains and draws stands "
         "in; each fit's own size is in 'The fits'): " + json.dumps({"chains": args.chains, "warmup": args.warmup, "draws": args.draws,
                                            "seed": args.seed, "predictive draws": args.n_pred,
                                            "leave-one-run-out warmup/draws": [args.loro_warmup, args.loro_draws]})
         + ".", ""]  # fmt: skip
    # the independent and the OU likelihood are every model's; the per-run rate likelihood is an addition
    core = [p for p in args.missing if not p.endswith("/rate")]
    no_rate = [p.split("/")[0] for p in args.missing if p.endswith("/rate")]
    if core:
        L += [f"**Partial report**: not fitted with these settings (neither under --out nor in "
              "`inference/fits/prediction`; a fit made with other settings or fewer draws is not reused), so absent "
              f"from every table: {', '.join(core)}. Fits made before the archive existed were not kept; "
              "`git log -p docs/dem-prediction.md` shows the earlier reports that scored them.", ""]  # fmt: skip
    if no_rate:
        with_rate = [m for m, x in fits if x == "rate"]
        L += [f"The per-run rate likelihood (`rate`, beside the independent and the OU one) is fitted for "
              f"{', '.join(with_rate) or 'no model'} only; not for {', '.join(no_rate)}.", ""]  # fmt: skip
    # summary per model
    L += ["## Summary: prediction of the validation runs", "",
          "Per model and likelihood, over the validation runs: median RMSE of the predictive median, the smallest "
          "per-run share inside the 90 % band, the pooled shares inside the 50 % and 90 % bands, the mean 90 % band "
          "width, mean CRPS; the noise scale (sigma_model, and for `ou` the innovation at the data's 0.05 s "
          "spacing; `rate` fits give each run its own dh/dt scale e^b, b ~ N(0, sigma_rate^2), and predict a new "
          "run with a new b); posterior C against the DEM force data.", "",
          "| model / likelihood | median RMSE (m) | min in 90 % | pooled in 50 % | pooled in 90 % | mean 90 % width (m) "
          "| CRPS (m) | sigma_model (m) | innovation (m) | C (N/m) | C / C_DEM | max R-hat |",
          "|---|---|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    summary = {}
    for key, idata in fits.items():
        sc = scores[key, "validation"]
        pooled = _pooled(sc)
        post = idata.posterior
        sig = float(post["sigma_model"].median())
        innov = sig
        if "tau_noise" in post:
            tau = post["tau_noise"].values.ravel()
            innov = float(np.median(post["sigma_model"].values.ravel() * np.sqrt(-np.expm1(-2 * 0.05 / tau))))
        C = float(post["C"].median())
        rhat = max_rhat(idata)
        row = {"rmse": float(np.median([s["rmse"] for s in sc])), "in90_min": min(s["in90"] for s in sc), **pooled,
               "sigma": sig, "innov": innov, "C": C, "C_ratio": C / C_dem, "rhat": rhat}  # fmt: skip
        summary[key] = row
        L.append(f"| {label[key]} | {row['rmse']:.4f} | {row['in90_min']:.2f} | {row['in50']:.2f} | {row['in90']:.2f} | "
                 f"{row['width90']:.4f} | {row['crps']:.4f} | {sig:.4f} | {innov:.4f} | {C:.0f} | {C / C_dem:.2f} | "
                 f"{rhat:.3f} |")  # fmt: skip
    best = min(summary, key=lambda k: summary[k]["crps"])
    L += ["", f"Best by mean CRPS on the validation runs: **{label[best]}**.", ""]
    L += targets_section(best, summary, args, fits, train, fit, "## Targets for the best model")
    mixed = [k for k in summary if summary[k]["rhat"] < 1.01]
    if summary[best]["rhat"] >= 1.01 and mixed:  # a model to use needs chains that agree
        settled = min(mixed, key=lambda k: summary[k]["crps"])
        L += [f"Its chains do not agree (max R-hat {summary[best]['rhat']:.3f}). Best by mean CRPS among the fits "
              f"whose chains do (max R-hat < 1.01): **{label[settled]}**.", ""]  # fmt: skip
        L += targets_section(settled, summary, args, fits, train, fit,
                             "## Targets for the best model whose chains agree")  # fmt: skip
    # misses of every model
    L += ["## How far each model misses the targets (validation runs)", "",
          "| model / likelihood | min in 90 % (≥ 0.80) | pooled in 50 % (0.40–0.60) | median RMSE (≤ 0.015 m) "
          "| mean 90 % width (≤ 0.05 m) | noise (≤ 0.01 m) | C / C_DEM (0.67–1.5) |",
          "|---|---|---|---|---|---|---|"]  # fmt: skip
    for key, r in summary.items():
        L.append(f"| {label[key]} | {r['in90_min']:.2f} | {r['in50']:.2f} | {r['rmse']:.3f} | {r['width90']:.3f} | "
                 f"{r['innov']:.3f} | {r['C_ratio']:.2f} |")  # fmt: skip
    L.append("")
    # interpolation against extrapolation in the stroke's peak speed
    v_train = max(2 * np.pi * r.A * r.f for r in train.runs)
    inside = np.array([2 * np.pi * r.A * r.f <= v_train for r in val.runs])
    outside = [f"{r.run_id} (A w = {2 * np.pi * r.A * r.f:.1f} m/s)" for r, i in zip(val.runs, inside) if not i]
    L += ["## Inside and outside the training runs' stroke speeds", "",
          f"The fastest training stroke has A w = {v_train:.1f} m/s; "
          + (f"the validation runs beyond it: {', '.join(outside)}. " if outside else "no validation run is faster. ")
          + "Per model, the validation runs split by that speed: median RMSE and mean CRPS.", "",
          "| model / likelihood | median RMSE, inside (m) | mean CRPS, inside (m) | median RMSE, outside (m) "
          "| mean CRPS, outside (m) |", "|---|---|---|---|---|"]  # fmt: skip
    split = {}
    for key in fits:
        sc = scores[key, "validation"]
        part = [[s for s, i in zip(sc, inside) if i == want] for want in (True, False)]
        cell = [(f"{np.median([s['rmse'] for s in q]):.4f}", f"{np.mean([s['crps'] for s in q]):.4f}") if q
                else ("–", "–") for q in part]  # fmt: skip
        split[key] = np.mean([s["crps"] for s in part[0]]) if part[0] else np.inf
        L.append(f"| {label[key]} | {cell[0][0]} | {cell[0][1]} | {cell[1][0]} | {cell[1][1]} |")
    if outside:
        b_in = min(split, key=split.get)
        L += ["", f"Best by mean CRPS on the validation runs inside the training speeds: **{label[b_in]}**."]
    L.append("")
    # residual structure in sample: why a likelihood that respects trajectories
    L += ["## Residuals of the fitted runs", "",
          "Lag-1 autocorrelation (at the data's 0.05 s spacing) of the residuals of each training run against its "
          "fit's posterior predictive median: median and range over the 12 runs. Independent errors would give ≈ 0.", "",
          "| model / likelihood | median lag-1 autocorrelation | min | max |", "|---|---|---|---|"]  # fmt: skip
    for key in fits:
        pr = preds[key, "training"]
        med = np.median(pr["model"], 0)
        ac = []
        for j in range(med.shape[0]):
            m = np.asarray(pr["batch"].mask[j])
            r = np.asarray(pr["batch"].h[j])[m] - med[j][m]
            r = r - r.mean()
            ac.append(float(np.sum(r[1:] * r[:-1]) / np.sum(r * r)))
        L.append(f"| {label[key]} | {np.median(ac):.2f} | {min(ac):.2f} | {max(ac):.2f} |")
    L.append("")
    # per run
    for name, ts in sets.items():
        if name == "training":
            continue
        L += [f"## Per run: {name}", "",
              "RMSE (m) / share inside the 90 % band / CRPS (m) of each model's prediction.", "",
              "The DEM's own numbers first: its mean rise speed over the first 2 s, and its depth change over the "
              "first 0.3 s (the AO starts from rest in a static bed; a positive value is an initial sinking "
              "transient no model here has).", "",
              "| run | A (m) | f (Hz) | DEM rise speed, first 2 s (cm/s) | DEM h(0.3 s) − h0 (cm) | "
              + " | ".join(label[k] for k in fits) + " |",
              "|---|---|---|---|---|" + "---|" * len(fits)]  # fmt: skip
        for j, r in enumerate(ts.runs):
            cells = [f"{scores[k, name][j]['rmse']:.3f} / {scores[k, name][j]['in90']:.2f} / "
                     f"{scores[k, name][j]['crps']:.3f}" for k in fits]  # fmt: skip
            k03 = min(int(np.searchsorted(r.t, 0.3)), len(r.t) - 1)
            L.append(f"| {r.run_id} | {r.A:g} | {r.f:g} | {100 * rise_speed(r.t, r.h):.1f} | "
                     f"{100 * (r.h[k03] - r.h[0]):.1f} | " + " | ".join(cells) + " |")  # fmt: skip
        L.append("")
    if finite is not None:
        lab_by_af = {r.design_point: r for r in train.runs}
        L += ["## Finite size: the paper's box against the lab box", "",
              "Mean rise speed over the first 2 s at the same (A, f); the paper-box runs start deeper "
              "(their settled bed stands higher, docs/dem.md), so box and depth are confounded.", "",
              "| (A, f) | paper box h0 (m) | paper box (cm/s) | lab box h0 (m) | lab box (cm/s) | best model's 90 % band of "
              "the paper-box rise speed (cm/s) |", "|---|---|---|---|---|---|"]  # fmt: skip
        pb = preds[best, "finite-size"]
        for j, r in enumerate(finite.runs):
            lab = lab_by_af.get(r.design_point)
            m = np.asarray(pb["batch"].mask[j])
            tt = np.asarray(pb["batch"].t[j])[m]
            sp = [rise_speed(tt, d[j][m]) for d in pb["noisy"]]
            lo, hi = np.quantile(sp, [0.05, 0.95])
            L.append(f"| ({r.A:g}, {r.f:g}) | {r.h0:.3f} | {100 * rise_speed(r.t, r.h):.1f} | "
                     + (f"{lab.h0:.3f} | {100 * rise_speed(lab.t, lab.h):.1f}" if lab else "– | –")
                     + f" | [{100 * lo:.1f}, {100 * hi:.1f}] |")  # fmt: skip
        L.append("")
    if reps is not None:
        L += replicates_section(train, reps, scores, summary, fits, label, best, preds, Path(args.figures), plt)
    # PSIS-LOO of the fits to all 12, beside the exact leave-one-run-out
    psis = {}
    for key, idata in fits.items():
        ll = run_log_likelihood(preds[key, "training"])
        chains = idata.posterior.sizes["chain"]
        psis[key] = psis_loo_by_run(ll, chains=chains if ll.shape[0] % chains == 0 else 1)
    good_k = min(p["good_k"] for p in psis.values())
    L += ["## PSIS-LOO of the fits to all runs against exact leave-one-run-out", "",
          "PSIS-LOO (arviz's `loo`, one training run per observation) from each fit to all 12 training runs, on the "
          f"{args.n_pred} posterior draws of the predictions; arviz trusts an estimate whose Pareto k is ≤ "
          f"{good_k:.2f} at this many draws. Beside it the exact leave-one-run-out elpd where all 12 refits exist.",
          "", "| model / likelihood | elpd (PSIS) | runs with k ≤ good | max k | elpd (exact) | PSIS − exact |",
          "|---|---|---|---|---|---|"]  # fmt: skip
    for key, p in psis.items():
        n_good = int(np.sum(p["k"] <= p["good_k"]))
        exact = f"{np.sum(loro[key]['lpd']):.1f}" if key in loro else "–"
        diff = f"{p['elpd'] - np.sum(loro[key]['lpd']):+.1f}" if key in loro else "–"
        L.append(f"| {label[key]} | {p['elpd']:.1f} | {n_good} of {len(p['k'])} | {np.max(p['k']):.2f} | {exact} | "
                 f"{diff} |")  # fmt: skip
    psis_only = [k for k, p in psis.items() if k not in loro and np.all(p["k"] <= p["good_k"])]
    L += ["", "A pair without its 12 exact refits joins the stacking with its PSIS estimates only where every run's "
          "k is ≤ good: " + (", ".join(label[k] for k in psis_only) if psis_only else "none") + ".", ""]  # fmt: skip
    # LORO and stacking
    if loro or psis_only:
        keys = list(loro) + psis_only
        lpd = np.array([loro[k]["lpd"] if k in loro else psis[k]["lpd"] for k in keys])
        w = stacking_weights(lpd)
        L += ["## Leave one run out (training runs) and stacking", "",
              "Each training run left out in turn, the model fitted to the other 11 and the left-out run predicted; "
              "elpd = sum of the exact leave-one-run-out log predictive densities (whole trajectories under each "
              "fit's own error model); stacking weights maximise the pooled leave-one-run-out predictive density. "
              "The last column is the largest R-hat of each of the 12 fits, their range and how many exceed 1.1: an "
              "elpd whose fits have not mixed rests on their chains' disagreement, so read it with care.", "",
              "| model / likelihood | elpd (LORO) | median RMSE (m) | pooled in 90 % | pooled in 50 % | stacking weight "
              "| max R-hat of the 12 fits |",
              "|---|---|---|---|---|---|---|"]  # fmt: skip
        for i, k in enumerate(keys):
            if k not in loro:  # PSIS estimates: no refits, so no scores of left-out runs
                L.append(f"| {label[k]} (PSIS) | {lpd[i].sum():.1f} | – | – | – | {w[i]:.2f} | – |")
                continue
            sc, rh = loro[k]["scores"], np.asarray(loro[k]["rhat"])
            pooled = _pooled(sc)
            L.append(f"| {label[k]} | {lpd[i].sum():.1f} | {np.median([s['rmse'] for s in sc]):.4f} | "
                     f"{pooled['in90']:.2f} | {pooled['in50']:.2f} | {w[i]:.2f} | "
                     f"{rh.min():.3f}–{rh.max():.3f} ({int(np.sum(rh > 1.1))} > 1.1) |")  # fmt: skip
        L.append("")
        if args.loro_missing or len(loro) < len(fits):
            part = args.loro_partial
            absent = [label[k] + (f" ({part[k]} of {len(train.runs)} fits archived with these settings)" if part.get(k) else "")
                      for k in fits if k not in loro]  # fmt: skip
            L += [f"Leave-one-run-out fits exist for {len(loro)} of the {len(fits)} pairs; not run for: "
                  f"{', '.join(absent)} (`--loro --loro-pairs MODEL/LIKELIHOOD`, 12 fits each). The stacking weights "
                  "are over the pairs in the table only.", ""]  # fmt: skip
    else:
        L += ["## Leave one run out", "", "Not run in this report (rerun with `--loro`: 12 fits per model and "
              "likelihood).", ""]  # fmt: skip
    # parameters against the DEM's force data
    L += ["## Posterior physical parameters beside the DEM's force data", "",
          f"DEM (1 kHz contact force, {n_strokes} strokes): C = {C_dem:.0f} ± {C_se:.0f} N/m; v_c by depth: "
          + "; ".join(f"{lo:.2f}–{hi:.2f} m: {m:.2f} m/s ({n} strokes)" for lo, hi, m, n in vc_rows) + ".", "",
          "| model / likelihood | C (N/m) [94 %] | v_c(0.3 m) (m/s) [94 %] | own parameters (median) |",
          "|---|---|---|---|"]  # fmt: skip
    for key, idata in fits.items():
        post = idata.posterior
        C = post["C"].values.ravel()
        v3 = vc_at(idata, 0.3)
        own = []
        for v in MODELS[key[0]].own_fields():
            if v in post:
                own.append(
                    f"{v} = {np.round(np.median(post[v].values.reshape(-1, *post[v].shape[2:]), 0), 3).tolist()}"
                )
        L.append(f"| {label[key]} | {np.median(C):.0f} [{np.quantile(C, 0.03):.0f}, {np.quantile(C, 0.97):.0f}] | "
                 f"{v3[0]:.2f} [{v3[1]:.2f}, {v3[2]:.2f}] | {'; '.join(own) or '–'} |")  # fmt: skip
    L.append("")
    L += fits_section(fits, label)
    # rise-speed map of the best model with the DEM runs on the same colour scale
    fig_dir = Path(args.figures)
    fig_dir.mkdir(parents=True, exist_ok=True)
    fig = rise_map(fits[best], best[0], train, val, plt)
    fig.savefig(fig_dir / "dem-prediction-rise-map.png", dpi=100)
    L += ["## Predicted mean rise speed over the (A, f) plane", "",
          f"Posterior mean of the rise speed over the first 2 s from h0 = {train.runs[0].h0:.3f} m, best model "
          f"({label[best]}); circles: training runs, squares: validation runs, coloured on the same scale by the "
          "DEM's own rise speed.", "", "![rise-speed map](figures/dem-prediction-rise-map.png)", ""]  # fmt: skip
    for key in [k for k in fits if MODELS[k[0]].find(LearnedCorrection)]:  # the hybrids
        L += correction_section(fits[key], key, label[key], train, val, fig_dir, plt)
    write_text(args.doc, "\n".join(L))
    print("wrote", args.doc)


def targets_section(key, summary, args, fits, train, fit, title) -> list:
    """The issue's targets for the model / likelihood `key`: each with met or not and its value,
    and with `--seeds` R-hat over the chains of fits with those seeds (refitted where missing)."""
    b = summary[key]
    checks = [
        ("every validation run ≥ 80 % inside the 90 % band", b["in90_min"] >= 0.8, f"min {b['in90_min']:.2f}"),
        ("pooled 40–60 % inside the 50 % band", 0.4 <= b["in50"] <= 0.6, f"{b['in50']:.2f}"),
        ("median RMSE ≤ 1.5 cm", b["rmse"] <= 0.015, f"{100 * b['rmse']:.1f} cm"),
        ("mean 90 % band width ≤ 5 cm", b["width90"] <= 0.05, f"{100 * b['width90']:.1f} cm"),
        ("noise or innovation scale ≤ 1 cm", b["innov"] <= 0.01, f"{100 * b['innov']:.2f} cm"),
        ("C within a factor 1.5 of the DEM's", 1 / 1.5 <= b["C_ratio"] <= 1.5, f"C / C_DEM = {b['C_ratio']:.2f}"),
    ]
    L = [title, "", "| target | met | value |", "|---|---|---|"]
    L += [f"| {t} | {'yes' if ok else '**no**'} | {v} |" for t, ok, v in checks]
    seeds = [int(s) for s in args.seeds.split(",") if s]
    if len(seeds) >= 2:
        extra = [fits[key] if s == args.seed else fit(train.runs, key[0], key[1], f"{key[0]}-{key[1]}-seed{s}", s)
                 for s in seeds]  # fmt: skip
        rmax = max_rhat(*extra)  # every variable and element, a hybrid's correction weights included
        L.append(f"| two fits with seeds {seeds} agree (R-hat < 1.01 over both) | {'yes' if rmax < 1.01 else '**no**'} "
                 f"| max R-hat {rmax:.3f} |")  # fmt: skip
    else:
        own = b["rhat"]  # a second seed cannot agree where the fit's own chains do not
        L.append(f"| two fits with different seeds agree (R-hat < 1.01) | not run{'' if own < 1.01 else ' (**no** within this fit)'} "
                 f"| this fit's own max R-hat {own:.3f}; rerun with `--seeds 0,1` |")  # fmt: skip
    L.append("")
    return L


def replicates_section(train, reps, scores, summary, fits, label, best, preds, fig_dir, plt) -> list:
    """The DEM against itself: training (A, f) points repeated in a bed poured from another seed
    (`sinkrise.dem.reproducibility`), and every model's prediction of those new realisations,
    with a figure of each pair and the best model's band for the replicate."""
    pairs = replicate_pairs(train, reps)
    if not pairs:
        return []
    pr = preds[best, "replicates"]
    rep_ids = [r.run_id for r in reps.runs]
    fig, axes = plt.subplots(1, len(pairs), figsize=(4 * len(pairs), 3.6), squeeze=False)
    for ax, p in zip(axes[0], pairs):
        orig, rep = train[p["run_ids"][0]], reps[p["run_ids"][1]]
        j = rep_ids.index(rep.run_id)
        m = np.asarray(pr["batch"].mask[j])
        tt = np.asarray(pr["batch"].t[j])[m]
        lo, med, hi = np.quantile(np.asarray(pr["noisy"])[:, j][:, m], [0.05, 0.5, 0.95], axis=0)
        ax.fill_between(tt, lo, hi, color="C1", alpha=0.3, label=f"{label[best]}: 90 % band")
        ax.plot(tt, med, color="C1", lw=1)
        ax.plot(orig.t, orig.h, "k.", ms=2, label="seed 1 (training run)")
        ax.plot(rep.t, rep.h, "C0.", ms=2, label="seed 2 (replicate)")
        ax.set_xlim(0, p["span"] + 0.1)
        ax.invert_yaxis()
        ax.set_xlabel("t (s)")
        ax.set_ylabel("depth h (m)")
        ax.set_title(f"A = {p['A']:g} m, f = {p['f']:g} Hz")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig_dir.mkdir(parents=True, exist_ok=True)
    fig.savefig(fig_dir / "dem-prediction-replicates.png", dpi=100)
    plt.close(fig)
    L = ["## The DEM against itself: the same (A, f) in another packing", "",
         f"Every training and validation run starts from one bed (seed 1). `{REPLICATES.name}` repeats training "
         "points in a bed poured and settled from seed 2 (docs/dem.md). The RMSE between a run and its replicate "
         "(depth changes h − h0, over the span both cover) is the DEM's own run-to-run spread; if the two are "
         "independent draws of one process, a model that predicts their mean exactly misses either by RMSE / √2 "
         "(the floor). Beside it the best model's RMSE on the original (a training run it was fitted to) and on "
         "the replicate (a run no fit has seen).", "",
         "| (A, f) | h0, seed 1 / 2 (m) | rise speed, first 2 s, seed 1 / 2 (cm/s) | span (s) | RMSE between runs "
         "(cm) | floor (cm) | lag-1 of the difference | best model's RMSE, original / replicate (cm) |",
         "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    train_ids = [r.run_id for r in train.runs]
    for p in pairs:
        s_orig = scores[best, "training"][train_ids.index(p["run_ids"][0])]["rmse"]
        s_rep = scores[best, "replicates"][rep_ids.index(p["run_ids"][1])]["rmse"]
        L.append(f"| ({p['A']:g}, {p['f']:g}) | {p['h0'][0]:.4f} / {p['h0'][1]:.4f} | "
                 f"{100 * p['rise_speed'][0]:.1f} / {100 * p['rise_speed'][1]:.1f} | {p['span']:.2f} | "
                 f"{100 * p['rmse']:.2f} | {100 * p['floor']:.2f} | {p['lag1']:.2f} | "
                 f"{100 * s_orig:.2f} / {100 * s_rep:.2f} |")  # fmt: skip
    floor = float(np.median([p["floor"] for p in pairs]))
    L += ["", f"Median floor over the {len(pairs)} pairs: **{100 * floor:.2f} cm**, against the target median RMSE "
          f"of {100 * TARGETS['rmse_median']:.1f} cm and the best model's {100 * summary[best]['rmse']:.2f} cm on the "
          "validation runs.", "",
          "Every model's prediction of the replicate runs (each predicted as a new run):", "",
          "| model / likelihood | median RMSE (m) | min in 90 % | pooled in 50 % | pooled in 90 % | CRPS (m) |",
          "|---|---|---|---|---|---|"]  # fmt: skip
    fig_line = ["", "Each pair: the training run (seed 1, black), its replicate (seed 2, blue) and the best model's "
                "median and 90 % band for the replicate (orange).", "",
                "![replicate runs](figures/dem-prediction-replicates.png)"]  # fmt: skip
    for key in fits:
        sc = scores[key, "replicates"]
        pooled = _pooled(sc)
        L.append(f"| {label[key]} | {np.median([s['rmse'] for s in sc]):.4f} | {min(s['in90'] for s in sc):.2f} | "
                 f"{pooled['in50']:.2f} | {pooled['in90']:.2f} | {pooled['crps']:.4f} |")  # fmt: skip
    return L + fig_line + [""]


def fits_section(fits, label) -> list:
    """Per fit: the commit that made it, the likelihood's solver (diffrax and its rtol, or the
    quadrature and its panels) and A/B switch, the sampler's size and its cost (mean leapfrog
    steps per draw, divergences, sampling wall time)."""
    rows = ["## The fits", "",
            "Each fit's provenance (from its archived file): the likelihood's trajectory solver and the smooth model's "
            "A/B switch it was fitted with (`sinkrise.calibration.SOLVER_SETTINGS`: its comment gives why they "
            "changed). The report's predictions are recomputed with today's likelihood solver "
            "(`sinkrise.calibration.DEFAULT_SOLVER`) and each fit's own switch.", "",
            "| model / likelihood | commit | likelihood solver | A/B switch | chains x (warmup + draws) "
            "| leapfrog steps per draw | divergent draws | sampling wall time (s) |",
            "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for key, idata in fits.items():
        at = idata.posterior.attrs
        smp = json.loads(at.get("sampler", "{}"))
        solver = json.loads(at.get("solver_settings", '{"solver": "diffrax", "rtol": 1e-06}'))
        if solver.get("solver", "diffrax") == "diffrax":
            solver = f"diffrax, rtol {solver.get('rtol', '?'):g}"
        else:
            solver = f"quadrature, {solver.get('n_nodes', '?')} panels"
        switch = fitted_model(idata)[0].switch  # the one it was fitted and is predicted with
        ss = idata.sample_stats
        steps = f"{float(ss['n_steps'].mean()):.0f}" if "n_steps" in ss else "–"
        div = int(ss["diverging"].sum()) if "diverging" in ss else 0
        rows.append(f"| {label[key]} | {at.get('source_commit', '?')} | {solver} | {switch} | {smp.get('chains', '?')} x "
                    f"({smp.get('warmup', '?')} + {smp.get('draws', '?')}) | {steps} | {div} | "
                    f"{float(at.get('wall_time_sampling_s', float('nan'))):.0f} |")  # fmt: skip
    return rows + [""]


def correction_section(idata, key, name, train, val, fig_dir, plt):
    """The hybrid's learned correction: posterior of its exponents and maps of its sink and rise
    factors exp(w . phi) over the (A, f) plane at the runs' h0."""
    from sinkrise import CORRECTION_FEATURES, stroke

    post = idata.posterior
    w = post["correction"].values.reshape(-1, 2, 3)
    lam = post["correction_scale"].values.ravel()
    rows = ["| half | " + " | ".join(f"exponent of {f}" for f in CORRECTION_FEATURES) + " |", "|---|---|---|---|"]
    fixed = MODELS[key[0]].fixed_sites()
    for i, half in enumerate(("sink", "rise")):
        cells = ["0 (not learned)" if f"correction[{i}, {j}]" in fixed else
                 f"{np.median(w[:, i, j]):.2f} [{np.quantile(w[:, i, j], 0.03):.2f}, {np.quantile(w[:, i, j], 0.97):.2f}]"
                 for j in range(3)]  # fmt: skip
        rows.append(f"| {half} | " + " | ".join(cells) + " |")
    A = np.linspace(0.05, 0.2, 16)
    f = np.linspace(2.0, 16.0, 15)
    h0 = float(train.runs[0].h0)
    base = Params.paper()
    AA, FF = np.meshgrid(A, f, indexing="ij")
    st = stroke(h0, AA, 2 * np.pi * FF, base)
    phi = np.asarray(LearnedCorrection().features(st, h0, AA, base))  # (A, f, 3); the same in every hybrid
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    for i, (ax, half) in enumerate(zip(axes, ("sink", "rise"))):
        factor = np.median(np.exp(np.einsum("afk,sk->saf", phi, w[:, i, :])), 0)
        lim = float(np.max(np.abs(np.log10(factor)))) or 1.0
        m = ax.pcolormesh(f, A, np.log10(factor), cmap="PuOr", vmin=-lim, vmax=lim, shading="nearest")
        fig.colorbar(m, ax=ax, label=f"log10 of the {half} factor exp(w·φ)")
        for r in train.runs:
            ax.plot(r.f, r.A, "ko", ms=6, mfc="none")
        for r in val.runs:
            ax.plot(r.f, r.A, "ks", ms=6, mfc="none")
        ax.set_xlabel("f (Hz)")
        ax.set_ylabel("A (m)")
        ax.set_title(f"{half} per stroke: learned factor at h = {h0:.2f} m")
    fig.tight_layout()
    stem = key[1] if key[0] == "hybrid" else f"{key[0]}-{key[1]}"
    path = fig_dir / f"dem-prediction-correction-{stem}.png"
    fig.savefig(path, dpi=100)
    return ["## The hybrid's learned correction" + f" ({name})", "",
            f"Posterior median [94 %] of the exponents (0 = the physics of "
            f"`{name_of(MODELS[key[0]].without(LearnedCorrection))}`); shrinkage scale "
            f"correction_scale = {np.median(lam):.2f} [{np.quantile(lam, 0.03):.2f}, {np.quantile(lam, 0.97):.2f}] "
            "(prior HalfNormal(0.5)).", "", *rows, "",
            "Where in the plane the correction is large: the posterior median factor on each half of Eq. EoM at the "
            "runs' h0 (circles: training runs, squares: validation runs).", "",
            f"![hybrid correction](figures/{path.name})", ""]  # fmt: skip


def rise_map(idata, model, train, val, plt, n_draws: int = 20):
    import jax.numpy as jnp

    from sinkrise import trajectory
    from sinkrise.calibration import fitted_model, params_from, posterior_draws

    physics, smooth, _ = fitted_model(idata)  # the fit's own model form (its A/B switch)
    A = np.linspace(0.05, 0.2, 16)
    f = np.linspace(2.0, 16.0, 15)
    AA, FF = np.meshgrid(A, f, indexing="ij")
    h0 = float(train.runs[0].h0)
    draws = posterior_draws(idata, n_draws)
    # a `rate` fit predicts a new run with its own dh/dt scale e^b, b ~ N(0, sigma_rate^2): the
    # depth at 2 s is the model's at 2 e^b s; one b per posterior draw (fixed key), as the report's
    # predictions of the validation runs draw theirs
    n = len(next(iter(draws.values())))
    z = jax.random.normal(jax.random.key(0), (n,))
    log_rate = draws["sigma_rate"] * z if "sigma_rate" in draws else jnp.zeros(n)

    @jax.jit
    def speeds(theta, b):
        p = params_from(theta, Params.paper())
        m = physics.with_values(theta)

        def cell(a, ff):
            tr = trajectory(a, ff, h0, p, m, smooth, save_times=jnp.array([0.0, 2.0 * jnp.exp(b)]))
            return (tr.h[0] - tr.h[1]) / 2.0

        return jax.vmap(cell)(jnp.asarray(AA.ravel()), jnp.asarray(FF.ravel()))

    v = np.asarray(jax.lax.map(lambda x: speeds(*x), (draws, log_rate))).mean(0).reshape(AA.shape)
    obs = [(r.A, r.f, rise_speed(r.t, r.h), "o") for r in train.runs] + [
        (r.A, r.f, rise_speed(r.t, r.h), "s") for r in val.runs
    ]
    lim = max(np.nanmax(np.abs(v)), max(abs(o[2]) for o in obs))
    fig, ax = plt.subplots(figsize=(7, 5))
    mesh = ax.pcolormesh(f, A, 100 * v, cmap="RdBu", vmin=-100 * lim, vmax=100 * lim, shading="nearest")
    for a, ff, s, mk in obs:
        ax.scatter([ff], [a], c=[100 * s], cmap="RdBu", vmin=-100 * lim, vmax=100 * lim, marker=mk, s=90,
                   edgecolors="k")  # fmt: skip
    fig.colorbar(mesh, ax=ax, label="mean rise speed over the first 2 s (cm/s, positive = rising)")
    ax.set_xlabel("f (Hz)")
    ax.set_ylabel("A (m)")
    ax.set_title(f"predicted ({model}) and DEM rise speed")
    fig.tight_layout()
    return fig


if __name__ == "__main__":
    main()
