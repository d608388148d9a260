"""Priors of the calibrated parameters: the paper's physical parameters (`priors`) and each
mechanism's own (`MECHANISM_PRIORS`, keyed by the mechanism's class; `register_prior` adds one).

Physical parameters (each physically bounded; the reason for each):

- `C ~ LogNormal(log 1770, 0.5)` N/m: positive; centred on the paper's fit, a factor ~1.6 wide
  because the bed, friction and AO differ between set-ups.
- `v_inf ~ LogNormal(log 4.3, 0.3)` m/s, `vc_length ~ LogNormal(log 0.236, 0.5)` m: positive
  (v_c > 0 and monotone rising to a plateau); centred on the values that reproduce the paper's
  3.1 m/s at 0.3 m and ~4.2 m/s plateau.
- `C_sink ~ LogNormal(log 1e-4, 1.0)` s^2/kg: positive; the paper only says "~ 1e-4", so an order
  of magnitude either way.
- `alpha ~ Uniform(pi/6, pi/4)` rad: the paper's argument (alpha <= pi/4 by construction, > pi/6
  from earlier work), nothing more.
- `beta ~ Beta(2, 2)`: a fraction in (0, 1); the paper's 1/4 is an equipartition guess.
- `sigma_model ~ HalfNormal(0.01)` m: depth noise and model error of order a grain radius.

Mechanisms (set before looking at any fit):

- `SpeedResistance.n_speed ~ TruncatedNormal(0.63, 0.18, -1, 2)`: the lab DEM's own force data
  (`sinkrise.dem.analysis.speed_exponent` on `data/dem/lab-ao.nc`, `N_SPEED_FORCE`; tested).
- `AmplitudeLever.kappa ~ HalfNormal(2)`: shrinks to the paper's lever R; kappa = 2 doubles it at
  A = R / 2.
- `RatchetCap.climb ~ LogNormal(0, 1)`: climb = 2 tan(theta) for a face inclined at theta over the
  2 A the AO travels in a rising window: median 1 (theta = 27 deg), 95 % in [0.14, 7.1].
- `GravityFill.fill ~ LogNormal(log 0.02, 1)` m: the bed's grain diameter; 95 % in [2.8 mm, 14 cm],
  from a tenth of a grain to more than the AO's radius.
- `LearnedCorrection.weights = lambda z`, z ~ N(0, 1) for each learned weight, lambda =
  `correction_scale ~ HalfNormal(0.5)`: a shrinkage prior, so the data must ask for a correction
  for lambda to leave zero; a weight the mechanism does not learn stays exactly 0.
- `PersistentLift` has no parameters.

A mechanism's sites are sampled in the order of the model's tuple, each mechanism's in the order
of its `FIELDS`, so a model's prior draws depend only on its composition.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import jax.numpy as jnp
import numpyro
import numpyro.distributions as dist

from .._mechanisms import (
    FILL_DEFAULT,
    AmplitudeLever,
    GravityFill,
    LearnedCorrection,
    Mechanism,
    PersistentLift,
    RatchetCap,
    SpeedResistance,
)
from .._model import Model
from .._registry import resolve_model

__all__ = ["priors", "MECHANISM_PRIORS", "N_SPEED_FORCE", "register_prior", "independent", "sample_mechanisms",
           "mechanism_priors"]  # fmt: skip

N_SPEED_FORCE = (0.63, 0.18)  # n_speed and its standard error from the lab DEM's force data


def priors() -> dict:
    """The prior of every calibrated physical parameter (module docstring)."""
    return {
        "C": dist.LogNormal(math.log(1770.0), 0.5),
        "v_inf": dist.LogNormal(math.log(4.3), 0.3),
        "vc_length": dist.LogNormal(math.log(0.236), 0.5),
        "C_sink": dist.LogNormal(math.log(1e-4), 1.0),
        "alpha": dist.Uniform(math.pi / 6, math.pi / 4),
        "beta": dist.Beta(2.0, 2.0),
        "sigma_model": dist.HalfNormal(0.01),
    }


# mechanism class -> sampler: called with the mechanism inside a numpyro model, it samples the
# mechanism's sites and returns {parameter: value}
MECHANISM_PRIORS: dict[type, Callable[[Mechanism], dict]] = {}


def register_prior(kind: type):
    """Decorator: `fn(mechanism) -> {parameter: value}` samples the prior of mechanisms of class
    `kind` in a numpyro model (replaces an earlier one)."""

    def wrap(fn):
        MECHANISM_PRIORS[kind] = fn
        return fn

    return wrap


def independent(**factories) -> Callable[[Mechanism], dict]:
    """A sampler of independent priors, one `factory() -> Distribution` per parameter; its
    `distributions()` gives them (tests, reports)."""

    def sample(mechanism: Mechanism) -> dict:
        del mechanism  # unused: the prior does not depend on the current values
        return {k: numpyro.sample(k, f()) for k, f in factories.items()}

    sample.distributions = lambda: {k: f() for k, f in factories.items()}
    return sample


def _sampler(mechanism: Mechanism):
    for kind in type(mechanism).__mro__:
        if kind in MECHANISM_PRIORS:
            return MECHANISM_PRIORS[kind]
    raise ValueError(f"no prior for the mechanism {type(mechanism).__name__}: register one with "
                     f"sinkrise.calibration.register_prior({type(mechanism).__name__})")  # fmt: skip


def sample_mechanisms(model) -> dict:
    """Sample the own parameters of every mechanism of `model` (a `Model` or a name) in a numpyro
    model, in the tuple's order: {parameter: value}."""
    out = {}
    for m in resolve_model(model).mechanisms:
        out |= _sampler(m)(m)
    return out


def mechanism_priors(model: Model | str) -> dict:
    """{parameter: Distribution} of the model's mechanisms with independent priors."""
    out = {}
    for m in resolve_model(model).mechanisms:
        fn = _sampler(m)
        out |= fn.distributions() if hasattr(fn, "distributions") else {}
    return out


MECHANISM_PRIORS[SpeedResistance] = independent(
    n_speed=lambda: dist.TruncatedNormal(N_SPEED_FORCE[0], N_SPEED_FORCE[1], low=-1.0, high=2.0)
)
MECHANISM_PRIORS[AmplitudeLever] = independent(kappa=lambda: dist.HalfNormal(2.0))
MECHANISM_PRIORS[RatchetCap] = independent(climb=lambda: dist.LogNormal(0.0, 1.0))
MECHANISM_PRIORS[GravityFill] = independent(fill=lambda: dist.LogNormal(math.log(FILL_DEFAULT), 1.0))
MECHANISM_PRIORS[PersistentLift] = independent()


def correction_scale_prior():
    return dist.HalfNormal(0.5)


@register_prior(LearnedCorrection)
def _correction(mechanism: LearnedCorrection) -> dict:
    lam = numpyro.sample("correction_scale", correction_scale_prior())
    free = mechanism.free()
    if free.all():
        z = numpyro.sample("correction_z", dist.Normal(0.0, 1.0).expand((2, 3)).to_event(2))
    else:  # only the learned weights are sampled; the fixed ones stay exactly 0
        z_free = numpyro.sample("correction_z", dist.Normal(0.0, 1.0).expand((int(free.sum()),)).to_event(1))
        z = jnp.zeros((2, 3), z_free.dtype).at[free].set(z_free)
    return {"correction": numpyro.deterministic("correction", lam * z)}
