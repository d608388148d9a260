"""Calibration: the model's likelihood structure, the CLI's error paths, and parameter recovery
from synthetic data with fixed keys (the 5-run recovery fit and the tiny SBC are `extended`, run by
`.ci/run` after the default run; the longer recoveries are `slow`: `python -m pytest -m slow`)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import arviz as az
import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest
from conftest import full_optimisation_env
from numpyro import handlers

import sinkrise as sr
from sinkrise import data
from sinkrise.calibration import FIT_PARAMS, FitSettings, calibrate, diagnostics, make_batch, model, predict_runs
from sinkrise.cli import main
from sinkrise.synthetic import TRUTH, make_synthetic


@pytest.fixture(scope="module")
def synthetic():
    return make_synthetic(runs=[(0.1, 3.0, 0.5), (0.1, 12.0, 0.5)], n_obs=11, seed=1)


def test_predictions_match_simulate_and_stop_at_boundary(synthetic):
    base = sr.Params.paper()
    batch = make_batch(synthetic, base)
    # jitted throughout this file: evaluated eagerly, the solvers' loops are compiled piecemeal
    pred = jax.jit(lambda th: predict_runs(th, batch, base, "derived", 0.02))(
        {k: jnp.asarray(v) for k, v in TRUTH.items()}
    )
    pred = np.asarray(pred)
    for k, r in enumerate(synthetic.runs):
        m = np.asarray(batch.mask[k])
        assert m.sum() == len(r.t)
        np.testing.assert_allclose(pred[k, m], r.h, atol=5 * 0.002 + 1e-3)  # truth within noise
    # the sinking run is cut at the bottom: padded entries repeat the last observation time
    assert not np.asarray(batch.mask[1]).all() and float(batch.t[1, -1]) == synthetic.runs[1].t[-1]
    wide = make_batch(synthetic, base, pad_to=15)  # a common width for fits of different subsets
    assert wide.h.shape == (2, 15) and int(wide.mask.sum()) == int(batch.mask.sum())
    with pytest.raises(ValueError, match="pad_to"):
        make_batch(synthetic, base, pad_to=3)


@pytest.mark.extended
def test_quadrature_likelihood_matches_diffrax(synthetic):
    """The likelihood's two solvers (`FitSettings.solver`, `--solver`) predict the same depths
    (both within ~2e-5 m of a tight solve at the likelihood's settings, against depth noise of
    2 mm) and give a finite log density and gradient; one default (quadrature) everywhere."""
    base = sr.Params.paper()
    batch = make_batch(synthetic, base)
    theta = {k: jnp.asarray(v) for k, v in TRUTH.items()}
    ref = np.asarray(jax.jit(lambda th: predict_runs(th, batch, base, "derived", 0.02, solver="diffrax"))(theta))
    quad = np.asarray(jax.jit(lambda th: predict_runs(th, batch, base, "derived", 0.02, solver="quadrature"))(theta))
    m = np.asarray(batch.mask)
    np.testing.assert_allclose(quad[m], ref[m], atol=5e-5)
    from sinkrise.cli import build_parser

    assert sr.calibration.DEFAULT_SOLVER == FitSettings().solver == "quadrature"
    parser = build_parser()
    assert parser.parse_args(["calibrate", "x.nc", "--out", "p.nc"]).solver == sr.calibration.DEFAULT_SOLVER
    assert parser.parse_args(["demo", "d"]).solver == sr.calibration.DEFAULT_SOLVER
    values = sr.calibration.sampling_values(dict(TRUTH, sigma_model=0.002))

    def log_joint(v, solver):
        tr = handlers.trace(handlers.substitute(model, v)).get_trace(batch, base, "derived", 0.02, True, solver)
        return sum(jnp.sum(site["fn"].log_prob(site["value"])) for site in tr.values() if site["type"] == "sample")

    lq, gq = jax.jit(jax.value_and_grad(lambda v: log_joint(v, "quadrature")))(values)
    ld = jax.jit(lambda v: log_joint(v, "diffrax"))(values)
    assert np.isfinite(float(lq)) and abs(float(lq) - float(ld)) < 0.05 * abs(float(ld)) + 1.0
    assert all(np.all(np.isfinite(np.asarray(g))) for g in jax.tree_util.tree_leaves(gq))
    with pytest.raises(ValueError, match="`solver` must be one of diffrax, quadrature"):
        FitSettings(solver="euler")


def test_log_likelihood_is_one_value_per_run(synthetic):
    base = sr.Params.paper()
    batch = make_batch(synthetic, base)
    values = sr.calibration.sampling_values(dict(TRUTH, sigma_model=0.002))
    tr = handlers.trace(handlers.substitute(model, values)).get_trace(batch, base, "derived", 0.02)
    np.testing.assert_allclose([float(tr["C"]["value"]), float(tr["C_sink"]["value"])], [TRUTH["C"], TRUTH["C_sink"]])
    site = tr["h"]
    assert site["fn"].batch_shape == (2,) and site["fn"].event_shape == (batch.h.shape[1],)
    lp = np.asarray(site["fn"].log_prob(site["value"]))
    assert lp.shape == (2,) and np.all(np.isfinite(lp))
    with pytest.raises(KeyError):
        _ = tr["h_model"]  # no per-point deterministic in the posterior


def test_predictive_and_log_likelihood_from_one_trace(synthetic):
    """`calibrate` takes its posterior predictive and pointwise log likelihood from one program
    (`programs.predictive_log_likelihood`): the same values as numpyro's `Predictive` with the
    same key and numpyro's `log_likelihood`, each its own program, at prior draws (the `rate`
    likelihood: it has a deterministic site, `log_rate`, recomputed, not substituted)."""
    programs, likelihood = sr.calibration.programs, "rate"
    base = sr.Params.paper()
    batch = make_batch(synthetic, base)
    args = (batch, base, sr.resolve_model("derived"), 0.02)
    zs = programs.prior_draws_z(model, (*args, True, "quadrature", likelihood), jax.random.PRNGKey(3), 3)
    samples = programs.constrain(model, (*args, True, "quadrature", likelihood), zs)
    key = jax.random.PRNGKey(7)
    pred_args = (*args, False, "quadrature", likelihood)
    draws, ll = programs.predictive_log_likelihood(model, pred_args, samples, key, {"h": batch.h})
    want_h = programs.predictive(model, pred_args, samples, key)["h"]
    want_ll = programs.log_likelihood(model, (*args, True, "quadrature", likelihood), samples)["h"]
    assert ll["h"].shape == (3, 2) and draws["h"].shape == (3, *batch.h.shape)
    assert np.all(np.isfinite(np.asarray(ll["h"])))
    np.testing.assert_allclose(draws["h"], want_h, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(ll["h"], want_ll, rtol=1e-12)
    np.testing.assert_allclose(draws["log_rate"], samples["log_rate"], rtol=1e-12)


def test_priors_bound_the_parameters():
    pri = sr.calibration.priors()
    key = jax.random.PRNGKey(0)
    a = np.asarray(pri["alpha"].sample(key, (1000,)))
    b = np.asarray(pri["beta"].sample(key, (1000,)))
    assert np.all((a > np.pi / 6) & (a < np.pi / 4)) and np.all((b > 0) & (b < 1))
    for k in ("C", "v_inf", "vc_length", "C_sink", "sigma_model"):
        assert np.all(np.asarray(pri[k].sample(key, (1000,))) > 0)


@pytest.mark.parametrize("solver", ["quadrature", pytest.param("diffrax", marks=pytest.mark.extended)])
def test_points_outside_the_support_are_rejected_not_raised(solver):
    """A leapfrog step deep into a tail can overflow a parameter (C = inf, beta = 0); the model
    must then give a non-finite log density (NUTS rejects it as a divergence) instead of the
    solver's event root-finder raising (as diffrax's did in the claims fit), and stay finite at an
    ordinary point. Value and gradient, as NUTS evaluates them; each solver of the claims' fates."""
    from numpyro.infer.util import log_density

    from sinkrise.calibration._claims import claims_model

    base = sr.Params.paper()
    claims = {"fates": {"A": 0.1, "h0": 0.5, "t1": 20.0, "frequencies": [3.0, 12.0], "claims": ["surface", "equilibrium"]},
              "C": {"value": 1770.0, "sd": 10.0}}  # fmt: skip
    good = sr.calibration.sampling_values(dict(TRUTH), direct_C=True)
    args = (claims, base, "derived", 0.02, solver)
    logp = jax.jit(jax.value_and_grad(lambda v: log_density(claims_model, args, {}, v)[0]))
    value, grad = logp(good)
    assert np.isfinite(float(value)) and all(np.isfinite(float(g)) for g in grad.values())
    # beta close to 1 is inside the support (u_kin = logit beta + log C_sink has no wall there)
    near_one = sr.calibration.sampling_values({**TRUTH, "beta": 0.999}, direct_C=True)
    value, grad = logp(near_one)
    assert np.isfinite(float(value)) and all(np.isfinite(float(g)) for g in grad.values())
    # C = inf; beta = 1 (u_kin = inf); C_sink = 0; beta rounding to 1 (finite u_kin); NaN
    beta_rounds_to_one = float(good["u_kin"]) + 60.0
    for site, bad in (("C", np.inf), ("u_kin", np.inf), ("log_C_work", -np.inf), ("u_kin", beta_rounds_to_one),
                      ("alpha", np.nan)):  # fmt: skip
        value, grad = logp({**good, site: jnp.asarray(bad)})
        assert not np.isfinite(float(value)), site
        if np.isfinite(bad):  # a finite point outside the support: the gradient stays finite too
            assert all(np.isfinite(float(g)) for g in grad.values()), site


