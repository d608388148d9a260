"""The numpyro model: priors on the calibrated parameters and the trajectory likelihood.

Calibrated (the paper's five plus noise): C, the v_c(h) parameters (v_inf, vc_length), C_sink,
alpha and beta, and `sigma_model`, a model-discrepancy/noise scale added in quadrature to any
per-point sigma the data carry. Each run keeps its own A, f, h0, R, rho_m (and H when given).

Priors: `sinkrise.calibration._priors` (the physical parameters and each mechanism's own).

Trajectories that reach the surface or bottom are held there by the EoM solver, and observed
depths stop at the boundary, so no unphysical continuation is fitted.

Sampling coordinates. The trajectories see C and alpha almost only through the rise stiffness
C_rise = C sin 2 alpha (Eqs. RiseHA, RiseHBC), and C_sink, C and beta through the two terms of the
sinking depth (Eq. Hsink: Delta h_sink = C_sink [beta m v^2 / 2 - C h A (...)] / h), that is
through C_kin = C_sink beta and C_work = C_sink C. With C_rise, C_kin and C_work fixed, alpha can
still move (C ~ 1 / sin 2 alpha, C_sink ~ sin 2 alpha, beta ~ 1 / sin 2 alpha): alpha is identified
by its prior only, and in (C, alpha, C_sink, beta) the posterior is a set of thin curved ridges
(Laplace correlations -1.000 and -0.998 on 5 synthetic runs; in (log C_rise, logit alpha, log
C_kin, beta) beta still bends with alpha, and NUTS reached a bulk ESS of 75 in 1200 draws).
`sample_theta` therefore samples log C_rise, log C_work, logit kappa with

    kappa = C_kin C_rise / C_work = beta sin 2 alpha    (in (0, 1), since beta < 1 and alpha <= pi/4),

which for small kappa is log C_kin up to a constant and carries the bound beta < 1 smoothly, and a
coordinate w_alpha for alpha given them: beta < 1 holds exactly for sin 2 alpha > kappa, so alpha's
range is (alpha_lo, pi/4] with alpha_lo = max(pi/6, asin(kappa) / 2), and

    alpha = alpha_lo + (pi/4 - alpha_lo) sigmoid(w_alpha).

C, C_sink, alpha and beta are deterministic sites. The map from (log C, log C_sink, log beta,
alpha) to (log C_rise, log C_work, logit kappa, w_alpha) is block-triangular with Jacobian
determinant 1 / [(1 - kappa) d alpha / d w_alpha], so a `factor` carrying the documented priors
(as densities of log C, log C_sink, log beta and alpha) times that factor makes this a change of
coordinates only: the posterior over the physical parameters is exactly the one defined by the
priors above (tested against `priors()` with a KS test). There is no wall anywhere in these
coordinates. History: sampling alpha itself with log C_kin put a rejection wall at beta = 1 in
alpha's direction, and simulation-based calibration showed truths with beta near 1 outside the
posterior draws (beta and C_sink ranks piled at the ends); sampling logit beta + log C_sink
removed the wall but tied alpha to C_kin again (ESS of alpha 320 of 2000 draws, R-hat 1.02 on the
5 synthetic runs); w_alpha with log C_kin left a wall at kappa = 1 in the identified coordinates.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist

from .._options import SolverOptions
from .._params import Params, SaturatingVc
from .._registry import MODELS, resolve_model
from .._trajectory import trajectory
from ..data import TrajectorySet
from ._likelihood import LIKELIHOODS, rate_prior, rate_scaled, tau_prior, trajectory_likelihood
from ._priors import priors, sample_mechanisms

__all__ = [
    "FIT_PARAMS",
    "VAR_NAMES",
    "NOISE_NAMES",
    "RUN_EFFECTS",
    "MODEL_PARAMS",
    "REPORTED",
    "LIKELIHOODS",
    "Batch",
    "make_batch",
    "sample_theta",
    "sampling_values",
    "params_from",
    "predict_runs",
    "model",
]

FIT_PARAMS = ("C", "v_inf", "vc_length", "C_sink", "alpha", "beta")
VAR_NAMES = [*FIT_PARAMS, "sigma_model"]  # every sampled quantity a fit reports
NOISE_NAMES = ("sigma_model", "tau_noise", "sigma_rate")  # the error model's (tau_noise: `"ou"`, sigma_rate: `"rate"`)
RUN_EFFECTS = ("log_rate",)  # per-run sites (dim `run`): each run's log-rate under `"rate"`
# the built-in models' own parameters (their mechanisms'), sampled where the fitted model has them
MODEL_PARAMS = tuple(dict.fromkeys(k for m in MODELS.values() for k in (*m.own_fields(), *m.sites())))
REPORTED = [
    *FIT_PARAMS,
    *MODEL_PARAMS,
    *NOISE_NAMES,
    *RUN_EFFECTS,
]  # what tables and diagnostics show, where the fit has it
# Base densities of the sampling coordinates (any proper density works: it is divided out again);
# their medians (C = 1770 N/m, C_sink = 1e-4 s^2/kg, beta = 0.3) start the MAP fit.
_LOG_C_RISE = (math.log(1770.0 * math.sin(2 * 0.65)), 0.6)
_LOG_C_WORK = (math.log(1e-4 * 1770.0), 1.2)
_LOGIT_KAPPA = (math.log(0.29 / 0.71), 1.5)  # kappa = beta sin 2 alpha = 0.3 sin 1.3
_W_ALPHA = (0.0, 1.6)
_U_KIN = (math.log(0.3 / 0.7) + math.log(1e-4), 1.5)


class Batch(NamedTuple):
    """Runs padded to a common number of observations (arrays, leading axis = run)."""

    A: jax.Array
    f: jax.Array
    h0: jax.Array
    R: jax.Array
    rho_m: jax.Array
    H: jax.Array
    t: jax.Array
    h: jax.Array
    sigma: jax.Array
    mask: jax.Array


def make_batch(ts: TrajectorySet, base: Params | None = None, pad_to: int | None = None) -> Batch:
    """Pad the runs of `ts` to one array batch of `pad_to` observations per run (default: the
    longest run's; a common `pad_to` lets fits of different subsets share compiled programs).
    Missing H takes `base.H`; missing sigma is 0."""
    base = Params.paper() if base is None else base
    n = max(len(r.t) for r in ts.runs)
    if pad_to is not None:
        if pad_to < n:
            raise ValueError(f"`pad_to` must be at least the longest run's {n} observations, got {pad_to}")
        n = int(pad_to)

    def pad(x, fill):
        x = np.asarray(x, float)
        return np.concatenate([x, np.full(n - len(x), fill if fill is not None else x[-1])])

    cols = {k: [] for k in Batch._fields}
    for r in ts.runs:
        cols["A"].append(r.A)
        cols["f"].append(r.f)
        cols["h0"].append(r.h0)
        cols["R"].append(r.R)
        cols["rho_m"].append(r.rho_m)
        cols["H"].append(r.H if math.isfinite(r.H) else float(base.H))
        cols["t"].append(pad(r.t, None))  # repeated last time: save times stay non-decreasing
        cols["h"].append(pad(r.h, None))
        cols["sigma"].append(pad(np.zeros(len(r.t)) if r.sigma is None else r.sigma, 0.0))
        cols["mask"].append(np.arange(n) < len(r.t))
    return Batch(**{k: jnp.asarray(np.array(v)) for k, v in cols.items()})


def params_from(theta: dict, base: Params) -> Params:
    """`base` with the calibrated fields replaced by `theta` (a dict keyed by FIT_PARAMS)."""
    return Params(
        R=base.R, rho_m=base.rho_m, rho_b=base.rho_b, H=base.H, g=base.g, C=theta["C"], C_sink=theta["C_sink"],
        alpha=theta["alpha"], beta=theta["beta"], eta=base.eta,
        vc=SaturatingVc(v_inf=theta["v_inf"], length=theta["vc_length"]),
    )  # fmt: skip


# The likelihood's solver settings (`SolverOptions` fields) for each solver, shared with the
# diagnostics that re-solve its runs. Why these values (the measurements: benchmarks/log.md):
# - diffrax at rtol 1e-10, atol 1e-12: at looser tolerances the error of a run that crosses the
#   smoothed A/B switch changes with the step sequence, so the log density is rough at the scale of
#   the posterior and NUTS adapts tiny steps; at these it is smooth. diffrax stays the integrator of
#   record (`simulate`'s default, and the reference the tests hold the quadrature to).
# - the quadrature (the default): with the soft A/B switch (`sinkrise.DEFAULT_SWITCH`) its depths
#   are far within the data's noise of a tight diffrax solve, and its gradient is several times
#   cheaper, with the same posterior.
# - 32 panels laid over the save times' window (`window`): the fewest that keep the depth error far
#   below the data's noise at the fits' posterior draws; 16 were not accurate enough.
# - `adjoint: False`: the gradient of the discretised value, the one NUTS's acceptance step
#   evaluates (the exact sensitivities of t(h) differ from it where the value jumps).
# - no Newton step (`n_newton: 0`): it costs as much per gradient as the panels it saves.
SOLVER_SETTINGS = {
    "diffrax": {"solver": "diffrax", "rtol": 1e-10, "atol": 1e-12, "max_steps": 512, "n_grid": 48},
    "quadrature": {
        "solver": "quadrature",
        "n_grid": 48,
        "n_nodes": 32,
        "n_newton": 0,
        "adjoint": False,
        "window": True,
    },
}
DEFAULT_SOLVER = "quadrature"


def predict_runs(theta: dict, batch: Batch, base: Params, variant: str, smooth, n_grid: int | None = None,
                 solver: str = DEFAULT_SOLVER, solver_options: dict | None = None):  # fmt: skip
    """Model depths at every (padded) observation time of every run, shape (n_runs, n_obs), with the
    likelihood's `solver` (`SOLVER_SETTINGS`; `n_grid` overrides its equilibrium scan and
    `solver_options` any other of `trajectory`'s keywords, e.g. a tighter rtol for a reference).
    `variant` is a model name or `Model`; its own parameters are taken from `theta` where it has
    them."""
    p = params_from(theta, base)
    variant = resolve_model(variant).with_values(theta)
    opts = SolverOptions.of(None, **SOLVER_SETTINGS[solver], **(solver_options or {}))
    if n_grid is not None:
        opts = SolverOptions.of(opts, n_grid=n_grid)

    return _run_depths(batch.A, batch.f, batch.h0, batch.R, batch.rho_m, batch.H, batch.t, p, variant, smooth, opts)


@eqx.filter_jit
def _run_depths(A, f, h0, R, rho_m, H, t, p, variant, smooth, opts: SolverOptions):
    """The runs' depths, one vmapped solve. Jitted on its own so that its trace, and JAX's
    transformations of it (gradient, batching over draws), are made once per process and shapes,
    and every program that calls it reuses them: the MAP's gradient, NUTS's, the log-likelihood
    and the predictive (tracing the runs' solve once per fit, not once per program: benchmarks/log.md)."""

    def one(A, f, h0, R, rho_m, H, t):
        pr = Params(R=R, rho_m=rho_m, rho_b=p.rho_b, H=H, g=p.g, C=p.C, C_sink=p.C_sink, alpha=p.alpha,
                    beta=p.beta, eta=p.eta, vc=p.vc)  # fmt: skip
        tr = trajectory(A, f, h0, pr, variant, smooth, save_times=t, options=opts)
        return tr.h

    return jax.vmap(one)(A, f, h0, R, rho_m, H, t)


def _alpha_lo(kappa):
    """Lower end of alpha's range given kappa = beta sin 2 alpha (beta < 1 needs sin 2 alpha > kappa)."""
    return jnp.maximum(math.pi / 6, 0.5 * jnp.arcsin(kappa))


def sample_theta(direct_C: bool = False) -> dict:
    """Sample the calibrated parameters under `priors()` in the sampling coordinates of the module
    docstring; returns a dict keyed by FIT_PARAMS (C, C_sink, alpha and beta are deterministic).

    `direct_C=True` samples C itself (site `C`) and alpha (site `alpha`) instead of log C_rise and
    w_alpha: for data that constrain C directly (a stated value of C, as in the paper's claims),
    where fixing C turns (log C_rise, alpha) into a curved ridge. Then beta = C_kin C / C_work does
    not depend on alpha, and C_sink and beta are reached through log C_work and u_kin = logit beta
    + log C_sink (a smooth bound at beta = 1)."""
    pri = priors()
    v_inf = numpyro.sample("v_inf", pri["v_inf"])
    vc_length = numpyro.sample("vc_length", pri["vc_length"])
    q_work = dist.Normal(*_LOG_C_WORK)
    log_c_work = numpyro.sample("log_C_work", q_work)
    if direct_C:
        alpha = numpyro.sample("alpha", pri["alpha"])
        C = numpyro.sample("C", pri["C"])
        log_c = jnp.log(C)
        q_kin = dist.Normal(*_U_KIN)
        u_kin = numpyro.sample("u_kin", q_kin)
        log_c_sink = log_c_work - log_c
        logit_beta = u_kin - log_c_sink
        # density of logit beta = p_beta(beta) beta (1 - beta), in logs without cancellation
        log_beta, log_1m_beta = -jax.nn.softplus(-logit_beta), -jax.nn.softplus(logit_beta)
        beta = jax.nn.sigmoid(logit_beta)
        valid = (beta > 0.0) & (beta < 1.0)  # false only where the sigmoid rounds to 0 or 1
        log_w = log_1m_beta - q_kin.log_prob(u_kin)  # log target minus log base density
    else:
        q_rise, q_kappa, q_alpha = dist.Normal(*_LOG_C_RISE), dist.Normal(*_LOGIT_KAPPA), dist.Normal(*_W_ALPHA)
        log_c_rise = numpyro.sample("log_C_rise", q_rise)
        t = numpyro.sample("logit_kappa", q_kappa)
        w = numpyro.sample("w_alpha", q_alpha)
        # kappa = C_kin C_rise / C_work = beta sin 2 alpha in (0, 1): beta < 1 needs sin 2 alpha > kappa
        kappa = jax.nn.sigmoid(t)
        log_c_kin = -jax.nn.softplus(-t) + log_c_work - log_c_rise
        valid = kappa < 1.0  # false only where the sigmoid rounds to 1
        alpha_lo = _alpha_lo(jnp.where(valid, kappa, 0.5))  # double-where
        span = math.pi / 4 - alpha_lo
        alpha = numpyro.deterministic("alpha", alpha_lo + span * jax.nn.sigmoid(w))
        log_c = log_c_rise - jnp.log(jnp.sin(2.0 * alpha))
        C = numpyro.deterministic("C", jnp.exp(log_c))
        log_c_sink = log_c_work - log_c
        log_beta = log_c_kin - log_c_sink
        beta = jnp.exp(log_beta)
        valid &= beta < 1.0  # up to rounding, true by construction
        # Jacobian: d alpha / d w times d log C_kin / d logit kappa = 1 - kappa; alpha's uniform density
        log_jac = jnp.log(span) - jax.nn.softplus(-w) - jax.nn.softplus(w) - jax.nn.softplus(t)
        log_w = pri["C"].log_prob(C) + log_c - q_rise.log_prob(log_c_rise)
        log_w = log_w + log_jac - math.log(math.pi / 12) - q_kappa.log_prob(t) - q_alpha.log_prob(w)
    C_sink = numpyro.deterministic("C_sink", jnp.exp(log_c_sink))
    beta = numpyro.deterministic("beta", beta)
    log_p_beta = jnp.where(valid, pri["beta"].log_prob(jnp.where(valid, beta, 0.5)), -jnp.inf)  # double-where
    log_w = log_w + pri["C_sink"].log_prob(C_sink) + log_c_sink - q_work.log_prob(log_c_work)
    log_w = log_w + log_p_beta + log_beta
    numpyro.factor("prior_C_C_sink", log_w)
    theta = {"C": C, "v_inf": v_inf, "vc_length": vc_length, "C_sink": C_sink, "alpha": alpha, "beta": beta}
    return _guard(theta)


_SAFE = {"C": 1770.0, "v_inf": 4.3, "vc_length": 0.236, "C_sink": 1e-4, "alpha": 0.65, "beta": 0.5}


def _guard(theta: dict) -> dict:
    """A leapfrog step far into a tail can overflow a parameter (exp -> inf, sigmoid -> 0 or 1);
    the solver's event root-finder would then raise instead of returning NaN. Outside the
    support, every parameter is replaced by a harmless value (double-`where`: no NaN reaches the
    gradient) and a -inf factor rejects the point, which NUTS treats as a divergence."""
    ok = jnp.isfinite(theta["beta"]) & (theta["beta"] > 0) & (theta["beta"] < 1)
    ok &= (theta["alpha"] >= math.pi / 6) & (theta["alpha"] <= math.pi / 4)
    for k in ("C", "v_inf", "vc_length", "C_sink"):
        ok &= jnp.isfinite(theta[k]) & (theta[k] > 0)
    numpyro.factor("support", jnp.where(ok, 0.0, -jnp.inf))
    return {k: jnp.where(ok, v, _SAFE[k]) for k, v in theta.items()}


def sampling_values(theta: dict, direct_C: bool = False) -> dict:
    """The sample-site values of `sample_theta(direct_C)` for physical parameters `theta` (keyed
    by FIT_PARAMS, plus any other site such as `sigma_model`, passed through): for substituting
    known parameters into the model."""
    out = {k: v for k, v in theta.items() if k not in FIT_PARAMS or k in ("v_inf", "vc_length")}
    out["log_C_work"] = jnp.log(theta["C_sink"] * theta["C"])
    if direct_C:
        out["alpha"], out["C"] = theta["alpha"], theta["C"]
        out["u_kin"] = jnp.log(theta["beta"] / (1.0 - theta["beta"])) + jnp.log(theta["C_sink"])
        return out
    alpha = jnp.asarray(theta["alpha"])
    out["log_C_rise"] = jnp.log(theta["C"] * jnp.sin(2.0 * alpha))
    kappa = theta["beta"] * jnp.sin(2.0 * alpha)
    out["logit_kappa"] = jnp.log(kappa / (1.0 - kappa))
    alpha_lo = _alpha_lo(kappa)
    x = (alpha - alpha_lo) / (math.pi / 4 - alpha_lo)
    out["w_alpha"] = jnp.log(x / (1.0 - x))
    return out


def model(batch: Batch, base: Params, variant: str = "derived", smooth=0.02, observed: bool = True,
          solver: str = DEFAULT_SOLVER, likelihood: str = "iid"):  # fmt: skip
    """numpyro model. `observed=False` draws the depths (prior/posterior predictive); `solver`
    names the trajectory solver of the likelihood (`SOLVER_SETTINGS`); `likelihood` its error
    model (`"iid"`, `"ou"` or `"rate"`, `sinkrise.calibration._likelihood`; `"ou"` adds the site
    `tau_noise`, the errors' correlation time in s, with prior `tau_prior()`; `"rate"` adds
    `sigma_rate` (prior `rate_prior()`) and per run `rate_z` ~ N(0, 1), non-centred, with the
    run's log-rate `log_rate` = sigma_rate rate_z as a deterministic site)."""
    pri = priors()
    theta = sample_theta()
    physics = resolve_model(variant)
    theta |= sample_mechanisms(physics)
    sigma_model = numpyro.sample("sigma_model", pri["sigma_model"])
    tau_noise = numpyro.sample("tau_noise", tau_prior()) if likelihood == "ou" else None
    solved = batch
    if likelihood == "rate":
        sigma_rate = numpyro.sample("sigma_rate", rate_prior())
        with numpyro.plate("run", batch.A.shape[0]):
            z = numpyro.sample("rate_z", dist.Normal(0.0, 1.0))
        solved = rate_scaled(batch, numpyro.deterministic("log_rate", sigma_rate * z))
    h_pred = predict_runs(theta, solved, base, variant, smooth, solver=solver)
    lik = trajectory_likelihood(likelihood, h_pred, batch, sigma_model, tau_noise)
    with numpyro.plate("run", batch.A.shape[0]):
        numpyro.sample("h", lik, obs=batch.h if observed else None)
