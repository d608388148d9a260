"""Simulation-based calibration of the fitting recipe, N >= 100 replicates.

    python benchmarks/bench_sbc.py [--n 100] [--chains 2 --warmup 250 --draws 200] [--out sbc.npz] [--resume]
    python benchmarks/bench_sbc.py --first 80 --out sbc-tail.npz   # replicates 80..99, in parallel
    python benchmarks/bench_sbc.py --merge sbc.npz sbc-tail.npz [--out all.npz]
    python benchmarks/bench_sbc.py --sampler smc --chains 2 --draws 250 --out sbc-smc.npz   # tempered SMC

Design (small, so that 100 replicates fit in a few CPU hours): three runs, A = 0.1 m at f = 3 and
12 Hz from h0 = 0.5 m and A = 0.15 m at 6 Hz, observed every second for 10 s, `derived` variant,
smooth switch 0.02. Warm-up 250: numpyro's last slow window then holds 100 draws for the dense
mass matrix (at 150 it held 25, and the smallest bulk ESS per replicate had a median of 36 of 300
draws, below L = 19 in 11 of 28 replicates). Prints, per parameter, the chi-square p-value of
rank uniformity on 5 bins with the bin counts, and the share of ranks at 0 or L (uniform:
2 / (L + 1); a one-sided binomial p: too many means overconfident posteriors), over all replicates
and over those whose smallest bulk ESS reached L; saves ranks and truths to --out. Replicate i is
the same in every process (`sbc(start=...)`), so the sequence can be split: `--first K` runs replicates K, K+1, ... into
its own file (the fits are single-threaded: one process per core), and `--merge` checks that
files are consecutive pieces of one sequence and reports them together.
"""

from __future__ import annotations

import argparse
import functools
import time
from pathlib import Path

import jax
import numpy as np
from scipy import stats

jax.config.update("jax_enable_x64", True)

from sinkrise.calibration import DEFAULT_SOLVER, FitSettings, rank_uniformity, sbc  # noqa: E402
from sinkrise.data import atomic_path  # noqa: E402
from sinkrise.engine import SCHEDULER_HELP, connect, fan_out  # noqa: E402

RUNS = [(0.1, 3.0, 0.5), (0.1, 12.0, 0.5), (0.15, 6.0, 0.5)]
T_OBS = np.linspace(0.0, 10.0, 11)


def load(path) -> dict:
    """A saved SBC file as {"first", "ranks", "truths", "divergences", "ess_min", "missed_modes",
    "dead_chains"} (lists; fields a file predates are NaN)."""
    with np.load(path) as f:
        return {
            "first": int(f["first"]) if "first" in f.files else 0,
            "ranks": {k[5:]: list(f[k]) for k in f.files if k.startswith("rank_")},
            "truths": {k[6:]: list(f[k]) for k in f.files if k.startswith("truth_")},
            "divergences": list(f["divergences"]),
            "ess_min": list(f["ess_min"]) if "ess_min" in f.files else [np.nan] * len(f["divergences"]),
            **{
                k: list(f[k]) if k in f.files else [np.nan] * len(f["divergences"])
                for k in ("missed_modes", "dead_chains")
            },
        }


def save(acc: dict, out) -> None:
    """Write `acc` to `out` atomically (through a temporary file)."""
    with atomic_path(out) as tmp:
        np.savez(tmp, **{f"rank_{k}": np.asarray(v) for k, v in acc["ranks"].items()},
                 **{f"truth_{k}": np.asarray(v) for k, v in acc["truths"].items()}, first=acc["first"],
                 divergences=np.asarray(acc["divergences"]), ess_min=np.asarray(acc["ess_min"]),
                 missed_modes=np.asarray(acc["missed_modes"], float),
                 dead_chains=np.asarray(acc["dead_chains"], float))  # fmt: skip


def merge(paths) -> dict:
    """Concatenate SBC files that are consecutive pieces of one replicate sequence."""
    pieces = sorted(((load(p), p) for p in paths), key=lambda a: a[0]["first"])
    acc = pieces[0][0]
    for piece, path in pieces[1:]:
        end = acc["first"] + len(acc["divergences"])
        if piece["first"] != end or set(piece["ranks"]) != set(acc["ranks"]):
            raise SystemExit(
                f"{path}: starts at replicate {piece['first']}, expected {end} (pieces must be consecutive)"
            )
        for k in acc["ranks"]:
            acc["ranks"][k] += piece["ranks"][k]
            acc["truths"][k] += piece["truths"][k]
        acc["divergences"] += piece["divergences"]
        acc["ess_min"] += piece["ess_min"]
        acc["missed_modes"] += piece["missed_modes"]
        acc["dead_chains"] += piece["dead_chains"]
    return acc


