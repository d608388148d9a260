"""Where SBC divergences come from (benchmarks/log.md): refit replicates of bench_sbc's sequence
with the draws kept and compare divergent and other draws.

    python benchmarks/sbc_divergences.py 5 [more 0-based replicate indices]
    WU=500 TA=0.95 MS=1000 SM=0.1 python benchmarks/sbc_divergences.py 5   # other settings

Prints per chain the step size, divergences and posterior mean and sd (physical and sampling
coordinates), the MAP, each run's fates and event times in divergent and other draws, the slope of
dh/dt at the third run's equilibrium, and the share of non-finite potentials at perturbations of
0.1, 0.5 and 1 posterior sd around the draws. Environment: WU warm-up, TA target acceptance, MS
MAP steps, SM switch width (the data are simulated and fitted with it), CH chains.
"""

from __future__ import annotations

import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

from bench_sbc import RUNS, T_OBS  # noqa: E402

from sinkrise import (  # noqa: E402
    Params,  # noqa: E402
    depth_rate,
    trajectory,
)
from sinkrise.calibration import (  # noqa: E402
    SOLVER_SETTINGS,
    VAR_NAMES,
    FitSettings,
    design_batch,
    model,
    params_from,
    priors,
    programs,
    run_sampler,
    simulate_design,
)

S = FitSettings(chains=int(os.environ.get("CH", 2)), warmup=int(os.environ.get("WU", 250)), draws=200, map_starts=8,
                map_steps=int(os.environ.get("MS", 200)), target_accept=float(os.environ.get("TA", 0.9)),
                smooth=float(os.environ.get("SM", 0.02)), progress=False)  # fmt: skip
BASE = Params.paper()


def solve(th, A, f, h0):
    p = params_from(th, BASE)
    return p, trajectory(A, f, h0, p, S.variant, S.smooth, save_times=jnp.asarray(T_OBS), **SOLVER_SETTINGS["diffrax"])


@jax.jit
def events(th):
    """(fate, event time, solver ok) of every run."""
    return [(tr.fate, tr.event_time, tr.solver_ok) for tr in (solve(th, *run)[1] for run in RUNS)]


@jax.jit
def slope(th):
    """The third run's equilibrium depth and d(dh/dt)/dh there."""
    A, f, h0 = RUNS[2]
    p, tr = solve(th, A, f, h0)
    he = tr.equilibrium_depth
    return he, jax.grad(lambda x: depth_rate(x, A, f, p, S.variant, S.smooth))(he)


def diagnose(i, theta, args, key):
    t0 = time.perf_counter()
    fit, mp, _ = run_sampler(model, args, S, key)
    div = fit.chains.diverging.reshape(-1)
    print(f"replicate {i}: {time.perf_counter() - t0:.0f} s, divergences {div.sum()}, truth",
          {k: round(float(v), 5) for k, v in theta.items()})  # fmt: skip
    truth = {k: theta[k] for k in VAR_NAMES if k != "sigma_model"}
    print("  truth events:", [(int(a), round(float(b), 2), bool(c)) for a, b, c in events(truth)])
    g = fit.get_samples(group_by_chain=True)
    for c in range(S.chains):
        print(
            f"  chain {c}: divergences {int(fit.chains.diverging[c].sum())}, step {float(fit.chains.step_size[c, -1]):.4f}"
        )
        print("    ", {k: (round(float(np.mean(g[k][c])), 5), round(float(np.std(g[k][c])), 5)) for k in VAR_NAMES})
        print(
            "    z",
            {k: (round(float(np.mean(v[c])), 3), round(float(np.std(v[c])), 3)) for k, v in fit.chains.z.items()},
        )
    print("  MAP", {k: round(float(v), 5) for k, v in mp.values.items() if k in VAR_NAMES})
    smp = fit.get_samples()
    n = len(div)
    draws = [{k: jnp.asarray(smp[k][j]) for k in VAR_NAMES if k != "sigma_model"} for j in range(n)]
    rows = [[(int(a), float(b), bool(c)) for a, b, c in events(d)] for d in draws]
    for r in range(len(RUNS)):
        fates, te, ok = (np.array([row[r][q] for row in rows]) for q in range(3))
        for name, m in (("divergent", div), ("other", ~div)):
            if m.sum():
                u, cnt = np.unique(fates[m], return_counts=True)
                inwin = np.isfinite(te[m]) & (te[m] < T_OBS[-1])
                t_med = np.median(te[m][inwin]) if inwin.any() else np.nan
                print(f"  run {r} {name} n={m.sum()}: fates {dict(zip(u.tolist(), cnt.tolist()))}, event in window "
                      f"{inwin.mean():.2f}, median event time {t_med:.2f} s, solver ok {ok[m].mean():.2f}")  # fmt: skip
    sl = np.abs(np.array([float(slope(d)[1]) for d in draws]))
    print(f"  |d(dh/dt)/dh| at run 2's equilibrium, median: divergent {np.nanmedian(sl[div]) if div.any() else np.nan:.2f}, "
          f"other {np.nanmedian(sl[~div]):.2f} 1/s")  # fmt: skip
    zs = {k: np.asarray(v).reshape(n, *v.shape[2:]) for k, v in fit.chains.z.items()}
    rng = np.random.default_rng(0)
    for scale in (0.1, 0.5, 1.0):
        pert = {k: v + scale * v.std(axis=0) * rng.standard_normal(v.shape) for k, v in zs.items()}
        pe, _ = programs.potential_and_grad(model, args, pert)
        print(f"  perturbed by {scale} sd: non-finite potential {np.mean(~np.isfinite(np.asarray(pe))):.3f}")
    sys.stdout.flush()


def main():
    targets = [int(a) for a in sys.argv[1:]] or [5]
    print(S)
    template, pri = design_batch(RUNS, T_OBS, BASE), priors()
    key = jax.random.PRNGKey(0)
    for i in range(max(targets) + 1):  # the key sequence of `sbc(seed=0)`
        key, k_theta, k_noise, k_fit = jax.random.split(key, 4)
        if i not in targets:
            continue
        theta = {k: pri[k].sample(kk) for k, kk in zip(VAR_NAMES, jax.random.split(k_theta, len(VAR_NAMES)))}
        h = simulate_design({k: theta[k] for k in VAR_NAMES if k != "sigma_model"}, template, BASE, S.variant, S.smooth)
        h = h + theta["sigma_model"] * jax.random.normal(k_noise, h.shape)
        diagnose(i, theta, (template._replace(h=h), BASE, S.variant, S.smooth), k_fit)


if __name__ == "__main__":
    main()
