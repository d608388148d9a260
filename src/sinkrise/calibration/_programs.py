"""`sinkrise.calibration.programs`: the compiled programs of a fit, one compilation serving every
fit of the same shape, gathered under one public name. Each lives in the module of its concept:

- `_density`: the shared compiled log density (`potential`, `potential_and_grad`, the prior
  draws, `constrain`, `log_likelihood`, `predictive`, `predictive_log_likelihood`);
- `_optimise`: the MAP's optimisers on it (`adam_map`, `lbfgs_map`);
- `_nuts`: the NUTS driver (`nuts_chains`, `NutsSpec`, `chain_devices`, `chunk_length`);
- `_chains`: `Chains`, what NUTS and tempered SMC return.
"""

from ._chains import Chains as Chains
from ._density import constrain as constrain
from ._density import log_likelihood as log_likelihood
from ._density import potential as potential
from ._density import potential_and_grad as potential_and_grad
from ._density import predictive as predictive
from ._density import predictive_log_likelihood as predictive_log_likelihood
from ._density import prior_draws_z as prior_draws_z
from ._density import prior_median_z as prior_median_z
from ._nuts import NutsSpec as NutsSpec
from ._nuts import chain_devices as chain_devices
from ._nuts import chunk_length as chunk_length
from ._nuts import nuts_chains as nuts_chains
from ._optimise import adam_map as adam_map
from ._optimise import lbfgs_map as lbfgs_map

__all__ = ["prior_median_z", "prior_draws_z", "potential", "potential_and_grad", "adam_map", "lbfgs_map",
           "predictive", "predictive_log_likelihood", "NutsSpec", "Chains", "nuts_chains", "chain_devices",
           "chunk_length", "constrain", "log_likelihood"]  # fmt: skip
