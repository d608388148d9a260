"""Bayesian calibration of the sink-rise EoM: the numpyro model (`model`, priors and sampling
coordinates in `_model`), fits (`calibrate`: multi-start MAP, then NUTS or blackjax's tempered
SMC), diagnostics, posterior predictive checks over the (A, f) plane, the paper's claims as data,
and simulation-based calibration. Everything the CLI, `inference/`, `benchmarks/` and the
notebooks use is exported here; the underscored modules are implementation. Its figures
(`plot_ppc_plane`, `plot_run_bands`) are in `sinkrise.plotting`, which builds on this package.

- Fitting (`_settings`, `_fit`, `_map`, `_samplers`, `_diagnostics`, `_io`): `FitSettings`, `calibrate`, `FitError`,
  `FitJob` and `run_fit_job` (a fit as a picklable task, for `sinkrise.engine.fan_out`),
  `run_sampler`, `SamplerFit`, `map_fit`, `MapResult`, `laplace_covariance`, `chain_starts`,
  `diagnostics`, `max_rhat`, `optima_outside_draws`, `save_idata`, `compact_fit`, `file_sha256`, `fit_provenance`,
  `reuse_mismatch` and `reusable_fit` (whether a saved fit stands for a new one: what the scripts' `--reuse` checks),
  `SAMPLERS`, `VAR_NAMES`. Solver breakdowns inside a fit are rejected points: equinox runs in its
  NaN mode (`sinkrise.SOLVER_ERROR_MODE`).
- The model: `model`, `sample_theta`, `sampling_values`, `params_from`, `make_batch`,
  `Batch`, `predict_runs`, `FIT_PARAMS`, `NOISE_NAMES`, `REPORTED`, `SOLVER_SETTINGS`, `DEFAULT_SOLVER`
  (the likelihood's solver).
- Priors (`_priors`): `priors` (the physical parameters), `MECHANISM_PRIORS` (each mechanism's own,
  keyed by its class), `register_prior` and `independent` (a new mechanism's), `sample_mechanisms`,
  `mechanism_priors`, `N_SPEED_FORCE`.
- Likelihoods of a trajectory (`_likelihood`): `LIKELIHOODS`, `trajectory_likelihood`,
  `OUResiduals` (errors correlated in time), `tau_prior`, `rate_prior`, `rate_scaled` (a run's own rate).
- Samplers' compiled programs: `programs` (shared by every fit of one shape); tempered SMC:
  `smc_chains`, `SmcError`, `SmcResult`, `SMC_KERNELS` (its moves: random walk or HMC).
- Run metadata (the `constant_data` group): `constant_data`, `runs_of`, `observation_times`,
  `base_from`, `is_posterior`.
- Predicting runs (`_predict`): `predict_trajectories`, `run_scores` (RMSE, band coverage and
  width, CRPS), `log_predictive_density`, `run_log_likelihood` (per draw), `psis_loo_by_run` (PSIS-LOO
  with a run per observation, and its Pareto k), `stacking_weights`.
- Leaving a run out without a refit (`_loro`): `fit_loro` (every run of a fit tempered away from
  its draws), `fit_model_args` (a fit's model arguments on given runs), `temper_away`, `LeftOut`,
  `unconstrained_draws`; `recorded_settings` (the `FitSettings` a fit records).
- Checks and reports: `posterior_draws`, `data_setup`, `observed_rise`, `loo_pit_inputs`, `ppc_plane`,
  `posterior_table`, `fit_header`, `loo_table`, `fate_table`, `vc_at`.
- The paper's claims: `load_claims`, `claims_log_likelihood`, `claims_model`, `calibrate_claims`,
  `fate_check`, `claims_solver_options`, `FATE_NAMES`.
- Simulation-based calibration: `sbc`, `design_batch`, `simulate_design`, `rank_uniformity`.
"""