@pytest.mark.extended
def test_trajectory_model_bounds_are_smooth_or_rejected():
    """In the trajectory model's coordinates (log C sin 2 alpha, log C_sink C, logit beta sin 2
    alpha, w_alpha) beta near 1 and alpha at either end of its range are reached smoothly (finite
    log density and gradient, the mapping round-trips), while beta sin 2 alpha rounding to 1 (no
    alpha gives beta < 1) is rejected with a finite gradient."""
    from numpyro.infer.util import log_density

    ts = make_synthetic(runs=[(0.1, 12.0, 0.5)], n_obs=4, seed=0)
    batch = make_batch(ts)
    base = sr.Params.paper()
    logp = jax.jit(jax.value_and_grad(lambda v: log_density(model, (batch, base, "derived", 0.02), {}, v)[0]))
    for point in ({"beta": 0.999}, {"alpha": np.pi / 6 + 1e-6}, {"alpha": np.pi / 4 - 1e-6},
                  {"beta": 0.95, "alpha": 0.7}):  # fmt: skip
        theta = dict(TRUTH, sigma_model=0.002) | point
        z = sr.calibration.sampling_values(theta)
        value, grad = logp(z)
        assert np.isfinite(float(value)) and all(np.isfinite(float(g)) for g in grad.values()), point
        back = handlers.substitute(handlers.seed(sr.calibration.sample_theta, 0), data=z)()
        for k, v in theta.items():
            if k in back:
                np.testing.assert_allclose(float(back[k]), v, rtol=1e-6, err_msg=k)
    good = sr.calibration.sampling_values(dict(TRUTH, sigma_model=0.002))
    # kappa = beta sin 2 alpha rounding to 1 (finite logit kappa); and a NaN
    for site, bad in (("logit_kappa", 60.0), ("w_alpha", np.nan)):
        value, grad = logp({**good, site: jnp.asarray(bad)})
        assert not np.isfinite(float(value)), site
        if np.isfinite(bad):
            assert all(np.isfinite(float(g)) for g in grad.values()), site


@pytest.mark.parametrize("direct_C", [False, True])
def test_sampling_coordinates_keep_the_documented_priors(direct_C):
    """`sample_theta` samples (log C sin 2 alpha, log C_sink C, logit beta + log C_sink) for NUTS
    (or C itself in place of the first, `direct_C`); the prior it implies on the physical parameters must still be the
    documented one. NUTS on the prior alone, then a Kolmogorov-Smirnov test of every marginal
    against `priors()`."""
    from numpyro.infer import MCMC, NUTS
    from scipy import stats

    def prior_only():
        sr.calibration.sample_theta(direct_C)

    mcmc = MCMC(NUTS(prior_only), num_warmup=500, num_samples=4000, progress_bar=False)
    mcmc.run(jax.random.PRNGKey(3))
    s = mcmc.get_samples()
    pri = sr.calibration.priors()

    def independent(x):
        """Thinned to about one draw per effective sample: the KS test assumes independent draws, and
        a chain thinned by a fixed 4 failed it by chance (p = 0.0025, beta) when the floating-point
        details changed."""
        x = np.asarray(x)
        return x[:: max(1, int(np.ceil(len(x) / float(az.ess(x)))))]

    for k in FIT_PARAMS:
        x = independent(s[k])
        ref = np.asarray(pri[k].sample(jax.random.PRNGKey(4), (20000,)))
        assert len(x) >= 300 and stats.ks_2samp(x, ref).pvalue > 0.01, (k, len(x))
    # and a wrong prior is detected by the same test (it has power at this sample size)
    wrong = np.asarray(dist.LogNormal(np.log(1770.0 * 1.15), 0.5).sample(jax.random.PRNGKey(5), (20000,)))
    assert stats.ks_2samp(independent(s["C"]), wrong).pvalue < 0.01


