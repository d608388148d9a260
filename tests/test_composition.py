"""Models composed from mechanisms (`sinkrise.Model`, `sinkrise.Mechanism`): the named models give
the numbers of the class-per-model code they replaced, value for value; any combination is a
model; a new mechanism is a few lines and one registry line; bad compositions are one-line errors."""

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from golden_models import GOLDEN, compute

import sinkrise as sr
from sinkrise._eom import _stroke_of

W = np.array([[0.3, -0.4, 0.2], [0.5, 0.25, -0.6]])


def _same_as_reference(parts):
    ref = np.load(GOLDEN)
    new = compute(parts)
    assert new and set(new) <= set(ref.files)
    differ = [k for k, v in new.items() if not np.array_equal(v, ref[k], equal_nan=True)]
    assert not differ, differ[:10]


def test_named_models_give_the_class_per_model_numbers_bit_for_bit():
    """Every named model, at its defaults and at other values of its own parameters, sharp and
    smooth, with either A/B switch: per-stroke sink and rise, dh/dt, jump codes, regimes,
    gradients in C and in its own parameters, the resistance and lift integrands, and the prior
    draws of its own parameters, equal to the reference values of the code before the
    composition (`tests/golden_models.py`)."""
    _same_as_reference(("strokes",))


@pytest.mark.extended
def test_named_models_trajectories_and_log_density_are_unchanged():
    """Trajectories with both solvers and the calibration model's log density, bit for bit."""
    _same_as_reference(("trajectories", "density"))


def test_the_registry_names_compositions():
    m = sr.MODELS["hybrid-persistent-vc"]
    assert m.base == "derived"
    assert [type(x) for x in m.mechanisms] == [sr.SpeedResistance, sr.AmplitudeLever, sr.RatchetCap,
                                               sr.GravityFill, sr.PersistentLift, sr.LearnedCorrection]  # fmt: skip
    assert list(m.own_fields()) == ["n_speed", "kappa", "climb", "fill", "correction"]
    assert m.sites() == ("correction_scale",) and m.fixed_sites() == ("correction[0, 2]",)
    assert sr.name_of(m.without(sr.LearnedCorrection)) == "persistent-lift"
    assert sr.name_of(sr.MODELS["hybrid"].without(sr.LearnedCorrection)) == "derived"
    assert sr.make_model("speed", n_speed=0.4).values() == {"n_speed": 0.4}
    assert sr.make_model("ratchet", switch="clipped").switch == "clipped"


def test_saved_fits_still_load_as_their_compositions():
    """An archived fit records its model by name; reading it gives the composed model."""
    import arviz as az

    from sinkrise.calibration import fitted_model

    archive = Path(__file__).resolve().parents[1] / "inference" / "fits" / "prediction"
    for stem in ("persistent-lift-iid", "hybrid-iid"):
        idata = az.from_netcdf(archive / f"{stem}.nc")
        model, smooth, likelihood = fitted_model(idata)
        want = sr.MODELS[idata.posterior.attrs["variant"]]
        assert (model.base, model.mechanisms, model.name) == (want.base, want.mechanisms, want.name)
        assert likelihood == "iid" and smooth == pytest.approx(0.02)


def test_any_combination_is_a_model(paper):
    """A combination no name has: the paper's forms with the speed resistance, the fill and a
    learned correction. It simulates (both solvers agree), its default name says what it is, its
    own parameters are checked by range, and dh/dt's gradient is finite and matches finite
    differences."""
    m = sr.Model("paper", (sr.GravityFill(fill=0.03), sr.SpeedResistance(n_speed=0.3), sr.LearnedCorrection(W)))
    assert m.name == "paper+fill+speed+correction"
    a = sr.simulate(0.1, 5.0, 0.3, paper, m, smooth=0.02, t1=4.0, n_save=9)
    b = sr.simulate(0.1, 5.0, 0.3, paper, m, smooth=0.02, t1=4.0, n_save=9, solver="quadrature")
    np.testing.assert_allclose(np.asarray(a.h), np.asarray(b.h), atol=2e-5)
    # each mechanism did its part: the fill's share of the rise, the correction's factors
    st, p = _stroke_of(m, 0.3, 0.1, 5.0, paper, 0.02)
    bare = sr.Model("paper", (sr.SpeedResistance(n_speed=0.3),))
    s0, r0 = bare.per_stroke(st, 0.3, 0.1, p, 0.02)
    s1, r1 = m.per_stroke(st, 0.3, 0.1, p, 0.02)
    fs, fr = m.find(sr.LearnedCorrection).factors(st, 0.3, 0.1, p)
    assert float(s1) == pytest.approx(float(s0 * fs), rel=1e-14)
    assert float(r1) == pytest.approx(float(r0 * sr.fill_factor(st.omega, p.g, 0.03) * fr), rel=1e-14)

    def rate(x):
        mm = m.with_values({"fill": x[0], "n_speed": x[1]})
        return sr.depth_rate(0.3, 0.1, 5.0, paper, mm, 0.02)

    x = jnp.array([0.03, 0.3])
    g = np.asarray(jax.grad(rate)(x))
    assert np.all(np.isfinite(g))
    for i, step in enumerate((1e-6, 1e-6)):
        e = jnp.zeros(2).at[i].set(step)
        assert g[i] == pytest.approx((float(rate(x + e)) - float(rate(x - e))) / (2 * step), rel=1e-5)
    with pytest.raises(sr.ParameterError, match=r"`paper\+fill\+speed\+correction.n_speed` must be in \(-1, 2\)"):
        sr.simulate(0.1, 5.0, 0.3, paper, m.with_values({"n_speed": 3.0}))


