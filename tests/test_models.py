"""Models as compositions of mechanisms (`sinkrise.Model`): the registry, the paper's two models unchanged, the
physics extensions' closed forms against quadrature of their defining integrals, their limits,
finite gradients across every regime boundary, and their use in simulate and calibration."""

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import integrate

import sinkrise as sr
from sinkrise._eom import _stroke_of
from sinkrise._rise import rise_A, rise_B_after_derived, rise_B_before
from sinkrise._sink import sink_derived

W_HYBRID = np.array([[0.3, -0.4, 0.2], [0.5, 0.25, -0.6]])
HYBRID = sr.make_model("hybrid", correction=W_HYBRID)
EXTENSIONS = [sr.make_model("speed", n_speed=0.6), sr.make_model("amplitude", kappa=1.5),
              sr.make_model("speed-amplitude", n_speed=-0.3, kappa=0.7), HYBRID]  # fmt: skip
# the ratchets bound the closed forms' rise rather than integrate a lift of their own
RATCHETS = [
    sr.make_model("ratchet", climb=0.15),
    sr.make_model("speed-amplitude-ratchet", n_speed=0.4, kappa=1.2, climb=0.1),
]
# and the void-filling models keep a share of the bounded rise
FILLS = [
    sr.make_model("ratchet-fill", climb=0.15, fill=0.03),
    sr.make_model("speed-amplitude-ratchet-fill", n_speed=0.4, kappa=1.2, climb=0.1, fill=0.03),
]
PERSISTENT = sr.make_model("persistent-lift", n_speed=0.4, kappa=1.2, climb=0.1, fill=0.03)


def _strokes(points_by_regime, model, paper, n, scales=(1.0,)):
    """(regime, h, A, f, w, effective params, stroke) at the first `n` points of regimes A, BII
    and BIII, each amplitude also times `scales`."""
    for k in (0, 2, 3):
        for h, A, f in points_by_regime[k][:n]:
            for A_ in (A * c for c in scales):
                w = 2 * np.pi * f
                p = model.effective_params(paper, A_, w)
                yield k, h, A_, f, w, p, sr.stroke(h, A_, w, p)


def quad(fun, a, b):
    return integrate.quad(fun, a, b, epsabs=1e-14, epsrel=1e-12, limit=200)[0]


def test_registry_names_and_resolution():
    assert sr.MODEL_NAMES == ("paper", "derived", "speed", "amplitude", "speed-amplitude", "ratchet",
                              "speed-amplitude-ratchet", "ratchet-fill", "speed-amplitude-ratchet-fill",
                              "persistent-lift", "hybrid", "hybrid-ratchet", "hybrid-persistent",
                              "hybrid-persistent-vc")  # fmt: skip
    assert sr.VARIANTS == sr.MODEL_NAMES
    for name, m in sr.MODELS.items():
        assert m.name == name and sr.resolve_model(name) is m
    m = sr.make_model("speed", n_speed=0.1)
    assert sr.resolve_model(m) is m
    with pytest.raises(ValueError, match="`model` must be one of paper, derived, speed"):
        sr.resolve_model("printed")
    with pytest.raises(sr.ParameterError, match=r"`speed.n_speed` must be in \(-1, 2\)"):
        sr.simulate(0.1, 4.0, 0.3, variant=sr.make_model("speed", n_speed=5.0))
    with pytest.raises(sr.ParameterError, match="`amplitude.kappa` must be finite"):
        sr.simulate(0.1, 4.0, 0.3, variant=sr.make_model("amplitude", kappa=float("nan")))