def test_calibrate_cli_errors(tmp_path, synthetic):
    path = data.save(synthetic, tmp_path / "syn.nc")
    assert main(["calibrate", str(tmp_path / "missing.nc"), "--out", str(tmp_path / "p.nc")]) == 2
    bad = tmp_path / "bad.nc"
    bad.write_text("x")
    assert main(["calibrate", str(bad), "--out", str(tmp_path / "p.nc")]) == 2
    assert main(["calibrate", str(path), "--chains", "0", "--out", str(tmp_path / "p.nc")]) == 2
    assert main(["calibrate", str(path), "--variant", "nope", "--out", str(tmp_path / "p.nc")]) == 2
    (tmp_path / "exists.nc").write_text("keep")
    assert main(["calibrate", str(path), "--out", str(tmp_path / "exists.nc")]) == 2
    assert (tmp_path / "exists.nc").read_text() == "keep"
    assert main(["ppc", str(tmp_path / "missing.nc")]) == 2
    assert main(["ppc", str(bad), "--out", str(tmp_path / "ppc")]) == 2


# The quadrature likelihood (32 panels: within 3e-6 m of diffrax, against 2 mm noise; the diffrax
# likelihood is fitted end to end by the SBC test). Since the fit shares one gradient program
# its time is NUTS running, not compiling. It was 2 chains x (300 + 500) (vectorised
# chains move in lockstep, so 2 long chains were cheaper than 4 short ones); now 4 chains, the fewest
# R-hat's authors recommend for its 1.01 threshold: at 2 chains the estimate is noisy at this ESS
# (~450): the 32-panel likelihood gave R-hat 1.016 on v_inf with every truth inside its HDI, and
# 4 x (300 + 250), the same 1000 draws, 1.006 in 6 min 16 s on a core shared with a fit.
# 250 draws a chain was still too few for the threshold: the largest of 7 rank-normalised R-hats of
# 4 independent AR(1) chains with this fit's ESS (about 0.6 per draw) is >= 1.01 a quarter of the time
# at 250 draws, 2 % at 400 and never in 200 trials at 1000, and after the one-call-site quadrature
# (8235052, values changed by 1e-15) this fit gave 1.011 (on CI and here at seed 0; 1.006 at seed 2;
# at 400 draws 1.004-1.013 over seeds 0-2). At 1000 draws seeds 0-3 gave 1.0029-1.0039 with bulk
# ESS >= 1862, 301-343 s on one core (188 s at 250 draws).
RECOVERY_CHAINS, RECOVERY_DRAWS = 4, 1000
RECOVERY_SETTINGS = ["--model", "derived", "--chains", str(RECOVERY_CHAINS), "--warmup", "300", "--draws",
                     str(RECOVERY_DRAWS), "--seed", "0", "--solver", "quadrature"]  # fmt: skip


@pytest.fixture(scope="module")
def recovery_fit(tmp_path_factory):
    """One CLI fit shared by the recovery and end-to-end tests: the 5 synthetic runs of
    `make_synthetic(seed=0)` (rising, sinking and equilibrating), 4 chains x (300 + 1000)."""
    tmp = tmp_path_factory.mktemp("recovery")
    ts = make_synthetic(seed=0)
    src = data.save(ts, tmp / "syn.nc")
    post = tmp / "post.nc"
    args = ["calibrate", str(src), *RECOVERY_SETTINGS, "--quiet", "--out", str(post)]
    # in a subprocess at XLA's full optimisation: this fit's time is running NUTS, not compiling
    run = [sys.executable, "-c", "import sys; from sinkrise.cli import main; sys.exit(main(sys.argv[1:]))", *args]
    done = subprocess.run([*run, "--json"], env=full_optimisation_env(), check=True, capture_output=True, text=True)
    summary = json.loads(done.stdout)  # --json: stdout is one JSON object
    assert summary["posterior"] == str(post) and set(summary["quantiles_5_50_95"]) >= set(FIT_PARAMS)
    return ts, args, post


def assert_truth_recovered(idata):
    """Every true value inside the 94 % HDI and R-hat < 1.01; returns (diagnostics passed, report)."""
    passed, text, summary = diagnostics(idata)
    hdi = az.hdi(idata, hdi_prob=0.94)
    for k in FIT_PARAMS:
        lo, hi = (float(x) for x in hdi[k].values)
        assert lo <= TRUTH[k] <= hi, (k, lo, TRUTH[k], hi, text)
    assert float(summary["r_hat"].max()) < 1.01, text
    return passed, text


@pytest.mark.extended
@pytest.mark.xdist_group("recovery")
def test_parameter_recovery(recovery_fit):
    """Synthetic runs from known truth -> every true value inside the 94 % HDI, R-hat < 1.01, no
    divergences (fixed keys)."""
    ts, _, post = recovery_fit
    idata = az.from_netcdf(str(post))
    passed, text = assert_truth_recovered(idata)
    assert int(np.asarray(idata.sample_stats["diverging"]).sum()) == 0, text
    assert passed, text


@pytest.mark.slow
@pytest.mark.xfail(
    reason="known miscalibration on sparse designs (benchmarks/log.md, SBC v4/v5: a multimodal posterior "
    "along the C_sink ridge): at 4 x (1000 + 1000) this fit has 52 divergences, R-hat up to 1.027 and C_sink's "
    "truth 1.5e-4 above its 94 % HDI [4.1e-5, 1.34e-4] (before the screened MAP: 31, HDI [4.0e-5, 1.38e-4])"
)
def test_parameter_recovery_two_runs_other_seed(tmp_path):
    """Recovery from a poorer design (one rising and one sinking run, 11 points each, another noise
    seed), longer chains: truths inside the 94 % HDI, R-hat < 1.01."""
    ts = make_synthetic(runs=[(0.1, 3.0, 0.5), (0.1, 12.0, 0.5)], n_obs=11, seed=1)
    idata = calibrate(ts, FitSettings(chains=4, warmup=1000, draws=1000, seed=0, progress=False))
    assert_truth_recovered(idata)


