"""The `paper` variant pins the printed equations, and the facts that distinguish them from the
derived variant (docs/equations.md) are checked as stated."""

import numpy as np
import pytest

import sinkrise as sr
from sinkrise._rise import rise_A, rise_B_after_derived, rise_B_after_paper, rise_B_before, rise_scale
from sinkrise._sink import sink_derived, sink_paper


def printed_hsink(h, A, f, p):
    """Eq. Hsink typed from the paper, term by term, with gamma, tau and t_u from their printed definitions."""
    w = 2 * np.pi * f
    vc = float(p.vc(h))
    tau = np.arccos(vc / (A * w)) / w
    s = np.sin(w * tau)
    m = float(p.mass)
    C, beta, Cs = float(p.C), float(p.beta), float(p.C_sink)
    gamma = beta * m * A * w**2 / (C * h * (1 - s))
    tu = np.arcsin((np.sqrt(1 + 4 * gamma * (gamma - s)) - 1) / (2 * gamma)) / w
    theta = tu if tu < tau else tau
    bracket = (
        gamma / 2 - s + (np.sin(2 * w * theta) + np.sin(2 * w * tau)) / (4 * w * (theta + tau))
        - (np.cos(w * theta) - np.cos(w * tau)) / (w * (theta + tau))
    )  # fmt: skip
    return Cs * C * A * (1 - s) / 2 * bracket, gamma, s


@pytest.mark.parametrize("k", [2, 3])
def test_hsink_as_printed(points_by_regime, paper, k):
    for h, A, f in points_by_regime[k]:
        st = sr.stroke(h, A, 2 * np.pi * f, paper)
        expected, gamma, s = printed_hsink(h, A, f, paper)
        np.testing.assert_allclose(float(sink_paper(h, A, st, paper)), expected, rtol=1e-9, atol=1e-15)


def test_printed_rise_forms(points_by_regime, paper):
    for h, A, f in points_by_regime[0][:5]:
        st = sr.stroke(h, A, 2 * np.pi * f, paper)
        M = float(sr.lifted_mass(h, paper))
        K = float(paper.C * paper.R * paper.sin2alpha) / (24 * M * (2 * np.pi * f) ** 2)
        np.testing.assert_allclose(float(rise_A(st, paper)), K * (np.pi**2 - 4), rtol=1e-12)  # Eq. RiseHA
    for h, A, f in points_by_regime[3][:5]:
        st = sr.stroke(h, A, 2 * np.pi * f, paper)
        K, L, s = float(rise_scale(st, paper)), np.pi / 2 - float(st.a), float(st.s)
        np.testing.assert_allclose(float(rise_B_before(st, paper)), K * (L**2 - 2 * (1 - s)), rtol=1e-12)
        np.testing.assert_allclose(float(rise_B_after_paper(st, paper)), K * ((1 - s) * L**2 - 2 * (1 - s)), rtol=1e-12)


def test_fact_a_printed_bracket_is_not_the_mean(points_by_regime, paper):
    """(a): the printed sin-2w term lacks a factor gamma and the cos term has the opposite sign."""
    for h, A, f in points_by_regime[2][:10]:
        st = sr.stroke(h, A, 2 * np.pi * f, paper)
        gamma = float(st.G / (1 - st.s))
        X, Y = float(st.theta + st.a), float(st.theta - st.a)
        sin_term = np.sin(X) * np.cos(Y) / (2 * X)  # (sin 2w theta + sin 2w tau) / (4 w (theta + tau))
        cos_term = -np.sin(X / 2) * np.sin(Y / 2) / (X / 2)  # (cos w theta - cos w tau) / (w (theta + tau))
        pref = float(paper.C_sink * paper.C) * A * (1 - float(st.s)) / 2
        diff = float(sink_paper(h, A, st, paper) - sink_derived(h, A, st, paper))
        np.testing.assert_allclose(diff, pref * ((1 - gamma) * sin_term - 2 * cos_term), rtol=1e-7, atol=1e-15)