def test_paper_and_derived_rates_are_unchanged(points_by_regime, paper):
    """The registry's `paper` and `derived` are the closed forms as before, value for value."""
    from sinkrise._rise import rise_B_after_paper
    from sinkrise._sink import sink_paper

    for k in (0, 2, 3):
        for h, A, f in points_by_regime[k][:8]:
            st = sr.stroke(h, A, 2 * np.pi * f, paper)
            isB = bool(st.is_B)
            rise_d = (
                float(rise_B_before(st, paper) + rise_B_after_derived(st, paper)) if isB else float(rise_A(st, paper))
            )
            sink_d = float(sink_derived(h, A, st, paper)) if isB else 0.0
            assert float(sr.depth_rate(h, A, f, paper, "derived")) == 2 * f * (sink_d - rise_d)
            rise_p = (
                float(rise_B_before(st, paper) + rise_B_after_paper(st, paper)) if isB else float(rise_A(st, paper))
            )
            sink_p = float(sink_paper(h, A, st, paper)) if isB and bool(st.paper_sinks) else 0.0
            assert float(sr.depth_rate(h, A, f, paper, "paper")) == 2 * f * (sink_p - rise_p)


@pytest.mark.parametrize("model", EXTENSIONS, ids=lambda m: m.name)
def test_extension_closed_forms_are_their_integrals(points_by_regime, paper, model):
    """Sink = C_sink <dE>/h with the model's resistance; each rise = double integral from rest of
    the model's F_z / M over its window; summed as Eq. EoM."""
    for _, h, A, _, w, p, st in _strokes(points_by_regime, model, paper, 6):
        sink, rise = (float(x) for x in model.per_stroke(st, h, A, p))

        def acc(t):
            return float(model.lift_acceleration(t, h, A, w, paper))

        def rest(t0, t1):
            return quad(lambda t: (t1 - t) * acc(t), t0, t1)

        T4, tau = np.pi / (2 * w), float(st.a) / w
        if bool(st.is_B):
            want_rise = rest(-T4, -tau) + rest(tau, T4)
            theta = float(st.theta) / w

            def dE(t):  # beta m v^2 / 2 minus the work of the model's resistance from -tau
                work = quad(lambda s: float(model.resistance_force(s, h, A, w, paper)) * A * w * np.cos(w * s), -tau, t)
                return float(p.beta * p.mass) * (A * w * np.cos(w * t)) ** 2 / 2 - work

            want_sink = float(p.C_sink) * quad(dE, -tau, theta) / (theta + tau) / h
            corr = model.find(sr.LearnedCorrection)  # the hybrid's correction multiplies the sinking
            want_sink *= 1.0 if corr is None else float(corr.factors(st, h, A, p)[0])
            np.testing.assert_allclose(sink, want_sink, rtol=1e-7, atol=1e-14)
        else:
            want_rise = rest(-T4, T4)
            assert sink == 0.0
        np.testing.assert_allclose(rise, want_rise, rtol=1e-8, atol=1e-15)


def test_extensions_reduce_to_derived_at_zero(paper, rng):
    from conftest import random_points

    h, A, f = random_points(rng, 200, paper)
    ref = np.asarray(sr.depth_rate(h, A, f, paper, "derived"))
    for m in (
        sr.make_model("speed", n_speed=0.0),
        sr.make_model("amplitude", kappa=0.0),
        sr.make_model("speed-amplitude", n_speed=0.0, kappa=0.0),
        sr.MODELS["hybrid"],
    ):
        np.testing.assert_allclose(np.asarray(sr.depth_rate(h, A, f, paper, m)), ref, rtol=1e-13, atol=0)
    # and the extensions do change the rate: the rise grows with A (amplitude) and with A w (speed)
    base = float(sr.depth_rate(0.3, 0.1, 2.0, paper, "derived"))
    assert float(sr.depth_rate(0.3, 0.1, 2.0, paper, sr.make_model("amplitude", kappa=1.0))) < base < 0
    assert float(sr.depth_rate(0.3, 0.1, 2.0, paper, sr.make_model("speed", n_speed=0.5))) < base