@pytest.mark.slow
@pytest.mark.xfail(
    reason="tempered SMC covers every truth here (C_sink's 94 % HDI [4.1e-5, 1.78e-4] holds 1.5e-4, NUTS's does "
    "not), but its 4 populations of 1000 disagree on the weights of the C_sink/beta modes: R-hat 1.17, bulk ESS "
    "17 (benchmarks/log.md, SBC v6, where the same sampler is calibrated on the 3-run design)"
)
def test_parameter_recovery_two_runs_other_seed_smc():
    """The same poorer design with tempered SMC (4 populations x 1000 particles): truths inside
    the 94 % HDI, R-hat < 1.01, and no MAP optimum outside the particles."""
    ts = make_synthetic(runs=[(0.1, 3.0, 0.5), (0.1, 12.0, 0.5)], n_obs=11, seed=1)
    idata = calibrate(ts, FitSettings(sampler="smc", chains=4, draws=1000, seed=0, progress=False))
    passed, text = assert_truth_recovered(idata)
    assert json.loads(idata.posterior.attrs["map_optima_outside_draws"]) == [], text


@pytest.mark.extended
def test_paper_claims_likelihood(tmp_path):
    """The shipped claims load; the likelihood is finite with finite gradients; and on claims made
    from the model's own fates it prefers the parameters that made them."""
    from pathlib import Path

    from sinkrise.calibration._claims import FATE_NAMES, claims_log_likelihood, load_claims

    root = Path(__file__).resolve().parents[1]
    claims = load_claims(root / "data" / "paper_claims.json")
    assert claims["fates"]["claims"][:8] == ["surface"] * 8 and claims["C"]["value"] == 1770.0
    base = sr.Params.paper()
    theta = {k: jnp.asarray(v) for k, v in TRUTH.items()}
    # jitted: evaluated eagerly, every diffrax loop is compiled piecemeal on each call (minutes)
    value, grad = jax.jit(jax.value_and_grad(lambda th: claims_log_likelihood(th, claims, base)))(theta)
    assert np.isfinite(float(value)) and all(np.isfinite(float(g)) for g in grad.values())
    # the fates' end depths by diffrax (the claims fits' earlier solver) give the same
    # likelihood and gradient as the default quadrature (measured: equal to 1e-13)
    ref = jax.jit(jax.value_and_grad(lambda th: claims_log_likelihood(th, claims, base, solver="diffrax")))(theta)
    np.testing.assert_allclose(float(ref[0]), float(value), rtol=1e-6)
    for k, g in grad.items():
        np.testing.assert_allclose(float(ref[1][k]), float(g), rtol=1e-4, atol=1e-6, err_msg=k)

    own = {"fates": dict(claims["fates"], frequencies=[3.0, 9.0, 16.0])}
    fates = [sr.simulate(0.1, f, 0.5, sr.calibration.params_from(theta, base), smooth=0.02, t1=60.0).fate_name
             for f in own["fates"]["frequencies"]]  # fmt: skip
    own["fates"]["claims"] = [n if n in FATE_NAMES else "equilibrium" for n in fates]
    other = dict(theta, C_sink=jnp.asarray(TRUTH["C_sink"] / 20))  # hardly sinks: the bottom claims fail
    own_ll = jax.jit(lambda th: claims_log_likelihood(th, own, base))
    assert float(own_ll(theta)) > float(own_ll(other))
    bad = tmp_path / "c.json"
    bad.write_text('{"fates": {"A": 0.1, "h0": 0.5, "t1": 60, "frequencies": [1], "claims": ["sideways"]}}')
    with pytest.raises(data.DataError, match="must be one of"):
        load_claims(bad)


def test_rank_uniformity_statistic():
    """The SBC rank test accepts uniform ranks and rejects the shapes a broken sampler gives
    (ranks piled at the ends: overconfident; in the middle: underconfident)."""
    from sinkrise.calibration._sbc import rank_uniformity

    rng = np.random.default_rng(0)
    p_uniform, counts = rank_uniformity(rng.integers(0, 20, 200), 19)
    assert p_uniform > 0.01 and counts.sum() == 200
    ends = np.concatenate([rng.integers(0, 3, 100), rng.integers(17, 20, 100)])
    middle = rng.integers(8, 12, 200)
    assert rank_uniformity(ends, 19)[0] < 1e-6 and rank_uniformity(middle, 19)[0] < 1e-6
    with pytest.raises(ValueError, match="divide"):
        rank_uniformity(ends, 19, n_bins=3)
    with pytest.raises(ValueError, match=r"\[0, 19\]"):
        rank_uniformity(np.array([20]), 19)


