"""Leaving a run out by tempering it away (`calibration._loro`) against the closed form of a
conjugate Gaussian model: runs of noisy observations of one mean, one run far from the others, so
that leaving it out moves the posterior by several of its standard deviations (importance
sampling alone would fail there)."""

import jax
import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist
import pytest
from scipy import stats

from sinkrise.calibration import _loro

PRIOR_SD, NOISE = 2.0, 0.5


def runs_model(h, mask):
    """mu ~ N(0, PRIOR_SD^2); every observation of every run ~ N(mu, NOISE^2), padded ones masked."""
    mu = numpyro.sample("mu", dist.Normal(0.0, PRIOR_SD))
    numpyro.sample("h", dist.Normal(mu, NOISE).expand(h.shape).mask(mask).to_event(1), obs=h)


def _posterior(y):  # mean and sd of mu given the observations y (flat)
    prec = 1 / PRIOR_SD**2 + len(y) / NOISE**2
    return np.sum(y) / NOISE**2 / prec, prec**-0.5


@pytest.fixture(scope="module")
def runs():
    rng = np.random.default_rng(3)
    h = 0.3 + NOISE * rng.standard_normal((4, 6))
    h[3] += 1.2  # the last run is far from the others: leaving it out moves mu by several sd
    mask = np.ones(h.shape, bool)
    mask[1, 4:] = False  # a shorter run, padded
    return h, mask


@pytest.mark.parametrize("left_out", [0, 3])
def test_tempering_a_run_away_gives_the_exact_leave_one_out_density_and_posterior(runs, left_out):
    h, mask = runs
    m_full, s_full = _posterior(h[mask])
    rng = np.random.default_rng(0)
    draws = {"mu": jnp.asarray(m_full + s_full * rng.standard_normal((2, 2000)))}  # the full posterior's draws
    args = (jnp.asarray(h), jnp.asarray(mask))
    one = (jnp.asarray(h[left_out : left_out + 1]), jnp.asarray(mask[left_out : left_out + 1]))
    z = _loro.unconstrained_draws(runs_model, args, draws)
    out = _loro.temper_away(runs_model, args, one, z, jax.random.PRNGKey(1), num_mcmc_steps=10)

    rest = np.delete(np.arange(len(h)), left_out)
    m, s = _posterior(h[rest][mask[rest]])
    y = h[left_out][mask[left_out]]
    exact = stats.multivariate_normal(np.full(len(y), m), NOISE**2 * np.eye(len(y)) + s**2).logpdf(y)
    assert abs(out.lpd - exact) < max(0.05, 4 * out.lpd_se)
    if left_out == 0:
        assert abs(out.lpd_draws - exact) < 0.05
    else:  # p(y_i | theta) peaks in the tail of p(theta | D_-i): the mean over draws falls short (Jensen)
        # by far more than the evidence's error, as a refit's prediction of the run would
        assert out.lpd_draws < exact - 0.3 and abs(out.lpd - exact) < 0.1
    mu = np.asarray(out.smc.chains.z["mu"]).ravel()
    assert abs(mu.mean() - m) < 0.1 * s
    assert abs(mu.std() / s - 1) < 0.1
    if left_out == 3:  # the far run: many tempering stages, and a posterior moved by several sd
        assert abs(m - m_full) > 3 * s_full and out.smc.stages.min() > 1


def test_tempering_away_refuses_a_model_with_a_latent_per_run(runs):
    h, mask = runs

    def per_run(h, mask):
        mu = numpyro.sample("mu", dist.Normal(0.0, 1.0).expand((h.shape[0],)).to_event(1))
        numpyro.sample("h", dist.Normal(mu[:, None], NOISE).mask(mask).to_event(1), obs=h)

    args, one = (jnp.asarray(h), jnp.asarray(mask)), (jnp.asarray(h[:1]), jnp.asarray(mask[:1]))
    z = {"mu": jnp.zeros((2, 10, h.shape[0]))}
    with pytest.raises(ValueError, match="latent sites differ"):
        _loro.temper_away(per_run, args, one, z, jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match="lack the latent site"):
        _loro.unconstrained_draws(runs_model, args, {"sigma": np.ones(3)})


@pytest.mark.extended
def test_fit_loro_runs_on_a_shipped_fit_of_the_dem_runs():
    """The real model (persistent-lift, iid errors, the quadrature likelihood) from a shipped fit,
    thinned to every tenth draw: one run tempered away gives a finite density and draws of the
    fit's shape, and a run the fit did not see is refused."""
    from pathlib import Path

    import arviz as az

    from sinkrise.data import load

    root = Path(__file__).resolve().parents[1]
    idata = az.from_netcdf(root / "inference" / "fits" / "prediction" / "persistent-lift-iid.nc")
    idata = idata.sel(draw=slice(0, None, 10))
    data = load(root / "data" / "dem" / "lab-trajectories.nc")
    rid = data.runs[0].run_id
    out = _loro.fit_loro(idata, data, jax.random.PRNGKey(0), run_ids=[rid], num_mcmc_steps=2)[rid]
    assert np.isfinite(out.lpd) and np.isfinite(out.lpd_se) and np.isfinite(out.lpd_draws)
    assert np.shape(out.smc.chains.z["logit_kappa"]) == (2, idata.posterior.sizes["draw"])
    assert out.smc.stages.min() >= 1
    with pytest.raises(ValueError, match="lack the fitted run"):
        _loro.fit_loro(idata, type(data)(data.runs[1:], data.attrs), jax.random.PRNGKey(0), run_ids=[rid])
