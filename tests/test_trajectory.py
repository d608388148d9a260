"""Trajectories: an analytic solution, solver convergence and agreement with scipy, fates,
equilibria, batching."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import sinkrise as sr


def analytic_case_A(p, A, f, h0):
    """With v_c above A omega everywhere, dh/dt = -k / M(h), M = a + b h: exact time to the surface and h(t)."""
    w = 2 * np.pi * f
    R, rho_b, eta, chi = float(p.R), float(p.rho_b), float(p.eta), float(p.rho_m / p.rho_b)
    pre = 2 * np.pi * R**3 * rho_b / 3
    a, b = pre * (2 * chi - eta), pre * 1.5 * eta / R
    k = 2 * f * float(p.C * p.R * p.sin2alpha) * (np.pi**2 - 4) / (24 * w**2)

    def h_of_t(t):  # a (h - h0) + b (h^2 - h0^2)/2 = -k t
        c = k * t - a * h0 - b * h0**2 / 2
        return (-a + np.sqrt(a**2 - 2 * b * c)) / b

    t_surface = (a * (h0 - R) + b * (h0**2 - R**2) / 2) / k
    return h_of_t, t_surface


def test_matches_analytic_solution_and_event_time():
    p = sr.Params.paper(vc=sr.ConstantVc(v=100.0))
    h_of_t, t_s = analytic_case_A(p, 0.1, 3.0, 0.6)
    tr = sr.simulate(0.1, 3.0, 0.6, p, t1=2 * t_s, n_save=201)
    assert tr.fate_name == "surface"
    np.testing.assert_allclose(float(tr.event_time), t_s, rtol=1e-8)
    t, h = np.asarray(tr.t), np.asarray(tr.h)
    before = t < t_s
    np.testing.assert_allclose(h[before], h_of_t(t[before]), rtol=1e-7)
    np.testing.assert_allclose(h[~before], float(p.R), rtol=1e-7)  # held at the surface


def test_error_converges_with_tolerance():
    """Log error against log rtol decreases (Tsit5 is 5th order; the controller is what we test)."""
    p = sr.Params.paper(vc=sr.ConstantVc(v=100.0))
    h_of_t, t_s = analytic_case_A(p, 0.1, 3.0, 0.6)
    errors = []
    for rtol in (1e-4, 1e-6, 1e-8, 1e-10):
        tr = sr.simulate(0.1, 3.0, 0.6, p, t1=0.9 * t_s, n_save=51, rtol=rtol, atol=rtol * 1e-2)
        errors.append(np.max(np.abs(np.asarray(tr.h) - h_of_t(np.asarray(tr.t)))))
    errors = np.array(errors)
    assert np.all(np.diff(np.log10(errors)) < -1.0), errors
    assert errors[-1] < 1e-9


@pytest.mark.parametrize("variant", ["paper", "derived"])
@pytest.mark.parametrize("A,f", [(0.1, 9.5), (0.15, 3.0), (0.2, 12.0)])
def test_agrees_with_scipy_reference(paper, variant, A, f):
    """Same EoM through scipy's RK45 (no regime switch is crossed in a sign-changing way here)."""
    tr = sr.simulate(A, f, 0.5, paper, variant, t1=5.0, n_save=26)
    t = np.asarray(tr.t)
    valid = t <= float(tr.event_time)

    def rhs(_, y):
        return [float(sr.depth_rate(y[0], A, f, paper, variant))]

    ref = solve_ivp(rhs, (0, 5.0), [0.5], t_eval=t[valid], rtol=1e-10, atol=1e-12, method="DOP853")
    np.testing.assert_allclose(np.asarray(tr.h)[valid][: ref.y.shape[1]], ref.y[0], atol=2e-6)


def test_equilibria_are_roots_or_sign_changing_switches(paper):
    A = np.array([0.05, 0.1, 0.1, 0.15, 0.2])
    f = np.array([3.0, 3.0, 5.0, 6.0, 4.0])
    for variant in ("paper", "derived"):
        for a, ff in zip(A, f):
            tr = sr.simulate(a, ff, 0.5, paper, variant, t1=60.0)
            if not bool(tr.has_equilibrium):
                continue
            he = float(tr.equilibrium_depth)
            lo, hi = (float(sr.depth_rate(he + s, a, ff, paper, variant)) for s in (-1e-7, 1e-7))
            # stable as seen from the side the AO comes from: sinks above, rises below (or zero)
            assert lo >= -1e-9 and hi <= 1e-9, (variant, a, ff, he, lo, hi)