@pytest.mark.extended
def test_sbc_replicates_tiny(monkeypatch):
    """Two SBC replicates at tiny size run the whole recipe (prior draw, simulation from the
    model, MAP, Laplace, NUTS) and give one rank in 0..L per parameter; a replicate's truth is a
    prior draw; and replicates after the first compile nothing: the fitting programs take the data
    as arguments, so one compilation serves every replicate."""
    from jax import monitoring

    from sinkrise.calibration import _model
    from sinkrise.calibration._sbc import sbc

    compiles = []

    def listener(event, duration, **kwargs):
        if event == "/jax/core/compile/backend_compile_duration":
            compiles.append(duration)

    after = []
    monitoring.register_event_duration_secs_listener(listener)
    solves = []  # Python calls of the trajectory solver, i.e. traces of it
    traced = _model.trajectory
    monkeypatch.setattr(_model, "trajectory", lambda *a, **k: solves.append(1) or traced(*a, **k))
    try:
        # warm-up 40: at 20, numpyro's step-size adaptation had not settled (final step sizes 1.4-2.2,
        # 15-20 of a chain's 20 draws divergent, with the MAP polished by L-BFGS or not), so whether
        # every chain moved was luck; at 40 the step sizes are 0.48-0.51 with 0-3 divergences
        settings = FitSettings(chains=2, warmup=40, draws=20, map_starts=2, map_steps=20, progress=False)
        res = sbc(2, [(0.1, 3.0, 0.5)], np.linspace(0.0, 4.0, 5), settings, n_rank=9, seed=0,
                  progress=lambda i, r: after.append(len(compiles)))  # fmt: skip
    finally:
        monitoring.unregister_event_duration_listener(listener)
    assert after[0] > 0 and after[1] == after[0], after  # the later replicate compiled nothing
    # the runs' solve is traced once (`_model._run_depths`), not once per program: the simulation
    # of the replicates' data and the MAP, Laplace and NUTS programs share its trace
    assert len(solves) == 1, len(solves)
    for k in (*FIT_PARAMS, "sigma_model"):
        r = res["ranks"][k]
        assert r.shape == (2,) and np.all((r >= 0) & (r <= 9))
    assert np.all((res["truths"]["alpha"] > np.pi / 6) & (res["truths"]["alpha"] < np.pi / 4))
    assert res["truths"]["C"][0] != res["truths"]["C"][1]
    assert res["ess_min"].shape == (2,) and np.all(res["ess_min"] > 0)  # recorded beside the ranks
    assert res["missed_modes"].shape == (2,) and np.all(res["missed_modes"] >= 0)
    assert res["dead_chains"].shape == (2,) and np.all(res["dead_chains"] == 0)  # every chain moved
    # a run in pieces: replicate 1 alone (start=1) is the same replicate
    last = sbc(2, [(0.1, 3.0, 0.5)], np.linspace(0.0, 4.0, 5), settings, n_rank=9, seed=0, start=1)
    assert last["truths"]["C"].shape == (1,) and last["truths"]["C"][0] == res["truths"]["C"][1]
    assert all(last["ranks"][k][0] == res["ranks"][k][1] for k in FIT_PARAMS)


@pytest.mark.extended
@pytest.mark.xdist_group("recovery")
def test_calibrate_and_ppc_end_to_end(tmp_path, recovery_fit):
    """CLI end to end: `calibrate` wrote a posterior (all groups, per-run log-likelihood labelled by
    run, provenance) and its report, refuses to overwrite it, and `ppc` turns it into the A-f maps
    and run bands, whose fate probabilities are probabilities."""
    import xarray as xr

    ts, args, post = recovery_fit
    idata = az.from_netcdf(str(post))
    for group in ("posterior", "sample_stats", "log_likelihood", "posterior_predictive", "observed_data"):
        assert group in idata.groups(), group
    ids = [r.run_id for r in ts.runs]
    assert list(idata.log_likelihood.data_vars) == ["h"]  # trajectories only: what LOO should see
    assert list(idata.log_likelihood["run"].values) == ids and list(idata.observed_data["run"].values) == ids
    assert idata.log_likelihood["h"].shape == (RECOVERY_CHAINS, RECOVERY_DRAWS, len(ts))
    # every draw's posterior predictive, by chain: arviz's LOO-PIT runs on it
    assert idata.posterior_predictive["h"].shape[:3] == (RECOVERY_CHAINS, RECOVERY_DRAWS, len(ts))
    pit = az.loo_pit(**sr.calibration.loo_pit_inputs(idata))
    assert pit.shape == (sum(len(r.t) for r in ts.runs),) and 0.25 < float(np.mean(pit)) < 0.75
    az.plot_loo_pit(**sr.calibration.loo_pit_inputs(idata))
    np.testing.assert_allclose(idata.observed_data["h"].values[0, : len(ts.runs[0].t)], ts.runs[0].h)
    assert idata.posterior.attrs["variant"] == "derived" and len(idata.posterior.attrs["data_sha256"]) > 10
    assert idata.posterior.attrs["source_commit"] == sr.source_commit()  # which code made it
    # the cores its wall times had, in its report's header; an archive that did not record them says so
    from sinkrise.calibration._report import fit_header

    cores = int(idata.posterior.attrs["cpu_cores"])
    devices = int(idata.posterior.attrs.get("chain_devices", 1))  # the CLI spreads chains over the cores
    spread = f", chains on {devices} devices" if devices > 1 else ""
    assert 1 <= cores <= (os.cpu_count() or 1) and 1 <= devices <= RECOVERY_CHAINS
    assert f"s ({cores}-core CPU{spread})" in fit_header(idata)
    archive = (
        Path(__file__).resolve().parents[1]
        / "inference"
        / "fits"
        / "prediction"
        / "speed-amplitude-ratchet-iid-seed1.nc"
    )
    assert "(cores not recorded)" in fit_header(az.from_netcdf(archive))
    # the run metadata is plain arrays with dims and units in constant_data, readable without sinkrise
    cd = idata.constant_data
    assert list(cd["run"].values) == ids and cd["t"].dims == ("run", "obs") and cd["t"].attrs["units"] == "s"
    assert cd["A"].attrs["units"] == "m" and cd["f"].attrs["units"] == "Hz" and cd["base_rho_b"].attrs["units"]
    np.testing.assert_allclose(cd["A"].values, [r.A for r in ts.runs])
    np.testing.assert_allclose(cd["t"].values[0, : len(ts.runs[0].t)], ts.runs[0].t)
    assert int(cd["mask"].values[0].sum()) == len(ts.runs[0].t)
    assert sr.calibration.runs_of(idata)[1]["f"] == ts.runs[1].f
    assert "runs_meta" not in idata.posterior.attrs  # no JSON copy to parse back
    assert post.with_suffix(".txt").read_text().startswith(("DIAGNOSTICS PASSED", "WARNING: DIAGNOSTICS FAILED"))
    before = post.read_bytes()
    assert main(args) == 2 and post.read_bytes() == before  # never overwritten
    out = tmp_path / "ppc"
    assert main(["ppc", str(post), "--out", str(out), "--na", "2", "--nf", "3", "--draws", "4", "--t1", "5"]) == 0
    ds = xr.open_dataset(out / "ppc-plane.nc", engine="h5netcdf")
    total = sum(ds[f"p_{k}"] for k in ("surface", "bottom", "equilibrium", "moving"))
    np.testing.assert_allclose(total.values, 1.0)
    assert ds["v_q05"].shape == (2, 3) and bool((ds["v_q05"] <= ds["v_q95"]).all())
    for name in (
        "ppc-plane.png",
        "ppc-runs.png",
        "trace.png",
        "pair.png",
        "posterior.png",
        "loo-pit.png",
    ):  # arviz's plots too
        assert (out / name).stat().st_size > 0, name


