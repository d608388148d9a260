"""Tempered SMC (`calibration._smc`, blackjax): the tempered density's split, mode masses and the
marginal likelihood against quadrature on a bimodal toy posterior, and the settings' error paths."""

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist
import pytest
from scipy import integrate, stats

from sinkrise.calibration import FitSettings, _smc, map_fit, programs


def bimodal(y):
    """a and b with N(0, 3) base densities; a factor makes a's prior N(0.5, 1.5); y = a^2 + 0.3 b
    + noise, so that a = +-2 are two modes of unequal mass (the prior favours a > 0)."""
    a = numpyro.sample("a", dist.Normal(0.0, 3.0))
    b = numpyro.sample("b", dist.Normal(0.0, 3.0))
    numpyro.factor("prior_a", dist.Normal(0.5, 1.5).log_prob(a) - dist.Normal(0.0, 3.0).log_prob(a))
    numpyro.sample("y", dist.Normal(a**2 + 0.3 * b, 0.2), obs=y)


def _density(b, a):
    return stats.norm.pdf(a, 0.5, 1.5) * stats.norm.pdf(b, 0, 3) * stats.norm.pdf(4.0, a**2 + 0.3 * b, 0.2)


@pytest.fixture(scope="module")
def toy_run():
    return _smc.smc_chains(
        bimodal, (jnp.asarray(4.0),), jax.random.PRNGKey(0), chains=4, particles=1000, progress=False
    )


@pytest.fixture(scope="module")
def toy_run_hmc():
    return _smc.smc_chains(bimodal, (jnp.asarray(4.0),), jax.random.PRNGKey(0), chains=4, particles=1000,
                           num_mcmc_steps=5, kernel="hmc", progress=False)  # fmt: skip


def test_density_split_adds_up_to_minus_the_potential():
    """log q (the base densities the first population is drawn from) + log p/q (the tempered
    part: the factor and the likelihood) = minus numpyro's potential."""
    args = (jnp.asarray(4.0),)
    z = programs.prior_draws_z(bimodal, args, jax.random.PRNGKey(1), 32)
    lq, lr = _smc.log_density_split(bimodal, args, z)
    np.testing.assert_allclose(np.asarray(lq + lr), -np.asarray(programs.potential(bimodal, args, z)), rtol=1e-12)
    a, b = np.asarray(z["a"]), np.asarray(z["b"])
    np.testing.assert_allclose(np.asarray(lq), stats.norm.logpdf(a, 0, 3) + stats.norm.logpdf(b, 0, 3), rtol=1e-12)
    lik = stats.norm.logpdf(4.0, a**2 + 0.3 * b, 0.2)
    factor = stats.norm.logpdf(a, 0.5, 1.5) - stats.norm.logpdf(a, 0, 3)
    np.testing.assert_allclose(np.asarray(lr), lik + factor, rtol=1e-10)


@pytest.mark.extended
def test_smc_weights_modes_by_their_mass_and_estimates_the_evidence(toy_run):
    """Mode masses and log Z against 2-d quadrature; NUTS-style local search from one optimum
    would give P(a > 0) of 0 or 1."""
    Z = integrate.dblquad(_density, -8, 8, -15, 15, epsabs=1e-13)[0]
    p_pos = integrate.dblquad(_density, 0, 8, -15, 15, epsabs=1e-13)[0] / Z
    assert 0.6 < p_pos < 0.8  # the toy is what it says: two modes, unequal mass
    a = np.asarray(toy_run.chains.z["a"])
    assert a.shape == (4, 1000)
    assert abs((a > 0).mean() - p_pos) < 0.05, ((a > 0).mean(axis=1), p_pos)
    assert np.all(((a > 0).mean(axis=1) > 0.55) & ((a > 0).mean(axis=1) < 0.85))  # every population has both
    assert abs(np.mean(toy_run.log_evidence) - np.log(Z)) < 0.15, (toy_run.log_evidence, np.log(Z))
    flat = {k: jnp.asarray(np.asarray(v).reshape(-1)) for k, v in toy_run.chains.z.items()}
    pe = np.asarray(programs.potential(bimodal, (jnp.asarray(4.0),), flat))
    np.testing.assert_allclose(toy_run.chains.potential_energy.ravel(), pe, rtol=1e-10)  # the particles' own
    for betas in toy_run.betas:  # every population's own schedule, from the reference to the posterior
        assert betas[0] == 0.0 and betas[-1] == 1.0 and np.all(np.diff(betas) > 0)
    # within a mode the draws match the exact conditional of b (a ~ +2: b ~ (4 - a^2) / 0.3 spread)
    pos = a > 0
    b = np.asarray(toy_run.chains.z["b"])[pos]
    grid = np.linspace(-15, 15, 601)
    w = np.array([integrate.quad(lambda s: _density(bb, s), 0, 8)[0] for bb in grid])
    mean_b = np.sum(grid * w) / np.sum(w)
    sd_b = np.sqrt(np.sum((grid - mean_b) ** 2 * w) / np.sum(w))
    assert abs(b.mean() - mean_b) < 0.15 * sd_b and abs(b.std() / sd_b - 1) < 0.1, (b.mean(), mean_b, b.std(), sd_b)


