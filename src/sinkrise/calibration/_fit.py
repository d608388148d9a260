"""Fitting trajectories: `FitSettings` and `calibrate` (a MAP point estimate with optax, then
NUTS with several chains or, `FitSettings.sampler = "smc"`, blackjax's tempered SMC; `_samplers`),
packaged as an arviz InferenceData with the run metadata (`_meta`) and provenance. The pieces
live one concept per module: `_density` (the compiled log density), `_map` (MAP and
Laplace), `_samplers`, `_diagnostics`, `_io`.

Sparse designs can give multimodal posteriors (benchmarks/log.md, SBC). The MAP fit therefore
starts from the best of many prior draws, and after sampling every MAP end point that is more
probable than half the draws yet outside all of them is recorded (`optima_outside_draws`,
provenance `map_optima_outside_draws`) and fails `diagnostics`: the sampler then missed a mode.
Tempered SMC weights such modes by their mass: on the 3-run SBC design NUTS's C_sink and beta
ranks piled at the ends (20 of 100 each, p 0.002), SMC's did not (14 and 13 of 100)."""

from __future__ import annotations

import dataclasses
import json

import arviz as az
import jax
import numpy as np

from .. import __version__
from .._devices import _cores
from .._params import Params
from .._provenance import source_commit
from ..data import TrajectorySet
from . import _density as density
from ._diagnostics import dead_chains, diagnostics, optima_outside_draws
from ._io import FIT_ENGINE, file_sha256, save_idata
from ._map import MapResult, chain_starts, laplace_covariance, map_fit
from ._meta import constant_data
from ._model import REPORTED, SOLVER_SETTINGS, VAR_NAMES, make_batch, model
from ._nuts import chain_devices
from ._samplers import NutsFit, SamplerFit, run_sampler
from ._settings import SAMPLERS, FitSettings

__all__ = [
    "FitSettings",
    "calibrate",
    "FitJob",
    "run_fit_job",
    "fit_provenance",
    "FitError",
    # re-exported from the modules they live in
    "MapResult",
    "map_fit",
    "laplace_covariance",
    "chain_starts",
    "optima_outside_draws",
    "NutsFit",
    "SamplerFit",
    "run_sampler",
    "SAMPLERS",
    "VAR_NAMES",
    "diagnostics",
    "save_idata",
    "file_sha256",
]


def fit_provenance(settings: FitSettings, fit: MapResult, timing: dict, base: Params, data_files=(),
                   solver_options: dict | None = None) -> dict:  # fmt: skip
    """Provenance attributes common to every fit: package version, data hashes, variant, smooth,
    seed, sampler settings, the solver's options (`solver_options`, default
    `SOLVER_SETTINGS[settings.solver]`, those of a trajectory fit), MAP values, mass-matrix start,
    wall times and the fixed parameters."""
    solver_options = SOLVER_SETTINGS[settings.solver] if solver_options is None else solver_options
    return {
        "sinkrise_version": __version__,
        "source_commit": source_commit(),
        "fit_engine": FIT_ENGINE,
        "data_sha256": json.dumps({str(f): file_sha256(f) for f in data_files}),
        "variant": settings.variant,
        "likelihood": settings.likelihood,
        "smooth": "none" if settings.smooth is None else settings.smooth,
        "smooth_switch": settings.switch,
        "seed": settings.seed,
        "sampler": json.dumps(dataclasses.asdict(settings)),
        "solver_settings": json.dumps(solver_options),
        "map_values": json.dumps({k: np.asarray(fit.values[k]).tolist() for k in REPORTED if k in fit.values}),
        "mass_matrix_init": timing["mass_init"],
        "wall_time_map_s": timing["map"],
        "wall_time_sampling_s": timing["sample"],
        "cpu_cores": _cores(),  # the cores the wall times had (a process pinned with taskset has fewer)
        # the devices the NUTS chains ran on (`_nuts.chain_devices`)
        **({"chain_devices": chain_devices(settings.chains)} if settings.sampler == "nuts" else {}),
        **({"wall_time_nuts_s": timing["nuts"]} if "nuts" in timing else {}),
        **{k: json.dumps(v) for k, v in timing.items() if k.startswith("smc_")},
        "map_optima_outside_draws": json.dumps(timing.get("optima_outside_draws", [])),
    }


