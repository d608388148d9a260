"""Every closed form of the derived variant against direct numerical quadrature of its defining
integral, at random points across all regimes; plus identities of the cone model."""

import numpy as np
import pytest
from scipy import integrate

import sinkrise as sr
from sinkrise._rise import rise_A, rise_B_after_derived, rise_B_before
from sinkrise._sink import sink_derived


def test_regimes_are_all_sampled(points_by_regime):
    for k in (0, 2, 3):
        assert len(points_by_regime[k]) >= 20, f"too few points in regime {sr.REGIMES[k]}"


def quad(fun, a, b):
    value, _ = integrate.quad(fun, a, b, epsabs=1e-14, epsrel=1e-12, limit=200)
    return value


@pytest.mark.parametrize("k", [2, 3])
def test_work_is_integral_of_resistance_times_speed(points_by_regime, paper, k):
    for h, A, f in points_by_regime[k][:10]:
        w = 2 * np.pi * f
        st = sr.stroke(h, A, w, paper)
        tau = float(st.a) / w
        for t in np.linspace(-tau, tau, 5)[1:]:
            numeric = quad(lambda s: float(sr.resistance_force(s, h, A, w, paper)) * A * w * np.cos(w * s), -tau, t)
            np.testing.assert_allclose(float(sr.work(t, h, A, w, paper)), numeric, rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize("k", [2, 3])
def test_sink_is_mean_excess_energy(points_by_regime, paper, k):
    """Derived Delta h_sink = C_sink <dE>/h, <dE> = mean of dE over [-tau, theta]."""
    for h, A, f in points_by_regime[k]:
        w = 2 * np.pi * f
        st = sr.stroke(h, A, w, paper)
        tau, theta = float(st.a) / w, float(st.theta) / w
        mean = quad(lambda t: float(sr.excess_energy(t, h, A, w, paper)), -tau, theta) / (theta + tau)
        expected = float(paper.C_sink) * mean / h
        np.testing.assert_allclose(float(sink_derived(h, A, st, paper)), expected, rtol=1e-8, atol=1e-14)
        assert expected > 0  # the window is where dE >= 0


def test_unjamming_time_is_root_of_excess_energy(points_by_regime, paper):
    for h, A, f in points_by_regime[2]:
        w = 2 * np.pi * f
        st = sr.stroke(h, A, w, paper)
        tu = float(sr.unjamming_phase(h, A, w, paper)) / w
        tau = float(st.a) / w
        scale = float(paper.beta * paper.mass) * (A * w) ** 2
        assert abs(float(sr.excess_energy(tu, h, A, w, paper))) < 1e-10 * scale
        inside = np.linspace(-tau, tu, 50)[1:-1]
        assert np.all(np.asarray(sr.excess_energy(inside, h, A, w, paper)) > 0)
        assert -tau < tu <= tau


def rise_from_rest(acc, t0, t1):
    """Double integral of acc from rest: int_{t0}^{t1} (t1 - t) acc(t) dt."""
    return quad(lambda t: (t1 - t) * acc(t), t0, t1)


def test_rise_case_A(points_by_regime, paper):
    for h, A, f in points_by_regime[0]:
        w = 2 * np.pi * f
        st = sr.stroke(h, A, w, paper)
        T4 = np.pi / (2 * w)
        numeric = rise_from_rest(lambda t: float(sr.lift_acceleration(t, h, A, w, paper)), -T4, T4)
        np.testing.assert_allclose(float(rise_A(st, paper)), numeric, rtol=1e-9)


@pytest.mark.parametrize("k", [2, 3])
def test_rise_case_B_windows(points_by_regime, paper, k):
    for h, A, f in points_by_regime[k]:
        w = 2 * np.pi * f
        st = sr.stroke(h, A, w, paper)
        T4, tau = np.pi / (2 * w), float(st.a) / w

        def acc(t):
            return float(sr.lift_acceleration(t, h, A, w, paper))

        np.testing.assert_allclose(
            float(rise_B_before(st, paper)), rise_from_rest(acc, -T4, -tau), rtol=1e-8, atol=1e-15
        )
        np.testing.assert_allclose(
            float(rise_B_after_derived(st, paper)), rise_from_rest(acc, tau, T4), rtol=1e-8, atol=1e-15
        )
        assert float(rise_B_after_derived(st, paper)) >= 0


def test_resistance_force_is_continuous_and_peaks_at_Ch(points_by_regime, paper):
    for k in (0, 2, 3):
        for h, A, f in points_by_regime[k][:5]:
            w = 2 * np.pi * f
            t = np.linspace(-np.pi / (2 * w), np.pi / (2 * w), 20001)
            F = np.asarray(sr.resistance_force(t, h, A, w, paper))
            assert np.max(np.abs(np.diff(F))) < 1e-3 * float(paper.C) * h
            if k == 0:
                np.testing.assert_allclose(F[-1], float(paper.C) * h, rtol=1e-12)
            assert np.all(F >= 0)


def test_cone_model_identities(paper, rng):
    h = rng.uniform(0.1, 0.9, 20)
    K = float(sr.pressure_coefficient(paper))
    FR = np.asarray(sr.cone_resistance(h, K, paper))
    np.testing.assert_allclose(FR, float(paper.C) * h, rtol=1e-12)  # Eq. ResForce1 with K from C
    Fz = float(sr.cone_lift(K, paper))
    np.testing.assert_allclose(Fz / FR, float(paper.sin2alpha) / 6 * float(paper.R) / h, rtol=1e-12)  # Eq. LiftForce1
    np.testing.assert_allclose(np.asarray(sr.lift_from_resistance(FR, h, paper)), Fz, rtol=1e-12)


def test_lifted_mass_is_ao_plus_column(paper, rng):
    h = rng.uniform(float(paper.R), 0.9, 20)
    R, rho_b = float(paper.R), float(paper.rho_b)
    column = np.pi * R**2 * h - 2 * np.pi * R**3 / 3  # cylinder to the centre less the upper half-sphere
    np.testing.assert_allclose(np.asarray(sr.lifted_mass(h, paper)), float(paper.mass) + rho_b * column, rtol=1e-12)
