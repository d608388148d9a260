"""Predicting runs from a fit: posterior predictive draws of whole trajectories (noise from the
fit's own likelihood, so the `"ou"` fits draw correlated errors and the `"rate"` fits a rate of
each predicted run's own), per-run scores of a prediction
(RMSE of the predictive median, shares inside the 50 % and 90 % bands, the 90 % band's mean width,
CRPS from `scoringrules`), and the log predictive density of each run (for exact leave-one-run-out
and stacking), with PSIS-LOO of the fitted runs beside it (`psis_loo_by_run`: usable only where its
Pareto k allows).

The runs predicted need not be the fitted ones: `predict_trajectories(idata, ts)` solves the
fitted model at the runs of `ts` (each with its own A, f, h0, R, rho_m, H)."""

from __future__ import annotations

import math
import warnings

import arviz as az
import jax
import jax.numpy as jnp
import numpy as np
import xarray as xr
from scipy.special import logsumexp

from .._compile_cache import filter_jit_fast_compile
from .._params import Params
from ..data import TrajectorySet
from ._likelihood import rate_scaled, trajectory_likelihood
from ._meta import base_from, fitted_model
from ._model import NOISE_NAMES, make_batch, predict_runs
from ._ppc import posterior_draws

__all__ = [
    "predict_trajectories",
    "run_scores",
    "log_predictive_density",
    "run_log_likelihood",
    "psis_loo_by_run",
    "stacking_weights",
]


def predict_trajectories(idata: az.InferenceData, ts: TrajectorySet, n_draws: int = 200, seed: int = 0,
                         base: Params | None = None, solver: str | None = None, rates: str = "new"):  # fmt: skip
    """Posterior predictive of the runs of `ts` under the fit `idata`: a dict with `model`
    (draws, run, obs) model depths, `noisy` (the same plus the fit's error model), `batch` (the
    padded runs) and the draws' parameters. `n_draws` spread over all chains; `base` defaults to
    the fit's fixed parameters. Under the `"rate"` likelihood each (draw, run) gets its own
    log-rate (`log_rate`, in `model` already): `rates="new"` draws it from N(0, sigma_rate^2), a
    run the fit has not seen; `rates="fitted"` takes the fit's posterior log-rate of the run of
    the same id (every run of `ts` must be one the fit saw)."""
    from ._model import DEFAULT_SOLVER

    if rates not in ("new", "fitted"):
        raise ValueError(f"`rates` must be 'new' or 'fitted', got {rates!r}")
    base = base_from(idata) if base is None else base
    variant, smooth, likelihood = fitted_model(idata)
    batch = make_batch(ts, base)
    draws = posterior_draws(idata, n_draws)
    noise = {k: draws[k] for k in NOISE_NAMES if k in draws}
    solver = solver or DEFAULT_SOLVER
    n = len(draws["C"])
    k_noise, k_rate = jax.random.split(jax.random.PRNGKey(seed))
    log_rate = jnp.zeros((n, batch.A.shape[0]))
    if "sigma_rate" in noise and rates == "new":
        log_rate = noise["sigma_rate"][:, None] * jax.random.normal(k_rate, log_rate.shape)
    elif "sigma_rate" in noise:
        fitted = draws["log_rate"]  # (draw, fitted run)
        ids = [str(r) for r in idata.posterior["run"].values]
        unknown = [r.run_id for r in ts.runs if r.run_id not in ids]
        if unknown:
            raise ValueError(f"rates='fitted': runs {unknown} are not among the fit's runs {ids}")
        log_rate = fitted[:, np.array([ids.index(r.run_id) for r in ts.runs])]
    form = (base, variant, smooth, solver)
    pred = _depths(draws, log_rate, batch, *form)
    keys = jax.random.split(k_noise, n)

    def noisy_one(h, key, sig, tau):
        return trajectory_likelihood(likelihood, h, batch, sig, tau).sample(key)

    tau = noise.get("tau_noise", jnp.ones_like(noise["sigma_model"]))
    noisy = jax.vmap(noisy_one)(pred, keys, noise["sigma_model"], tau)
    return {"model": np.asarray(pred), "noisy": np.asarray(noisy), "batch": batch, "draws": draws, "noise": noise,
            "likelihood": likelihood, "log_rate": np.asarray(log_rate), "form": form}  # fmt: skip


