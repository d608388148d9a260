"""The mechanisms a model composes (`sinkrise.Model`): one physical effect each, one file each."""

from ._base import Mechanism as Mechanism
from .correction import CORRECTION_FEATURES as CORRECTION_FEATURES
from .correction import LearnedCorrection as LearnedCorrection
from .fill import FILL_DEFAULT as FILL_DEFAULT
from .fill import GravityFill as GravityFill
from .fill import fill_factor as fill_factor
from .fill import free_fall as free_fall
from .lever import AmplitudeLever as AmplitudeLever
from .persistent import PersistentLift as PersistentLift
from .ratchet import RatchetCap as RatchetCap
from .ratchet import capped_rise as capped_rise
from .speed import V_REF as V_REF
from .speed import SpeedResistance as SpeedResistance
