"""Generate synthetic trajectories from the EoM with known truth (recorded in the file).

python inference/make_synthetic.py OUT.nc [--noise 0.002] [--seed 0] [--variant derived]
    [--truth '{"C": 1600, ...}'] [--t1 10] [--n-obs 21] [--force]
"""

import argparse
import json
import sys

import sinkrise as sr
from sinkrise import data
from sinkrise.synthetic import TRUTH, make_synthetic


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out")
    ap.add_argument("--noise", type=float, default=0.002)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--variant", default="derived")
    ap.add_argument("--truth", default=json.dumps(TRUTH))
    ap.add_argument("--t1", type=float, default=10.0)
    ap.add_argument("--n-obs", type=int, default=21)
    ap.add_argument("--force", action="store_true")
    args = ap.parse_args(argv)
    sr.enable_x64()
    try:
        ts = make_synthetic(json.loads(args.truth), noise=args.noise, t1=args.t1, n_obs=args.n_obs, seed=args.seed,
                            variant=args.variant)  # fmt: skip
        path = data.save(ts, args.out, overwrite=args.force)
    except (ValueError, FileExistsError) as e:
        print(f"make_synthetic: error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {path}: {len(ts)} runs, truth {ts.attrs['truth']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