@filter_jit_fast_compile  # runs once per prediction
def _depths(draws, log_rate, batch, base, variant, smooth, solver):
    """The runs' model depths (draw, run, obs) at each draw's parameters and per-run log-rates.
    Jitted once per shapes and model form (every leave-one-run-out prediction reuses it)."""
    return jax.lax.map(lambda x: _solve(x[0], x[1], batch, base, variant, smooth, solver), (draws, log_rate))


def _solve(theta, log_rate, batch, base, variant, smooth, solver):
    """One draw's model depths (run, obs), run r solved at e^{log_rate[r]} t."""
    return predict_runs(theta, rate_scaled(batch, log_rate), base, variant, smooth, solver=solver)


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


def log_predictive_density(pred: dict, n_rate: int = 241, n_peak: int = 161) -> np.ndarray:
    """log p(run | fit) of every run of a `predict_trajectories` result: the log of the mean over
    posterior draws of the run's whole-trajectory likelihood (under the fit's error model), shape
    (run,). For a run the fit did not see, this is the exact leave-one-run-out predictive density
    up to the Monte Carlo error of the draws.

    Under the `"rate"` likelihood the run's log-rate b = sigma_rate z, z ~ N(0, 1), is integrated
    out per draw, not sampled: p(run | theta) = int p(run | theta, sigma_rate z) phi(z) dz. A
    trajectory pins its rate far more tightly than the prior spreads it (a peak of width ~0.01 in
    z for 2 mm noise at sigma_rate 0.3), so one sampled b per draw would leave the estimate to the
    few draws that land near the peak, and a fixed grid fine enough for every peak would cost
    thousands of solves. Per draw and run: `n_rate` points on [-6, 6] find the peak of the log
    integrand (smooth, where its exponential is not), three Newton steps (autodiff gradient,
    curvature by central differences of it) place it, and `n_peak` more points within 10 of its
    widths of it join the grid; the trapezoid rule on the union (within 1e-4 of a direct sum on
    4001 points, tested)."""
    ll = run_log_likelihood(pred, n_rate=n_rate, n_peak=n_peak)
    return logsumexp(ll, axis=0) - np.log(ll.shape[0])


def run_log_likelihood(pred: dict, n_rate: int = 241, n_peak: int = 161) -> np.ndarray:
    """log p(run | draw) of every run of a `predict_trajectories` result under each posterior draw,
    shape (draw, run): the whole trajectory's likelihood under the fit's error model (`"rate"`:
    with the run's rate integrated out, as in `log_predictive_density`)."""
    batch = pred["batch"]
    noise = pred["noise"]
    tau = noise.get("tau_noise", jnp.ones_like(noise["sigma_model"]))

    def one(h, sig, t):
        return trajectory_likelihood(pred["likelihood"], jnp.asarray(h), batch, sig, t).log_prob(batch.h)

    if pred["likelihood"] == "rate":  # the rate integrated out per draw
        ll = _rate_lpd(pred["draws"], noise["sigma_model"], noise["sigma_rate"], batch, *pred["form"], n_rate, n_peak)
    else:
        ll = jax.vmap(one)(jnp.asarray(pred["model"]), noise["sigma_model"], tau)
    return np.asarray(ll)