@pytest.mark.extended
def test_smc_with_hmc_moves_weights_modes_by_their_mass_and_estimates_the_evidence(toy_run_hmc):
    """The HMC kernel (gradients, step sizes tuned per particle by blackjax's pretuning) on the
    same toy: the modes' masses and log Z against quadrature as the random walk's, its step sizes
    chosen well below the first guess d^(-1/4) (the population's covariance spans both modes, each
    mode is narrow) with a useful acceptance rate."""
    r = toy_run_hmc
    Z = integrate.dblquad(_density, -8, 8, -15, 15, epsabs=1e-13)[0]
    p_pos = integrate.dblquad(_density, 0, 8, -15, 15, epsabs=1e-13)[0] / Z
    a = np.asarray(r.chains.z["a"])
    assert abs((a > 0).mean() - p_pos) < 0.05, ((a > 0).mean(axis=1), p_pos)
    assert np.all(((a > 0).mean(axis=1) > 0.55) & ((a > 0).mean(axis=1) < 0.85))
    assert abs(np.mean(r.log_evidence) - np.log(Z)) < 0.15, (r.log_evidence, np.log(Z))
    for betas in r.betas:
        assert betas[0] == 0.0 and betas[-1] == 1.0 and np.all(np.diff(betas) > 0)
    step = r.chains.step_size[:, 0]
    assert np.all((step > 0) & (step < 0.5 * 2**-0.25)), step
    assert 0.2 < r.acceptance[-1] < 0.95, r.acceptance
    assert np.all(r.chains.num_steps == 5 * _smc.HMC_LEAPFROG)


def test_smc_covers_the_optima_a_local_search_finds(toy_run):
    fit = map_fit(bimodal, (jnp.asarray(4.0),), jax.random.PRNGKey(2), steps=300, n_starts=8, n_screen=64)
    ends = np.asarray(fit.ends["a"])[np.isfinite(fit.start_losses)]
    assert (ends > 0).any() and (ends < 0).any()  # the local searches land in both modes
    a = np.asarray(toy_run.chains.z["a"]).ravel()
    for e in ends:
        assert np.min(np.abs(a - e)) < 0.05  # particles sit at every optimum found


def test_smc_settings_errors():
    with pytest.raises(ValueError, match="`sampler` must be one of nuts, smc"):
        FitSettings(sampler="mh")
    with pytest.raises(ValueError, match="`smc_ess` must lie in"):
        FitSettings(smc_ess=1.5)
    with pytest.raises(ValueError, match="`ess_target` must lie in"):
        _smc.smc_chains(bimodal, (jnp.asarray(4.0),), jax.random.PRNGKey(0), ess_target=0.0, progress=False)
    with pytest.raises(ValueError, match="`smc_steps` must be >= 1"):
        FitSettings(smc_steps=0)
    with pytest.raises(ValueError, match="`smc_kernel` must be one of rw, hmc"):
        FitSettings(smc_kernel="mala")
    with pytest.raises(ValueError, match="`kernel` must be one of rw, hmc, got 'mala'"):
        _smc.smc_chains(bimodal, (jnp.asarray(4.0),), jax.random.PRNGKey(0), kernel="mala", progress=False)
    with pytest.raises(ValueError, match="`particles` >= 2"):
        _smc.smc_chains(bimodal, (jnp.asarray(4.0),), jax.random.PRNGKey(0), particles=1, progress=False)


def test_every_sampler_fit_settings_accepts_has_a_step_in_the_registry():
    from sinkrise.calibration import _samplers

    assert tuple(_samplers.SAMPLER_STEPS) == _samplers.SAMPLERS


def test_smc_population_without_support_is_an_error():
    def nowhere(y):
        a = numpyro.sample("a", dist.Normal(0.0, 1.0))
        numpyro.factor("support", jnp.where(a > 100.0, 0.0, -jnp.inf))
        numpyro.sample("y", dist.Normal(a, 1.0), obs=y)

    with pytest.raises(_smc.SmcError, match="degenerated"):
        _smc.smc_chains(nowhere, (jnp.asarray(0.0),), jax.random.PRNGKey(0), chains=2, particles=50, progress=False)