@pytest.mark.parametrize("model", RATCHETS, ids=lambda m: m.name)
def test_ratchet_rise_is_the_smooth_minimum_of_its_parent_and_the_bound(points_by_regime, paper, model):
    """The ratchet's rise per stroke is its parent's closed-form rise (tested against its integral
    above) through the smooth minimum with climb A: never above either, within 2^(-1/4) of the
    smaller, and the parent's exactly as climb -> infinity; the sinking is the parent's."""
    parent = (
        sr.MODELS["derived"] if model.name == "ratchet" else sr.make_model("speed-amplitude", n_speed=0.4, kappa=1.2)
    )
    bound_hit = 0
    for _, h, A_, _, _, p, st in _strokes(points_by_regime, model, paper, 8, scales=(1.0, 0.25)):
        sink, rise = (float(x) for x in model.per_stroke(st, h, A_, p, 0.02))
        sink0, rise0 = (float(x) for x in parent.per_stroke(st, h, A_, p, 0.02))
        cap = model.values()["climb"] * A_
        assert sink == sink0
        want = rise0 / (1.0 + (rise0 / cap) ** 4) ** 0.25
        assert rise == pytest.approx(want, rel=1e-12)
        assert rise <= min(rise0, cap) * (1 + 1e-12) and rise >= 2**-0.25 * min(rise0, cap)
        bound_hit += rise0 > cap
        far = model.with_values({"climb": 1e9})
        assert float(far.per_stroke(st, h, A_, p, 0.02)[1]) == pytest.approx(rise0, rel=1e-12)
    assert bound_hit > 0  # the points reach the bound, not only the force-driven side
    # the bound slows the low-frequency rise (A = 0.1 m, 2 Hz) and leaves the high-frequency one
    slow = float(sr.depth_rate(0.3, 0.1, 2.0, paper, model.with_values({"climb": 0.1})))
    assert float(sr.depth_rate(0.3, 0.1, 2.0, paper, model.with_values({"climb": 1e9}))) < slow < 0
    hi = [float(sr.depth_rate(0.3, 0.1, 10.0, paper, model.with_values({"climb": c}))) for c in (0.1, 1e9)]
    assert hi[0] == pytest.approx(hi[1], rel=1e-3)
    with pytest.raises(NotImplementedError, match="bound on the integral"):
        model.lift_acceleration(0.0, 0.3, 0.1, 2 * np.pi * 4.0, paper)
    with pytest.raises(sr.ParameterError, match=rf"`{model.name}.climb` must be in \(0, inf\)"):
        sr.simulate(0.1, 4.0, 0.3, variant=model.with_values({"climb": 0.0}))


@pytest.mark.parametrize("model", FILLS, ids=lambda m: m.name)
def test_fill_keeps_the_share_of_the_bounded_rise_that_falling_grains_hold(points_by_regime, paper, model):
    """The void-filling models' rise per stroke is their parent's (the ratchets, tested above)
    times 1 - exp(-g / (8 f^2 fill)), value for value; the sinking is the parent's; fill -> 0
    gives the parent; the share falls with frequency and with fill; bad fill is a one-line error."""
    parent = sr.make_model("ratchet", climb=0.15) if model.name == "ratchet-fill" else RATCHETS[1]
    assert float(sr.free_fall(2 * np.pi * 4.0, 9.81)) == pytest.approx(9.81 / (8 * 16), rel=1e-14)
    for _, h, A, f, _, p, st in _strokes(points_by_regime, model, paper, 8):
        sink, rise = (float(x) for x in model.per_stroke(st, h, A, p, 0.02))
        sink0, rise0 = (float(x) for x in parent.per_stroke(st, h, A, p, 0.02))
        assert sink == sink0
        assert rise == pytest.approx(rise0 * (1.0 - np.exp(-paper.g / (8 * f**2) / model.values()["fill"])), rel=1e-12)
        near = model.with_values({"fill": 1e-9})
        assert float(near.per_stroke(st, h, A, p, 0.02)[1]) == pytest.approx(rise0, rel=1e-12)
    share = [float(sr.fill_factor(2 * np.pi * f, 9.81, 0.03)) for f in (2.0, 4.0, 8.0, 12.0, 16.0)]
    assert share[0] > 0.999 and all(a > b for a, b in zip(share, share[1:])) and share[-1] < 0.2
    assert float(sr.fill_factor(2 * np.pi * 8.0, 9.81, 0.06)) < share[2]
    # the high-frequency rise is what it changes: at 2 Hz the gap fills, at 12 Hz most of the rise is lost
    lo = [float(sr.depth_rate(0.3, 0.1, 2.0, paper, m)) for m in (model, parent)]
    assert lo[0] == pytest.approx(lo[1], rel=1e-3)
    hi = [float(sr.depth_rate(0.3, 0.05, 12.0, paper, m)) for m in (model, parent)]
    assert hi[1] < hi[0]
    with pytest.raises(NotImplementedError, match="bound on the integral"):
        model.lift_acceleration(0.0, 0.3, 0.1, 2 * np.pi * 4.0, paper)
    for bad in (0.0, float("nan")):
        with pytest.raises(sr.ParameterError, match=rf"`{model.name}.fill`"):
            sr.simulate(0.1, 4.0, 0.3, variant=model.with_values({"fill": bad}))


