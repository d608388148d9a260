"""Benchmark: effective samples per second of `sinkrise calibrate` against emcee + scipy.

    python benchmarks/bench_calibration.py [--chains 4 --warmup 300 --draws 500] [--ref-steps 3000]

Both sample the same posterior: the 5 synthetic runs of `sinkrise.synthetic.DEFAULT_RUNS` (the
truth recorded in `sinkrise.synthetic.TRUTH`), the `derived` variant with the smooth regime switch
(w = 0.02), the priors of `sinkrise.calibration.priors()`, Gaussian depth noise.

- sinkrise: `calibrate()` (multi-start MAP, Laplace mass matrix, NUTS with vectorised chains),
  timed end to end (compilation, MAP and NUTS; not the posterior predictive draws).
- reference, what a physicist would otherwise write: the same EoM in plain numpy
  (`bench_grid.NumpyEoM` with `width`: the same logistic A/B blend), `scipy.integrate.solve_ivp` (RK45,
  same rtol/atol as the calibration likelihood) per run per likelihood evaluation, terminal events
  at the surface, the bottom and where dh/dt changes sign (then held there), and emcee's
  affine-invariant ensemble (2 d + 2 walkers) in the physical parameters. It is started from
  sinkrise's MAP (a head start it would not have on its own) and its first half is discarded.

Figure: bulk ESS of the slowest parameter / wall time, each as arviz computes it (emcee walkers
as chains; the emcee integrated autocorrelation time is printed beside it).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time

import arviz as az
import emcee
import jax
import numpy as np
from scipy import stats
from scipy.integrate import solve_ivp

jax.config.update("jax_enable_x64", True)

from bench_grid import NumpyEoM  # noqa: E402

import sinkrise as sr  # noqa: E402
from sinkrise.calibration import VAR_NAMES, FitSettings, calibrate, params_from  # noqa: E402
from sinkrise.synthetic import make_synthetic  # noqa: E402

SMOOTH, RTOL, ATOL = 0.02, 1e-6, 1e-8
SWITCH = FitSettings().switch


def solve_run(p, A, f, h0, t_obs):
    """Depths at t_obs; held at the surface, bottom or sign change once reached. The A/B switch is
    the fit's (`FitSettings().switch`, the soft one since it was introduced)."""
    eom = NumpyEoM(p, A, f, "derived", width=SMOOTH, switch=SWITCH)
    R, H = float(p.R), float(p.H)
    d0 = np.sign(eom(0, [h0])[0])

    def surface(t, y):
        return y[0] - R

    def bottom(t, y):
        return (H - R) - y[0]

    def stall(t, y):
        return d0 * eom(t, y)[0]

    for e in (surface, bottom, stall):
        e.terminal = True
    sol = solve_ivp(eom, (0, t_obs[-1]), [h0], method="RK45", rtol=RTOL, atol=ATOL, t_eval=t_obs,
                    events=(surface, bottom, stall))  # fmt: skip
    h = np.full(t_obs.shape, sol.y[0, -1] if sol.y.size else h0)
    h[: sol.y.shape[1]] = sol.y[0]
    if sol.status == 1:  # an event: hold the state at the event
        # the state at the event that fired (the other events' arrays are empty, of varying shape)
        fired = [y for y in sol.y_events if np.size(y)]
        h[sol.y.shape[1] :] = np.ravel(fired[0])[0] if fired else sol.y[0, -1]
    return np.clip(h, R, H - R)


PRI = {
    "C": stats.lognorm(s=0.5, scale=1770.0),
    "v_inf": stats.lognorm(s=0.3, scale=4.3),
    "vc_length": stats.lognorm(s=0.5, scale=0.236),
    "C_sink": stats.lognorm(s=1.0, scale=1e-4),
    "alpha": stats.uniform(math.pi / 6, math.pi / 4 - math.pi / 6),
    "beta": stats.beta(2, 2),
    "sigma_model": stats.halfnorm(scale=0.01),
}


