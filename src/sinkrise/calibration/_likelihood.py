"""Likelihoods of one observed trajectory given the model's depths: independent errors, errors
correlated in time (an Ornstein-Uhlenbeck process), or independent errors about a run whose rate
is its own (a per-run random effect), selected by name (`LIKELIHOODS`).

Why a structured likelihood: the residuals of a DEM run against a smooth EoM are a stroke-scale
wobble and a slow drift, strongly autocorrelated (lag-1 autocorrelation at the 0.05 s sampling of
the lab runs; `docs/dem-prediction.md` gives the figures). Treating 100 such points as independent counts
the same misfit 100 times: the parameters come out overconfident and the per-run predictive
densities (leave-one-run-out, stacking) far too peaked.

`"iid"`:   h_i = m(t_i) + e_i,            e_i ~ N(0, sigma_i^2 + s^2) independent.
`"ou"`:    h_i = m(t_i) + e(t_i) + eps_i,  eps_i ~ N(0, sigma_i^2) independent (the DEM series' own
           per-point sigma) and e an OU process, stationary N(0, s^2), with
           Cov[e(t), e(t')] = s^2 exp(-|t - t'| / tau).

`"rate"`:  h_i = m(e^{b_r} t_i) + e_i,    e_i as in `"iid"`, and b_r = sigma_rate z_r, z_r ~ N(0, 1)
           per run r: run r's dh/dt is the model's times e^{b_r}. The EoM is autonomous
           (dh/dt = F(h)), so scaling it by e^b is the same trajectory at e^b t: the same stop,
           reached sooner or later, one solve per run as before (`rate_scaled`). A run no fit has
           seen gets b ~ N(0, sigma_rate^2): its predictive carries the spread of rates between
           runs that the physics does not explain, and it reduces to `"iid"` as sigma_rate -> 0
           (tested).

`s` is `sigma_model` (m) in all three; `tau` is `tau_noise` (s). As tau -> 0 the OU errors at distinct
times decorrelate and `"ou"` becomes `"iid"` exactly (tested). The OU density is evaluated by
the exact scalar Kalman filter over the observation times (O(n), no n x n matrix); it equals the
dense multivariate normal (tested). Between observations i-1 and i (dt apart) the innovation of
e has variance s^2 (1 - exp(-2 dt / tau)): that is the "innovation scale" the prediction report
quotes, s sqrt(1 - rho^2) at the data's 0.05 s spacing.

Padded observations (`mask` False; only ever at the end of a run) carry no density and do not
move the filter.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpyro.distributions as dist
from numpyro.distributions import constraints
from numpyro.distributions.util import promote_shapes

__all__ = ["LIKELIHOODS", "OUResiduals", "trajectory_likelihood", "tau_prior", "rate_prior", "rate_scaled"]

LIKELIHOODS = ("iid", "ou", "rate")


def tau_prior() -> dist.Distribution:
    """`tau_noise ~ LogNormal(log 0.5, 1.0)` s: positive; from a stroke (0.05-0.5 s at 2-20 Hz) to
    a slow drift over the run (several seconds) within two prior scales."""
    return dist.LogNormal(math.log(0.5), 1.0)


def rate_prior() -> dist.Distribution:
    """`sigma_rate ~ HalfNormal(0.5)` (1, the sd of a run's log-rate): rates within a factor
    e^0.5 = 1.6 of the model's are typical, a factor 2-3 (the misfit of the paper's EoM on the
    fast lab risers, issue 13) two prior scales out."""
    return dist.HalfNormal(0.5)


def rate_scaled(batch, log_rate):
    """`batch` (a `Batch`) with every run's times scaled by e^{log_rate} (shape (run,) or
    broadcastable): the model's depths at those times are the trajectory of a run whose dh/dt is
    e^{log_rate} times the model's (`"rate"` likelihood)."""
    return batch._replace(t=batch.t * jnp.exp(jnp.asarray(log_rate))[..., None])