def test_persistent_lift_rises_as_in_regime_a_everywhere_and_sinks_as_derived(points_by_regime, paper):
    """`persistent-lift`: the rise per stroke is regime A's closed form (times the lever, bounded,
    kept by the fill factor) in every regime (sharp switches); the sinking is `speed-amplitude`'s;
    in regime A it is `speed-amplitude-ratchet-fill` value for value; in B it rises more."""
    from sinkrise._mechanisms import capped_rise

    model = sr.make_model("persistent-lift", n_speed=0.4, kappa=1.2, climb=0.1, fill=0.03)
    parent = sr.make_model("speed-amplitude-ratchet-fill", n_speed=0.4, kappa=1.2, climb=0.1, fill=0.03)
    more = 0
    for k, h, A, _, w, p, st in _strokes(points_by_regime, model, paper, 8):
        sink, rise = (float(x) for x in model.per_stroke(st, h, A, p))
        sink0, rise0 = (float(x) for x in parent.per_stroke(st, h, A, p))
        assert sink == sink0
        want = capped_rise(rise_A(st, p) * (1 + 1.2 * A / p.R), 0.1, A, 4) * sr.fill_factor(w, p.g, 0.03)
        assert rise == pytest.approx(float(want), rel=1e-12)
        if k == 0:
            assert rise == pytest.approx(rise0, rel=1e-12)
        more += rise > rise0 * (1 + 1e-9)
    assert more > 0


@pytest.mark.parametrize(
    ("model", "field"),
    [(m, k) for m in EXTENSIONS[:3] + RATCHETS + FILLS + [PERSISTENT] for k in m.own_fields()],
    ids=lambda x: x if isinstance(x, str) else x.name,
)
def test_extension_gradients_are_finite_and_match_fd_across_boundaries(paper, model, field):
    """d(dh/dt)/d(each own parameter, C, A) at points on both sides of and at the A/B switch
    (sharp and smooth), never NaN; against central differences away from the switch."""
    w = 2 * np.pi * 4.0
    vc = paper.vc  # v_c(h) = v_inf (1 - exp(-h / length)) = A w at the A/B switch
    h_switch = float(-vc.length * np.log(1.0 - 0.1 * w / vc.v_inf))
    for smooth in (None, 0.02):
        for h in (h_switch - 0.02, h_switch, h_switch + 0.02):

            def rate(x):
                m = model.with_values({field: x[0]})
                return sr.depth_rate(h, x[2], 4.0, sr.Params.paper(C=x[1]), m, smooth)

            x = jnp.array([model.values()[field], 1770.0, 0.1])
            g = np.asarray(jax.grad(rate)(x))
            assert np.all(np.isfinite(g)), (smooth, h, g)
            if abs(h - h_switch) > 0.01:
                for i, step in enumerate([1e-6 * max(1.0, abs(float(x[0]))), 1e-3, 1e-7]):
                    e = jnp.zeros(3).at[i].set(step)
                    fd = (float(rate(x + e)) - float(rate(x - e))) / (2 * step)
                    assert g[i] == pytest.approx(fd, rel=1e-5, abs=1e-12)


