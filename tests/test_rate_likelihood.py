"""The `"rate"` likelihood (a per-run random effect on dh/dt): a rate scaled by e^b is the same
trajectory at e^b t, the model reduces to `"iid"` as sigma_rate -> 0, a new run's predictive
draws its own rate, a fitted run keeps its posterior rate, and the log predictive density
integrates the rate out accurately."""

import arviz as az
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from numpyro import handlers
from scipy.integrate import solve_ivp

import sinkrise as sr
from sinkrise.calibration import (
    constant_data,
    log_predictive_density,
    make_batch,
    model,
    predict_trajectories,
    rate_scaled,
    sampling_values,
    trajectory_likelihood,
)
from sinkrise.synthetic import TRUTH, make_synthetic

RUNS = [(0.1, 3.0, 0.5), (0.15, 5.0, 0.4)]


@pytest.fixture(scope="module")
def base():
    return sr.Params.paper()


@pytest.fixture(scope="module")
def runs():
    return make_synthetic(runs=RUNS, n_obs=9, seed=3)


def test_a_scaled_rate_is_the_trajectory_at_scaled_times(base):
    """dh/dt = e^b F(h) integrated directly (scipy, the library's own rate) against the model's
    trajectory evaluated at e^b t: the autonomy the `"rate"` likelihood relies on."""
    A, f, h0, b = 0.1, 3.0, 0.5, 0.4
    p = sr.calibration.params_from(TRUTH, base)
    t = np.linspace(0.0, 6.0, 13)
    h_model = np.asarray(sr.trajectory(A, f, h0, p, "derived", 0.02, save_times=jnp.asarray(t * np.exp(b))).h)
    rate = jax.jit(lambda h: sr.depth_rate(h, A, f, p, "derived", 0.02))
    sol = solve_ivp(lambda _, y: [np.exp(b) * float(rate(y[0]))], (0.0, t[-1]), [h0], t_eval=t, rtol=1e-10,
                    atol=1e-12)  # fmt: skip
    assert sol.success and np.ptp(h_model) > 0.05  # the run moves
    np.testing.assert_allclose(h_model, sol.y[0], atol=2e-6)


def _trace(batch, base, values, likelihood):
    args = (batch, base, "derived", 0.02, True, "quadrature", likelihood)
    return handlers.trace(handlers.substitute(model, values)).get_trace(*args)


def test_rate_reduces_to_iid_as_its_spread_vanishes(base, runs):
    batch = make_batch(runs, base)
    values = sampling_values(dict(TRUTH, sigma_model=0.002))
    z = jnp.array([0.7, -1.2])

    names = {}

    def ll(likelihood, sigma_rate):
        v = dict(values, sigma_rate=sigma_rate, rate_z=z) if likelihood == "rate" else values
        tr = _trace(batch, base, v, likelihood)
        names[likelihood] = {k: jnp.shape(s["value"]) for k, s in tr.items()}
        return tr["h"]["fn"].log_prob(tr["h"]["value"])

    iid = jax.jit(lambda: ll("iid", 0.0))()
    tiny = jax.jit(lambda: ll("rate", 1e-12))()
    wide = jax.jit(lambda: ll("rate", 0.3))()
    np.testing.assert_allclose(np.asarray(tiny), np.asarray(iid), rtol=1e-9)
    assert np.all(np.abs(np.asarray(wide) - np.asarray(iid)) > 1.0)  # and not before
    assert names["rate"]["rate_z"] == (2,) and names["rate"]["log_rate"] == (2,) and "sigma_rate" in names["rate"]
    assert "rate_z" not in names["iid"]


def test_the_rate_model_gradient_is_finite_and_matches_finite_differences(base, runs):
    batch = make_batch(runs, base)
    values = sampling_values(dict(TRUTH, sigma_model=0.002))

    def f(x):
        tr = _trace(batch, base, dict(values, sigma_rate=x[0], rate_z=x[1:]), "rate")
        return jnp.sum(tr["h"]["fn"].log_prob(tr["h"]["value"]))

    x = jnp.array([0.3, 0.5, -0.4])
    g = np.asarray(jax.jit(jax.grad(f))(x))
    assert np.all(np.isfinite(g))
    fj = jax.jit(f)
    for i in range(3):
        e = jnp.zeros(3).at[i].set(1e-6)
        assert g[i] == pytest.approx((float(fj(x + e)) - float(fj(x - e))) / 2e-6, rel=1e-4)


