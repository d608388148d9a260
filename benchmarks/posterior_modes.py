"""Compare the posterior regions that two or more fits of the same model to the same runs found.

    python benchmarks/posterior_modes.py results/dem-paper.nc paper-seed2.nc [--data ...]

Fits of one model, likelihood and dataset that differ only in their seed may settle in different
modes; each fit's own diagnostics cannot see a mode its chains never visited. For every fit this
prints, on one potential (the fit's numpyro model on `--data`, unconstrained coordinates):

- the potential at each chain's best draw (the same as the draw's `lp`, with the sign flipped);
- a Gaussian estimate of each fit's log posterior mass from its pooled draws: mean lp + d/2 +
  (d/2) log 2 pi + (1/2) log det Cov(z). Chains that did not mix understate the covariance, so for
  them it is an underestimate; the per-chain log det is printed beside the pooled one;
- the potential along the straight line (unconstrained) between the best draws of the first two
  fits: a barrier there says the two regions are separate modes, not one ridge;
- with `--probe SITE`, the potential at the first fit's best draw moved by 0, +-1, +-10 `--step`
  along that site's unconstrained coordinate, and the log likelihood of each run that moves by
  more than 0.1 there: a kink, and which run makes it.

benchmarks/log.md has its runs on the `paper` fits of the 12 lab DEM runs at seeds 0 and 2, and a
probe of the highest of them along v_inf (`--probe v_inf --step 5e-5`).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

import arviz as az  # noqa: E402
from numpyro.infer.util import unconstrain_fn  # noqa: E402

from sinkrise.calibration import base_from, fitted_model, make_batch, model, programs  # noqa: E402
from sinkrise.data import TrajectorySet, load  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def _fit_of(path: str, idata) -> tuple:
    """(model, smooth, likelihood, solver, fixed parameters) the fit was made with: the package's
    own readers of a fit's record (`fitted_model`, `base_from`), and the likelihood's solver."""
    solver = json.loads(idata.posterior.attrs.get("sampler", "{}")).get("solver")
    if solver is None:
        raise SystemExit(f"{path}: records no likelihood solver (a fit older than the quadrature solver)")
    return (*fitted_model(idata), solver, base_from(idata))


def probe(margs, names, z_best, site: str, step: float, run_ids):
    """The potential, and each run's log likelihood where it moves by more than 0.1, at `z_best`
    moved by 0, +-1 and +-10 `step` along `site` (unconstrained)."""
    if site not in names:
        raise SystemExit(f"--probe: no latent site {site!r}; the sites are {', '.join(names)}")
    offsets = np.array([-10.0, -1.0, 0.0, 1.0, 10.0]) * step
    k = names.index(site)
    pts = {n: jnp.asarray(z_best[j] + (offsets if j == k else 0.0 * offsets)) for j, n in enumerate(names)}
    pe = np.asarray(programs.potential(model, margs, pts, width=len(offsets)))
    ll = np.asarray(programs.log_likelihood(model, margs, programs.constrain(model, margs, pts))["h"])
    per_run = ll.reshape(ll.shape[0], len(run_ids), -1).sum(axis=2)
    per_run = per_run - per_run[2]
    print(f"probe along {site} (unconstrained) at the first fit's best draw, offsets {offsets.tolist()}:")
    print(f"  potential minus its value there: {np.round(pe - pe[2], 2).tolist()}")
    for r, rid in enumerate(run_ids):
        if np.abs(per_run[:, r]).max() > 0.1:
            print(f"  log likelihood of {rid}: {np.round(per_run[:, r], 2).tolist()}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("fits", nargs="+", help="posterior files (.nc) of one model fitted to the same runs")
    ap.add_argument("--data", default=str(ROOT / "data" / "dem" / "lab-trajectories.nc"))
    ap.add_argument("--line", type=int, default=21, help="points on the line between the first two fits' best draws")
    ap.add_argument("--probe", help="a latent site: the potential and each run's log likelihood along it")
    ap.add_argument("--step", type=float, default=5e-5, help="the probe's step (unconstrained coordinate)")
    args = ap.parse_args(argv)
    fits = [az.from_netcdf(f) for f in args.fits]
    recorded = [_fit_of(f, i) for f, i in zip(args.fits, fits)]
    for f, r in zip(args.fits[1:], recorded[1:]):
        if r != recorded[0]:
            raise SystemExit(
                f"{f}: another model, smooth width, likelihood, solver or fixed parameters than {args.fits[0]}"
            )
    physics, smooth, likelihood, solver, base = recorded[0]
    ts = load(args.data)
    batch = make_batch(TrajectorySet(ts.runs, ts.attrs).validate(), base, max(len(r.t) for r in ts.runs))
    margs = (batch, base, physics, smooth, True, solver, likelihood)
    names = sorted(programs.prior_median_z(model, margs, jax.random.PRNGKey(0)))
    d = len(names)
    print(f"# {physics.name} / {likelihood} on {args.data}: {d} latent sites ({', '.join(names)})")
    best = []
    for path, idata in zip(args.fits, fits):
        post, lp = idata.posterior, idata.sample_stats["lp"].values
        vals = {n: jnp.asarray(post[n].values.reshape(-1)) for n in names}
        z = jax.vmap(lambda v: unconstrain_fn(model, margs, {}, v))(vals)
        Z = np.stack([np.asarray(z[n]) for n in names], axis=1)
        chains = lp.shape[0]
        i_best = [c * lp.shape[1] + int(np.argmax(lp[c])) for c in range(chains)]
        z_best = {n: jnp.asarray(Z[i_best, k]) for k, n in enumerate(names)}
        pe = np.asarray(programs.potential(model, margs, z_best, width=chains))
        logdet = np.linalg.slogdet(np.cov(Z.T))[1]
        per_chain = [np.linalg.slogdet(np.cov(Z.reshape(chains, -1, d)[c].T))[1] for c in range(chains)]
        mass = lp.mean() + d / 2 + 0.5 * d * np.log(2 * np.pi) + 0.5 * logdet
        means = {k: np.round(post[k].values.mean(axis=1), 3).tolist() for k in ("C", "v_inf", "vc_length") if k in post}
        print(f"{path} (seed {post.attrs.get('seed')}, commit {post.attrs.get('source_commit')}):")
        print(
            f"  potential at each chain's best draw {np.round(pe, 1).tolist()}; mean lp {lp.mean():.1f}; chain means {means}"
        )
        print(f"  (1/2) log det Cov(z): pooled {0.5 * logdet:.1f}, per chain {np.round(0.5 * np.array(per_chain), 1).tolist()}; "
              f"Gaussian log mass {mass:.1f}")  # fmt: skip
        k = int(np.argmin(pe))
        best.append(Z[i_best[k]])
    if args.probe is not None:
        probe(margs, names, best[0], args.probe, args.step, [r.run_id for r in ts.runs])
    if len(best) >= 2:
        t = np.linspace(0.0, 1.0, args.line)
        line = {n: jnp.asarray((1 - t) * best[0][k] + t * best[1][k]) for k, n in enumerate(names)}
        pl = np.asarray(programs.potential(model, margs, line, width=args.line))
        print(
            f"potential on the line from the first fit's best draw to the second's: {' '.join(f'{v:.0f}' for v in pl)}"
        )


if __name__ == "__main__":
    main()