def test_extension_simulates_and_solvers_agree(paper):
    m = sr.make_model("speed-amplitude", n_speed=0.4, kappa=1.0)
    a = sr.simulate(0.1, 4.0, 0.3, paper, m, t1=10.0, n_save=41)
    b = sr.simulate(0.1, 4.0, 0.3, paper, m, t1=10.0, n_save=41, solver="quadrature")
    assert bool(a.solver_ok) and bool(b.solver_ok)
    np.testing.assert_allclose(np.asarray(a.h), np.asarray(b.h), atol=2e-5)
    assert float(a.initial_velocity) < float(sr.depth_rate(0.3, 0.1, 4.0, paper, "derived")) < 0  # faster rise
    assert float(a.initial_velocity) == pytest.approx(float(sr.depth_rate(0.3, 0.1, 4.0, paper, m)), rel=1e-12)
    by_name = sr.depth_rate(0.3, 0.1, 4.0, paper, "speed-amplitude")
    assert float(by_name) == float(sr.depth_rate(0.3, 0.1, 4.0, paper, sr.MODELS["speed-amplitude"]))


@pytest.mark.parametrize("hybrid", [HYBRID, sr.make_model("hybrid-ratchet", n_speed=0.4, kappa=1.2, climb=0.1, correction=W_HYBRID),
                                    sr.make_model("hybrid-persistent", n_speed=0.4, kappa=1.2, climb=0.1, fill=0.03,
                                                        correction=W_HYBRID),
                                    sr.make_model("hybrid-persistent-vc", n_speed=0.4, kappa=1.2, climb=0.1, fill=0.03,
                                                          correction=np.asarray(W_HYBRID) * [[1, 1, 0], [1, 1, 1]])],
                         ids=lambda m: m.name)  # fmt: skip
def test_hybrid_gradients_through_its_weights_are_finite_and_exact(paper, hybrid):
    """d(dh/dt)/d(weights) at, below and above the A/B switch: the correction multiplies each half
    of Eq. EoM by exp(w . phi), so d/dw = (half) x phi, known in closed form; on top of the
    ratchet (and of persistent-lift) the halves are the bounded ones, and zero weights give the
    physics alone; a weight the model does not learn (`hybrid-persistent-vc`'s sink x log(h/R))
    has no gradient."""
    w = 2 * np.pi * 4.0
    h_switch = float(-paper.vc.length * np.log(1.0 - 0.07 * w / paper.vc.v_inf))
    physics = {
        "hybrid": sr.MODELS["derived"],
        "hybrid-ratchet": sr.make_model("speed-amplitude-ratchet", n_speed=0.4, kappa=1.2, climb=0.1),
        "hybrid-persistent": sr.make_model("persistent-lift", n_speed=0.4, kappa=1.2, climb=0.1, fill=0.03),
        "hybrid-persistent-vc": sr.make_model("persistent-lift", n_speed=0.4, kappa=1.2, climb=0.1, fill=0.03),
    }[hybrid.name]
    correction = hybrid.find(sr.LearnedCorrection)
    free = correction.free()
    for smooth in (None, 0.02):
        for h in (h_switch - 0.02, h_switch, h_switch + 0.02):
            g = np.asarray(jax.grad(lambda W: sr.depth_rate(h, 0.07, 4.0, paper, hybrid.with_values({"correction": W}),
                                                            smooth))(jnp.asarray(correction.weights)))  # fmt: skip
            assert np.all(np.isfinite(g))
            st, p = _stroke_of(hybrid, h, 0.07, 4.0, paper, smooth)  # the stroke at the model's own switch
            phi = np.asarray(correction.features(st, h, 0.07, p))
            sink, rise = (float(x) for x in hybrid.per_stroke(st, h, 0.07, p, smooth))
            expect = 2 * 4.0 * np.stack([sink * phi, -rise * phi]) * free
            np.testing.assert_allclose(g, expect, rtol=1e-10, atol=1e-16)
            zero = hybrid.with_values({"correction": np.zeros((2, 3))})
            assert float(sr.depth_rate(h, 0.07, 4.0, paper, zero, smooth)) == pytest.approx(
                float(sr.depth_rate(h, 0.07, 4.0, paper, physics, smooth)), rel=1e-13, abs=1e-16
            )


