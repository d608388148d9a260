"""`FitSettings`: what a fit is asked to do (model, sampler, chain lengths, MAP, solver, error
model), validated when made and recorded in every fit's provenance. Low in the package: the
samplers, the fit driver, the claims fit and the SBC all take it."""

from __future__ import annotations

import dataclasses

from .._model import DEFAULT_SWITCH, Model
from .._registry import MODELS, resolve_model
from .._validate import check_choice
from ._model import DEFAULT_SOLVER, LIKELIHOODS, SOLVER_SETTINGS
from ._smc import KERNELS as SMC_KERNELS

__all__ = ["FitSettings", "SAMPLERS", "recorded_settings"]

SAMPLERS = ("nuts", "smc")  # the samplers behind `run_sampler` (`_samplers`)


@dataclasses.dataclass(frozen=True)
class FitSettings:
    """Sampler settings (recorded in the output's provenance)."""

    variant: str = "derived"
    smooth: float | None = 0.02
    sampler: str = "nuts"  # or "smc": tempered SMC (blackjax, `_smc`), `chains` populations of `draws` particles
    chains: int = 4
    warmup: int = 500
    draws: int = 500
    seed: int = 0
    target_accept: float = 0.9
    max_tree_depth: int = 8
    map_steps: int = 400
    map_starts: int = 16
    dense_mass: bool = True
    init_spread: float = 1.0  # chain starts: Laplace draws scaled by this (0: every chain at the MAP)
    ppc_draws: int | None = None  # posterior predictive draws; None: every draw, by chain (LOO-PIT needs it)
    progress: bool = True
    solver: str = DEFAULT_SOLVER  # the likelihood's trajectory solver: "diffrax" or "quadrature"
    likelihood: str = "iid"  # the error model: "iid", "ou" (errors correlated in time) or "rate" (a rate per run)
    switch: str = DEFAULT_SWITCH  # the smooth model's A/B switch: "soft" or "clipped" (`sinkrise.Model`)
    smc_ess: float = 0.5  # SMC: effective sample size kept per tempering stage, as a fraction
    smc_steps: int = 25  # SMC: Metropolis (random walk) or HMC moves per particle and stage
    smc_kernel: str = "rw"  # SMC: the moves, "rw" (random-walk Metropolis) or "hmc" (`_smc.KERNELS`)

    def __post_init__(self):
        check_choice("sampler", self.sampler, SAMPLERS, ValueError)
        check_choice("variant", self.variant, tuple(MODELS), ValueError)  # every registered model
        if not (0.0 < self.smc_ess < 1.0):
            raise ValueError(f"`smc_ess` must lie in (0, 1), got {self.smc_ess}")
        check_choice("solver", self.solver, SOLVER_SETTINGS, ValueError)
        check_choice("likelihood", self.likelihood, LIKELIHOODS, ValueError)
        check_choice("switch", self.switch, Model.SWITCHES, ValueError)
        check_choice("smc_kernel", self.smc_kernel, SMC_KERNELS, ValueError)
        if not (int(self.smc_steps) >= 1):
            raise ValueError(f"`smc_steps` must be >= 1, got {self.smc_steps}")
        if not (int(self.map_starts) >= 1):
            raise ValueError(f"`map_starts` must be an integer >= 1, got {self.map_starts}")
        if not (int(self.map_steps) >= 0):
            raise ValueError(f"`map_steps` must be an integer >= 0, got {self.map_steps}")

    @property
    def model(self) -> Model:
        """The `Model` fitted: the registered `variant` with this `switch`."""
        return dataclasses.replace(resolve_model(self.variant), switch=self.switch)


def recorded_settings(idata, **changes) -> FitSettings:
    """The `FitSettings` a saved fit records in its provenance (`sampler`), with `changes`; a
    recorded field this version no longer has is dropped."""
    import json

    saved = json.loads(idata.posterior.attrs["sampler"])
    known = {f.name for f in dataclasses.fields(FitSettings)}
    return FitSettings(**({k: v for k, v in saved.items() if k in known} | changes))
