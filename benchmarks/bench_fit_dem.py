"""Benchmark: `inference/fit_dem.py` with this checkout's engine against a reference commit's
(issue 14 item 5: the fits of the 12 lab DEM runs >= 5x faster in wall time than with the engine
of the issue, c709ea1), one after the other on the same machine.

    python benchmarks/bench_fit_dem.py [--ref c709ea1] [--chains 4 --warmup 300 --draws 300]

The default is `fit_dem.py`'s own fit (4 chains x (300 + 300), what the script runs and its
report shows: about 5 min with this engine on the 2-core machine, 24 min with c709ea1's).
`--chains 2 --warmup 150 --draws 150`, the size timed before, is mostly compiling: a
figure for the fixed costs, not the headline (benchmarks/log.md).

The reference is checked out with `git worktree` into a temporary folder and run from there with
its own `src/` first on the path; both write their posteriors and report into temporary folders
(nothing in the checkout changes), with JAX's compilation cache off (`SINKRISE_CACHE_DIR=off`), so
each compiles everything, as on a fresh machine. Neither is pinned: each may use every core this
process may run on. Prints each wall time and the ratio.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run(tree: Path, out: Path, fit_args: list[str]) -> float:
    env = dict(os.environ, SINKRISE_CACHE_DIR="off", PYTHONPATH=str(tree / "src"))
    cmd = [sys.executable, "inference/fit_dem.py", *fit_args, "--out", str(out), "--doc", str(out / "report.md")]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"{tree}: fit_dem.py failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    return wall


def headers(report: Path) -> list[str]:
    return [line for line in report.read_text().splitlines() if " chains × (" in line]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--ref", default="c709ea1", help="the reference engine's commit")
    ap.add_argument("--chains", default="4")
    ap.add_argument("--warmup", default="300")
    ap.add_argument("--draws", default="300")
    ap.add_argument("--seed", default="0")
    args = ap.parse_args()
    fit_args = ["--chains", args.chains, "--warmup", args.warmup, "--draws", args.draws, "--seed", args.seed]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        ref_tree = tmp / "ref"
        subprocess.run(["git", "worktree", "add", "--detach", "-q", str(ref_tree), args.ref], cwd=ROOT, check=True)
        try:
            walls = {}
            for name, tree in (("this checkout", ROOT), (args.ref, ref_tree)):
                out = tmp / name.replace(" ", "-")
                out.mkdir()
                walls[name] = run(tree, out, fit_args)
                print(f"{name}: {walls[name]:.0f} s", flush=True)
                for line in headers(out / "report.md"):
                    print("   ", line[:300])
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(ref_tree)], cwd=ROOT, check=False)
    print(f"fit_dem.py {' '.join(fit_args)}; {len(os.sched_getaffinity(0))} cores")
    print(f"SPEED-UP against {args.ref}: {walls[args.ref] / walls['this checkout']:.2f}x (target >= 5x)")


if __name__ == "__main__":
    main()
