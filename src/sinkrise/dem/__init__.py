"""LIGGGHTS DEM pipeline: decks, driver, parsers and the resistance-force analysis."""

from .presets import PRESETS as PRESETS
from .presets import DEMConfig as DEMConfig
from .presets import preset as preset
from .runner import DEMRun as DEMRun
from .runner import DEMRunError as DEMRunError
from .runner import LiggghtsNotFoundError as LiggghtsNotFoundError
from .runner import SettledBed as SettledBed
from .runner import find_liggghts as find_liggghts
from .runner import run as run
from .runner import settle as settle