def _rate_idata(base, runs, n=400, sigma_rate=0.3, log_rate=(0.2, -0.1)):
    post = {k: np.full((1, n), float(v)) for k, v in TRUTH.items()}
    post["sigma_model"] = np.full((1, n), 0.002)
    post["sigma_rate"] = np.full((1, n), sigma_rate)
    post["log_rate"] = np.broadcast_to(np.asarray(log_rate, float), (1, n, len(log_rate))).copy()
    ids = [r.run_id for r in runs.runs]
    idata = az.from_dict(posterior=post, coords={"run": ids}, dims={"log_rate": ["run"]})
    idata.add_groups(constant_data=constant_data(base))
    idata.posterior.attrs.update(variant="derived", smooth=0.02, likelihood="rate")
    return idata


def test_new_runs_draw_their_own_rate_and_fitted_runs_keep_theirs(base, runs):
    idata = _rate_idata(base, runs)
    new = predict_trajectories(idata, runs, n_draws=400, seed=2)
    lr = new["log_rate"]
    assert lr.shape == (400, 2) and abs(lr.std() / 0.3 - 1) < 0.1 and abs(lr.mean()) < 0.05
    fitted = predict_trajectories(idata, runs, n_draws=4, seed=2, rates="fitted")
    np.testing.assert_allclose(fitted["log_rate"], np.broadcast_to([0.2, -0.1], (4, 2)))
    # the fitted depths are the model's at e^b t
    batch = fitted["batch"]
    form = sr.calibration.fitted_model(idata)[0]  # as the fit records it (here: no switch recorded)
    want = sr.calibration.predict_runs(TRUTH, rate_scaled(batch, jnp.array([0.2, -0.1])), base, form, 0.02)
    np.testing.assert_allclose(fitted["model"][0], np.asarray(want), atol=1e-12)
    other = make_synthetic(runs=[(0.12, 4.0, 0.5)], n_obs=9, seed=4)
    with pytest.raises(ValueError, match="not among the fit's runs"):
        predict_trajectories(idata, other, n_draws=4, rates="fitted")
    with pytest.raises(ValueError, match="`rates` must be"):
        predict_trajectories(idata, runs, n_draws=4, rates="mine")


def test_the_predictive_density_integrates_the_rate_out(base, runs):
    """The adaptive rule (a coarse grid, the peak placed by Newton, points around it) against a
    direct trapezoid sum on 4001 points of z (3 per peak width), at two rate spreads; and the rate changes the
    density (it is not the iid one at b = 0)."""
    batch = make_batch(runs, base)
    z = np.linspace(-6, 6, 4001)
    form = sr.calibration.fitted_model(_rate_idata(base, runs, n=2))[0]
    solve = jax.jit(jax.vmap(lambda zk, s: sr.calibration.predict_runs(TRUTH, rate_scaled(batch, jnp.full(2, s * zk)),
                                                                       base, form, 0.02), (0, None)))  # fmt: skip
    for s in (0.3, 0.05):
        pred = predict_trajectories(_rate_idata(base, runs, n=2, sigma_rate=s), runs, n_draws=2, seed=0)
        got = log_predictive_density(pred)
        lls = np.concatenate([np.asarray(jax.vmap(lambda h: trajectory_likelihood("iid", h, batch, 0.002).log_prob(
            batch.h))(solve(jnp.asarray(zc), s))) for zc in np.array_split(z, 4)])  # fmt: skip
        lf = lls - 0.5 * z[:, None] ** 2
        top = lf.max(0)
        w = np.exp(lf - top)
        direct = top + np.log(np.sum(0.5 * (w[1:] + w[:-1]) * np.diff(z)[:, None], 0)) - 0.5 * np.log(2 * np.pi)
        np.testing.assert_allclose(got, direct, atol=1e-4)  # the solver's own 1e-6 m wiggles in h(e^b t)
        at_zero = np.asarray(trajectory_likelihood("iid", solve(jnp.zeros(1), s)[0], batch, 0.002).log_prob(batch.h))
        assert np.all(np.isfinite(got)) and np.all(np.abs(got - at_zero) > 0.1)


