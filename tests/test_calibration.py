"""Calibration: the model's likelihood structure, the CLI's error paths, and parameter recovery
from synthetic data with fixed keys (slow: run with `python -m pytest -m slow`)."""

import arviz as az
import jax
import jax.numpy as jnp
import numpy as np
import pytest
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
    pred = np.asarray(predict_runs({k: jnp.asarray(v) for k, v in TRUTH.items()}, batch, base, "derived", 0.02))
    for k, r in enumerate(synthetic.runs):
        m = np.asarray(batch.mask[k])
        assert m.sum() == len(r.t)
        np.testing.assert_allclose(pred[k, m], r.h, atol=5 * 0.002 + 1e-3)  # truth within noise
    # the sinking run is cut at the bottom: padded entries repeat the last observation time
    assert not np.asarray(batch.mask[1]).all() and float(batch.t[1, -1]) == synthetic.runs[1].t[-1]


def test_log_likelihood_is_one_value_per_run(synthetic):
    base = sr.Params.paper()
    batch = make_batch(synthetic, base)
    values = dict(TRUTH, sigma_model=0.002)
    tr = handlers.trace(handlers.substitute(model, values)).get_trace(batch, base, "derived", 0.02)
    site = tr["h"]
    assert site["fn"].batch_shape == (2,) and site["fn"].event_shape == (batch.h.shape[1],)
    lp = np.asarray(site["fn"].log_prob(site["value"]))
    assert lp.shape == (2,) and np.all(np.isfinite(lp))
    with pytest.raises(KeyError):
        _ = tr["h_model"]  # no per-point deterministic in the posterior


def test_priors_bound_the_parameters():
    pri = sr.calibration.priors()
    key = jax.random.PRNGKey(0)
    a = np.asarray(pri["alpha"].sample(key, (1000,)))
    b = np.asarray(pri["beta"].sample(key, (1000,)))
    assert np.all((a > np.pi / 6) & (a < np.pi / 4)) and np.all((b > 0) & (b < 1))
    for k in ("C", "v_inf", "vc_length", "C_sink", "sigma_model"):
        assert np.all(np.asarray(pri[k].sample(key, (1000,))) > 0)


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


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    reason="known open problem (issue 3): the posterior is multimodal and the multi-start MAP of calibrate(seed=0) "
    "lands in a wrong mode (v_inf ~ 6.5-7.1 vs truth 4.0); 34 min on 2 cores. Remove this mark once it passes.",
)
def test_parameter_recovery(tmp_path):
    """Synthetic runs from known truth -> every true value inside the 94 % HDI, R-hat < 1.01, no divergences."""
    ts = make_synthetic(seed=0)
    idata = calibrate(ts, FitSettings(chains=4, warmup=500, draws=500, seed=0, progress=False))
    passed, text, summary = diagnostics(idata)
    hdi = az.hdi(idata, hdi_prob=0.94)
    for k in FIT_PARAMS:
        lo, hi = (float(x) for x in hdi[k].values)
        assert lo <= TRUTH[k] <= hi, (k, lo, TRUTH[k], hi, text)
    assert float(summary["r_hat"].max()) < 1.01, text
    assert int(np.asarray(idata.sample_stats["diverging"]).sum()) == 0, text
    assert idata.log_likelihood["h"].shape[-1] == len(ts)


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
    value, grad = jax.value_and_grad(lambda th: claims_log_likelihood(th, claims, base))(theta)
    assert np.isfinite(float(value)) and all(np.isfinite(float(g)) for g in grad.values())

    own = {"fates": dict(claims["fates"], frequencies=[3.0, 9.0, 16.0])}
    fates = [sr.simulate(0.1, f, 0.5, sr.calibration.params_from(theta, base), smooth=0.02, t1=60.0).fate_name
             for f in own["fates"]["frequencies"]]  # fmt: skip
    own["fates"]["claims"] = [n if n in FATE_NAMES else "equilibrium" for n in fates]
    other = dict(theta, C_sink=jnp.asarray(TRUTH["C_sink"] / 20))  # hardly sinks: the bottom claims fail
    assert float(claims_log_likelihood(theta, own, base)) > float(claims_log_likelihood(other, own, base))
    bad = tmp_path / "c.json"
    bad.write_text('{"fates": {"A": 0.1, "h0": 0.5, "t1": 60, "frequencies": [1], "claims": ["sideways"]}}')
    with pytest.raises(data.DataError, match="must be one of"):
        load_claims(bad)