def test_non_finite_results_are_an_error_not_a_file():
    """A solver breakdown at a posterior draw (NaN in the predictive depths or the log-likelihood)
    stops the fit with FitError naming what and how many draws, and the CLI reports it in one line;
    padded entries (outside the mask) do not count."""
    from sinkrise.calibration import FitError
    from sinkrise.calibration._fit import _check_finite
    from sinkrise.cli import UserError, _sampler_failure_as_user_error

    pp = np.zeros((4, 2, 3))
    mask = np.array([[True, True, False], [True, True, True]])
    pp[1, 0, 2] = np.nan  # padding: ignored
    _check_finite(pp, mask, "posterior predictive depth")
    pp[2, 1, 0] = pp[3, 0, 1] = np.inf
    with pytest.raises(FitError, match="posterior predictive depth is not finite at 2 posterior draw"):
        _check_finite(pp, mask, "posterior predictive depth")
    ll = np.zeros((2, 5, 3))
    ll[1, 4, 2] = np.nan
    with pytest.raises(FitError, match="log-likelihood is not finite at 1 posterior draw"):
        _check_finite(ll, None, "log-likelihood")
    with pytest.raises(UserError, match="nothing was written"), _sampler_failure_as_user_error():
        _check_finite(ll, None, "log-likelihood")


def test_nuts_chains_that_never_moved_are_an_error_not_a_file():
    """A NUTS chain that diverged at every draw (its step size collapsed) is one point, not a
    posterior: FitError naming the chains and the step size, one CLI line; a chain with some
    divergences, or an SMC fit, passes."""
    from types import SimpleNamespace

    from sinkrise.calibration import FitError
    from sinkrise.calibration._fit import _check_chains_moved
    from sinkrise.cli import UserError, _sampler_failure_as_user_error

    div = np.zeros((2, 6), bool)
    step = np.full((2, 6), 0.1)
    div[0, :3] = True
    _check_chains_moved(SimpleNamespace(sampler="nuts", chains=SimpleNamespace(diverging=div, step_size=step)))
    div[1] = True
    step[1, -1] = 4.6e-151
    dead = SimpleNamespace(sampler="nuts", chains=SimpleNamespace(diverging=div, step_size=step))
    with pytest.raises(FitError, match=r"did not move in 1 of 2 chain\(s\).*step size 4.6e-151"):
        _check_chains_moved(dead)
    with pytest.raises(UserError, match="Nothing was written"), _sampler_failure_as_user_error():
        _check_chains_moved(dead)
    _check_chains_moved(SimpleNamespace(sampler="smc", chains=dead.chains))
    # the same per-chain test that the SBC records beside its ranks
    from sinkrise.calibration._diagnostics import dead_chains

    assert dead_chains(dead).tolist() == [False, True]
    assert dead_chains(SimpleNamespace(sampler="smc", chains=dead.chains)).tolist() == [False, False]


def test_calibrate_claims_cli_errors(tmp_path, synthetic):
    path = data.save(synthetic, tmp_path / "syn.nc")
    from pathlib import Path

    claims = str(Path(__file__).resolve().parents[1] / "data" / "paper_claims.json")
    assert main(["calibrate", "--out", str(tmp_path / "p.nc")]) == 2  # neither data nor claims
    assert main(["calibrate", str(path), "--claims", claims, "--out", str(tmp_path / "p.nc")]) == 2  # both
    assert main(["calibrate", "--claims", str(tmp_path / "none.json"), "--out", str(tmp_path / "p.nc")]) == 2


@pytest.mark.parametrize("solver", ["diffrax", "quadrature"])
def test_non_finite_parameters_are_rejections_not_errors(solver):
    """A sampler step into an overflowing tail (C = inf or NaN) reached diffrax's event
    root-finder, whose linear solve raises (lineax's non-finite-input check). Both solvers guard
    their inputs: NaN depths with solver_ok False and a finite gradient (a rejection), outside
    any fit and without touching equinox's settings, while a finite neighbour is unaffected."""
    ts = jnp.linspace(0.0, 3.0, 7)

    def loss(C):
        q = sr.Params.paper(C=C)
        return jnp.sum(sr.trajectory(0.1, 4.0, 0.3, q, "derived", 0.02, save_times=ts, solver=solver).h)

    value_and_grad = jax.jit(jax.value_and_grad(loss))
    for C in (jnp.inf, jnp.nan):
        v, g = value_and_grad(jnp.asarray(C))
        assert np.isnan(float(v)) and np.isfinite(float(g))
    tr = jax.jit(lambda C: sr.trajectory(0.1, 4.0, 0.3, sr.Params.paper(C=C), "derived", 0.02, save_times=ts,
                                         solver=solver))(jnp.asarray(jnp.inf))  # fmt: skip
    assert not bool(tr.solver_ok) and np.all(np.isnan(np.asarray(tr.h)))
    v, g = value_and_grad(jnp.asarray(1770.0))
    assert np.isfinite(float(v)) and np.isfinite(float(g)) and float(v) > 0


def test_solver_errors_are_nan_through_equinox_public_switch(tmp_path):
    """sinkrise sets EQX_ON_ERROR=nan before equinox is imported, so a runtime check in the solver
    stack returns NaN (a fit's rejected point) in every program; a user's own choice is kept, and a
    fit then warns once that a breakdown would stop it."""
    import warnings

    import equinox as eqx

    from sinkrise import _errors_mode

    assert sr.SOLVER_ERROR_MODE == "nan"  # this test session imports sinkrise before equinox
    out = jax.jit(lambda x: eqx.error_if(x, x > 1.0, "x too large") * 2.0)(jnp.asarray(2.0))
    assert np.isnan(float(out))
    code = ("import os, sinkrise, equinox as eqx, jax, jax.numpy as jnp\n"
            "print(sinkrise.SOLVER_ERROR_MODE, os.environ['EQX_ON_ERROR'])\n"
            "jax.jit(lambda x: eqx.error_if(x, x > 1.0, 'x too large'))(jnp.asarray(2.0)).block_until_ready()\n")  # fmt: skip
    env = {k: v for k, v in full_optimisation_env().items() if k != "EQX_ON_ERROR"}
    done = subprocess.run([sys.executable, "-c", code], env=env | {"EQX_ON_ERROR": "raise"}, capture_output=True,
                          text=True, cwd=tmp_path)  # fmt: skip
    assert done.returncode != 0 and done.stdout.split() == ["raise", "raise"], (done.stdout, done.stderr[-500:])
    assert "x too large" in done.stderr
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, cwd=tmp_path)
    assert done.returncode == 0 and done.stdout.split() == ["nan", "nan"], (done.stdout, done.stderr[-500:])
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(_errors_mode, "SOLVER_ERROR_MODE", "raise")
        mp.setattr(_errors_mode, "_warned", False)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            _errors_mode.check_fit_error_mode()
            _errors_mode.check_fit_error_mode()
        assert len(caught) == 1 and "EQX_ON_ERROR='raise'" in str(caught[0].message)


