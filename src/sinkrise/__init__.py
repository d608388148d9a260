"""sinkrise: sink-rise dynamics of a horizontally oscillating object in a granular bed.

float64: sinkrise does not change JAX's global precision on import. Call `sinkrise.enable_x64()`
(or `jax.config.update("jax_enable_x64", True)`) before use; the CLI and inference entry points do.
"""

import importlib.metadata

from ._cone import (
    cone_lift as cone_lift,
    cone_resistance as cone_resistance,
    lift_from_resistance as lift_from_resistance,
    lifted_mass as lifted_mass,
    pressure_coefficient as pressure_coefficient,
)
from ._eom import depth_rate as depth_rate, jump_code as jump_code, per_stroke as per_stroke
from ._params import (
    ConstantVc as ConstantVc,
    ParameterError as ParameterError,
    Params as Params,
    SaturatingVc as SaturatingVc,
)
from ._phase import phase_diagram as phase_diagram
from ._resistance import (
    excess_energy as excess_energy,
    lift_acceleration as lift_acceleration,
    resistance_force as resistance_force,
    unjamming_phase as unjamming_phase,
    work as work,
)
from ._simulate import (
    enable_x64 as enable_x64,
    simulate as simulate,
    simulate_grid as simulate_grid,
)
from ._stroke import REGIMES as REGIMES, Stroke as Stroke, regime as regime, stroke as stroke
from ._trajectory import (
    FATES as FATES,
    Trajectory as Trajectory,
    equilibrium_depth as equilibrium_depth,
    trajectory as trajectory,
)
from ._validate import VARIANTS as VARIANTS

try:
    __version__ = importlib.metadata.version("sinkrise")
except importlib.metadata.PackageNotFoundError:  # running from a source tree
    __version__ = "0+unknown"
