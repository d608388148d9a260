"""Fitting: a MAP point estimate with optax (used to initialise NUTS), then NUTS with several
chains, packaged as an arviz InferenceData with diagnostics and provenance."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import time
from pathlib import Path

import arviz as az
import jax
import jax.numpy as jnp
import numpy as np
import optax
from numpyro.infer import MCMC, NUTS, Predictive, init_to_median, init_to_uniform, init_to_value
from numpyro.infer.util import initialize_model

from .. import __version__
from .._params import Params
from ..data import TrajectorySet
from ._model import FIT_PARAMS, make_batch, model

__all__ = ["map_fit", "FitSettings", "calibrate", "diagnostics", "save_idata", "file_sha256"]

VAR_NAMES = [*FIT_PARAMS, "sigma_model"]


def map_fit(batch, base: Params, variant: str, smooth, key, steps: int = 400, learning_rate: float = 0.05,
            n_starts: int = 8):  # fmt: skip
    """Maximum a posteriori by Adam on the unconstrained parameters, from `n_starts` starts (the
    prior median and draws uniform in (-2, 2) around it in unconstrained space), run in parallel;
    the posterior can be multimodal, so the best end point wins. Returns (values, losses of the
    winning start, final losses of all starts)."""
    args = (batch, base, variant, smooth)
    keys = jax.random.split(key, n_starts)
    inits = [initialize_model(keys[0], model, model_args=args, init_strategy=init_to_median())]
    inits += [initialize_model(k, model, model_args=args, init_strategy=init_to_uniform(radius=2.0)) for k in keys[1:]]
    potential = inits[0].potential_fn
    z0 = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *[i.param_info.z for i in inits])
    opt = optax.adam(learning_rate)

    def run(x0):
        def step(carry, _):
            x, state = carry
            loss, g = jax.value_and_grad(potential)(x)
            # a non-finite gradient (a rare corner of parameter space) skips the update
            ok = jnp.all(jnp.array([jnp.all(jnp.isfinite(v)) for v in jax.tree_util.tree_leaves(g)])) & jnp.isfinite(
                loss
            )
            updates, new_state = opt.update(g, state, x)
            new_x = optax.apply_updates(x, updates)
            x = jax.tree_util.tree_map(lambda a, b: jnp.where(ok, a, b), new_x, x)
            return (x, new_state), jnp.where(jnp.isfinite(loss), loss, jnp.inf)

        (x, _), losses = jax.lax.scan(step, (x0, opt.init(x0)), None, length=steps)
        return x, losses, potential(x)

    xs, losses, final = jax.jit(jax.vmap(run))(z0)
    final = jnp.where(jnp.isfinite(final), final, jnp.inf)
    best = int(jnp.argmin(final))
    values = inits[0].postprocess_fn(jax.tree_util.tree_map(lambda x: x[best], xs))
    return {k: values[k] for k in VAR_NAMES}, np.asarray(losses[best]), np.asarray(final)


@dataclasses.dataclass(frozen=True)
class FitSettings:
    """Sampler settings (recorded in the output's provenance)."""

    variant: str = "derived"
    smooth: float | None = 0.02
    chains: int = 4
    warmup: int = 500
    draws: int = 500
    seed: int = 0
    target_accept: float = 0.9
    max_tree_depth: int = 8
    map_steps: int = 250
    map_starts: int = 16
    dense_mass: bool = True
    ppc_draws: int = 100
    progress: bool = True


def file_sha256(path) -> str:
    h = hashlib.sha256()
    p = Path(path)
    files = sorted(p.rglob("*")) if p.is_dir() else [p]
    for f in files:
        if f.is_file():
            h.update(f.read_bytes())
    return h.hexdigest()


def calibrate(data: TrajectorySet, settings: FitSettings = FitSettings(), base: Params | None = None,
              data_files=()) -> az.InferenceData:  # fmt: skip
    """MAP then NUTS on `data`; returns InferenceData with posterior, sample_stats, log_likelihood
    (one value per run), posterior_predictive, observed_data and provenance attributes."""
    base = Params.paper() if base is None else base
    batch = make_batch(data, base)
    key = jax.random.PRNGKey(settings.seed)
    k_map, k_mcmc, k_pp = jax.random.split(key, 3)
    t0 = time.perf_counter()
    map_values, losses, starts = map_fit(
        batch, base, settings.variant, settings.smooth, k_map, steps=settings.map_steps, n_starts=settings.map_starts
    )
    t_map = time.perf_counter() - t0
    kernel = NUTS(
        model, init_strategy=init_to_value(values=map_values), target_accept_prob=settings.target_accept,
        max_tree_depth=settings.max_tree_depth, dense_mass=settings.dense_mass,
    )  # fmt: skip
    mcmc = MCMC(
        kernel, num_warmup=settings.warmup, num_samples=settings.draws, num_chains=settings.chains,
        chain_method="vectorized", progress_bar=settings.progress,
    )  # fmt: skip
    t0 = time.perf_counter()
    mcmc.run(k_mcmc, batch, base, settings.variant, settings.smooth, extra_fields=("diverging",))
    t_mcmc = time.perf_counter() - t0
    samples = mcmc.get_samples()
    n = len(samples["C"])
    take = np.linspace(0, n - 1, min(settings.ppc_draws, n)).astype(int)
    thinned = {k: v[take] for k, v in samples.items()}
    pp = Predictive(model, posterior_samples=thinned)(k_pp, batch, base, settings.variant, settings.smooth, False)
    idata = az.from_numpyro(mcmc, log_likelihood=True)
    pp_h = np.asarray(pp["h"])
    idata.add_groups(
        posterior_predictive={"h": pp_h[None]},
        dims={"h": ["run", "obs"]},
        coords={"run": [r.run_id for r in data.runs]},
    )
    idata.observed_data = (
        idata.observed_data.assign_coords(h_dim_0=[r.run_id for r in data.runs])
        if "h_dim_0" in idata.observed_data.dims
        else idata.observed_data
    )
    prov = {
        "sinkrise_version": __version__,
        "data_sha256": json.dumps({str(f): file_sha256(f) for f in data_files}),
        "variant": settings.variant,
        "smooth": "none" if settings.smooth is None else settings.smooth,
        "seed": settings.seed,
        "sampler": json.dumps(dataclasses.asdict(settings)),
        "run_ids": json.dumps([r.run_id for r in data.runs]),
        "map_values": json.dumps({k: float(v) for k, v in map_values.items()}),
        "map_final_loss": float(losses[-1]),
        "map_start_losses": json.dumps([float(x) for x in starts]),
        "wall_time_map_s": t_map,
        "wall_time_nuts_s": t_mcmc,
        "ppc_draw_index": json.dumps(take.tolist()),
        "mask": json.dumps(np.asarray(batch.mask).astype(int).tolist()),
        "obs_times": json.dumps(np.asarray(batch.t).tolist()),
        "runs_meta": json.dumps(
            [
                {"run_id": r.run_id, "A": r.A, "f": r.f, "h0": r.h0, "R": r.R, "rho_m": r.rho_m, "H": float(b)}
                for r, b in zip(data.runs, np.asarray(batch.H))
            ]
        ),  # fmt: skip
        "base_params": json.dumps({k: float(getattr(base, k)) for k in ("R", "rho_m", "rho_b", "H", "g", "eta")}),
    }
    for group in idata.groups():
        getattr(idata, group).attrs.update(prov)
    return idata


def diagnostics(idata: az.InferenceData, rhat_max: float = 1.01, ess_min: float = 100.0) -> tuple[bool, str, object]:
    """(passed, report text, az.summary table). Fails on R-hat >= rhat_max, bulk or tail ESS below
    `ess_min`, or any divergence."""
    summary = az.summary(idata, var_names=VAR_NAMES, round_to="none")
    div = int(np.asarray(idata.sample_stats["diverging"]).sum())
    problems = []
    if float(summary["r_hat"].max()) >= rhat_max:
        problems.append(f"R-hat up to {summary['r_hat'].max():.3f} (>= {rhat_max})")
    if float(summary["ess_bulk"].min()) < ess_min:
        problems.append(f"bulk ESS down to {summary['ess_bulk'].min():.0f} (< {ess_min:g})")
    if float(summary["ess_tail"].min()) < ess_min:
        problems.append(f"tail ESS down to {summary['ess_tail'].min():.0f} (< {ess_min:g})")
    if div:
        problems.append(f"{div} divergent transitions")
    passed = not problems
    head = "DIAGNOSTICS PASSED" if passed else "WARNING: DIAGNOSTICS FAILED: " + "; ".join(problems)
    text = head + "\n" + summary[["mean", "sd", "hdi_3%", "hdi_97%", "r_hat", "ess_bulk", "ess_tail"]].to_string()
    text += f"\ndivergences: {div}"
    return passed, text, summary


def save_idata(idata: az.InferenceData, path, force: bool = False) -> Path:
    """Write to netCDF atomically; refuses to overwrite unless `force`."""
    path = Path(path)
    if path.exists() and not force:
        raise FileExistsError(f"refusing to overwrite existing {path} (use --force)")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    idata.to_netcdf(str(tmp), engine="h5netcdf")
    os.replace(tmp, path)
    return path
