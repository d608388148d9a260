"""A DEM campaign of 4 `smoke` runs on a 2-worker Dask LocalCluster against the serial path, in
one run on one machine (target: >= 1.6x wall-time speed-up on 2 cores).

    python benchmarks/bench_campaign.py [--duration 0.3] [--chunk 0.1] [--workers 2]

Both campaigns start from the same settled bed (settled once, not timed) and run the same 4 runs
(A = 0.03 m at 4, 5, 6, 7 Hz) in the same chunks; the serial path is `--scheduler none` (one
LIGGGHTS process at a time), the Dask path one task per run. Records are compared bit for bit.
"""

from __future__ import annotations

import argparse
import io
import json
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from sinkrise.dem import campaign, runner
from sinkrise.dem.presets import preset


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=0.3)
    ap.add_argument("--chunk", type=float, default=0.1)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args(argv)
    from distributed import Client, LocalCluster

    root = Path(tempfile.mkdtemp(prefix="sinkrise-bench-campaign-"))
    try:
        spec = root / "spec.json"
        spec.write_text(json.dumps({"preset": "smoke", "duration": args.duration, "chunk_time": args.chunk,
                                    "runs": [{"A": 0.03, "f": f} for f in (4, 5, 6, 7)]}))  # fmt: skip
        t0 = time.perf_counter()
        runner.settle(preset("smoke"), root / "bed")
        settle = time.perf_counter() - t0
        walls = {}
        for name in ("serial", "dask"):
            work = root / name
            work.mkdir()
            shutil.copytree(root / "bed", work / "bed")
            client = cluster = None
            if name == "dask":
                cluster = LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True,
                                       dashboard_address=":0")  # fmt: skip
                client = Client(cluster)
                client.run(lambda: None)  # workers up before the clock starts
            t0 = time.perf_counter()
            campaign.run_campaign(spec, work, cores=1, records=work / "rec", client=client, log=io.StringIO())
            walls[name] = time.perf_counter() - t0
            if client is not None:
                client.close()
                cluster.close()
        same = all(
            all(np.array_equal(np.load(root / "serial" / "rec" / p.name)[k], np.load(p)[k]) for k in np.load(p).files)
            for p in (root / "dask" / "rec").glob("*.npz")
        )
        print(f"bed settled once in {settle:.1f} s (not timed)")
        print(
            f"serial (--scheduler none): {walls['serial']:.1f} s for 4 runs of {args.duration} s in {args.chunk} s chunks"
        )
        print(f"Dask LocalCluster, {args.workers} workers: {walls['dask']:.1f} s")
        print(
            f"speed-up: {walls['serial'] / walls['dask']:.2f}x (target >= 1.6x on 2 cores); records identical: {same}"
        )
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