@pytest.mark.extended
def test_calibrate_with_smc_writes_a_complete_posterior(tmp_path):
    """`calibrate(..., sampler="smc")` on 2 synthetic runs, tiny: populations as chains, the
    schedule and evidence in provenance, the groups a NUTS fit has; the CLI rejects a bad sampler."""
    from sinkrise.calibration import calibrate, diagnostics, save_idata
    from sinkrise.cli import main
    from sinkrise.synthetic import make_synthetic

    ts = make_synthetic(runs=[(0.1, 3.0, 0.5), (0.1, 12.0, 0.5)], n_obs=11, seed=1)
    settings = FitSettings(sampler="smc", chains=2, draws=64, map_starts=2, map_steps=0, ppc_draws=10,
                           progress=False, solver="quadrature", smc_steps=5)  # fmt: skip
    idata = calibrate(ts, settings)
    post, at = idata.posterior, idata.posterior.attrs
    assert post.sizes["chain"] == 2 and post.sizes["draw"] == 64
    for k in ("C", "v_inf", "vc_length", "C_sink", "alpha", "beta", "sigma_model"):
        assert np.all(np.isfinite(post[k].values)), k
    assert np.all((post["alpha"].values > np.pi / 6) & (post["alpha"].values <= np.pi / 4))
    for betas in json.loads(at["smc_betas"]):
        assert betas[0] == 0.0 and betas[-1] == 1.0 and len(betas) > 2
    assert np.all(np.isfinite(json.loads(at["smc_log_evidence"])))
    assert json.loads(at["sampler"])["sampler"] == "smc" and at["wall_time_sampling_s"] > 0
    assert np.isfinite(json.loads(at["map_start_losses"])).all()  # map_steps = 0: the screened starts
    assert "tree_depth" not in idata.sample_stats and int(idata.sample_stats["diverging"].sum()) == 0
    assert idata.log_likelihood["h"].shape == (2, 64, 2)  # one value per run
    assert idata.posterior_predictive["h"].shape[:2] == (1, 10)
    passed, text, _ = diagnostics(idata)
    assert "R-hat" in text or passed
    from sinkrise.calibration._report import fit_header

    assert fit_header(idata).startswith("tempered SMC, 2 populations × 64 particles")
    save_idata(idata, tmp_path / "post.nc")
    assert main(["calibrate", "x.nc", "--sampler", "gibbs", "--out", str(tmp_path / "p.nc")]) == 2


def test_cli_reports_an_smc_failure_in_one_line():
    from sinkrise.cli import UserError, _sampler_failure_as_user_error

    with pytest.raises(UserError, match="degenerated"):
        with _sampler_failure_as_user_error():
            raise _smc.SmcError("SMC population degenerated")


def test_cli_smc_steps_reach_the_fit_and_bad_values_are_refused(tmp_path, monkeypatch, capsys):
    """`calibrate --sampler smc --smc-steps N` hands N to the fit's settings (its help's default is the
    library's); 0 steps, or the option without SMC, are refused in one line naming the option."""
    import sinkrise.calibration
    from sinkrise._cli_reference import _subparsers
    from sinkrise.cli import build_parser, main

    seen = []

    def stop(data, settings, **kwargs):  # stands in for the fit: records its settings, then stops
        seen.append(settings)
        raise ValueError("stopped before fitting")

    monkeypatch.setattr(sinkrise.calibration, "calibrate", stop)
    lab = str(Path(__file__).parents[1] / "data" / "dem" / "lab-trajectories.nc")
    base = ["calibrate", lab, "--out", str(tmp_path / "p.nc"), "--quiet"]
    assert main([*base, "--sampler", "smc", "--smc-steps", "7"]) == 2
    assert seen[-1].sampler == "smc" and seen[-1].smc_steps == 7
    assert main([*base, "--sampler", "smc"]) == 2 and seen[-1].smc_steps == FitSettings().smc_steps
    assert "stopped before fitting" in capsys.readouterr().err
    assert main([*base, "--sampler", "smc", "--smc-steps", "0"]) == 2
    assert "`--smc-steps` (Metropolis steps per particle and stage) must be an integer >= 1, got 0" in (
        capsys.readouterr().err
    )
    assert main([*base, "--smc-steps", "7"]) == 2
    assert "`--smc-steps` applies to `--sampler smc` only" in capsys.readouterr().err
    assert len(seen) == 2 and not (tmp_path / "p.nc").exists()
    calibrate_help = " ".join(dict(_subparsers(build_parser()))["calibrate"].format_help().split())
    assert f"(default: {FitSettings().smc_steps})" in calibrate_help
    # --smc-kernel the same way: it reaches the settings, and is refused without SMC or unknown
    assert main([*base, "--sampler", "smc", "--smc-kernel", "hmc", "--smc-steps", "3"]) == 2
    assert seen[-1].smc_kernel == "hmc" and seen[-1].smc_steps == 3
    assert main([*base, "--sampler", "smc"]) == 2 and seen[-1].smc_kernel == FitSettings().smc_kernel == "rw"
    capsys.readouterr()
    assert main([*base, "--smc-kernel", "hmc"]) == 2
    assert "`--smc-kernel` applies to `--sampler smc` only" in capsys.readouterr().err
    assert main([*base, "--sampler", "smc", "--smc-kernel", "mala"]) == 2
    assert "`--smc-kernel` must be one of rw, hmc" in capsys.readouterr().err
    assert len(seen) == 4 and not (tmp_path / "p.nc").exists()
    assert f"{_smc.HMC_LEAPFROG} leapfrog steps a move" in calibrate_help
