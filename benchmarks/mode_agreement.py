"""Do fits of one model to one dataset land in one posterior region whatever their seed and
sampler? Fits with NUTS at several seeds and one with tempered SMC, then, per fit, its mean and
best lp and every parameter's median and sd, and the verdict of issue 54's check: every fit's
mean lp within `--lp-tol` nats of the others, and every parameter's median within its posterior
sd (the smaller of the two fits') of every other fit's.

    python benchmarks/mode_agreement.py [--model persistent-lift --likelihood iid]
                                        [--seeds 0,1,2] [--smc] [--chains 2 --warmup 500 --draws 500]
                                        [--out results/modes]

The fits are saved under --out (NAME-seedN.nc, NAME-smc.nc) and reused when they stand for the
fit asked (`calibration.reusable_fit`; one made otherwise is refitted and replaced), so a stopped
run resumes. With NUTS each fit starts from
its own multi-start MAP (`FitSettings.map_starts` starts screened from prior draws, polished by
L-BFGS); SMC starts from the prior. `benchmarks/posterior_modes.py` on the saved fits puts them
on one potential.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

from sinkrise import DEFAULT_MODEL, use_cpu_devices  # noqa: E402

use_cpu_devices()  # NUTS chains on the cores

from sinkrise.calibration import REPORTED, FitSettings, calibrate, max_rhat, reusable_fit, save_idata  # noqa: E402
from sinkrise.data import load  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", default=str(ROOT / "data" / "dem" / "lab-trajectories.nc"))
    ap.add_argument("--model", default=DEFAULT_MODEL)
    ap.add_argument("--likelihood", default="iid")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--smc", action="store_true", help="one more fit by tempered SMC (seed 0)")
    ap.add_argument("--chains", type=int, default=2)
    ap.add_argument("--warmup", type=int, default=500)
    ap.add_argument("--draws", type=int, default=500)
    ap.add_argument("--smc-particles", type=int, default=1000)
    ap.add_argument("--lp-tol", type=float, default=2.0)
    ap.add_argument("--out", default=str(ROOT / "results" / "modes"))
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    data = load(args.data)
    base = FitSettings(variant=args.model, likelihood=args.likelihood, chains=args.chains, warmup=args.warmup,
                       draws=args.draws, progress=False)  # fmt: skip
    asked = {f"seed{s}": dataclasses.replace(base, seed=int(s)) for s in args.seeds.split(",") if s}
    if args.smc:
        asked["smc"] = dataclasses.replace(base, sampler="smc", draws=args.smc_particles)
    fits = {}
    for name, settings in asked.items():
        path = out / f"{args.model}-{args.likelihood}-{name}.nc"
        idata = reusable_fit(path, settings, [r.run_id for r in data.runs], [args.data], force=True)
        if idata is None:
            t0 = time.perf_counter()
            idata = calibrate(data, settings, data_files=[args.data])
            save_idata(idata, path, force=True)
            print(f"{name}: fitted in {time.perf_counter() - t0:.0f} s", flush=True)
        fits[name] = idata
    rows = {}
    for name, idata in fits.items():
        post, lp = idata.posterior, idata.sample_stats["lp"].values
        rows[name] = {
            "lp_mean": float(lp.mean()),
            "lp_best": float(lp.max()),
            "max_rhat": max_rhat(idata),
            **{k: (float(post[k].median()), float(post[k].std())) for k in REPORTED if k in post and post[k].ndim == 2},
        }  # fmt: skip  (scalar parameters)
    names = list(rows)
    params = [k for k in REPORTED if k in rows[names[0]]]
    print("| fit | mean lp | best lp | max R-hat | " + " | ".join(params) + " |")
    print("|---|---|---|---|" + "---|" * len(params))
    for name, r in rows.items():
        cells = [f"{r[k][0]:.4g} ± {r[k][1]:.2g}" for k in params]
        print(f"| {name} | {r['lp_mean']:.1f} | {r['lp_best']:.1f} | {r['max_rhat']:.3f} | " + " | ".join(cells) + " |")
    lp_gap = max(r["lp_mean"] for r in rows.values()) - min(r["lp_mean"] for r in rows.values())
    worst = max(
        (abs(rows[a][k][0] - rows[b][k][0]) / min(rows[a][k][1], rows[b][k][1]), k, a, b)
        for a in names for b in names if a < b for k in params
    )  # fmt: skip
    ok = lp_gap <= args.lp_tol and worst[0] <= 1.0
    print(f"\nmean lp spread {lp_gap:.2f} nats (tolerance {args.lp_tol}); largest median gap {worst[0]:.2f} sd "
          f"({worst[1]}, {worst[2]} against {worst[3]}): {'ONE REGION' if ok else 'NOT ONE REGION'}")  # fmt: skip
    (out / "agreement.json").write_text(json.dumps({"rows": rows, "lp_spread": lp_gap, "worst": worst[:2], "ok": ok}))


if __name__ == "__main__":
    main()
