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
chains and draws, made by today's fitting engine, `calibration.reuse_mismatch`; any other is
refitted, and the script says why; `--allow-stale` lets fits of an earlier engine stand in).

Every main fit is also kept, compact, in the repository: `inference/fits/prediction/NAME.nc` holds
its posterior, sample statistics, run metadata and provenance (about 0.2 MB; the predictive and the
log-likelihood, 6 MB, are left out because the report recomputes predictions from the posterior).
A leave-one-run-out refit is kept as what the report uses of it, in
`inference/fits/prediction/loro-scores.json`: the left-out run's log predictive density, its
scores, the refit's max R-hat and the refit's provenance (settings, data hashes, runs, commit), so
that the scores stand for the refit exactly as the fit would (`reuse_mismatch`); the refits
themselves stay under --out (`--loro-pairs` chooses which pairs get them). The Markdown is
written by `inference/dem_report.py`. `--reuse` reads a fit or a score from --out and, where it
is not there, from that archive, so the report can be regenerated on a fresh checkout without the
hours of fitting; each fit's provenance records the commit that made it.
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
import xarray as xr  # noqa: E402

jax.config.update("jax_enable_x64", True)
if __name__ == "__main__":
    from sinkrise import use_cpu_devices

    use_cpu_devices()  # NUTS chains of the fits made in this process spread over its cores

import matplotlib  # noqa: E402

matplotlib.use("Agg")

from dem_report import write_report  # noqa: E402  (inference/dem_report.py, beside this script)

from sinkrise import MODELS, source_commit  # noqa: E402
from sinkrise.calibration import (  # noqa: E402
    FIT_ENGINE,
    LIKELIHOODS,
    FitJob,
    FitSettings,
    compact_fit,
    log_predictive_density,
    max_rhat,
    predict_trajectories,
    reuse_mismatch,
    run_fit_job,
    run_scores,
    runs_of,
)
from sinkrise.data import TrajectorySet, atomic_path, load  # noqa: E402
from sinkrise.engine import SCHEDULER_HELP, connect, fan_out  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DEM = ROOT / "data" / "dem"
TRAIN = DEM / "lab-trajectories.nc"
VALIDATION = DEM / "lab-validation-trajectories.nc"  # read here and nowhere else
FINITE_SIZE = DEM / "paper-finite-size-trajectories.nc"
REPLICATES = DEM / "lab-replicates-trajectories.nc"  # training (A, f) points in a bed poured from another seed
ARCHIVE = ROOT / "inference" / "fits" / "prediction"  # compact copies of the main fits (committed)
FORCES = DEM / "lab-ao.nc"  # the lab runs' 1 kHz contact force (C and v_c measured by the DEM)


def release_compiled():
    """Drop JAX's compiled programs between models. Each XLA executable holds memory maps, and a
    report over 25 fits (and their leave-one-run-out fits) passed the kernel's `vm.max_map_count`
    (65530 by default) after 16-19 min: LLVM "Cannot allocate memory" and a segfault with 18 GiB
    free; 300 small programs take 1400 maps here, and this call gives back all but 80.
    Called as the report starts each model's predictions (the likelihoods of one model share their
    trajectory programs) and before each pair's leave-one-run-out predictions; with it the full
    report's process stays well below the limit (benchmarks/log.md)."""
    jax.clear_caches()
    gc.collect()


def archived(out: Path) -> Path:
    """Where a fit's compact copy is kept: the main fits in ARCHIVE; a leave-one-run-out refit is
    kept as its scores (`LORO_SCORES`), its fit only under --out (ARCHIVE/loro, where such fits
    were once kept, is still read)."""
    return ARCHIVE / ("loro" if "-without-" in out.name else "") / out.name


LORO_SCORES = ARCHIVE / "loro-scores.json"
# what a leave-one-run-out fit's scores record of it, so that they stand for it as the fit would
# (`reuse_mismatch` reads these attributes)
_FIT_ATTRS = ("sampler", "data_sha256", "smooth_switch", "solver_settings", "source_commit", "variant", "likelihood",
              "fit_engine")  # fmt: skip


def read_loro_scores() -> dict:
    """The archived leave-one-run-out scores: {"model/likelihood": {left-out run id: entry}}, each
    entry the left-out run's log predictive density ("lpd"), its `run_scores` ("scores"), the
    refit's max R-hat ("rhat"), the predictive draws they used ("n_pred"), the refit's provenance
    ("fit": its settings, data hashes, runs and commit) and the commit that scored it."""
    return json.loads(LORO_SCORES.read_text()) if LORO_SCORES.exists() else {}


def write_loro_scores(kept: dict) -> None:
    LORO_SCORES.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(LORO_SCORES) as tmp:
        Path(tmp).write_text(json.dumps(kept, indent=1, sort_keys=True) + "\n")


def stand_in(entry: dict) -> az.InferenceData:
    """A fit holding only the provenance an archived score recorded of its refit: what
    `reuse_mismatch` compares with the fit asked for."""
    return az.InferenceData(
        posterior=xr.Dataset({"recorded": ((), 0.0)}, attrs=entry["fit"])
    )  # a group needs a variable


