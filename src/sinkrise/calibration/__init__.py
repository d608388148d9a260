"""Bayesian calibration of the sink-rise EoM with numpyro (see `_model` for priors)."""

from ._fit import FitSettings as FitSettings
from ._fit import calibrate as calibrate
from ._fit import diagnostics as diagnostics
from ._fit import map_fit as map_fit
from ._fit import save_idata as save_idata
from ._model import FIT_PARAMS as FIT_PARAMS
from ._model import make_batch as make_batch
from ._model import model as model
from ._model import params_from as params_from
from ._model import predict_runs as predict_runs
from ._model import priors as priors
from ._model import sample_theta as sample_theta
from ._model import sampling_values as sampling_values
