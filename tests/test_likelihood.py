"""The trajectory likelihoods: the OU (correlated-in-time) error model against the dense
multivariate normal it stands for, its independent limit, its samples' covariance, masking,
gradients, and its use in the numpyro model and the fit settings."""

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest
from numpyro import handlers

import sinkrise as sr
from sinkrise.calibration import LIKELIHOODS, FitSettings, OUResiduals, make_batch, model, trajectory_likelihood
from sinkrise.cli import main
from sinkrise.synthetic import TRUTH, make_synthetic


@pytest.fixture(scope="module")
def series():
    rng = np.random.default_rng(7)
    n = 25
    t = np.sort(rng.uniform(0.0, 3.0, n))
    loc = 0.3 - 0.02 * t
    sd = 0.001 + 0.002 * rng.random(n)
    y = loc + 0.02 * rng.standard_normal(n)
    return t, loc, sd, y


def dense_cov(t, sd, s, tau):
    return s**2 * np.exp(-np.abs(t[:, None] - t[None]) / tau) + np.diag(sd**2)


@pytest.mark.parametrize("tau", [0.01, 0.3, 5.0])
def test_ou_density_is_the_dense_multivariate_normal(series, tau):
    t, loc, sd, y = series
    got = float(OUResiduals(loc, sd, 0.02, tau, t).log_prob(y))
    want = float(dist.MultivariateNormal(loc, dense_cov(t, sd, 0.02, tau)).log_prob(y))
    assert got == pytest.approx(want, rel=1e-10, abs=1e-9)


def test_ou_reduces_to_iid_as_tau_goes_to_zero(series):
    t, loc, sd, y = series
    iid = float(dist.Normal(loc, np.sqrt(sd**2 + 0.02**2)).log_prob(y).sum())
    assert float(OUResiduals(loc, sd, 0.02, 1e-9, t).log_prob(y)) == pytest.approx(iid, rel=1e-12)
    # and not before: correlated errors change the density
    assert abs(float(OUResiduals(loc, sd, 0.02, 0.3, t).log_prob(y)) - iid) > 1.0


def test_ou_masked_points_carry_no_density_and_batches_broadcast(series):
    t, loc, sd, y = series
    k = 18
    full = float(OUResiduals(loc[:k], sd[:k], 0.02, 0.3, t[:k]).log_prob(y[:k]))
    tp = np.concatenate([t[:k], np.full(len(t) - k, t[k - 1])])  # padded as `make_batch` pads
    mask = np.arange(len(t)) < k
    padded = OUResiduals(loc, sd, 0.02, 0.3, tp, mask)
    assert float(padded.log_prob(y)) == pytest.approx(full, rel=1e-12)
    two = OUResiduals(np.stack([loc, loc]), np.stack([sd, sd]), 0.02, 0.3, np.stack([tp, t]), np.stack([mask, mask]))
    assert two.batch_shape == (2,) and two.event_shape == (len(t),)
    np.testing.assert_allclose(np.asarray(two.log_prob(np.stack([y, y]))), [full, full], rtol=1e-12)


def test_ou_samples_have_the_ou_covariance(series):
    t, loc, sd, _ = series
    draws = np.asarray(OUResiduals(loc, sd, 0.02, 0.4, t).sample(jax.random.PRNGKey(0), (40000,)))
    np.testing.assert_allclose(draws.mean(0), loc, atol=4 * 0.02 / np.sqrt(40000) * 1.5)
    np.testing.assert_allclose(np.cov(draws.T), dense_cov(t, sd, 0.02, 0.4), atol=2.5e-5)


def test_ou_gradient_is_finite_and_matches_finite_differences(series):
    t, loc, sd, y = series

    def f(x):
        return OUResiduals(loc + x[2], sd, x[0], x[1], t).log_prob(y)

    x = jnp.array([0.02, 0.3, 0.001])
    g = np.asarray(jax.grad(f)(x))
    assert np.all(np.isfinite(g))
    for i, h in enumerate([1e-7, 1e-6, 1e-8]):
        e = jnp.zeros(3).at[i].set(h)
        fd = (float(f(x + e)) - float(f(x - e))) / (2 * h)
        assert g[i] == pytest.approx(fd, rel=1e-5)