def test_a_fill_without_a_bound_keeps_a_lift_integrand(paper):
    """The fill multiplies the rise from outside its integral: alone on `derived` the model's lift
    integrand is `derived`'s times the fill factor (the ratchet's bound has none)."""
    m = sr.Model("derived", (sr.GravityFill(fill=0.03),))
    w = 2 * np.pi * 6.0
    t = np.linspace(-0.03, 0.03, 5)
    acc = np.asarray(jax.vmap(lambda s: m.lift_acceleration(s, 0.3, 0.1, w, paper))(t))
    acc0 = np.asarray(jax.vmap(lambda s: sr.MODELS["derived"].lift_acceleration(s, 0.3, 0.1, w, paper))(t))
    np.testing.assert_allclose(acc, acc0 * float(sr.fill_factor(w, paper.g, 0.03)), rtol=1e-14)
    with pytest.raises(NotImplementedError, match="bound on the integral"):
        sr.Model("derived", (sr.GravityFill(), sr.RatchetCap())).lift_acceleration(0.0, 0.3, 0.1, w, paper)


ROOT = Path(__file__).resolve().parents[1]


def _extending_example() -> str:
    """The code block of docs/extending.md that defines the toy mechanism `Drag`."""
    blocks = (ROOT / "docs" / "extending.md").read_text().split("```python\n")[1:]
    return next(b.split("```")[0] for b in blocks if "class Drag" in b)


@pytest.fixture
def toy_model():
    """docs/extending.md's example run as written: `Drag` registered as `toy-drag` with its prior;
    both taken back afterwards."""
    from sinkrise.calibration import MECHANISM_PRIORS

    namespace = {}
    exec(compile(_extending_example(), "docs/extending.md", "exec"), namespace)
    try:
        yield namespace["Drag"]
    finally:
        del sr.MODELS["toy-drag"]
        del MECHANISM_PRIORS[namespace["Drag"]]


class Unregistered(sr.Mechanism):
    """A mechanism with no prior."""

    NAME = "unregistered"


def test_a_new_mechanism_is_a_few_lines_and_one_registry_line(paper, toy_model):
    """The toy mechanism works by name wherever a model is taken: dh/dt, simulate, its checks,
    its prior in calibration, the numpyro model's log density and a fit's settings."""
    import numpyro
    from numpyro.infer.util import log_density

    from sinkrise.calibration import FitSettings, make_batch, mechanism_priors, model, sample_mechanisms, sample_theta
    from sinkrise.synthetic import make_synthetic

    h, A, f = 0.3, 0.1, 4.0
    sink0, rise0 = sr.per_stroke(h, A, f, paper, "derived")
    sink, rise = sr.per_stroke(h, A, f, paper, "toy-drag")
    assert float(sink) == float(sink0) and float(rise) == pytest.approx(0.8 * float(rise0), rel=1e-14)
    tr = sr.simulate(A, f, h, paper, "toy-drag", t1=2.0, n_save=5)
    assert bool(tr.solver_ok) and float(tr.h[-1]) > float(
        sr.simulate(A, f, h, paper, "derived", t1=2.0, n_save=5).h[-1]
    )
    with pytest.raises(sr.ParameterError, match=r"`toy-drag.loss` must be in \(0, 1\)"):
        sr.simulate(A, f, h, paper, sr.make_model("toy-drag", loss=1.5))
    assert float(mechanism_priors("toy-drag")["loss"].mean) == pytest.approx(0.2)
    assert FitSettings(variant="toy-drag").model.find(toy_model) is not None
    ts = make_synthetic(runs=[(0.1, 3.0, 0.4)], t1=4.0, n_obs=5, seed=0, variant=sr.make_model("toy-drag", loss=0.3))
    batch = make_batch(ts, paper)
    with numpyro.handlers.seed(rng_seed=0):
        trace = numpyro.handlers.trace(lambda: (sample_theta(), sample_mechanisms("toy-drag"))).get_trace()
    point = {k: v["value"] for k, v in trace.items() if v["type"] == "sample"} | {"sigma_model": jnp.asarray(0.003)}
    assert "loss" in point
    lp, tr_ = log_density(model, (batch, paper, "toy-drag", 0.02, True, "quadrature", "iid"), {}, point)
    assert np.isfinite(float(lp)) and "loss" in tr_


def test_bad_compositions_are_one_line_errors():
    with pytest.raises(ValueError, match="`base` must be one of paper, derived; got 'printed'"):
        sr.Model("printed")
    with pytest.raises(ValueError, match="`n_speed` is a parameter of both SpeedResistance and SpeedResistance"):
        sr.Model("derived", (sr.SpeedResistance(), sr.SpeedResistance()))
    with pytest.raises(ValueError, match="`mechanisms` must hold sinkrise.Mechanism instances; got str"):
        sr.Model("derived", ("speed",))
    with pytest.raises(ValueError, match="got the mechanism PersistentLift: a model is sinkrise.Model"):
        sr.depth_rate(0.3, 0.1, 4.0, sr.Params.paper(), sr.PersistentLift())
    with pytest.raises(sr.ParameterError, match=r"`kappa` is not a parameter of `speed` \(its own: n_speed\)"):
        sr.make_model("speed", kappa=1.0)
    with pytest.raises(ValueError, match="a model named 'derived' is registered already"):
        sr.register_model(sr.Model("derived", (sr.RatchetCap(),), name="derived"))
    from sinkrise.calibration import sample_mechanisms

    with pytest.raises(ValueError, match=r"no prior for the mechanism Unregistered: .*register_prior\(Unregistered\)"):
        sample_mechanisms(sr.Model("derived", (Unregistered(),)))