def report(acc: dict, n_rank: int, header: str) -> None:
    div = np.asarray(acc["divergences"])
    print(f"# SBC: replicates {acc['first']}..{acc['first'] + len(div) - 1}, L = {n_rank}; {header}"
          f"replicates with divergences: {(div > 0).sum()}")  # fmt: skip
    mixed = np.asarray(acc["ess_min"]) >= n_rank  # NaN (not recorded) counts as not reached
    print(f"# smallest bulk ESS >= L in {mixed.sum()} of {len(div)} replicates")
    missed = np.asarray(acc["missed_modes"], float)
    recorded, flagged = np.isfinite(missed), missed > 0  # NaN (not recorded) counts as not flagged
    clear = recorded & ~flagged
    if recorded.any():
        print(f"# flagged multimodal (MAP optima outside the draws) in {flagged.sum()} of {recorded.sum()}")
    dead = np.asarray(acc["dead_chains"], float)
    if np.isfinite(dead).any():  # a chain that diverged at every draw ranks one point, not a posterior
        print(f"# replicates with a dead chain (every draw divergent): {(dead > 0).sum()} of {np.isfinite(dead).sum()}")
    for k, ranks in acc["ranks"].items():
        ranks = np.asarray(ranks)
        p, counts = rank_uniformity(ranks, n_rank)
        ends = (ranks == 0) | (ranks == n_rank)
        p_end = stats.binomtest(int(ends.sum()), len(ends), 2 / (n_rank + 1), alternative="greater").pvalue
        p_mixed = stats.binomtest(int(ends[mixed].sum()), max(int(mixed.sum()), 1), 2 / (n_rank + 1),
                                  alternative="greater").pvalue  # fmt: skip
        tail = f"; recorded and not flagged: {ends[clear].sum()}/{clear.sum()}" if recorded.any() else ""
        print(f"{k:12s} chi-square p = {p:.3f}  bins {counts.tolist()}  at 0 or L: {ends.sum()}/{len(ends)} "
              f"(p {p_end:.3f}; ESS >= L: {ends[mixed].sum()}/{mixed.sum()}, p {p_mixed:.3f}{tail})")  # fmt: skip


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=100)
    ap.add_argument("--chains", type=int, default=2)
    ap.add_argument("--warmup", type=int, default=250)
    ap.add_argument("--draws", type=int, default=200)
    ap.add_argument("--map-starts", type=int, default=8)
    ap.add_argument("--sampler", default="nuts", choices=["nuts", "smc"],
                    help="smc: --chains populations of --draws particles (no warm-up)")  # fmt: skip
    ap.add_argument("--solver", default=DEFAULT_SOLVER, choices=["diffrax", "quadrature"],
                    help="the likelihood's solver (default: the library's, calibration.DEFAULT_SOLVER); "
                         "v1-v7 ran with diffrax, so resume those with --solver diffrax")  # fmt: skip
    ap.add_argument("--n-rank", type=int, default=19)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", help="ranks file (sampling: default sbc.npz; --merge: optional merged copy)")
    ap.add_argument("--resume", action="store_true", help="continue the replicates saved in --out")
    ap.add_argument("--scheduler", default="local", help="where the replicates run: " + SCHEDULER_HELP)
    ap.add_argument("--workers", type=int, default=None, help="LocalCluster workers (default: the CPU count)")
    ap.add_argument("--first", type=int, default=0, help="first replicate of the sequence that --out holds")
    ap.add_argument("--merge", nargs="+", metavar="NPZ", help="report consecutive pieces together (no sampling)")
    args = ap.parse_args()
    if args.merge:
        acc = merge(args.merge)
        if args.out:
            if Path(args.out).exists():
                raise SystemExit(f"refusing to overwrite {args.out}")
            save(acc, args.out)
        report(acc, args.n_rank, "")
        return
    args.out = args.out or "sbc.npz"
    settings = FitSettings(sampler=args.sampler, chains=args.chains, warmup=args.warmup, draws=args.draws,
                           map_starts=args.map_starts, progress=False, solver=args.solver)  # fmt: skip
    t0 = time.perf_counter()

    # the ranks so far are saved after every replicate; --resume continues the same sequence
    acc = {"first": args.first, "ranks": {}, "truths": {}, "divergences": [], "ess_min": [], "missed_modes": [],
           "dead_chains": []}  # fmt: skip
    if Path(args.out).exists() and not args.resume:
        raise SystemExit(f"refusing to overwrite {args.out}: pass --resume to continue it, or another --out")
    if args.resume and Path(args.out).exists():
        acc = load(args.out)
    start = acc["first"] + len(acc["divergences"])

    def keep(record, i):
        for k, v in record["ranks"].items():
            acc["ranks"].setdefault(k, []).append(v)
            acc["truths"].setdefault(k, []).append(record["truths"][k])
        acc["divergences"].append(record["divergences"])
        acc["ess_min"].append(record["ess_min"])
        acc["missed_modes"].append(record["missed_modes"])
        acc["dead_chains"].append(record["dead_chains"])
        save(acc, args.out)
        print(f"replicate {i + 1}/{args.n} ({time.perf_counter() - t0:.0f} s): ranks {record['ranks']}, "
              f"divergences {record['divergences']}, min bulk ESS {record['ess_min']:.0f}, "
              f"missed modes {record['missed_modes']}, dead chains {record['dead_chains']}", flush=True)  # fmt: skip

    # one task per replicate (replicate i is the same in any process); saved in sequence order, so
    # an interrupted run resumes after its last contiguous replicate
    done, pending = {}, [start]

    def on_done(j, record):
        done[start + j] = record
        while pending[0] in done:
            keep(done.pop(pending[0]), pending[0])
            pending[0] += 1

    client, close = connect(args.scheduler, n_workers=args.workers)
    try:
        task = functools.partial(one_replicate, settings=settings, n_rank=args.n_rank, seed=args.seed)
        fan_out(task, range(start, args.n), client, progress=False, desc="replicates", on_done=on_done)
    finally:
        close()
    shape = (f"SMC, {args.chains} populations x {args.draws} particles" if args.sampler == "smc"
             else f"{args.chains} chains x ({args.warmup} + {args.draws})")  # fmt: skip
    report(acc, args.n_rank, f"{shape}; wall {time.perf_counter() - t0:.0f} s; ")


def one_replicate(i, settings, n_rank, seed):
    """Replicate `i` of the SBC sequence of `seed`, alone (a task for `sinkrise.engine.fan_out`)."""
    jax.config.update("jax_enable_x64", True)
    out = {}
    sbc(i + 1, RUNS, T_OBS, settings, n_rank=n_rank, seed=seed, progress=lambda _, r: out.update(r), start=i)
    return out


if __name__ == "__main__":
    main()