def test_model_with_ou_likelihood_has_tau_and_one_value_per_run():
    ts = make_synthetic(runs=[(0.1, 3.0, 0.5), (0.1, 12.0, 0.5)], n_obs=11, seed=1)
    base = sr.Params.paper()
    batch = make_batch(ts, base)
    values = sr.calibration.sampling_values(dict(TRUTH, sigma_model=0.002, tau_noise=0.5))
    args = (batch, base, "derived", 0.02, True, "quadrature")

    names = {}

    def log_lik(likelihood):  # traced once under jit (eagerly, the solver loops compile piecemeal)
        tr = handlers.trace(handlers.substitute(model, values)).get_trace(*args, likelihood)
        names[likelihood] = set(tr)
        return tr["h"]["fn"].log_prob(tr["h"]["value"])

    ll_ou = np.asarray(jax.jit(lambda: log_lik("ou"))())
    jax.eval_shape(lambda: log_lik("iid"))
    assert "tau_noise" in names["ou"] and "tau_noise" not in names["iid"]
    assert ll_ou.shape == (2,) and np.all(np.isfinite(ll_ou))
    with pytest.raises(ValueError, match="`likelihood` must be one of"):
        trajectory_likelihood("ar2", batch.h, batch, 0.01)
    with pytest.raises(ValueError, match="`likelihood` must be one of iid, ou"):
        FitSettings(likelihood="gp")
    assert LIKELIHOODS == ("iid", "ou", "rate") and FitSettings().likelihood == "iid"


