"""Benchmark: trajectories over a 100 x 100 (A, f) grid, sinkrise against a scipy reference, and
the cost of a gradient relative to the forward solve.

    python benchmarks/bench_grid.py [--n 100] [--sample 100] [--variant derived]

The reference is what a physicist would write: the same EoM in plain numpy (scalar, one call per
right-hand-side evaluation), `scipy.integrate.solve_ivp` (RK45) with the same rtol/atol, terminal
events at the surface and the bottom, and a terminal event when dh/dt changes sign (the natural
way to stop at an equilibrium without locating it first). It runs on a random subsample of the
grid (fixed seed); its per-trajectory mean is scaled to the full grid, and every sampled trajectory
is compared with sinkrise's (fate and final depth). All figures come from one run on one machine.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np
from scipy.integrate import solve_ivp

jax.config.update("jax_enable_x64", True)

import sinkrise as sr  # noqa: E402
from sinkrise import trajectory_batch  # noqa: E402

RTOL, ATOL, T1 = 1e-8, 1e-10, 30.0


class NumpyEoM:
    """The derived/paper EoM in plain numpy for one (A, f) (the reference implementation)."""

    def __init__(self, p: sr.Params, A: float, f: float, variant: str, width: float | None = None,
                 switch: str = "clipped"):  # fmt: skip
        # width: the library's logistic A/B blend (`smooth=w`), derived variant only; None = sharp.
        # switch: where the smooth model's B branch is evaluated (`sinkrise.Model.switch`): "clipped"
        # (r clipped below 1) or "soft" (r_b = 1 - w softplus((1 - r) / w), `_stroke.stroke`)
        if width is not None and variant != "derived":
            raise ValueError("the smooth blend is implemented for the derived variant only")
        if switch not in ("clipped", "soft"):
            raise ValueError(f"switch must be 'clipped' or 'soft', got {switch!r}")
        self.width, self.soft = width, (switch == "soft" and width is not None)
        self.R, self.rho_m, self.rho_b = float(p.R), float(p.rho_m), float(p.rho_b)
        self.C, self.Cs, self.beta, self.eta = float(p.C), float(p.C_sink), float(p.beta), float(p.eta)
        self.s2a = float(np.sin(2 * p.alpha))
        self.vinf, self.ell = float(p.vc.v_inf), float(p.vc.length)
        self.m = 4 / 3 * np.pi * self.R**3 * self.rho_m
        self.A, self.f, self.w, self.variant = A, f, 2 * np.pi * f, variant

    def __call__(self, t, y):
        h = y[0]
        A, w, C = self.A, self.w, self.C
        vc = self.vinf * (1 - np.exp(-h / self.ell))
        M = 2 * np.pi * self.R**3 * self.rho_b / 3 * ((1.5 * h / self.R - 1) * self.eta + 2 * self.rho_m / self.rho_b)
        K = C * self.R * self.s2a / (24 * M * w**2)
        r_raw = vc / (A * w)
        if self.width is None and r_raw >= 1:
            return [2 * self.f * (-K * (np.pi**2 - 4))]
        if self.soft:
            r = 1 - self.width * np.logaddexp(0.0, (1 - r_raw) / self.width)  # softplus
            r = min(max(r, 0.0), 1 - 1e-10)
        else:
            r = min(r_raw, 1 - 1e-10)
        s, c = np.sqrt(1 - r * r), r
        a = np.arctan2(s, c)
        G = self.beta * self.m * A * w**2 / (C * h)
        q = (1 - s) / G
        u = 2 * (1 - s * q) / (np.sqrt(q * q + 4 * (1 - s * q)) + q)
        theta = a if u >= s else np.arcsin(u)
        X, Y = theta + a, theta - a
        mean_cos2 = 0.5 + 0.5 * np.sin(X) / X * np.cos(Y)
        mean_sin = np.sin(X / 2) / (X / 2) * np.sin(Y / 2)
        L = np.pi / 2 - a
        before = K * (L * L - 2 * (1 - s))
        if self.variant == "derived":
            sink = (
                self.Cs
                * (self.beta * self.m * (A * w) ** 2 / 2 * mean_cos2 - C * h * A * (1 - s) / 2 * (s + mean_sin))
                / h
            )
            after = K * ((1 - 2 * s) * L * L + 2 * c * L - 2 * (1 - s))
        else:
            sink = self.Cs * C * A / 2 * (G / 2 + (1 - s) * (-s + (mean_cos2 - 0.5) + mean_sin))
            sink = sink if G >= s * (1 - s) else 0.0
            after = K * ((1 - s) * L * L - 2 * (1 - s))
        if self.width is None:
            return [2 * self.f * (sink - before - after)]
        wb = 1 / (1 + np.exp(-(1 - r_raw) / self.width))
        return [2 * self.f * (wb * sink - (wb * (before + after) + (1 - wb) * K * (np.pi**2 - 4)))]


class Budget(Exception):
    pass


def reference(p, A, f, h0, variant, budget_s=None):
    eom = NumpyEoM(p, A, f, variant)
    deadline = None if budget_s is None else time.perf_counter() + budget_s

    def rhs(t, y):
        if deadline is not None and time.perf_counter() > deadline:
            raise Budget
        return eom(t, y)

    R, H = float(p.R), float(p.H)

    def surface(t, y):
        return y[0] - R

    def bottom(t, y):
        return (H - R) - y[0]

    d0 = np.sign(eom(0, [h0])[0])

    def stall(t, y):
        return d0 * eom(t, y)[0]

    for e in (surface, bottom, stall):
        e.terminal = True
    with np.errstate(invalid="ignore"):  # trial stages may leave the bed; the step is then rejected
        try:
            sol = solve_ivp(rhs, (0, T1), [h0], method="RK45", rtol=RTOL, atol=ATOL, events=(surface, bottom, stall))
        except Budget:
            return "timeout", np.nan, -1
    if sol.t_events[0].size:
        fate = "surface"
    elif sol.t_events[1].size:
        fate = "bottom"
    elif sol.t_events[2].size:
        fate = "equilibrium"
    else:
        fate = "moving"
    return fate, sol.y[0, -1], sol.nfev


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=100)
    ap.add_argument("--sample", type=int, default=100)
    ap.add_argument("--variant", default="derived")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--checkpoints", type=int, default=None, help="RecursiveCheckpointAdjoint checkpoints")
    ap.add_argument("--nodes", type=int, default=64, help="quadrature panels")
    ap.add_argument("--ref-budget", type=float, default=30.0, help="wall-clock cap per reference trajectory (s)")
    args = ap.parse_args()
    p = sr.Params.paper()
    A = np.linspace(0.05, 0.25, args.n)
    f = np.linspace(1.0, 20.0, args.n)
    AA, FF = np.meshgrid(A, f, indexing="ij")
    a, ff = jnp.asarray(AA.ravel()), jnp.asarray(FF.ravel())
    h0 = jnp.full(a.shape, 0.5)
    pa = p
    opts = dict(variant=args.variant, smooth=None, t1=T1, n_save=31, rtol=RTOL, atol=ATOL, eq_tol=1e-4,
                max_steps=4096, n_grid=256, checkpoints=args.checkpoints)  # fmt: skip

    t0 = time.perf_counter()
    out = trajectory_batch(a, ff, h0, pa, **opts)
    out.h.block_until_ready()
    compile_and_run = time.perf_counter() - t0
    times = []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        out = trajectory_batch(a, ff, h0, pa, **opts)
        out.h.block_until_ready()
        times.append(time.perf_counter() - t0)
    t_sr = min(times)

    # gradient of a trajectory loss (all grid trajectories) w.r.t. every parameter
    def loss(params):
        tr = trajectory_batch(a, ff, h0, params, **opts)
        return jnp.mean((tr.h - 0.5) ** 2)

    fwd = jax.jit(loss)
    grad = jax.jit(jax.grad(loss))
    fwd(pa).block_until_ready()
    jax.tree_util.tree_leaves(grad(pa))[0].block_until_ready()
    tf, tg = [], []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        fwd(pa).block_until_ready()
        tf.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        g = grad(pa)
        jax.tree_util.tree_leaves(g)[0].block_until_ready()
        tg.append(time.perf_counter() - t0)
    finite_grad = all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree_util.tree_leaves(g))

    # the same ratio for small batches: one trajectory and a 5-run calibration-sized batch
    def small_ratio(m, opts=opts):
        idx_small = np.linspace(0, a.size - 1, m).astype(int)
        sa, sf, sh = a[idx_small], ff[idx_small], h0[idx_small]

        def loss_small(params):
            return jnp.mean((trajectory_batch(sa, sf, sh, params, **opts).h - 0.5) ** 2)

        fs, gs = jax.jit(loss_small), jax.jit(jax.grad(loss_small))
        fs(pa).block_until_ready()
        jax.tree_util.tree_leaves(gs(pa))[0].block_until_ready()
        best_f = best_g = np.inf
        for _ in range(20):
            t0 = time.perf_counter()
            fs(pa).block_until_ready()
            best_f = min(best_f, time.perf_counter() - t0)
            t0 = time.perf_counter()
            jax.tree_util.tree_leaves(gs(pa))[0].block_until_ready()
            best_g = min(best_g, time.perf_counter() - t0)
        return best_f, best_g

    small = {m: small_ratio(m) for m in (1, 5)}

    # the quadrature solver on the same grid, side by side: time, gradient/forward, and its largest
    # depth difference from the diffrax path
    qopts = dict(opts, solver="quadrature", n_nodes=args.nodes, n_newton=1)
    q = trajectory_batch(a, ff, h0, pa, **qopts)
    q.h.block_until_ready()
    tq = []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        q = trajectory_batch(a, ff, h0, pa, **qopts)
        q.h.block_until_ready()
        tq.append(time.perf_counter() - t0)
    t_q = min(tq)
    # the stop search that both solvers run first (`equilibrium_depth`, the same scan and
    # refinement): a quadrature that shares it can be at most (diffrax) / (search) times faster
    # than the diffrax path, even if its own integration cost nothing
    search = jax.jit(jax.vmap(lambda a_, f_, h_: sr.equilibrium_depth(a_, f_, h_, pa, args.variant, None, 256)[1]))
    search(a, ff, h0).block_until_ready()
    t_s = []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        search(a, ff, h0).block_until_ready()
        t_s.append(time.perf_counter() - t0)
    t_s = min(t_s)
    dq = np.abs(np.asarray(q.h) - np.asarray(out.h)).max(axis=1)
    fate_q = int(np.sum(np.asarray(q.fate) == np.asarray(out.fate)))
    # both against diffrax at rtol 1e-12, atol 1e-14: the difference of the two above is mostly
    # diffrax's own error at rtol 1e-8 on trajectories that cross a jump
    t0 = time.perf_counter()
    tight = trajectory_batch(a, ff, h0, pa, **dict(opts, rtol=1e-12, atol=1e-14, max_steps=100000))
    tight.h.block_until_ready()
    t_tight = time.perf_counter() - t0
    e_q = np.abs(np.asarray(q.h) - np.asarray(tight.h)).max(axis=1)
    e_d = np.abs(np.asarray(out.h) - np.asarray(tight.h)).max(axis=1)

    def loss_q(params):
        return jnp.mean((trajectory_batch(a, ff, h0, params, **qopts).h - 0.5) ** 2)

    def loss_q_disc(params):  # reverse mode through the discretisation (`adjoint=False`), the reference
        return jnp.mean((trajectory_batch(a, ff, h0, params, **dict(qopts, adjoint=False)).h - 0.5) ** 2)

    fq, gq, gq_disc = jax.jit(loss_q), jax.jit(jax.grad(loss_q)), jax.jit(jax.grad(loss_q_disc))
    fq(pa).block_until_ready()
    g_adj, g_disc = gq(pa), gq_disc(pa)
    grad_diff = max(float(jnp.max(jnp.abs(x - y)) / jnp.maximum(jnp.max(jnp.abs(y)), 1e-300))
                    for x, y in zip(jax.tree_util.tree_leaves(g_adj), jax.tree_util.tree_leaves(g_disc)))  # fmt: skip
    tfq, tgq, tgq_disc = [], [], []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        fq(pa).block_until_ready()
        tfq.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        jax.tree_util.tree_leaves(gq(pa))[0].block_until_ready()
        tgq.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        jax.tree_util.tree_leaves(gq_disc(pa))[0].block_until_ready()
        tgq_disc.append(time.perf_counter() - t0)
    small_q = {m: small_ratio(m, qopts) for m in (1, 5)}
    small_q_disc = {m: small_ratio(m, dict(qopts, adjoint=False)) for m in (1, 5)}

    rng = np.random.default_rng(0)
    idx = rng.choice(a.size, size=min(args.sample, a.size), replace=False)
    fates = np.asarray(out.fate)
    h_end = np.asarray(out.h)[:, -1]
    t_ref, nfev, agree, dh, capped = 0.0, [], 0, [], 0
    for i in idx:
        t0 = time.perf_counter()
        fate, y_end, n = reference(p, float(a[i]), float(ff[i]), 0.5, args.variant, args.ref_budget)
        t_ref += time.perf_counter() - t0
        if fate == "timeout":
            capped += 1
            continue
        nfev.append(n)
        agree += fate == sr.FATES[fates[i]]
        dh.append(abs(y_end - h_end[i]))
    per_traj = t_ref / len(idx)
    t_ref_grid = per_traj * a.size

    print(
        f"# sinkrise grid benchmark ({args.n} x {args.n} = {a.size} trajectories, t1 = {T1} s, variant {args.variant})"
    )
    print(f"jax {jax.__version__}, device {jax.devices()[0].platform}; rtol {RTOL}, atol {ATOL}")
    print(f"sinkrise: first call (compile + run) {compile_and_run:.2f} s; steady {t_sr:.3f} s "
          f"({1e3 * t_sr / a.size:.3f} ms/trajectory); max steps {int(out.num_steps.max())}, "
          f"all solver_ok {bool(np.all(out.solver_ok))}")  # fmt: skip
    print(f"scipy reference on {len(idx)} sampled trajectories: {t_ref:.2f} s ({1e3 * per_traj:.2f} ms/trajectory, "
          f"mean nfev {np.mean(nfev):.0f}, max nfev {np.max(nfev)}); scaled to the grid {t_ref_grid:.1f} s")  # fmt: skip
    print(f"{capped} reference trajectories hit the {args.ref_budget:g} s cap and count at the cap: "
          "the scipy time (and the speed-up) is a lower bound")  # fmt: skip
    print(f"agreement on the {len(idx) - capped} finished: fate {agree}/{len(idx) - capped}, max |h_end difference| {np.max(dh):.2e} m, "
          f"median {np.median(dh):.2e} m")  # fmt: skip
    print(f"SPEED-UP sinkrise vs scipy (grid): {t_ref_grid / t_sr:.1f}x  (target >= 100x)")
    print(f"gradient (checkpoints={args.checkpoints}): forward {min(tf):.3f} s, grad {min(tg):.3f} s, RATIO grad/forward {min(tg) / min(tf):.2f}  "
          f"(target <= 5); gradient finite: {finite_grad}")  # fmt: skip
    print(f"quadrature ({args.nodes} panels, 1 Newton step): steady {t_q:.3f} s; SPEED-UP vs diffrax {t_sr / t_q:.2f}x "
          f"(target >= 10x); max |h difference| {dq.max():.2e} m, 95th percentile {np.quantile(dq, 0.95):.2e} m "
          f"(target <= 1e-5 m); fates equal {fate_q}/{a.size}; all solver_ok {bool(np.all(q.solver_ok))}")  # fmt: skip
    print(f"the stop search both solvers run first (equilibrium_depth, n_grid 256): {t_s:.3f} s; their own parts: "
          f"diffrax {t_sr - t_s:.3f} s, quadrature {t_q - t_s:.3f} s ({(t_sr - t_s) / (t_q - t_s):.2f}x); "
          f"BOUND on the speed-up for a quadrature that cost nothing beyond the search: {t_sr / t_s:.2f}x")  # fmt: skip
    print(f"against diffrax at rtol 1e-12 ({t_tight:.1f} s, all solver_ok {bool(np.all(tight.solver_ok))}): max |h error| "
          f"quadrature {e_q.max():.2e} m (95th percentile {np.quantile(e_q, 0.95):.1e}), diffrax at rtol {RTOL:g} "
          f"{e_d.max():.2e} m (95th percentile {np.quantile(e_d, 0.95):.1e})")  # fmt: skip
    print(f"quadrature gradient (exact sensitivities): forward {min(tfq):.3f} s, grad {min(tgq):.3f} s, "
          f"RATIO {min(tgq) / min(tfq):.2f} (target <= 3); grad vs diffrax's grad {min(tg) / min(tgq):.2f}x faster")  # fmt: skip
    print(f"quadrature gradient through the discretisation (adjoint=False): grad {min(tgq_disc):.3f} s, "
          f"RATIO {min(tgq_disc) / min(tfq):.2f}; largest difference of the two gradients, relative to the "
          f"largest component: {grad_diff:.1e}")  # fmt: skip
    for name, table in (("diffrax", small), ("quadrature", small_q), ("quadrature, adjoint=False", small_q_disc)):
        for m, (sf_, sg_) in table.items():
            print(f"gradient, {name}, {m} trajectory(ies): forward {1e3 * sf_:.2f} ms, grad {1e3 * sg_:.2f} ms, "
                  f"RATIO {sg_ / sf_:.2f}")  # fmt: skip


if __name__ == "__main__":
    main()