@pytest.mark.parametrize("smooth", [0.02, None])
@pytest.mark.parametrize(
    ("variant", "A", "f"), [("paper", 0.1, 5.0), ("derived", 0.1, 5.0), ("persistent-lift", 0.1, 8.0)]
)
def test_stop_search_locates_roots_to_its_tolerance(paper, variant, A, f, smooth):
    """The stop search's bisection ends within 1e-12 m (its tolerance) of the root that brentq
    finds to float64 precision inside a bracket of +-1e-9 m around it."""
    from scipy.optimize import brentq

    found, he = sr.equilibrium_depth(A, f, 0.5, paper, variant, smooth)
    assert bool(found), (variant, A, f, smooth)
    he = float(he)

    def rate(h):
        return float(sr.depth_rate(h, A, f, paper, variant, smooth))

    ref = brentq(rate, he - 1e-9, he + 1e-9, xtol=1e-16, rtol=8.9e-16)
    assert abs(he - ref) <= 1e-12, (variant, A, f, smooth, he - ref)


def test_fates_on_the_paper_line(paper):
    """A = 0.1 m, h0 = 0.5 m, derived variant (recorded, not tuned): rises at 2 Hz, sinks at 16 Hz."""
    tr2 = sr.simulate(0.1, 2.0, 0.5, paper, "derived", t1=60.0)
    tr16 = sr.simulate(0.1, 16.0, 0.5, paper, "derived", t1=60.0)
    assert tr2.fate_name == "surface" and float(tr2.initial_velocity) < 0
    assert tr16.fate_name == "bottom" and float(tr16.initial_velocity) > 0
    np.testing.assert_allclose(float(tr16.h[-1]), float(paper.H - paper.R), rtol=1e-9)


def test_grid_matches_single_runs(paper):
    A = np.array([0.07, 0.12, 0.2])
    f = np.array([2.0, 7.0, 15.0])
    g = sr.simulate_grid(A, f, 0.5, paper, "paper", t1=30.0, n_save=31)
    assert g.h.shape == (3, 3, 31) and g.fate.shape == (3, 3)
    for i in range(3):
        for j in range(3):
            one = sr.simulate(A[i], f[j], 0.5, paper, "paper", t1=30.0, n_save=31)
            np.testing.assert_allclose(np.asarray(g.h[i, j]), np.asarray(one.h), rtol=1e-9)
            assert int(g.fate[i, j]) == int(one.fate)


def test_start_on_equilibrium(paper):
    he = float(sr.simulate(0.1, 6.0, 0.5, paper, "paper").equilibrium_depth)
    tr = sr.simulate(0.1, 6.0, he, paper, "paper", t1=5.0)
    assert tr.fate_name == "equilibrium" and float(tr.event_time) == 0.0
    np.testing.assert_allclose(np.asarray(tr.h), he, atol=1e-4)


def test_smooth_converges_to_sharp(paper, rng):
    h = rng.uniform(0.07, 0.93, 400)
    A = rng.uniform(0.05, 0.25, 400)
    f = rng.uniform(1, 20, 400)
    for variant in ("paper", "derived"):
        sharp = np.asarray(sr.depth_rate(h, A, f, paper, variant))
        st = sr.stroke(h, A, 2 * np.pi * f, paper)
        dist = np.minimum(
            np.abs(1 - np.asarray(st.r)), np.abs(np.asarray(st.G - st.s * (1 - st.s))) if variant == "paper" else 1
        )
        errs = []
        for w in (1e-1, 1e-2, 1e-3, 1e-4):
            smooth = np.asarray(sr.depth_rate(h, A, f, paper, variant, smooth=w))
            off = dist > 0.05  # the blend error is ~exp(-dist / w) off the switches
            errs.append(np.max(np.abs(smooth - sharp)[off]))
        assert errs[-1] < 1e-12 and errs[0] > errs[-1], errs
    # and the smooth trajectory approaches the sharp one
    sharp = sr.simulate(0.1, 12.0, 0.5, paper, "paper", t1=5.0)
    near = sr.simulate(0.1, 12.0, 0.5, paper, "paper", smooth=1e-4, t1=5.0)
    np.testing.assert_allclose(np.asarray(near.h), np.asarray(sharp.h), atol=1e-4)