def test_cli_rejects_an_unknown_likelihood(tmp_path, capsys):
    code = main(["calibrate", "data/dem/lab-trajectories.nc", "--likelihood", "gp", "--out", str(tmp_path / "p.nc")])
    err = capsys.readouterr().err
    assert code == 2 and "--likelihood" in err and "iid, ou" in err and not (tmp_path / "p.nc").exists()
    code = main(["calibrate", "data/dem/lab-trajectories.nc", "--model", "nope", "--out", str(tmp_path / "p.nc")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "`--model` must be one of paper, derived" in err[0] and "hybrid" in err[0]


def _idata_at_truth(base, likelihood, n=4):
    """A posterior of `n` identical draws at the synthetic truth (an InferenceData as `calibrate`
    writes it, without sampling)."""
    import arviz as az

    from sinkrise.calibration import constant_data

    post = {k: np.full((1, n), float(v)) for k, v in TRUTH.items()}
    post["sigma_model"] = np.full((1, n), 0.002)
    if likelihood == "ou":
        post["tau_noise"] = np.full((1, n), 0.5)
    idata = az.from_dict(posterior=post)
    idata.add_groups(constant_data=constant_data(base))
    idata.posterior.attrs.update(variant="derived", smooth=0.02, likelihood=likelihood)
    return idata


@pytest.mark.parametrize("likelihood", ["iid", "ou"])
def test_predictions_of_unseen_runs_scores_and_densities(likelihood):
    """`predict_trajectories` solves the fitted model at another run set; the scores and the log
    predictive density are the ones computed by hand."""
    import scoringrules

    from sinkrise.calibration import log_predictive_density, predict_trajectories, run_scores

    base = sr.Params.paper()
    ts = make_synthetic(runs=[(0.1, 3.0, 0.5), (0.15, 5.0, 0.4)], n_obs=9, seed=3)
    pred = predict_trajectories(_idata_at_truth(base, likelihood), ts, n_draws=4, seed=1)
    batch = pred["batch"]
    assert pred["model"].shape == pred["noisy"].shape == (4,) + batch.h.shape
    np.testing.assert_allclose(pred["model"][0], pred["model"][3])  # identical draws
    scores = run_scores(pred)
    obs, m = np.asarray(batch.h), np.asarray(batch.mask)
    for k, s in enumerate(scores):
        y, med = obs[k, m[k]], np.median(pred["model"][:, k, m[k]], 0)
        assert s["rmse"] == pytest.approx(float(np.sqrt(np.mean((med - y) ** 2))))
        assert s["rmse"] < 0.01 and 0 <= s["in50"] <= s["in90"] <= 1 and s["width90"] > 0
        ens = pred["noisy"][:, k, m[k]]
        assert s["crps"] == pytest.approx(float(np.mean(scoringrules.crps_ensemble(y, ens.T))))
    lpd = log_predictive_density(pred)
    one = trajectory_likelihood(likelihood, jnp.asarray(pred["model"][0]), batch, 0.002, 0.5).log_prob(batch.h)
    np.testing.assert_allclose(lpd, np.asarray(one), rtol=1e-10)


def test_a_compact_fit_predicts_as_the_full_one(tmp_path):
    """`compact_fit` drops the predictive, the log-likelihood and the observations, keeps what
    `predict_trajectories` and R-hat read, and survives a round trip through netCDF."""
    import arviz as az

    from sinkrise.calibration import COMPACT_GROUPS, compact_fit, predict_trajectories

    base = sr.Params.paper()
    ts = make_synthetic(runs=[(0.1, 3.0, 0.5)], n_obs=9, seed=3)
    full = _idata_at_truth(base, "ou")
    full.posterior.attrs["source_commit"] = "abc1234"
    import xarray as xr

    full.add_groups(posterior_predictive=xr.Dataset({"h": (("chain", "draw", "obs"), np.zeros((1, 4, 9)))}),
                    log_likelihood=xr.Dataset({"h": (("chain", "draw", "run"), np.zeros((1, 4, 1)))}),
                    observed_data=xr.Dataset({"h": (("obs",), np.zeros(9))}))  # fmt: skip
    small = compact_fit(full)
    assert set(small.groups()) == set(COMPACT_GROUPS) - {"sample_stats"}
    small.to_netcdf(tmp_path / "fit.nc")
    back = az.from_netcdf(tmp_path / "fit.nc")
    assert back.posterior.attrs["source_commit"] == "abc1234" and "posterior_predictive" not in back.groups()
    a, b = (predict_trajectories(x, ts, n_draws=4, seed=1) for x in (full, back))
    np.testing.assert_array_equal(a["model"], b["model"])
    np.testing.assert_array_equal(a["noisy"], b["noisy"])


def test_psis_loo_by_run_against_the_exact_leave_one_out():
    """PSIS-LOO (arviz) of a conjugate normal mean, y_i ~ N(mu, 1) with a flat prior: the posterior
    is N(ybar, 1/n) and y_i's exact leave-one-out predictive N(ybar_-i, 1 + 1/(n - 1)). With
    4000 exact posterior draws the estimates agree to 0.02 and every k is small; one far outlier
    gets a k above arviz's threshold (its estimate is then not to be used)."""
    from scipy import stats

    from sinkrise.calibration import psis_loo_by_run

    rng = np.random.default_rng(0)
    y = rng.normal(0.3, 1.0, 12)
    n = y.size

    def exact_and_psis(y):
        mu = rng.normal(y.mean(), 1 / np.sqrt(n), 4000)
        ll = stats.norm.logpdf(y[None, :], mu[:, None], 1.0)
        rest = (y.sum() - y) / (n - 1)
        return stats.norm.logpdf(y, rest, np.sqrt(1 + 1 / (n - 1))), psis_loo_by_run(ll, chains=4)

    exact, res = exact_and_psis(y)
    np.testing.assert_allclose(res["lpd"], exact, atol=0.02)
    assert res["elpd"] == pytest.approx(exact.sum(), abs=0.05)
    assert np.all(res["k"] < res["good_k"]) and 0.5 < res["good_k"] <= 0.7
    y_out = y.copy()
    y_out[0] = 40.0
    _, res = exact_and_psis(y_out)
    assert res["k"][0] > res["good_k"] and np.all(res["k"][1:] < res["good_k"])
    with pytest.raises(ValueError, match="chains=3"):
        psis_loo_by_run(np.zeros((10, 2)), chains=3)


def test_stacking_weights():
    from sinkrise.calibration import stacking_weights

    # one model better on every run: all weight on it
    w = stacking_weights(np.array([[-1.0, -2.0, -1.5], [-5.0, -6.0, -4.0]]))
    assert w[0] > 0.99 and w.sum() == pytest.approx(1.0)
    # each model right on half of the runs and hopeless on the rest: an even mixture
    lpd = np.array([[0.0, 0.0, -30.0, -30.0], [-30.0, -30.0, 0.0, 0.0]])
    np.testing.assert_allclose(stacking_weights(lpd), [0.5, 0.5], atol=1e-6)
    # a duplicated model shares the weight the pair earns (the objective only sees the mixture)
    lpd3 = np.array([[0.0, 0.0, -30.0, -30.0], [0.0, 0.0, -30.0, -30.0], [-30.0, -30.0, 0.0, 0.0]])
    w3 = stacking_weights(lpd3)
    assert w3[0] + w3[1] == pytest.approx(0.5, abs=1e-6) and w3[2] == pytest.approx(0.5, abs=1e-6)


@pytest.mark.extended
def test_ppc_plane_is_drawn_in_the_fitted_runs_own_setup(tmp_path):
    """A fit to runs in a 0.6 m bed from h0 = 0.3 m gets its PPC plane there (not in the paper's
    1 m bed from 0.5 m) unless told otherwise; observed initial slopes are measured from the data."""
    import arviz as az

    from sinkrise.calibration import constant_data, data_setup, observed_rise, ppc_plane

    base = sr.Params.paper()
    lab = sr.Params.paper(H=0.6)
    ts = make_synthetic(runs=[(0.1, 3.0, 0.3), (0.1, 12.0, 0.3)], n_obs=11, seed=1, base=lab, t1=4.0)
    batch = make_batch(ts, base)
    post = {k: np.full((1, 2), float(v)) for k, v in TRUTH.items()} | {"sigma_model": np.full((1, 2), 0.002)}
    idata = az.from_dict(posterior=post, observed_data={"h": np.asarray(batch.h)}, dims={"h": ["run", "obs"]})
    idata.add_groups(constant_data=constant_data(base, batch, [r.run_id for r in ts.runs]))
    idata.posterior.attrs.update(variant="derived", smooth=0.02, likelihood="iid")
    assert data_setup(idata) == {"h0": 0.3, "R": 0.06, "rho_m": 5000.0, "H": 0.6}
    slopes = observed_rise(idata)
    want = [float(np.polyfit(r.t[:3], r.h[:3], 1)[0]) for r in ts.runs]  # 0.4 s spacing: the first 3 points
    np.testing.assert_allclose(slopes, want)
    ds = ppc_plane(idata, [0.1], [3.0], t1=2.0, n_draws=2)
    assert (ds.attrs["h0"], ds.attrs["H"]) == (0.3, 0.6)
    v_lab = float(ds["v_median"].values[0, 0])
    assert v_lab == pytest.approx(float(sr.depth_rate(0.3, 0.1, 3.0, sr.calibration.params_from(
        {k: jnp.asarray(v) for k, v in TRUTH.items()}, lab), "derived", 0.02)), rel=1e-9)  # fmt: skip
    other = ppc_plane(idata, [0.1], [3.0], h0=0.5, t1=2.0, n_draws=2, setup={"H": 1.0})
    assert (other.attrs["h0"], other.attrs["H"]) == (0.5, 1.0)


def test_the_likelihood_solver_is_accurate_where_a_run_crosses_the_regime_switch():
    """The fit's diffrax tolerances (`SOLVER_SETTINGS`) against a much tighter solve, on the lab run
    that crosses the smoothed A/B switch (A = 0.1 m, 8 Hz) at the `persistent-lift` MAP of
    At rtol 1e-6 the error was 2.5e-5 m and made the log density rough (see the
    comment at SOLVER_SETTINGS)."""
    from sinkrise.calibration import SOLVER_SETTINGS, params_from
    from sinkrise.data import load

    run = next(
        r
        for r in load(Path(__file__).resolve().parents[1] / "data" / "dem" / "lab-trajectories.nc").runs
        if r.run_id == "lab-A0.100-f8"
    )
    theta = {"C": 1406.3, "v_inf": 7.4206, "vc_length": 0.18903, "C_sink": 9.8956e-05, "alpha": 0.64015,
             "beta": 0.028585, "n_speed": 0.67877, "kappa": 1.1076, "climb": 0.14858, "fill": 0.054064}  # fmt: skip
    p = params_from(theta, sr.Params.paper(R=run.R, rho_m=run.rho_m))
    physics = sr.resolve_model("persistent-lift").with_values(theta)
    t = jnp.asarray(run.t)
    fit = sr.trajectory(run.A, run.f, run.h0, p, physics, 0.02, save_times=t, **SOLVER_SETTINGS["diffrax"])
    tight = sr.trajectory(run.A, run.f, run.h0, p, physics, 0.02, save_times=t, rtol=1e-12, atol=1e-14,
                          max_steps=16384, n_grid=48)  # fmt: skip
    assert bool(fit.solver_ok) and bool(tight.solver_ok)
    assert float(fit.h[0] - fit.h[-1]) > 0.1  # it rises through the switch
    assert np.abs(np.asarray(fit.h - tight.h)).max() < 1e-7