def log_prob_factory(ts, base):
    runs = ts.runs

    def log_prob(x):
        theta = dict(zip(VAR_NAMES, x))
        lp = sum(PRI[k].logpdf(v) for k, v in theta.items())
        if not np.isfinite(lp):
            return -np.inf
        p = params_from({k: float(theta[k]) for k in VAR_NAMES[:-1]}, base)
        for r in runs:
            h = solve_run(p, r.A, r.f, r.h0, np.asarray(r.t))
            lp += stats.norm.logpdf(r.h, h, theta["sigma_model"]).sum()
        return lp if np.isfinite(lp) else -np.inf

    return log_prob


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--chains", type=int, default=4)
    ap.add_argument("--warmup", type=int, default=300)
    ap.add_argument("--draws", type=int, default=500)
    ap.add_argument("--ref-steps", type=int, default=3000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    ts = make_synthetic(seed=0)
    base = sr.Params.paper()

    settings = FitSettings(chains=args.chains, warmup=args.warmup, draws=args.draws, seed=args.seed, ppc_draws=1,
                           progress=False)  # fmt: skip
    t0 = time.perf_counter()
    idata = calibrate(ts, settings, base)
    t_total = time.perf_counter() - t0
    at = idata.posterior.attrs
    t_fit = at["wall_time_map_s"] + at["wall_time_nuts_s"]
    ess_sr = az.ess(idata, var_names=VAR_NAMES)
    ess_sr = {k: float(ess_sr[k]) for k in VAR_NAMES}
    slow_sr = min(ess_sr, key=ess_sr.get)
    div = int(np.asarray(idata.sample_stats["diverging"]).sum())
    rhat_sr = float(max(az.rhat(idata, var_names=VAR_NAMES)[k] for k in VAR_NAMES))
    # a second fit in the same process (another noise draw of the same 5 runs, another seed): the
    # compiled programs are reused, as in a calibration campaign, SBC or leave-one-run-out
    idata2 = calibrate(make_synthetic(seed=1), dataclasses.replace(settings, seed=args.seed + 1), base)
    at2 = idata2.posterior.attrs
    t_fit2 = at2["wall_time_map_s"] + at2["wall_time_nuts_s"]
    ess2 = az.ess(idata2, var_names=VAR_NAMES)
    ess2 = {k: float(ess2[k]) for k in VAR_NAMES}
    slow2 = min(ess2, key=ess2.get)
    rhat2 = float(max(az.rhat(idata2, var_names=VAR_NAMES)[k] for k in VAR_NAMES))
    div2 = int(np.asarray(idata2.sample_stats["diverging"]).sum())
    import json

    map_values = json.loads(at["map_values"])

    # the two likelihoods agree: depths of both solvers at the MAP
    from sinkrise.calibration import make_batch, predict_runs

    theta_map = {k: map_values[k] for k in VAR_NAMES[:-1]}
    pred = np.asarray(predict_runs(theta_map, make_batch(ts, base), base, "derived", SMOOTH))
    p_map = params_from(theta_map, base)
    dh = max(float(np.max(np.abs(solve_run(p_map, r.A, r.f, r.h0, np.asarray(r.t)) - pred[k, : len(r.t)])))
             for k, r in enumerate(ts.runs))  # fmt: skip
    log_prob = log_prob_factory(ts, base)
    x0 = np.array([map_values[k] for k in VAR_NAMES])
    ndim = x0.size
    nwalk = 2 * ndim + 2
    rng = np.random.default_rng(args.seed)
    p0 = x0 * (1 + 1e-3 * rng.standard_normal((nwalk, ndim)))
    t0 = time.perf_counter()
    lp0 = log_prob(x0)
    t_eval = time.perf_counter() - t0
    sampler = emcee.EnsembleSampler(nwalk, ndim, log_prob)
    t0 = time.perf_counter()
    sampler.run_mcmc(p0, args.ref_steps, progress=False)
    t_ref = time.perf_counter() - t0
    chain = sampler.get_chain()[args.ref_steps // 2 :]  # (steps, walkers, ndim)
    post = {k: chain[:, :, i].T for i, k in enumerate(VAR_NAMES)}
    ess_ref = {k: float(az.ess(v)) for k, v in post.items()}
    slow_ref = min(ess_ref, key=ess_ref.get)
    tau = sampler.get_autocorr_time(discard=args.ref_steps // 2, quiet=True)

    print("# calibration ESS/s benchmark: 5 synthetic runs, derived variant, smooth 0.02")
    print(f"jax {jax.__version__}, emcee {emcee.__version__}, device {jax.devices()[0].platform}")
    print(f"sinkrise: {args.chains} chains x ({args.warmup} warmup + {args.draws} draws); wall {t_total:.1f} s "
          f"(MAP + Laplace {at['wall_time_map_s']:.1f} s, NUTS {at['wall_time_nuts_s']:.1f} s incl. compilation); "
          f"divergences {div}; max R-hat {rhat_sr:.3f}")  # fmt: skip
    print("  bulk ESS: " + ", ".join(f"{k} {v:.0f}" for k, v in ess_sr.items()))
    print(f"  slowest {slow_sr}: ESS {ess_sr[slow_sr]:.0f}, ESS/s {ess_sr[slow_sr] / t_fit:.3f}")
    print(f"reference (emcee + solve_ivp): {nwalk} walkers x {args.ref_steps} steps, wall {t_ref:.1f} s "
          f"({1e3 * t_ref / (nwalk * args.ref_steps):.1f} ms per log-density; first one {1e3 * t_eval:.1f} ms, "
          f"log p at the MAP {lp0:.1f}); acceptance {np.mean(sampler.acceptance_fraction):.2f}")  # fmt: skip
    print("  bulk ESS (second half, walkers as chains): " + ", ".join(f"{k} {v:.0f}" for k, v in ess_ref.items()))
    print("  emcee autocorrelation time (steps): " + ", ".join(f"{k} {t:.0f}" for k, t in zip(VAR_NAMES, tau)))
    print(f"  slowest {slow_ref}: ESS {ess_ref[slow_ref]:.0f}, ESS/s {ess_ref[slow_ref] / t_ref:.4f}")
    n_kept = nwalk * (args.ref_steps - args.ref_steps // 2)
    ess_tau = n_kept / float(np.max(tau))
    print(f"  from emcee's own autocorrelation time (walkers x kept steps / max tau): ESS {ess_tau:.0f}, "
          f"ESS/s {ess_tau / t_ref:.4f}")  # fmt: skip
    print(f"sinkrise second fit (programs reused): MAP + Laplace {at2['wall_time_map_s']:.1f} s, NUTS "
          f"{at2['wall_time_nuts_s']:.1f} s; slowest {slow2}: ESS {ess2[slow2]:.0f}, ESS/s {ess2[slow2] / t_fit2:.3f}; "
          f"divergences {div2}; max R-hat {rhat2:.3f}")  # fmt: skip
    print(f"max |depth difference| between the two likelihoods' solvers at the MAP: {dh:.2e} m")
    ref_arviz, ref_tau = ess_ref[slow_ref] / t_ref, ess_tau / t_ref
    first, second = ess_sr[slow_sr] / t_fit, ess2[slow2] / t_fit2
    print(f"RATIO ESS/s sinkrise / reference (arviz ESS of emcee): first fit {first / ref_arviz:.1f}x, "
          f"second fit {second / ref_arviz:.1f}x  (target >= 10x)")  # fmt: skip
    print(f"RATIO ESS/s sinkrise / reference (emcee tau ESS):      first fit {first / ref_tau:.1f}x, "
          f"second fit {second / ref_tau:.1f}x  (target >= 10x)")  # fmt: skip


if __name__ == "__main__":
    main()
