"""NUTS and tempered SMC on the same data, side by side in one process: posterior agreement and
effective samples per second.

    python benchmarks/smc_vs_nuts.py [--runs 5|2] [--chains 4] [--draws 500] [--warmup 300]

`--runs 5`: the 5 synthetic runs of `sinkrise.synthetic.DEFAULT_RUNS` (where NUTS recovers the
truth, the default test); `--runs 2`: the sparse design of the slow recovery test (one rising,
one sinking run, 11 points each, noise seed 1), where NUTS misses the truth of C_sink. Both fits
use the same MAP settings and seed; SMC runs `--chains` populations of `--draws` particles.
Prints, per parameter, each fit's median, 94 % HDI, bulk ESS and whether the truth is inside
the HDI, the shift of the medians in posterior sd, the ratio of the sds, and per fit the wall
time (MAP and sampler, with compilation), the smallest bulk ESS per second and the diagnostics
verdict.
"""

from __future__ import annotations

import argparse
import dataclasses

import arviz as az
import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

from sinkrise.calibration import VAR_NAMES, FitSettings, calibrate, diagnostics  # noqa: E402
from sinkrise.synthetic import TRUTH, make_synthetic  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, choices=[2, 5], default=5)
    ap.add_argument("--chains", type=int, default=4)
    ap.add_argument("--draws", type=int, default=500)
    ap.add_argument("--warmup", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    if args.runs == 5:
        ts = make_synthetic(seed=0)
    else:
        ts = make_synthetic(runs=[(0.1, 3.0, 0.5), (0.1, 12.0, 0.5)], n_obs=11, seed=1)
    nuts = FitSettings(chains=args.chains, warmup=args.warmup, draws=args.draws, seed=args.seed, progress=False)
    fits = {}
    for name, s in (("nuts", nuts), ("smc", dataclasses.replace(nuts, sampler="smc"))):
        idata = calibrate(ts, s)
        at = idata.posterior.attrs
        wall = at["wall_time_map_s"] + at["wall_time_sampling_s"]
        passed, text, summary = diagnostics(idata)
        fits[name] = (idata, wall, passed, text, summary)
        print(f"{name}: MAP {at['wall_time_map_s']:.0f} s + sampler {at['wall_time_sampling_s']:.0f} s; "
              f"min bulk ESS {summary['ess_bulk'].min():.0f} -> {summary['ess_bulk'].min() / wall:.3f} ESS/s; "
              f"{text.splitlines()[0]}")  # fmt: skip
        if name == "smc":
            print(
                f"  SMC: stages per population {at['smc_stages']}, log evidence per population {at['smc_log_evidence']}"
            )
    print(
        f"\n{'param':12s} {'truth':>9s} | {'NUTS median [94% HDI]':>34s} ESS | {'SMC median [94% HDI]':>34s} ESS | shift/sd sd ratio"
    )
    for k in VAR_NAMES:
        row = []
        for name in ("nuts", "smc"):
            x = np.asarray(fits[name][0].posterior[k]).ravel()
            lo, hi = az.hdi(x, hdi_prob=0.94)
            ess = float(fits[name][4].loc[k, "ess_bulk"])
            t = TRUTH.get(k)
            mark = "" if t is None else (" in" if lo <= t <= hi else " OUT")
            row.append((np.median(x), x.std(), f"{np.median(x):10.4g} [{lo:9.4g}, {hi:9.4g}]{mark:4s} {ess:5.0f}"))
        shift = (row[1][0] - row[0][0]) / row[0][1]
        t = TRUTH.get(k, float("nan"))
        print(f"{k:12s} {t:9.4g} | {row[0][2]} | {row[1][2]} | {shift:+.2f} {row[1][1] / row[0][1]:.2f}")


if __name__ == "__main__":
    main()
