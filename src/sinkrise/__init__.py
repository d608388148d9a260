"""sinkrise: sink-rise dynamics of a horizontally oscillating object in a granular bed.

float64: sinkrise does not change JAX's global precision on import. Call `sinkrise.enable_x64()`
(or `jax.config.update("jax_enable_x64", True)`) before use; the CLI and inference entry points do.

Solver breakdowns are NaN, not exceptions: on import sinkrise sets equinox's `EQX_ON_ERROR` to
"nan" unless it is already set (`SOLVER_ERROR_MODE`; why, in `sinkrise._errors_mode`).
"""

import importlib.metadata

# first: equinox's error mode is fixed when equinox is imported (`_errors_mode`: NaN, not raise)
from ._errors_mode import SOLVER_ERROR_MODE as SOLVER_ERROR_MODE  # isort: skip

from ._compile_cache import FAST_COMPILE_FLAGS as FAST_COMPILE_FLAGS
from ._compile_cache import enable_compilation_cache as enable_compilation_cache
from ._compile_cache import use_fast_compile as use_fast_compile
from ._cone import cone_lift as cone_lift
from ._cone import cone_resistance as cone_resistance
from ._cone import lift_from_resistance as lift_from_resistance
from ._cone import lifted_mass as lifted_mass
from ._cone import pressure_coefficient as pressure_coefficient
from ._devices import use_cpu_devices as use_cpu_devices
from ._eom import depth_rate as depth_rate
from ._eom import jump_code as jump_code
from ._eom import per_stroke as per_stroke
from ._eom import regime as regime
from ._mechanisms import CORRECTION_FEATURES as CORRECTION_FEATURES
from ._mechanisms import AmplitudeLever as AmplitudeLever
from ._mechanisms import GravityFill as GravityFill
from ._mechanisms import LearnedCorrection as LearnedCorrection
from ._mechanisms import Mechanism as Mechanism
from ._mechanisms import PersistentLift as PersistentLift
from ._mechanisms import RatchetCap as RatchetCap
from ._mechanisms import SpeedResistance as SpeedResistance
from ._mechanisms import fill_factor as fill_factor
from ._mechanisms import free_fall as free_fall
from ._model import DEFAULT_SWITCH as DEFAULT_SWITCH
from ._model import Model as Model
from ._options import SOLVERS as SOLVERS
from ._options import SolverOptions as SolverOptions
from ._params import ConstantVc as ConstantVc
from ._params import ParameterError as ParameterError
from ._params import Params as Params
from ._params import SaturatingVc as SaturatingVc
from ._phase import phase_diagram as phase_diagram
from ._provenance import source_commit as source_commit
from ._registry import DEFAULT_MODEL as DEFAULT_MODEL
from ._registry import MODEL_NAMES as MODEL_NAMES
from ._registry import MODELS as MODELS
from ._registry import make_model as make_model
from ._registry import name_of as name_of
from ._registry import register_model as register_model
from ._registry import resolve_model as resolve_model
from ._resistance import excess_energy as excess_energy
from ._resistance import lift_acceleration as lift_acceleration
from ._resistance import resistance_force as resistance_force
from ._resistance import unjamming_phase as unjamming_phase
from ._resistance import work as work
from ._simulate import af_grid as af_grid
from ._simulate import enable_x64 as enable_x64
from ._simulate import simulate as simulate
from ._simulate import simulate_grid as simulate_grid
from ._simulate import trajectory_batch as trajectory_batch
from ._stroke import REGIMES as REGIMES
from ._stroke import Stroke as Stroke
from ._stroke import stroke as stroke
from ._trajectory import FATES as FATES
from ._trajectory import Trajectory as Trajectory
from ._trajectory import equilibrium_depth as equilibrium_depth
from ._trajectory import trajectory as trajectory
from ._validate import VARIANTS as VARIANTS

try:
    __version__ = importlib.metadata.version("sinkrise")
except importlib.metadata.PackageNotFoundError:  # running from a source tree
    __version__ = "0+unknown"