@pytest.mark.extended
def test_the_map_recovers_each_runs_rate_from_synthetic_runs(base):
    """7 synthetic runs of `derived` at the truth, each observed as a run whose dh/dt is e^{b_r}
    times the model's (its times divided by e^{b_r}, b_r from -0.4 to 0.4): the `"rate"` MAP finds
    the runs' rates relative to each other and fits to the 2 mm noise; the `"iid"` MAP cannot. A
    common shift of every b_r trades with the physical parameters, which scale every run's rate
    (measured: all recovered b_r 0.11-0.22 below the truth), so the b_r are compared centred."""
    import dataclasses

    from sinkrise.calibration import map_fit
    from sinkrise.data import TrajectorySet

    runs = [(0.1, 3.0, 0.5), (0.1, 12.0, 0.5), (0.15, 6.0, 0.5), (0.2, 4.0, 0.4), (0.08, 15.0, 0.3),
            (0.05, 4.0, 0.4), (0.2, 2.0, 0.5)]  # fmt: skip
    b = np.array([0.4, -0.3, 0.2, -0.1, 0.0, 0.3, -0.4])
    ts = make_synthetic(runs=runs, seed=2)
    ts = TrajectorySet([dataclasses.replace(r, t=r.t * np.exp(-bk)) for r, bk in zip(ts.runs, b)], ts.attrs)
    batch = make_batch(ts.validate(), base)
    fits = {}
    for likelihood in ("rate", "iid"):
        args = (batch, base, "derived", 0.02, True, "quadrature", likelihood)
        fits[likelihood] = map_fit(model, args, jax.random.PRNGKey(0), steps=600, n_starts=4, n_screen=64).values
    got = np.asarray(fits["rate"]["log_rate"])
    assert np.corrcoef(got, b)[0, 1] > 0.95
    np.testing.assert_allclose(got - got.mean(), b - b.mean(), atol=0.1)
    assert float(fits["rate"]["sigma_model"]) < 0.003 < float(fits["iid"]["sigma_model"])


@pytest.mark.extended
def test_calibrate_and_ppc_with_the_rate_likelihood(tmp_path, runs):
    """`sinkrise calibrate --likelihood rate` writes a posterior whose per-run log-rates carry the
    runs' ids and whose report lists them; `sinkrise ppc` draws its maps and bands from it."""
    from sinkrise.cli import main

    data = tmp_path / "syn.nc"
    sr.data.save(runs, data)
    post = tmp_path / "post.nc"
    # 50 warmup steps, not 20: NUTS adapts a step of ~0.01 here (the rate spread's funnel); after 20
    # it still had 0.05-0.3 and 9-20 of 20 draws diverged, and seed 0 died under the test flags at
    # 7ccd24e, whose last digits moved the path. With 50, seeds 0-5 gave 0-2 divergences.
    args = ["calibrate", str(data), "--model", "derived", "--likelihood", "rate", "--chains", "1", "--warmup", "50",
            "--draws", "20", "--map-starts", "2", "--map-steps", "50", "--quiet", "--out", str(post)]  # fmt: skip
    assert main(args) == 0
    idata = az.from_netcdf(post)
    assert idata.posterior["log_rate"].dims == ("chain", "draw", "run")
    assert list(idata.posterior["log_rate"]["run"].values) == [r.run_id for r in runs.runs]
    report = post.with_suffix(".txt").read_text()
    assert "sigma_rate" in report and f"log_rate[{runs.runs[0].run_id}]" in report
    out = tmp_path / "ppc"
    assert main(["ppc", str(post), "--out", str(out), "--na", "2", "--nf", "2", "--draws", "4", "--t1", "5"]) == 0
    assert (out / "ppc-plane.png").exists() and (out / "ppc-runs.png").exists()