class OUResiduals(dist.Distribution):
    """Depths of one run, `loc` (the model) plus an OU error of stationary sd `scale` (m) and
    correlation time `tau` (s) plus independent per-point noise `obs_sd` (m), observed at times
    `t` (s, non-decreasing). Event shape (n_obs,); batch shape from broadcasting `loc[..., 0]`
    with the others. `mask` (bool, like `loc`; kept as `obs_mask`, since `Distribution.mask` is a
    method numpyro's handlers call) drops padded points."""

    arg_constraints = {"loc": constraints.real_vector, "obs_sd": constraints.independent(constraints.nonnegative, 1),
                       "scale": constraints.positive, "tau": constraints.positive}  # fmt: skip
    support = constraints.real_vector
    reparametrized_params = ["loc", "scale", "tau"]

    def __init__(self, loc, obs_sd, scale, tau, t, mask=None, *, validate_args=None):
        mask = jnp.ones(jnp.shape(loc), bool) if mask is None else mask
        scale, tau = jnp.asarray(scale), jnp.asarray(tau)
        self.loc, self.obs_sd, self.t, self.obs_mask = jnp.broadcast_arrays(loc, obs_sd, t, mask)
        batch_shape = jax.lax.broadcast_shapes(jnp.shape(self.loc)[:-1], jnp.shape(scale), jnp.shape(tau))
        self.scale, self.tau = promote_shapes(scale, tau, shape=batch_shape)
        self.scale = jnp.broadcast_to(self.scale, batch_shape)
        self.tau = jnp.broadcast_to(self.tau, batch_shape)
        super().__init__(batch_shape=batch_shape, event_shape=jnp.shape(self.loc)[-1:], validate_args=validate_args)

    def _steps(self):
        """Per observation (leading axis = observation): rho_i = exp(-dt_i / tau) and the OU
        innovation variance q_i = s^2 (1 - rho_i^2); the first point starts from the stationary law."""
        shape = self.batch_shape + self.event_shape
        t = jnp.broadcast_to(self.t, shape)
        dt = jnp.diff(t, axis=-1)
        first = jnp.arange(shape[-1]) == 0
        x = jnp.concatenate([jnp.zeros(self.batch_shape + (1,)), dt], axis=-1) / self.tau[..., None]
        s2 = self.scale[..., None] ** 2
        rho = jnp.where(first, 0.0, jnp.exp(-x))  # the first point: the stationary law (rho 0, q s^2)
        q = jnp.where(first, s2, s2 * -jnp.expm1(-2.0 * x))

        def front(a):
            return jnp.moveaxis(jnp.broadcast_to(a, shape), -1, 0)

        return front(rho), front(q), front(self.obs_sd), front(self.obs_mask)

    def log_prob(self, value):
        rho, q, sd, mask = self._steps()
        r = jnp.moveaxis(jnp.broadcast_to(value - self.loc, self.batch_shape + self.event_shape), -1, 0)

        def step(carry, xs):
            mean, var, ll = carry
            rho_i, q_i, sd_i, m_i, r_i = xs
            m_p = rho_i * mean
            v_p = rho_i**2 * var + q_i
            S = jnp.maximum(v_p + sd_i**2, 1e-300)
            innov = r_i - m_p
            ll_i = -0.5 * (math.log(2.0 * math.pi) + jnp.log(S) + innov**2 / S)
            gain = v_p / S
            return (
                jnp.where(m_i, m_p + gain * innov, mean),
                jnp.where(m_i, v_p * sd_i**2 / S, var),
                ll + jnp.where(m_i, ll_i, 0.0),
            ), None

        zeros = jnp.zeros(self.batch_shape)
        (_, _, ll), _ = jax.lax.scan(step, (zeros, zeros, zeros), (rho, q, sd, mask, r))
        return ll

    def sample(self, key, sample_shape=()):
        rho, q, sd, _ = self._steps()
        shape = sample_shape + self.batch_shape + self.event_shape
        k_e, k_eps = jax.random.split(key)
        z = jnp.moveaxis(jax.random.normal(k_e, shape), -1, 0)

        def step(e, xs):
            rho_i, q_i, z_i = xs
            e = rho_i * e + jnp.sqrt(q_i) * z_i
            return e, e

        _, e = jax.lax.scan(step, jnp.zeros(shape[:-1]), (rho, q, z))
        eps = jnp.moveaxis(sd, 0, -1) * jax.random.normal(k_eps, shape)
        return self.loc + jnp.moveaxis(e, 0, -1) + eps

    @property
    def mean(self):
        return jnp.broadcast_to(self.loc, self.batch_shape + self.event_shape)


def trajectory_likelihood(name: str, h_pred, batch, sigma_model, tau_noise=None) -> dist.Distribution:
    """The per-run distribution of the observed depths (event shape (n_obs,), batch = runs)."""
    if name in ("iid", "rate"):  # "rate": the run's own rate is in h_pred (`rate_scaled`)
        sd = jnp.sqrt(batch.sigma**2 + sigma_model**2)
        return dist.Normal(h_pred, sd).mask(batch.mask).to_event(1)
    if name == "ou":
        return OUResiduals(h_pred, batch.sigma, sigma_model, tau_noise, batch.t, batch.mask)
    raise ValueError(f"`likelihood` must be one of {LIKELIHOODS}, got {name!r}")
