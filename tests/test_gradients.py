"""Gradients: jax.grad matches central finite differences away from regime boundaries, and no
value or gradient is NaN anywhere in the valid domain, including exactly on the boundaries."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import sinkrise as sr

LEAVES = ["R", "rho_m", "rho_b", "C", "C_sink", "alpha", "beta", "eta", "v_inf", "length"]


def unflatten(theta):
    kw = dict(zip(LEAVES, theta))
    vc = sr.SaturatingVc(v_inf=kw.pop("v_inf"), length=kw.pop("length"))
    return sr.Params(vc=vc, **kw)


def flat(p):
    return jnp.array([p.R, p.rho_m, p.rho_b, p.C, p.C_sink, p.alpha, p.beta, p.eta, p.vc.v_inf, p.vc.length])


def margin_ok(h, A, f, p, variant, eps=2e-3):
    st = sr.stroke(h, A, 2 * np.pi * f, p)
    ok = abs(1 - float(st.r)) > eps and abs(float(st.u - st.s)) > eps
    if variant == "paper":
        ok &= abs(float(st.G - st.s * (1 - st.s))) > eps
    return ok


@pytest.mark.parametrize("variant", ["paper", "derived"])
def test_grad_depth_rate_matches_finite_differences(rng, paper, variant):
    theta0 = flat(paper)
    checked = 0
    while checked < 12:
        h, A, f = rng.uniform(0.1, 0.9), rng.uniform(0.05, 0.25), rng.uniform(1, 20)
        if not margin_ok(h, A, f, paper, variant):
            continue

        def fun(x):
            return sr.depth_rate(x[0], x[1], x[2], unflatten(x[3:]), variant)

        x0 = jnp.concatenate([jnp.array([h, A, f]), theta0])
        g = np.asarray(jax.grad(fun)(x0))
        step = 1e-6 * np.maximum(np.abs(np.asarray(x0)), 1e-3)
        fd = np.array(
            [(fun(x0.at[i].add(step[i])) - fun(x0.at[i].add(-step[i]))) / (2 * step[i]) for i in range(len(x0))]
        )
        scale = np.abs(fd) + abs(float(fun(x0))) / np.abs(np.asarray(x0)) * 1e-6
        np.testing.assert_allclose(g, fd, rtol=2e-5, atol=float(np.max(scale)) * 1e-4)
        checked += 1


def boundary_points(paper):
    """Points exactly on every regime boundary and at the ends of the valid domain."""
    pts = []
    for h in (0.3, 0.5, 0.8):  # A omega = v_c(h) exactly
        f = 8.0
        pts.append((h, float(paper.vc(h)) / (2 * np.pi * f), f))
    # BII/BIII: u = s, located by bisection in A
    h, f = 0.5, 12.0

    def gap(A):
        st = sr.stroke(h, A, 2 * np.pi * f, paper)
        return float(st.u - st.s)

    grid = np.linspace(float(paper.vc(h)) / (2 * np.pi * f) * 1.0001, 0.25, 200)
    gaps = np.array([gap(a) for a in grid])
    k = int(np.nonzero(np.sign(gaps[1:]) != np.sign(gaps[:-1]))[0][0])
    lo, hi = grid[k], grid[k + 1]
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if gap(mid) * gap(lo) > 0 else (lo, mid)
    pts.append((h, lo, f))
    pts += [(float(paper.R), 0.1, 5.0), (float(paper.R), 0.2, 19.0), (float(paper.H - paper.R), 0.1, 12.0)]
    return pts


@pytest.mark.parametrize("variant", ["paper", "derived"])
@pytest.mark.parametrize("smooth", [None, 0.05])
def test_no_nan_value_or_gradient_on_boundaries(paper, variant, smooth):
    theta0 = flat(paper)
    for h, A, f in boundary_points(paper):

        def fun(x):
            return sr.depth_rate(x[0], x[1], x[2], unflatten(x[3:]), variant, smooth)

        x0 = jnp.concatenate([jnp.array([h, A, f]), theta0])
        value, g = jax.value_and_grad(fun)(x0)
        assert np.isfinite(float(value))
        assert np.all(np.isfinite(np.asarray(g))), (h, A, f, np.asarray(g))


def test_no_nan_when_vc_vanishes(paper):
    """At the surface v_c -> 0 (the lizard case): tau -> T/4, gamma -> inf; all finite."""
    for v in (1e-12, 1e-6, 1e-3):
        p = sr.Params.paper(vc=sr.ConstantVc(v=v), R=0.01, rho_m=955.0)

        def fun(x):
            return sr.depth_rate(x[0], x[1], x[2], sr.Params.paper(vc=sr.ConstantVc(v=x[3]), R=0.01, rho_m=955.0))

        value, g = jax.value_and_grad(fun)(jnp.array([0.02, 0.02, 30.0, v]))
        assert np.isfinite(float(value)) and np.all(np.isfinite(np.asarray(g)))
        assert int(sr.regime(0.02, 0.02, 30.0, p)) in (2, 3) and float(value) > 0  # sinks


def test_grad_on_dense_sweep_across_switches(paper):
    """Sweep h through every switch at several (A, f): value and dh/dt gradient never NaN."""
    h = jnp.linspace(float(paper.R), float(paper.H - paper.R), 2001)
    for A, f in [(0.1, 6.0), (0.1, 9.0), (0.05, 12.0), (0.2, 3.0), (0.25, 20.0)]:
        for variant in ("paper", "derived"):
            g = jax.vmap(jax.grad(lambda x, A=A, f=f, v=variant: sr.depth_rate(x, A, f, paper, v)))(h)
            assert np.all(np.isfinite(np.asarray(g)))


def test_trajectory_gradients_match_finite_differences():
    """Gradients w.r.t. (C, v_inf) of the final depth (moving), the event time (bottom), a regular
    equilibrium depth and a sliding one (on the A/B switch, which moves with v_c only), against
    central differences of the same solver."""

    @jax.jit
    def outputs(theta, A, f):
        p = sr.Params.paper(C=theta[0], vc=sr.SaturatingVc(v_inf=theta[1]))
        tr = sr.trajectory(A, f, 0.5, p, "derived", t1=20.0, n_save=11)
        out = jnp.stack([tr.h[-1], tr.event_time, tr.equilibrium_depth])
        return jnp.where(jnp.isfinite(out), out, 0.0)

    jac = jax.jit(jax.jacrev(outputs))
    cases = [(0.1, 9.5, 0), (0.1, 12.0, 1), (0.1, 3.0, 2), (0.1, 5.0, 2)]
    theta0 = jnp.array([1770.0, 4.3])
    for A, f, k in cases:
        g = np.asarray(jac(theta0, A, f))[k]
        assert np.all(np.isfinite(g))
        for i, step in enumerate([0.5, 1e-4]):
            e = jnp.zeros(2).at[i].set(step)
            fd = (float(outputs(theta0 + e, A, f)[k]) - float(outputs(theta0 - e, A, f)[k])) / (2 * step)
            np.testing.assert_allclose(g[i], fd, rtol=2e-3, atol=1e-9 if i == 0 else 1e-6)
        assert np.any(g != 0)
