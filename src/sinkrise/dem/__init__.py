"""LIGGGHTS DEM pipeline: decks, driver, parsers and the resistance-force analysis."""

from .presets import PRESETS as PRESETS, DEMConfig as DEMConfig, preset as preset
from .runner import (
    DEMRun as DEMRun,
    DEMRunError as DEMRunError,
    LiggghtsNotFoundError as LiggghtsNotFoundError,
    SettledBed as SettledBed,
    find_liggghts as find_liggghts,
    run as run,
    settle as settle,
)