def calibrate(data: TrajectorySet, settings: FitSettings = FitSettings(), base: Params | None = None,
              data_files=(), pad_to: int | None = None) -> az.InferenceData:  # fmt: skip
    """MAP then NUTS on `data`; returns InferenceData with posterior, sample_stats, log_likelihood
    (one value per run), posterior_predictive, observed_data and provenance attributes. Fits of
    datasets with the same number of runs and observations per run (`pad_to`, see `make_batch`)
    reuse one another's compiled programs."""
    base = Params.paper() if base is None else base
    batch = make_batch(data, base, pad_to)
    key = jax.random.PRNGKey(settings.seed)
    k_fit, k_pp = jax.random.split(key)
    args = (batch, base, settings.model, settings.smooth)
    mcmc, fit, timing = run_sampler(model, (*args, True, settings.solver, settings.likelihood), settings, k_fit)
    _check_chains_moved(mcmc)
    samples = mcmc.get_samples()
    n = len(samples["C"])
    every = settings.ppc_draws is None or settings.ppc_draws >= n
    take = np.arange(n) if every else np.linspace(0, n - 1, settings.ppc_draws).astype(int)
    run_ids = [r.run_id for r in data.runs]
    # the posterior predictive and the pointwise log likelihood of every draw from one trace of the
    # model (one compiled program, `density.predictive_log_likelihood`); a thinned predictive keeps
    # `take` of the draws. A solver breakdown at a draw is NaN (`sinkrise._errors_mode`), so both
    # are checked: no NaN reaches the file. The prior and support factors are not data: LOO sees
    # the trajectories only.
    draws, ll = density.predictive_log_likelihood(
        model, (*args, False, settings.solver, settings.likelihood), samples, k_pp, {"h": batch.h}
    )
    pp = np.asarray(draws["h"])[take]
    idata = mcmc.to_inference_data(log_likelihood={"h": ll["h"]}, observed={"h": np.asarray(batch.h)},
                                   coords={"run": run_ids}, dims={"h": ["run", "obs"], "rate_z": ["run"],
                                                                        "log_rate": ["run"]})  # fmt: skip
    _check_finite(pp, np.asarray(batch.mask), "posterior predictive depth")
    _check_finite(idata.log_likelihood["h"].values, None, "log-likelihood")
    # every draw: shaped (chain, draw) like the posterior, so that arviz pairs it with the
    # log-likelihood (LOO-PIT); a thinned set is one pseudo-chain
    pp = pp.reshape(mcmc.get_samples(group_by_chain=True)["C"].shape[:2] + pp.shape[1:]) if every else pp[None]
    idata.add_groups(posterior_predictive={"h": pp}, coords={"run": run_ids}, dims={"h": ["run", "obs"]})
    idata.add_groups(constant_data=constant_data(base, batch, run_ids))
    losses, starts = fit.losses, fit.start_losses
    prov = fit_provenance(settings, fit, timing, base, data_files)
    prov |= {
        "map_final_loss": float(losses[-1]),
        "map_start_losses": json.dumps([float(x) for x in starts]),
        "ppc_draw_index": json.dumps(take.tolist()),
    }
    for group in idata.groups():
        getattr(idata, group).attrs.update(prov)
    return idata


class FitError(RuntimeError):
    """A fit that sampled but cannot give a result: non-finite values, or NUTS chains that never
    moved (no file is written)."""


def _check_chains_moved(fit) -> None:
    """Raise FitError if a NUTS chain diverged at every draw: its step size collapsed (a non-finite
    or non-smooth log density near its start), so its "draws" are one point, not a posterior (seen
    on a hybrid fit with correlated errors: a step size of 1e-151 and every draw divergent)."""
    dead = dead_chains(fit)
    if dead.any():
        step = np.asarray(fit.chains.step_size)[dead, -1]
        raise FitError(f"NUTS did not move in {int(dead.sum())} of {len(dead)} chain(s): every draw diverged "
                       f"(final step size {float(step.min()):.2g}); the log density is not finite or not smooth "
                       "near the chains' starts. Nothing was written: try another --seed, --solver or "
                       "--likelihood")  # fmt: skip


def _check_finite(values: np.ndarray, mask, what: str):
    """Raise FitError if `values` (draws first; `mask` over the trailing axes, None for all) hold
    a non-finite entry: a solver breakdown at a posterior draw, which would be a NaN in the file."""
    v = np.asarray(values)
    bad = ~np.isfinite(v) & (True if mask is None else np.broadcast_to(mask, v.shape))
    if bad.any():
        k = 1 if mask is None else np.ndim(mask)  # the trailing axes of one draw
        n_draws = int(bad.reshape(*bad.shape[:-k], -1).any(axis=-1).sum())
        raise FitError(f"the {what} is not finite at {n_draws} posterior draw(s) (the trajectory solver broke "
                       "down there); nothing was written: refit with another --seed or --solver")  # fmt: skip


@dataclasses.dataclass(frozen=True)
class FitJob:
    """One fit as a self-contained, picklable task (for `sinkrise.engine.fan_out` on a cluster):
    the runs `run_ids` of the dataset file `data` (all when empty), `settings`, and where the
    posterior goes. `pad_to` as `calibrate`."""

    data: str
    out: str
    settings: FitSettings
    run_ids: tuple = ()
    pad_to: int | None = None


def run_fit_job(job: FitJob) -> str:
    """Run `job` (in any process: float64 is switched on here) unless its output exists; returns
    the output path. JAX's persistent compilation cache is switched on too (unless the caller
    chose one or turned it off; `sinkrise.enable_compilation_cache`), so that the other fits of the
    same shape, in other worker processes (the leave-one-run-out fits of one model), load the
    compiled programs instead of compiling them again."""
    from pathlib import Path

    from .._compile_cache import enable_compilation_cache
    from ..data import load

    if Path(job.out).exists():
        return job.out
    jax.config.update("jax_enable_x64", True)
    enable_compilation_cache()
    ts = load(job.data)
    runs = [r for r in ts.runs if not job.run_ids or r.run_id in job.run_ids]
    idata = calibrate(TrajectorySet(runs, ts.attrs).validate(), job.settings, data_files=[job.data], pad_to=job.pad_to)
    save_idata(idata, job.out)
    return job.out