def test_hybrid_prior_predictive_correction_is_centred_on_zero():
    from numpyro.infer import Predictive

    from sinkrise.calibration import sample_mechanisms

    draws = Predictive(lambda: sample_mechanisms("hybrid"), num_samples=4000)(jax.random.PRNGKey(0))
    w = np.asarray(draws["correction"])
    assert w.shape == (4000, 2, 3)
    np.testing.assert_allclose(w.mean(0), 0.0, atol=4 * w.std() / np.sqrt(4000))
    # the log factor at every lab design point is symmetric about 0: the median correction is 1
    paper = sr.Params.paper()
    for A, f, h in [(0.05, 4.0, 0.3), (0.15, 12.0, 0.2), (0.1, 2.0, 0.45)]:
        st = sr.stroke(h, A, 2 * np.pi * f, paper)
        logf = w @ np.asarray(sr.LearnedCorrection().features(st, h, A, paper))
        assert abs(float(np.median(logf))) < 0.05 and abs(float(np.mean(logf > 0)) - 0.5) < 0.03


def test_hybrid_weights_change_the_trajectory_and_non_finite_ones_are_rejected(paper):
    a, b = (
        sr.simulate(
            0.05,
            4.0,
            0.3,
            paper,
            sr.make_model("hybrid", correction=np.array([[0.0] * 3, [w, 0.0, 0.0]])),
            t1=5.0,
            n_save=11,
        )  # fmt: skip
        for w in (0.5, 0.9)
    )
    assert float(b.h[-1]) > float(a.h[-1])  # a larger exponent of A/R below the centre: a smaller rise
    with pytest.raises(sr.ParameterError, match=r"`hybrid.correction` must be finite and in \(-10, 10\)"):
        sr.simulate(0.1, 4.0, 0.3, paper, sr.make_model("hybrid", correction=np.array([[0.0] * 3, [np.nan, 0.0, 0.0]])))


def test_hybrid_persistent_vc_learns_five_weights_and_holds_the_sixth_at_zero(paper):
    """`hybrid-persistent-vc` samples only the five weights it learns (the sink row's log(h/R) one
    is exactly 0 in every prior draw), is `hybrid-persistent` wherever that weight is 0, rejects a
    model that sets it, and its fits' diagnostics and tables call it fixed, not stuck."""
    import arviz as az
    from numpyro.infer import Predictive

    from sinkrise.calibration import diagnostics, max_rhat, posterior_table, sample_mechanisms

    m = sr.MODELS["hybrid-persistent-vc"]
    assert m.fixed_sites() == ("correction[0, 2]",) and sr.MODELS["hybrid-persistent"].fixed_sites() == ()
    draws = Predictive(lambda: sample_mechanisms(m), num_samples=500)(jax.random.PRNGKey(1))
    w = np.asarray(draws["correction"])
    assert draws["correction_z"].shape == (500, 5) and np.all(w[:, 0, 2] == 0.0)
    assert np.all(np.abs(w[:, [0, 0, 1, 1, 1], [0, 1, 0, 1, 2]]) > 0.0)
    W = np.array([[0.3, -0.4, 0.0], [0.5, 0.25, -0.6]])
    for A, f, h in [(0.05, 4.0, 0.3), (0.15, 12.0, 0.2), (0.1, 2.0, 0.45)]:
        assert float(sr.depth_rate(h, A, f, paper, sr.make_model("hybrid-persistent-vc", correction=W), 0.02)) == float(
            sr.depth_rate(h, A, f, paper, sr.make_model("hybrid-persistent", correction=W), 0.02)
        )
    with pytest.raises(
        sr.ParameterError, match=r"weights\[0, 2\] \(sink x log\(h/R\)\) must be 0 in `hybrid-persistent-vc`"
    ):
        sr.simulate(
            0.1, 4.0, 0.3, paper, sr.make_model("hybrid-persistent-vc", correction=W + [[0, 0, 0.2], [0, 0, 0]])
        )
    rng = np.random.default_rng(0)
    post = {"C": rng.normal(1770, 10, (2, 400)), "correction": np.zeros((2, 400, 2, 3))}
    post["correction"][..., [0, 0, 1, 1, 1], [0, 1, 0, 1, 2]] = rng.normal(0, 1, (2, 400, 5))
    idata = az.from_dict(posterior=post, sample_stats={"diverging": np.zeros((2, 400), bool)})
    idata.posterior.attrs["variant"] = "hybrid-persistent-vc"
    passed, text, summary = diagnostics(idata)
    assert passed and "fixed by the model (not sampled): correction[0, 2]" in text, text
    assert "correction[0, 2]" not in summary.index and "correction[1, 2]" in summary.index
    assert "| correction[0, 2] | 1 | 0 (fixed) |" in posterior_table(idata)
    assert 1.0 <= max_rhat(idata) < 1.02  # the suite turns arviz's warning about the constant into an error
    idata.posterior.attrs["variant"] = "hybrid-persistent"  # there the same draws are a stuck weight
    passed, text, _ = diagnostics(idata)
    assert not passed and "not computable for correction[0, 2]" in text, text