def test_chain_starts_are_laplace_draws():
    """Chains start from draws of N(z, spread^2 cov) in the ravelled sorted-site order, and all at
    z for spread 0 (no model needed)."""
    from sinkrise.calibration import chain_starts

    z = {"a": jnp.asarray(1.0), "b": jnp.asarray([0.0, -2.0])}
    cov = np.array([[1.0, 0.5, 0.0], [0.5, 2.0, 0.0], [0.0, 0.0, 0.25]])
    starts = chain_starts(z, cov, jax.random.PRNGKey(0), 20000)
    assert starts["a"].shape == (20000,) and starts["b"].shape == (20000, 2)
    flat = np.column_stack([np.asarray(starts["a"]), np.asarray(starts["b"])])
    np.testing.assert_allclose(flat.mean(axis=0), [1.0, 0.0, -2.0], atol=0.05)
    np.testing.assert_allclose(np.cov(flat.T), cov, atol=0.06)
    same = chain_starts(z, cov, jax.random.PRNGKey(0), 3, spread=0.0)
    assert np.all(np.asarray(same["b"]) == np.asarray(z["b"]))


def _two_wells(width):
    """A toy posterior: x ~ Normal(0, 3) with a shallow well at the prior median and a deeper one
    of sd `width` at x = 6 (a global mode outside +-1 of the median)."""
    import numpyro

    x = numpyro.sample("x", dist.Normal(0.0, 3.0))
    numpyro.factor("wells", jnp.logaddexp(-0.5 * x**2, 40.0 - 0.5 * ((x - 6.0) / width) ** 2))


def test_map_fit_screens_prior_draws_for_the_global_mode():
    from sinkrise.calibration import map_fit

    args = (jnp.asarray(0.5),)
    fit = map_fit(_two_wells, args, jax.random.PRNGKey(0), steps=400, n_starts=4, n_screen=64)
    assert abs(float(fit.values["x"]) - 6.0 * 4.0 / (4.0 + 1.0 / 9.0)) < 0.01  # the deep mode, pulled by the prior
    assert len(fit.start_losses) == 4
    # the prior median alone stays in the shallow well: the screen is what finds the deep one
    alone = map_fit(_two_wells, args, jax.random.PRNGKey(0), steps=400, n_starts=1)
    assert abs(float(alone.values["x"])) < 0.05


_VALLEY_MEAN = jnp.asarray([1.0, -2.0])
_VALLEY_PRECISION = jnp.asarray([[1.0, 0.999], [0.999, 1.0]]) * 1e4  # condition number 2e3


def _valley(scale):
    """A toy posterior with a narrow straight valley: z ~ Normal(0, scale) and a Gaussian factor of
    mean `_VALLEY_MEAN` and precision `_VALLEY_PRECISION`; its mode is exact (`_valley_mode`)."""
    import numpyro

    z = numpyro.sample("z", dist.Normal(0.0, scale).expand([2]).to_event(1))
    r = z - _VALLEY_MEAN
    numpyro.factor("valley", -0.5 * r @ _VALLEY_PRECISION @ r)


def _valley_mode(scale):
    prior = jnp.eye(2) / scale**2
    return np.linalg.solve(_VALLEY_PRECISION + prior, _VALLEY_PRECISION @ _VALLEY_MEAN)


def test_map_fit_polishes_adam_ends_by_lbfgs():
    """Adam stops short of the floor of a narrow valley; L-BFGS from its ends reaches the exact mode
    of every start, in lockstep on one gradient program, with a potential that never rises. A
    start where the potential is not finite stays where it is (inf), and does not stop the others."""
    from sinkrise.calibration import map_fit, programs

    args = (jnp.asarray(10.0),)
    exact = _valley_mode(10.0)
    adam = map_fit(_valley, args, jax.random.PRNGKey(0), steps=100, n_starts=4, polish=0)
    assert np.abs(np.asarray(adam.ends["z"]) - exact).max() > 1e-2  # Adam alone: not at the mode
    fit = map_fit(_valley, args, jax.random.PRNGKey(0), steps=100, n_starts=4)
    np.testing.assert_allclose(np.asarray(fit.ends["z"]), np.broadcast_to(exact, (4, 2)), atol=1e-6)
    np.testing.assert_allclose(np.asarray(fit.values["z"]), exact, atol=1e-6)
    assert np.all(fit.start_losses < adam.start_losses)
    assert fit.losses.shape[0] > 100  # Adam's 100 steps, then the L-BFGS iterations
    assert np.all(np.diff(fit.losses[100:]) <= 1e-9)
    z0 = {"z": jnp.asarray([[0.0, 0.0], [jnp.nan, 0.0], [3.0, 3.0]])}
    ends, trace, final = programs.lbfgs_map(_valley, args, z0, 200)
    assert not np.isfinite(final[1]) and np.isnan(np.asarray(ends["z"])[1, 0])
    np.testing.assert_allclose(np.asarray(ends["z"])[[0, 2]], np.broadcast_to(exact, (2, 2)), atol=1e-6)
    assert trace.shape[0] == 3 and trace.shape[1] < 200  # every finite start converged


def _twin_peaks(width):
    import numpyro

    x = numpyro.sample("x", dist.Normal(0.0, 3.0))
    numpyro.factor("peaks", jnp.logaddexp(-0.5 * ((x - 4.0) / width) ** 2, -0.5 * ((x + 4.0) / width) ** 2))


