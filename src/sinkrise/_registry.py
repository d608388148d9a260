"""The named models: compositions of a base EoM and mechanisms (`sinkrise.Model`), registered by
name in `MODELS`. Wherever the library takes a model (simulate, the phase diagram, calibrate, ppc,
sensitivity, the CLI's `--model`), it takes a registered name or a `Model`.

- `paper`, `derived`: the base closed forms alone (as printed; re-derived, docs/equations.md).
- `speed`: `derived` with a resistance slope that grows with the stroke's speed (`SpeedResistance`).
- `amplitude`: `derived` with a lift lever that grows with the amplitude (`AmplitudeLever`).
- `speed-amplitude`: both.
- `ratchet`: `derived` with the rise per stroke bounded by the stroke length (`RatchetCap`).
- `speed-amplitude-ratchet`: `speed-amplitude` with the ratchet's bound.
- `ratchet-fill`, `speed-amplitude-ratchet-fill`: the ratchets whose rise is kept only as far as
  grains falling under gravity refill the gap in half a period (`GravityFill`).
- `persistent-lift`: `speed-amplitude-ratchet-fill` whose lift does not stop at v_c
  (`PersistentLift`): fluidisation only adds the sinking.
- `hybrid`, `hybrid-ratchet`, `hybrid-persistent`: `derived`, `speed-amplitude-ratchet` and
  `persistent-lift` times a learned power-law correction (`LearnedCorrection`).
- `hybrid-persistent-vc`: `hybrid-persistent` whose sink correction has no log(h/R) weight, the
  sinking's depth dependence left to v_c(h).

Adding a model is one line: `register_model(Model("derived", (MyMechanism(),), name="mine"))`
(docs/extending.md).
"""

from __future__ import annotations

from ._mechanisms import (
    AmplitudeLever,
    GravityFill,
    LearnedCorrection,
    Mechanism,
    PersistentLift,
    RatchetCap,
    SpeedResistance,
)
from ._model import Model
from ._params import ParameterError

__all__ = ["MODELS", "MODEL_NAMES", "DEFAULT_MODEL", "register_model", "resolve_model", "make_model", "name_of"]

MODELS: dict[str, Model] = {}


def register_model(model: Model, *, replace: bool = False) -> Model:
    """Register `model` under its `name` (then usable by name everywhere, `--model` included);
    refuses a taken name unless `replace`."""
    if not isinstance(model, Model):
        raise ValueError(f"`model` must be a sinkrise.Model; got {type(model).__name__}")
    if model.name in MODELS and not replace and MODELS[model.name] != model:
        raise ValueError(f"a model named {model.name!r} is registered already (replace=True replaces it)")
    MODELS[model.name] = model
    return model


_SAR = (SpeedResistance(), AmplitudeLever(), RatchetCap())  # speed-amplitude-ratchet's mechanisms
_PERSISTENT = (*_SAR, GravityFill(), PersistentLift())
for _m in (
    Model("paper", name="paper"),
    Model("derived", name="derived"),
    Model("derived", (SpeedResistance(),), name="speed"),
    Model("derived", (AmplitudeLever(),), name="amplitude"),
    Model("derived", (SpeedResistance(), AmplitudeLever()), name="speed-amplitude"),
    Model("derived", (RatchetCap(),), name="ratchet"),
    Model("derived", _SAR, name="speed-amplitude-ratchet"),
    Model("derived", (RatchetCap(), GravityFill()), name="ratchet-fill"),
    Model("derived", (*_SAR, GravityFill()), name="speed-amplitude-ratchet-fill"),
    Model("derived", _PERSISTENT, name="persistent-lift"),
    Model("derived", (LearnedCorrection(),), name="hybrid"),
    Model("derived", (*_SAR, LearnedCorrection()), name="hybrid-ratchet"),
    Model("derived", (*_PERSISTENT, LearnedCorrection()), name="hybrid-persistent"),
    Model("derived", (*_PERSISTENT, LearnedCorrection(mask=((1, 1, 0), (1, 1, 1)))), name="hybrid-persistent-vc"),
):
    register_model(_m)
MODEL_NAMES = tuple(MODELS)  # the built-in models; `MODELS` also holds those registered later

# The model `sinkrise calibrate` and `sinkrise demo` fit when none is named (how it was chosen:
# docs/dem-prediction.md). The Python API (`calibration.FitSettings`) keeps `derived`.
DEFAULT_MODEL = "persistent-lift"


def resolve_model(variant) -> Model:
    """A `Model` from a registered name (`MODELS`) or a `Model` instance."""
    if isinstance(variant, Model):
        return variant
    if isinstance(variant, str) and variant in MODELS:
        return MODELS[variant]
    if isinstance(variant, Mechanism):
        raise ValueError(f"`model` got the mechanism {type(variant).__name__}: a model is "
                         f"sinkrise.Model(base, (mechanisms, ...)) or one of {', '.join(MODELS)}")  # fmt: skip
    raise ValueError(f"`model` must be one of {', '.join(MODELS)} or a sinkrise.Model; got {variant!r}")


def make_model(name, *, switch: str | None = None, **values) -> Model:
    """The model `name` (registered, or a `Model`) with its own parameters set to `values`,
    e.g. `make_model("speed", n_speed=0.5)`; an unknown parameter is a `ParameterError`."""
    model = resolve_model(name)
    unknown = sorted(set(values) - set(model.own_fields()))
    if unknown:
        own = ", ".join(model.own_fields()) or "none"
        raise ParameterError(f"`{unknown[0]}` is not a parameter of `{model.name}` (its own: {own})")
    model = model.with_values(values)
    if switch is not None:
        model = Model(model.base, model.mechanisms, name=model.name, switch=switch)
    return model


def name_of(model: Model) -> str | None:
    """The name of the registered model with `model`'s base and mechanisms (their values included),
    or None: e.g. the physics under a learned correction, `name_of(m.without(LearnedCorrection))`."""
    return next((n for n, m in MODELS.items() if (m.base, m.mechanisms) == (model.base, model.mechanisms)), None)