def test_fact_b_tu_is_always_after_minus_tau(rng, paper):
    """(b): with W from -tau, dE(-tau) = beta m v_c^2/2 > 0, so t_u > -tau even when gamma < sin w tau."""
    h = rng.uniform(0.07, 0.93, 3000)
    A = rng.uniform(0.05, 0.25, 3000)
    f = rng.uniform(1, 20, 3000)
    st = sr.stroke(h, A, 2 * np.pi * f, paper)
    B = np.asarray(st.is_B)
    u, s = np.asarray(st.u)[B], np.asarray(st.s)[B]
    assert np.all(u > -s)
    low = ~np.asarray(st.paper_sinks)[B]
    assert low.sum() > 10  # the paper's "no sinking" regime BI is populated ...
    w = 2 * np.pi * f[B]
    dE = np.asarray(sr.excess_energy(-np.asarray(st.a)[B] / w, h[B], A[B], w, paper))
    vc = np.asarray(paper.vc(h[B]))
    np.testing.assert_allclose(dE, float(paper.beta * paper.mass) * vc**2 / 2, rtol=1e-9)  # ... yet dE(-tau) > 0


def test_fact_c_rise_jumps_at_the_A_B_switch(paper):
    """(c): at A w -> v_c the rise drops from (pi^2 - 4) K (case A) to (pi^2/2 - 4) K (printed) or
    (pi^2/2 + pi - 4) K (derived)."""
    h, f = 0.5, 6.0
    A = float(paper.vc(h)) / (2 * np.pi * f)
    st_B = sr.stroke(h, A * (1 + 1e-12), 2 * np.pi * f, paper)
    K = float(rise_scale(st_B, paper))
    np.testing.assert_allclose(float(rise_A(st_B, paper)) / K, np.pi**2 - 4, rtol=1e-9)
    printed = float(rise_B_before(st_B, paper) + rise_B_after_paper(st_B, paper)) / K
    derived = float(rise_B_before(st_B, paper) + rise_B_after_derived(st_B, paper)) / K
    np.testing.assert_allclose(printed, np.pi**2 / 2 - 4, atol=5e-4)  # O(sin w tau) from the limit
    np.testing.assert_allclose(derived, np.pi**2 / 2 + np.pi - 4, atol=5e-4)


def test_fact_d_printed_after_term_negative(paper):
    """(d): (1 - s)[(pi/2 - w tau)^2 - 2] < 0 exactly when w tau > pi/2 - sqrt 2."""
    h, f = 0.5, 10.0
    vc = float(paper.vc(h))
    for wt in [np.pi / 2 - np.sqrt(2) - 0.05, np.pi / 2 - np.sqrt(2) + 0.05, 1.2]:
        A = vc / (2 * np.pi * f * np.cos(wt))
        st = sr.stroke(h, A, 2 * np.pi * f, paper)
        negative = float(rise_B_after_paper(st, paper)) < 0
        assert negative == (wt > np.pi / 2 - np.sqrt(2))
        assert float(rise_B_after_derived(st, paper)) > 0


def test_fact_e_sliding_equilibrium_at_6Hz(paper):
    """(e): A = 0.1 m, f = 6 Hz: dh/dt jumps from +0.060 to -0.015 m/s across h = 0.494 m (paper variant)."""
    A, f = 0.1, 6.0
    hc = -0.236 * np.log(1 - A * 2 * np.pi * f / 4.3)
    np.testing.assert_allclose(hc, 0.494, atol=5e-4)
    above = float(sr.depth_rate(hc - 1e-7, A, f, paper, "paper"))
    below = float(sr.depth_rate(hc + 1e-7, A, f, paper, "paper"))
    np.testing.assert_allclose([above, below], [0.060, -0.015], atol=1e-3)
    tr = sr.simulate(A, f, 0.5, paper, "paper", t1=30.0)
    assert tr.fate_name == "equilibrium"
    np.testing.assert_allclose(float(tr.equilibrium_depth), hc, atol=1e-9)
    assert int(tr.num_steps) < 100  # the solver does not grind at the switch


def test_paper_bi_rule_and_derived_has_no_bi(rng, paper):
    h, A, f = rng.uniform(0.07, 0.93, 2000), rng.uniform(0.05, 0.25, 2000), rng.uniform(1, 20, 2000)
    reg_p = np.asarray(sr.regime(h, A, f, paper, "paper"))
    reg_d = np.asarray(sr.regime(h, A, f, paper, "derived"))
    assert (reg_p == 1).any() and not (reg_d == 1).any()
    bi = reg_p == 1
    sink, _ = sr.per_stroke(h[bi], A[bi], f[bi], paper, "paper")
    assert np.all(np.asarray(sink) == 0)