def psis_loo_by_run(log_lik: np.ndarray, chains: int = 1) -> dict:
    """PSIS-LOO with one run per observation (arviz's `loo`, Vehtari et al. 2017) from the fit to
    all runs: `log_lik` (draw, run) as `run_log_likelihood` gives it for the fitted runs, its draws
    in `chains` equal consecutive blocks (for arviz's relative efficiency). Returns `lpd` (run,),
    the PSIS estimates of the leave-one-run-out log predictive densities; `k` (run,), their Pareto
    shape estimates; `good_k`, arviz's threshold for a reliable estimate at this many draws
    (min(1 - 1 / log10 S, 0.7)); and `elpd`, their sum. Where k > good_k the estimate is not to
    be used (an exact refit without the run is). `good_k` falls back to that formula on an
    arviz older than its `good_k` (the pin allows 0.18)."""
    ll = np.asarray(log_lik, float)
    if ll.ndim != 2 or ll.shape[0] % chains:
        raise ValueError(f"`log_lik` must be (draw, run) with draws divisible by chains={chains}; got {ll.shape}")
    ll = ll.reshape(chains, ll.shape[0] // chains, ll.shape[1])
    data = az.InferenceData(posterior=xr.Dataset({"_": (("chain", "draw"), np.zeros(ll.shape[:2]))}),
                            log_likelihood=xr.Dataset({"h": (("chain", "draw", "run"), ll)}))  # fmt: skip
    with warnings.catch_warnings():  # the k > good_k warning: the caller reads `k` and decides
        warnings.simplefilter("ignore", UserWarning)
        res = az.loo(data, pointwise=True)
    S = ll.shape[0] * ll.shape[1]
    good = float(getattr(res, "good_k", min(1 - 1 / np.log10(S), 0.7)))
    return {"lpd": np.asarray(res.loo_i.values, float), "k": np.asarray(res.pareto_k.values, float),
            "good_k": good, "elpd": float(res.elpd_loo)}  # fmt: skip


@filter_jit_fast_compile  # runs once per prediction
def _rate_lpd(draws, sigma_model, sigma_rate, batch, base, variant, smooth, solver, n_rate, n_peak):
    """Per draw and run, log int p(run | theta, sigma_rate z) phi(z) dz (`log_predictive_density`),
    shape (draw, run). Every run's z enters only its own trajectory, so all runs are solved
    together, each at its own point; the Newton steps are one loop around one gradient."""
    n_runs = batch.A.shape[0]
    eps = 1e-4

    def per_draw(args):
        theta, sig, s_rate = args

        def f(z):  # (run,) -> (run,) log integrand
            h = _solve(theta, s_rate * z, batch, base, variant, smooth, solver)
            return trajectory_likelihood("rate", h, batch, sig).log_prob(batch.h) - 0.5 * z**2

        grad = jax.grad(lambda z: jnp.sum(f(z)))  # separable: run r's gradient is its own

        def slope_and_curvature(z):  # central differences of the gradient; >= the prior's own curvature
            g = jax.vmap(grad)(jnp.stack([z, z + eps, z - eps]))
            return g[0], jnp.maximum(-(g[1] - g[2]) / (2 * eps), 1.0)

        def newton(_, z):  # kept within the coarse grid's span
            g, c = slope_and_curvature(z)
            return jnp.clip(z + g / c, -6.0, 6.0)

        coarse = jnp.broadcast_to(jnp.linspace(-6.0, 6.0, n_rate)[:, None], (n_rate, n_runs))
        lf_coarse = jax.vmap(f)(coarse)
        z = jax.lax.fori_loop(0, 3, newton, coarse[jnp.argmax(lf_coarse, axis=0), jnp.arange(n_runs)])
        half = 10.0 / jnp.sqrt(slope_and_curvature(z)[1])
        peak = jnp.clip(z + half * jnp.linspace(-1.0, 1.0, n_peak)[:, None], -6.0, 6.0)
        zs = jnp.concatenate([coarse, peak])
        lf = jnp.concatenate([lf_coarse, jax.vmap(f)(peak)])
        order = jnp.argsort(zs, axis=0)
        zs, lf = jnp.take_along_axis(zs, order, 0), jnp.take_along_axis(lf, order, 0)
        mid = jnp.logaddexp(lf[1:], lf[:-1]) - jnp.log(2.0)  # the trapezoid rule, in logs
        log_dz = jnp.log(jnp.maximum(jnp.diff(zs, axis=0), 1e-300))
        return jax.nn.logsumexp(mid + log_dz, axis=0) - 0.5 * math.log(2 * math.pi)

    return jax.lax.map(per_draw, (draws, sigma_model, sigma_rate))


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
