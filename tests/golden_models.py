"""Reference values of every registered model, for the value-for-value test of the models'
composition from mechanisms (`tests/test_composition.py`).

`compute()` evaluates each registered model (at its defaults and at non-default values of its own
parameters) through the public, name-based API only: per-stroke sink and rise, dh/dt, the jump
code and the regime (sharp and smooth, both A/B switches), gradients, the lift and resistance
integrands, a few trajectories with both solvers, the prior draws of each model's own parameters
and the calibration model's log density. `python tests/golden_models.py` writes them to
`tests/fixtures/models-golden.npz`; it was run on the class-per-model code that the composition
replaced, so the test compares the composed models with that code's numbers.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

GOLDEN = Path(__file__).resolve().parent / "fixtures" / "models-golden.npz"

# non-default values of the models' own parameters (those the model has are used)
OWN = {
    "n_speed": 0.4,
    "kappa": 1.2,
    "climb": 0.1,
    "fill": 0.03,
    "correction": np.array([[0.3, -0.4, 0.2], [0.5, 0.25, -0.6]]),
}
TRAJECTORY_MODELS = ("paper", "derived", "persistent-lift", "hybrid-ratchet")
DENSITY_MODELS = ("derived", "speed-amplitude-ratchet-fill", "persistent-lift", "hybrid-persistent-vc")


def _points(n=80):
    rng = np.random.default_rng(20261224)
    h = rng.uniform(0.07, 0.53, n)
    A = rng.uniform(0.05, 0.25, n)
    f = rng.uniform(1.0, 20.0, n)
    # and points at and beside the A/B switch of the paper's v_c at 4 Hz, A = 0.1 m
    import sinkrise as sr

    vc = sr.Params.paper().vc
    w = 2 * np.pi * 4.0
    hs = float(-vc.length * np.log(1.0 - 0.1 * w / vc.v_inf))
    h = np.concatenate([h, hs + np.array([-0.01, -1e-4, 0.0, 1e-4, 0.01])])
    A = np.concatenate([A, np.full(5, 0.1)])
    f = np.concatenate([f, np.full(5, 4.0)])
    return h, A, f


def _own_names(model) -> list[str]:
    """The model's own parameter names, whichever API the code has."""
    if hasattr(model, "own_fields"):
        return list(model.own_fields())
    return list(model.EXTRA)


def _perturbed(model):
    names = _own_names(model)
    vals = {k: OWN[k] for k in names if k in OWN}
    if "correction" in vals:
        mask = _mask(model)
        vals["correction"] = OWN["correction"] * mask
    return model.with_values(vals)


def _mask(model):
    if hasattr(model, "mechanisms"):
        for m in model.mechanisms:
            if hasattr(m, "mask"):
                return np.ones((2, 3)) if m.mask is None else np.asarray(m.mask, float)
    return np.ones((2, 3)) if getattr(model, "MASK", None) is None else np.asarray(model.MASK, float)


def _sample_own(model):
    try:
        from sinkrise.calibration import sample_mechanisms

        return sample_mechanisms(model)
    except ImportError:
        return model.sample_own()


PARTS = ("strokes", "trajectories", "density")


