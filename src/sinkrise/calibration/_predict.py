"""Predicting runs from a fit: posterior predictive draws of whole trajectories (noise from the
fit's own likelihood, so the `"ou"` fits draw correlated errors), per-run scores of a prediction
(RMSE of the predictive median, shares inside the 50 % and 90 % bands, the 90 % band's mean width,
CRPS from `scoringrules`), and the log predictive density of each run (for exact leave-one-run-out
and stacking).

The runs predicted need not be the fitted ones: `predict_trajectories(idata, ts)` solves the
fitted model at the runs of `ts` (each with its own A, f, h0, R, rho_m, H)."""

from __future__ import annotations

import arviz as az
import jax
import jax.numpy as jnp
import numpy as np
from scipy.special import logsumexp

from .._params import Params
from ..data import TrajectorySet
from ._likelihood import trajectory_likelihood
from ._meta import base_from, fitted_model
from ._model import NOISE_NAMES, make_batch, predict_runs
from ._ppc import posterior_draws

__all__ = ["predict_trajectories", "run_scores", "log_predictive_density", "stacking_weights"]


def predict_trajectories(idata: az.InferenceData, ts: TrajectorySet, n_draws: int = 200, seed: int = 0,
                         base: Params | None = None, solver: str | None = None):  # fmt: skip
    """Posterior predictive of the runs of `ts` under the fit `idata`: a dict with `model`
    (draws, run, obs) model depths, `noisy` (the same plus the fit's error model), `batch` (the
    padded runs) and the draws' parameters. `n_draws` spread over all chains; `base` defaults to
    the fit's fixed parameters."""
    from ._model import DEFAULT_SOLVER

    base = base_from(idata) if base is None else base
    variant, smooth, likelihood = fitted_model(idata)
    batch = make_batch(ts, base)
    draws = posterior_draws(idata, n_draws)
    noise = {k: draws[k] for k in NOISE_NAMES if k in draws}
    solver = solver or DEFAULT_SOLVER
    pred = jax.jit(lambda th: jax.lax.map(lambda x: predict_runs(x, batch, base, variant, smooth, solver=solver), th))(
        draws
    )
    keys = jax.random.split(jax.random.PRNGKey(seed), len(draws["C"]))

    def noisy_one(h, key, sig, tau):
        return trajectory_likelihood(likelihood, h, batch, sig, tau).sample(key)

    tau = noise.get("tau_noise", jnp.ones_like(noise["sigma_model"]))
    noisy = jax.vmap(noisy_one)(pred, keys, noise["sigma_model"], tau)
    return {"model": np.asarray(pred), "noisy": np.asarray(noisy), "batch": batch, "draws": draws, "noise": noise,
            "likelihood": likelihood}  # fmt: skip


def run_scores(pred: dict) -> list[dict]:
    """Per run of a `predict_trajectories` result: `rmse` (m) of the predictive median of the
    model depths against the observations, `in50` and `in90` (shares of observations inside the
    central 50 % and 90 % bands of the noisy predictive), `width90` (mean width of that 90 % band,
    m) and `crps` (mean CRPS of the noisy predictive ensemble, m; `scoringrules.crps_ensemble`)."""
    import scoringrules

    batch = pred["batch"]
    obs, mask = np.asarray(batch.h), np.asarray(batch.mask)
    med = np.median(pred["model"], 0)
    q05, q25, q75, q95 = np.quantile(pred["noisy"], [0.05, 0.25, 0.75, 0.95], axis=0)
    crps = np.asarray(scoringrules.crps_ensemble(obs, np.moveaxis(pred["noisy"], 0, -1)))
    out = []
    for k in range(obs.shape[0]):
        m = mask[k]
        y = obs[k, m]
        out.append({
            "rmse": float(np.sqrt(np.mean((med[k, m] - y) ** 2))),
            "in50": float(np.mean((y >= q25[k, m]) & (y <= q75[k, m]))),
            "in90": float(np.mean((y >= q05[k, m]) & (y <= q95[k, m]))),
            "width90": float(np.mean(q95[k, m] - q05[k, m])),
            "crps": float(np.mean(crps[k, m])),
            "n": int(m.sum()),
        })  # fmt: skip
    return out


def log_predictive_density(pred: dict) -> np.ndarray:
    """log p(run | fit) of every run of a `predict_trajectories` result: the log of the mean over
    posterior draws of the run's whole-trajectory likelihood (under the fit's error model), shape
    (run,). For a run the fit did not see, this is the exact leave-one-run-out predictive density
    up to the Monte Carlo error of the draws."""
    batch = pred["batch"]
    noise = pred["noise"]
    tau = noise.get("tau_noise", jnp.ones_like(noise["sigma_model"]))

    def one(h, sig, t):
        return trajectory_likelihood(pred["likelihood"], jnp.asarray(h), batch, sig, t).log_prob(batch.h)

    ll = np.asarray(jax.vmap(one)(jnp.asarray(pred["model"]), noise["sigma_model"], tau))  # (draws, run)
    return logsumexp(ll, axis=0) - np.log(ll.shape[0])


def stacking_weights(lpd: np.ndarray, iters: int = 2000) -> np.ndarray:
    """Stacking of predictive distributions (Yao et al. 2018): the weights on the simplex that
    maximise sum_runs log sum_k w_k exp(lpd[k, run]), from the exact leave-one-run-out log
    predictive densities `lpd` (model, run). Exponentiated-gradient ascent (a concave problem)."""
    lpd = np.asarray(lpd, float)
    p = np.exp(lpd - lpd.max(0, keepdims=True))  # per run, common scale (cancels in the argmax)
    w = np.full(lpd.shape[0], 1.0 / lpd.shape[0])
    for _ in range(iters):
        mix = w @ p
        grad = (p / mix).mean(1)
        w = w * grad
        w /= w.sum()
    return w