from . import _programs as programs  # noqa: F401 (public: `sinkrise.calibration.programs`)
from ._claims import FATE_NAMES as FATE_NAMES
from ._claims import calibrate_claims as calibrate_claims
from ._claims import claims_log_likelihood as claims_log_likelihood
from ._claims import claims_model as claims_model
from ._claims import claims_solver_options as claims_solver_options
from ._claims import fate_check as fate_check
from ._claims import load_claims as load_claims
from ._diagnostics import diagnostics as diagnostics
from ._diagnostics import max_rhat as max_rhat
from ._diagnostics import optima_outside_draws as optima_outside_draws
from ._fit import FitError as FitError
from ._fit import FitJob as FitJob
from ._fit import calibrate as calibrate
from ._fit import fit_provenance as fit_provenance
from ._fit import run_fit_job as run_fit_job
from ._io import COMPACT_GROUPS as COMPACT_GROUPS
from ._io import ENGINES as ENGINES
from ._io import FIT_ENGINE as FIT_ENGINE
from ._io import compact_fit as compact_fit
from ._io import file_sha256 as file_sha256
from ._io import reusable_fit as reusable_fit
from ._io import reuse_mismatch as reuse_mismatch
from ._io import save_idata as save_idata
from ._likelihood import LIKELIHOODS as LIKELIHOODS
from ._likelihood import OUResiduals as OUResiduals
from ._likelihood import rate_prior as rate_prior
from ._likelihood import rate_scaled as rate_scaled
from ._likelihood import tau_prior as tau_prior
from ._likelihood import trajectory_likelihood as trajectory_likelihood
from ._loro import LeftOut as LeftOut
from ._loro import fit_loro as fit_loro
from ._loro import fit_model_args as fit_model_args
from ._loro import temper_away as temper_away
from ._loro import unconstrained_draws as unconstrained_draws
from ._map import MapResult as MapResult
from ._map import chain_starts as chain_starts
from ._map import laplace_covariance as laplace_covariance
from ._map import map_fit as map_fit
from ._meta import base_from as base_from
from ._meta import constant_data as constant_data
from ._meta import fitted_model as fitted_model
from ._meta import is_posterior as is_posterior
from ._meta import observation_times as observation_times
from ._meta import runs_of as runs_of
from ._model import DEFAULT_SOLVER as DEFAULT_SOLVER
from ._model import FIT_PARAMS as FIT_PARAMS
from ._model import MODEL_PARAMS as MODEL_PARAMS
from ._model import NOISE_NAMES as NOISE_NAMES
from ._model import REPORTED as REPORTED
from ._model import RUN_EFFECTS as RUN_EFFECTS
from ._model import SOLVER_SETTINGS as SOLVER_SETTINGS
from ._model import VAR_NAMES as VAR_NAMES
from ._model import Batch as Batch
from ._model import make_batch as make_batch
from ._model import model as model
from ._model import params_from as params_from
from ._model import predict_runs as predict_runs
from ._model import sample_theta as sample_theta
from ._model import sampling_values as sampling_values
from ._ppc import data_setup as data_setup
from ._ppc import loo_pit_inputs as loo_pit_inputs
from ._ppc import observed_rise as observed_rise
from ._ppc import posterior_draws as posterior_draws
from ._ppc import ppc_plane as ppc_plane
from ._predict import log_predictive_density as log_predictive_density
from ._predict import predict_trajectories as predict_trajectories
from ._predict import psis_loo_by_run as psis_loo_by_run
from ._predict import run_log_likelihood as run_log_likelihood
from ._predict import run_scores as run_scores
from ._predict import stacking_weights as stacking_weights
from ._priors import MECHANISM_PRIORS as MECHANISM_PRIORS
from ._priors import N_SPEED_FORCE as N_SPEED_FORCE
from ._priors import independent as independent
from ._priors import mechanism_priors as mechanism_priors
from ._priors import priors as priors
from ._priors import register_prior as register_prior
from ._priors import sample_mechanisms as sample_mechanisms
from ._report import fate_table as fate_table
from ._report import fit_header as fit_header
from ._report import loo_table as loo_table
from ._report import posterior_table as posterior_table
from ._report import vc_at as vc_at
from ._samplers import SamplerFit as SamplerFit
from ._samplers import run_sampler as run_sampler
from ._sbc import design_batch as design_batch
from ._sbc import rank_uniformity as rank_uniformity
from ._sbc import sbc as sbc
from ._sbc import simulate_design as simulate_design
from ._settings import SAMPLERS as SAMPLERS
from ._settings import FitSettings as FitSettings
from ._settings import recorded_settings as recorded_settings
from ._smc import KERNELS as SMC_KERNELS  # noqa: F401 (public: the SMC moves)
from ._smc import SmcError as SmcError
from ._smc import SmcResult as SmcResult
from ._smc import smc_chains as smc_chains

__all__ = [name for name in dir() if not name.startswith("_")]