def test_speed_prior_is_what_the_dem_force_data_give():
    """The `speed` model's prior on n_speed is the lab DEM's own force estimate (data/dem/lab-ao.nc)."""
    from pathlib import Path

    from sinkrise.calibration import N_SPEED_FORCE, mechanism_priors
    from sinkrise.dem.analysis import ao_tables, speed_exponent

    ao = Path(__file__).resolve().parents[1] / "data" / "dem" / "lab-ao.nc"
    n, se, C1, runs = speed_exponent(ao_tables(ao))
    assert (
        runs == 7
        and n == pytest.approx(N_SPEED_FORCE[0], abs=0.005)
        and se == pytest.approx(N_SPEED_FORCE[1], abs=0.005)
    )
    assert 1000 < C1 < 4000  # N/m at 1 m/s
    prior = mechanism_priors("speed")["n_speed"]
    assert float(prior.mean) == pytest.approx(n, abs=0.02)


RECOVERY_RUNS = [(0.1, 3.0, 0.5), (0.1, 12.0, 0.5), (0.15, 6.0, 0.5), (0.2, 4.0, 0.4), (0.08, 15.0, 0.3),
                 (0.05, 4.0, 0.4), (0.2, 2.0, 0.5)]  # fmt: skip


def _map_of(truth_model, name, steps=400):
    from sinkrise.calibration import make_batch, map_fit, model
    from sinkrise.synthetic import make_synthetic

    base = sr.Params.paper()
    ts = make_synthetic(runs=RECOVERY_RUNS, variant=truth_model, seed=2)
    args = (make_batch(ts, base), base, name, 0.02, True, "quadrature", "iid")
    return map_fit(model, args, jax.random.PRNGKey(0), steps=steps, n_starts=4, n_screen=64).values


@pytest.mark.extended
def test_speed_model_recovers_its_exponent_from_synthetic_runs():
    """7 synthetic runs made with `speed` at n_speed = 0.9 (its force-data prior says 0.63 ± 0.18):
    the MAP finds 0.9 and fits to the 2 mm noise."""
    v = _map_of(sr.make_model("speed", n_speed=0.9), "speed")
    assert float(v["n_speed"]) == pytest.approx(0.9, abs=0.03)
    assert float(v["sigma_model"]) < 0.003


@pytest.mark.extended
def test_fill_model_recovers_its_fill_length_from_synthetic_runs():
    """7 synthetic runs made with `ratchet-fill` at fill = 4 cm (its prior median is 2 cm): the MAP
    finds the fill length and fits to the 2 mm noise. At climb = 0.15 the bound is not reached on
    these runs (the MAP leaves climb near its prior median, 1), so only fill is asserted; with a
    binding climb = 0.05 the 4-start MAP stopped in a local optimum (measured: sigma 5.7 mm)."""
    v = _map_of(sr.make_model("ratchet-fill", climb=0.15, fill=0.04), "ratchet-fill")
    assert float(v["fill"]) == pytest.approx(0.04, rel=0.1)
    assert float(v["sigma_model"]) < 0.003