def score_left_out(idata, run, train: TrajectorySet, n_pred: int, commit: str) -> dict:
    """The archive entry of a leave-one-run-out refit `idata`: its prediction of the left-out `run`."""
    pred = predict_trajectories(idata, TrajectorySet([run], train.attrs).validate(), n_draws=n_pred)
    fit = {k: idata.posterior.attrs[k] for k in _FIT_ATTRS if k in idata.posterior.attrs}
    fit["runs_meta"] = json.dumps([{"run_id": r["run_id"]} for r in runs_of(idata)])  # what reuse_mismatch compares
    return {"lpd": float(log_predictive_density(pred)[0]), "scores": run_scores(pred)[0], "rhat": max_rhat(idata),
            "n_pred": n_pred, "fit": fit, "scored_at": commit}  # fmt: skip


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
    ap.add_argument("--allow-stale", action="store_true",
                    help="with --reuse, let fits (and leave-one-run-out scores) made by an earlier fitting engine "
                         "stand in (`calibration.FIT_ENGINE`); without it they are refitted")  # fmt: skip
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
    args.missing, args.loro_missing, args.loro_partial, args.loro_stale = [], [], {}, []
    models = [m for m in args.models.split(",") if m]
    liks = [x for x in args.likelihoods.split(",") if x]
    for m in models:
        if m not in MODELS:
            raise SystemExit(f"--models: unknown model {m!r}; known: {', '.join(MODELS)}")
    for x in liks:
        if x not in LIKELIHOODS:
            raise SystemExit(f"--likelihoods: unknown likelihood {x!r}; known: {', '.join(LIKELIHOODS)}")
    train = load(TRAIN)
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
                why = reuse_mismatch(az.from_netcdf(path), j.settings, j.run_ids, [j.data], args.allow_stale)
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
            if not out.exists() or "-without-" in out.name:  # leave-one-run-out refits: their scores only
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
            kept = read_loro_scores()

            def scored(k):  # the archived scores of the left-out run that stand for job k, or None
                entry = kept.get(f"{k[0]}/{k[1]}", {}).get(k[2])
                ok = args.reuse and entry is not None and entry["n_pred"] == args.n_pred
                return entry if ok and reuse_mismatch(stand_in(entry), jobs[k].settings, jobs[k].run_ids,
                                                      [jobs[k].data], args.allow_stale) is None else None  # fmt: skip

            standing = {k: scored(k) for k in jobs}  # checked once: each check hashes the data file
            if args.available:  # only the pairs whose twelve left-out runs are all scored or on disk
                n_ready = {k: sum(standing[(*k, r.run_id)] is not None or on_disk(jobs[(*k, r.run_id)])
                                  for r in train.runs) for k in pairs}  # fmt: skip
                done = [k for k in pairs if n_ready[k] == len(train.runs)]
                args.loro_partial = {k: n for k, n in n_ready.items() if k not in done}
                args.loro_missing = [f"{m}/{x}" for m, x in pairs if (m, x) not in done]
                pairs, jobs = done, {k: j for k, j in jobs.items() if k[:2] in done}
            held = fit_all({k: j for k, j in jobs.items() if standing[k] is None})
            if args.fits_only:  # the scores below are the report's
                return
            for m, x in pairs:
                if any(standing[(m, x, r.run_id)] is None for r in train.runs):
                    release_compiled()
                entries = {}
                for r in train.runs:
                    k = (m, x, r.run_id)
                    entries[r.run_id] = standing[k] or score_left_out(held[k], r, train, args.n_pred, args.commit)
                kept[f"{m}/{x}"] = entries
                write_loro_scores(kept)  # after each pair: a report stopped part-way resumes from here
                if any(int(e["fit"].get("fit_engine", 1)) != FIT_ENGINE for e in entries.values()):
                    args.loro_stale.append(f"{m}/{x}")
                loro[(m, x)] = {"lpd": [e["lpd"] for e in entries.values()],
                                "scores": [e["scores"] for e in entries.values()],
                                "rhat": [e["rhat"] for e in entries.values()]}  # fmt: skip
        if args.fits_only:
            return
        sets, files = report_sets(train)
        write_report(args, fits, loro, sets, files, predict_sets(fits, sets, args.n_pred), fit)
    finally:
        close()


def report_sets(train: TrajectorySet) -> tuple[dict, dict]:
    """The run sets the report predicts ({name: TrajectorySet}: the validation runs, the
    finite-size and replicate runs where shipped, the training runs) and the files they and the
    DEM's force data come from."""
    files = {"training": TRAIN, "validation": VALIDATION, "finite-size": FINITE_SIZE, "replicates": REPLICATES,
             "forces": FORCES}  # fmt: skip
    sets = {"validation": load(VALIDATION)}
    for name in ("finite-size", "replicates"):
        if files[name].exists():
            sets[name] = load(files[name])
    sets["training"] = train
    return sets, files


def predict_sets(fits: dict, sets: dict, n_pred: int) -> dict:
    """{((model, likelihood), set name): prediction} of every run set by every fit, `n_pred`
    posterior draws each; the training runs with their own fitted rates under `"rate"` (a new run
    draws one). The compiled programs are dropped between models (`release_compiled`): the
    likelihoods of one model share their trajectory programs."""
    preds = {}
    for _, of_model in itertools.groupby(fits.items(), key=lambda item: item[0][0]):
        release_compiled()
        for key, idata in of_model:
            for name, ts in sets.items():
                preds[key, name] = predict_trajectories(idata, ts, n_draws=n_pred,
                                                        rates="fitted" if name == "training" else "new")  # fmt: skip
    return preds


if __name__ == "__main__":
    main()