def compute(parts=PARTS) -> dict[str, np.ndarray]:
    """The reference values of `parts`: "strokes" (per-stroke values, rates, codes, regimes,
    gradients, integrands and prior draws of every model), "trajectories" and "density"."""
    import numpyro
    from numpyro.infer import Predictive
    from numpyro.infer.util import log_density

    import sinkrise as sr
    from sinkrise.calibration import make_batch, sample_theta
    from sinkrise.calibration import model as cal_model
    from sinkrise.synthetic import make_synthetic

    paper = sr.Params.paper()
    h, A, f = _points()
    out: dict[str, np.ndarray] = {}
    for name in sr.MODEL_NAMES if "strokes" in parts else ():
        for which, m0 in (("default", sr.resolve_model(name)), ("own", _perturbed(sr.resolve_model(name)))):
            for switch in ("soft", "clipped"):
                m = dataclasses.replace(m0, switch=switch)
                for smooth in (None, 0.02):
                    key = f"{name}/{which}/{switch}/{smooth}"
                    sink, rise = sr.per_stroke(h, A, f, paper, m, smooth)
                    out[f"{key}/sink"] = np.asarray(sink)
                    out[f"{key}/rise"] = np.asarray(rise)
                    out[f"{key}/rate"] = np.asarray(sr.depth_rate(h, A, f, paper, m, smooth))
                    out[f"{key}/code"] = np.asarray(sr.jump_code(h, A, f, paper, m, smooth))
            m = m0
            out[f"{name}/{which}/regime"] = np.asarray(sr.regime(h, A, f, paper, m))
            # gradients of dh/dt in C and in each own parameter, smooth, at 12 points
            names = [k for k in _own_names(m) if k in OWN]
            vals = m.values() if hasattr(m, "values") else {}

            def total(C, own, m=m):
                mm = m.with_values(own)
                return jnp.sum(sr.depth_rate(h[:12], A[:12], f[:12], sr.Params.paper(C=C), mm, 0.02))

            own0 = {k: jnp.asarray(vals[k], float) for k in names}
            gC, gown = jax.grad(total, argnums=(0, 1))(1770.0, own0)
            out[f"{name}/{which}/grad/C"] = np.asarray(gC)
            for k in names:
                out[f"{name}/{which}/grad/{k}"] = np.asarray(gown[k])
            # the integrands, where the model defines them
            t = np.linspace(-0.06, 0.06, 7)
            w = 2 * np.pi * 4.0
            out[f"{name}/{which}/resistance"] = np.asarray(
                jax.vmap(lambda s, m=m: m.resistance_force(s, 0.3, 0.1, w, paper))(t)
            )
            try:
                acc = jax.vmap(lambda s, m=m: m.lift_acceleration(s, 0.3, 0.1, w, paper))(t)
                out[f"{name}/{which}/lift"] = np.asarray(acc)
            except NotImplementedError:
                out[f"{name}/{which}/lift"] = np.array([np.nan])
        # prior draws of the model's own parameters (numpyro's site order decides the keys)
        m = sr.resolve_model(name)
        draws = Predictive(lambda m=m: _sample_own(m), num_samples=5)(jax.random.PRNGKey(3))
        for k, v in sorted(draws.items()):
            out[f"{name}/prior/{k}"] = np.asarray(v)
    for name in TRAJECTORY_MODELS if "trajectories" in parts else ():
        m = _perturbed(sr.resolve_model(name))
        for solver in ("diffrax", "quadrature"):
            tr = sr.simulate(0.1, 6.0, 0.3, paper, m, smooth=0.02, t1=8.0, n_save=17, solver=solver)
            out[f"{name}/trajectory/{solver}"] = np.asarray(tr.h)
    if "density" in parts:
        ts = make_synthetic(runs=[(0.1, 3.0, 0.4), (0.15, 8.0, 0.3)], t1=6.0, n_obs=9, seed=1)
        batch = make_batch(ts, paper)
    for name in DENSITY_MODELS if "density" in parts else ():
        args = (batch, paper, name, 0.02, True, "quadrature", "iid")
        with numpyro.handlers.seed(rng_seed=11):
            tr = numpyro.handlers.trace(lambda: (sample_theta(), _sample_own(sr.resolve_model(name)))).get_trace()
        point = {k: v["value"] for k, v in tr.items() if v["type"] == "sample"}
        point["sigma_model"] = jnp.asarray(0.004)
        lp, _ = log_density(cal_model, args, {}, point)
        out[f"{name}/log_density"] = np.asarray(lp)
    return out


if __name__ == "__main__":
    import sinkrise as sr

    sr.use_fast_compile()  # as the test suite (results do not depend on it)
    sr.enable_x64()
    values = compute()
    if GOLDEN.exists() and "--force" not in sys.argv:
        sys.exit(f"{GOLDEN} exists: the reference values are those of the code before the composition (--force)")
    GOLDEN.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(GOLDEN, **values)
    print(f"wrote {len(values)} arrays to {GOLDEN}")