def test_optima_outside_the_draws_are_reported():
    """Chains stuck in one of two equal modes: the MAP end point in the other is reported; end points
    inside the sampled mode are not (that a report fails `diagnostics` is the next test)."""
    from sinkrise.calibration import MapResult, optima_outside_draws, programs

    args = (jnp.asarray(0.3),)
    ends = {"x": jnp.asarray([4.0, 3.95, -4.0])}
    pot = np.asarray(programs.potential(_twin_peaks, args, ends))
    fit = MapResult({}, {"x": ends["x"][0]}, np.zeros(1), pot, ends)
    chains = programs.nuts_chains(_twin_peaks, args, {"x": jnp.asarray([4.0, 4.1])}, np.eye(1) * 0.09,
                                  jax.random.PRNGKey(0), warmup=100, draws=200, progress=False)  # fmt: skip
    assert np.all(np.asarray(chains.z["x"]) > 0)  # the barrier (about 180) is never crossed
    missed = optima_outside_draws(fit, chains)
    assert [m["start"] for m in missed] == [2]
    assert missed[0]["distance"] > missed[0]["draws_max_distance"]
    one_mode = fit._replace(ends={"x": ends["x"][:2]}, start_losses=pot[:2])
    assert optima_outside_draws(one_mode, chains) == []


def test_fit_provenance_records_the_solver_options():
    """A trajectory fit records its solver's `SOLVER_SETTINGS`; a claims fit, whose fates are
    solved with their own options, records those instead (one attribute, written once)."""
    from sinkrise.calibration import SOLVER_SETTINGS, MapResult, claims_solver_options, fit_provenance

    fit = MapResult({"C": np.asarray(1770.0)}, {}, np.zeros(1), np.zeros(1))
    timing = {"mass_init": "laplace", "map": 1.0, "sample": 2.0, "nuts": 2.0}
    for solver in ("quadrature", "diffrax"):
        settings = FitSettings(solver=solver)
        prov = fit_provenance(settings, fit, timing, sr.Params.paper())
        assert json.loads(prov["solver_settings"]) == SOLVER_SETTINGS[solver]
        claims = fit_provenance(settings, fit, timing, sr.Params.paper(), solver_options=claims_solver_options(solver))
        assert json.loads(claims["solver_settings"]) == claims_solver_options(solver)
    assert claims_solver_options("quadrature") != SOLVER_SETTINGS["quadrature"]  # n_grid differs


def test_max_rhat_is_the_worst_variable():
    """`max_rhat`: one figure per fit, the largest R-hat over every variable and element; chains
    that disagree in one element of one variable set it."""
    from sinkrise.calibration import max_rhat

    rng = np.random.default_rng(0)
    mixed = {"C": rng.normal(1770, 10, (2, 400)), "w": rng.normal(0, 1, (2, 400, 3))}
    assert max_rhat(az.from_dict(posterior=mixed)) < 1.01
    split = dict(mixed, w=mixed["w"] + np.array([0.0, 3.0])[:, None, None] * np.array([0, 0, 1]))
    assert max_rhat(az.from_dict(posterior=split)) == pytest.approx(float(az.rhat(split["w"][..., 2])), rel=1e-12)
    assert max_rhat(az.from_dict(posterior=split)) > 1.5


def test_max_rhat_over_fits_with_other_seeds():
    """`max_rhat(fit, *more)`: R-hat over the chains of several fits together (on the draws they
    all have), every variable and element: fits that each mix but sit apart in one element of a
    vector site (a hybrid's correction weight) disagree, which neither fit's own R-hat shows."""
    from sinkrise.calibration import max_rhat

    rng = np.random.default_rng(1)
    fit = lambda w0, n: az.from_dict(  # noqa: E731
        posterior={"C": rng.normal(1770, 10, (2, n)), "w": rng.normal(0, 1, (2, n, 3)) + np.array([w0, 0, 0])}
    )
    a, b, c = fit(0.0, 400), fit(0.0, 300), fit(3.0, 400)
    assert max(max_rhat(a), max_rhat(b), max_rhat(c)) < 1.02
    assert max_rhat(a, b) < 1.01  # the same posterior, 4 chains of 300 draws
    whole = {k: np.concatenate([a.posterior[k].values[:, :300], b.posterior[k].values]) for k in ("C", "w")}
    assert max_rhat(a, b) == pytest.approx(max_rhat(az.from_dict(posterior=whole)), rel=1e-12)
    assert max_rhat(a, c) > 1.5 and max_rhat(a, b, c) > 1.3


def test_diagnostics_fail_loudly_on_a_missed_mode():
    import json

    rng = np.random.default_rng(0)
    idata = az.from_dict(posterior={"C": rng.normal(1770, 10, (4, 500))},
                         sample_stats={"diverging": np.zeros((4, 500), bool)})  # fmt: skip
    passed, text, _ = diagnostics(idata)
    assert passed, text
    missed = [{"start": 3, "potential": -130.0, "distance": 14.4, "draws_max_distance": 6.1,
               "draws_median_potential": -124.3}]  # fmt: skip
    idata.posterior.attrs["map_optima_outside_draws"] = json.dumps(missed)
    passed, text, _ = diagnostics(idata)
    assert not passed and "posterior multimodal" in text and "14.4 > 6.1" in text, text


def test_diagnostics_fail_on_a_chain_that_never_moved_and_on_one_chain():
    """A chain stuck at one value (every proposal rejected) has no R-hat or ESS: a failure named in
    the report, not a NaN that passes and not a warning (found running the README's calibrate at 4
    draws); one chain cannot give an R-hat either."""
    rng = np.random.default_rng(0)
    draws = np.full((2, 500), 1770.0)  # no chain ever moved
    idata = az.from_dict(posterior={"C": draws, "alpha": rng.uniform(0.6, 0.7, (2, 500)),
                                    "correction": rng.normal(0, 1, (2, 500, 2, 3))},  # a vector site too
                         sample_stats={"diverging": np.zeros((2, 500), bool)})  # fmt: skip
    passed, text, _ = diagnostics(idata)  # the suite turns warnings into errors
    assert not passed and "never moved" in text and "C" in text, text
    one = az.from_dict(posterior={"C": rng.normal(1770, 10, (1, 2000))},
                       sample_stats={"diverging": np.zeros((1, 2000), bool)})  # fmt: skip
    passed, text, _ = diagnostics(one)
    assert not passed and "at least 2 chains" in text, text