@pytest.mark.slow
def test_hybrid_map_recovers_the_rise_exponent_and_fits_to_noise():
    """Synthetic runs made with the hybrid (rise x (A/R)^0.8 Gamma^0.4 at the design centre): the
    MAP recovers the amplitude exponent and fits to the 2 mm noise; the Gamma exponent trades
    against C (measured: 0.55 and C = 2060 against 0.4 and 1600), so only the first is asserted."""
    v = _map_of(sr.make_model("hybrid", correction=np.array([[0.0, 0.0, 0.0], [0.8, 0.4, 0.0]])), "hybrid")
    assert float(np.asarray(v["correction"])[1, 0]) == pytest.approx(0.8, abs=0.1)
    assert float(v["sigma_model"]) < 0.004


@pytest.mark.extended
def test_hybrid_persistent_map_recovers_the_depth_exponent_of_the_rise():
    """Synthetic runs made with `hybrid-persistent` whose rise grows as the AO gets shallower,
    (h/R)^-0.8 at the design centre (what its MAP on the DEM training runs asks for, -0.77): the
    MAP (4 starts x 800 steps) finds the exponent and fits to the 2 mm noise (at 400 steps it had
    the exponent but stopped at sigma 4.1 mm: 16 parameters)."""
    truth = sr.make_model("hybrid-persistent", correction=np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -0.8]]))
    v = _map_of(truth, "hybrid-persistent", steps=800)
    assert float(np.asarray(v["correction"])[1, 2]) == pytest.approx(-0.8, abs=0.15)
    assert float(v["sigma_model"]) < 0.004


HYBRID_NUTS_XFAIL = pytest.mark.xfail(
    reason="measured: the truths lie inside the 94 % HDI, but the 2 chains disagree (R-hat 1.83 on "
    "the correction): on 7 runs the sink exponents and the Gamma exponent trade against C (the MAP gives 0.55 and "
    "C = 2060 N/m against the truth's 0.4 and 1600), a ridge 2 x (300 + 300) NUTS does not mix along"
)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["speed", pytest.param("hybrid", marks=HYBRID_NUTS_XFAIL)])
def test_extension_posterior_covers_its_truth(name):
    """NUTS (2 x (300 + 300)) on the synthetic runs of an extension: its own parameters' truths
    inside the 94 % HDI, R-hat < 1.02."""
    import arviz as az

    from sinkrise.calibration import FitSettings, calibrate
    from sinkrise.synthetic import make_synthetic

    truth = {"speed": sr.make_model("speed", n_speed=0.9),
             "hybrid": sr.make_model("hybrid", correction=np.array([[0.0, 0.0, 0.0], [0.8, 0.4, 0.0]]))}[name]  # fmt: skip
    ts = make_synthetic(runs=RECOVERY_RUNS, variant=truth, seed=2)
    settings = FitSettings(variant=name, chains=2, warmup=300, draws=300, seed=0, progress=False, solver="quadrature")
    idata = calibrate(ts, settings)
    hdi = az.hdi(idata, hdi_prob=0.94)
    key = "n_speed" if name == "speed" else "correction"
    lo, hi = np.asarray(hdi[key].values)[..., 0], np.asarray(hdi[key].values)[..., 1]
    want = np.asarray(truth.values()[key])
    assert np.all((lo <= want) & (want <= hi)), (lo, want, hi)
    assert float(az.rhat(idata)[key].max()) < 1.02


def test_posterior_table_names_every_parameter_of_an_extension_with_its_unit():
    """The text report of `calibrate` and `demo` (`posterior_table`) on archived fits of the
    extensions: each model's own parameters get their unit from `Model.own_fields`, and a vector
    parameter (the hybrid's correction) one row per entry (it raised KeyError: 'n_speed' before)."""
    import arviz as az

    from sinkrise.calibration import posterior_table

    archive = Path(__file__).resolve().parents[1] / "inference" / "fits" / "prediction"
    table = posterior_table(az.from_netcdf(archive / "persistent-lift-iid.nc"))
    for name, unit in [("n_speed", "1"), ("kappa", "1"), ("climb", "1"), ("fill", "m"), ("C", "N/m")]:
        assert f"| {name} | {unit} |" in table, name
    table = posterior_table(az.from_netcdf(archive / "hybrid-iid.nc"))
    assert "| correction[1, 2] | 1 |" in table and "| correction_scale | 1 |" in table
