"""Fitting: a MAP point estimate with optax (used to initialise NUTS), then NUTS with several
chains (or, `FitSettings.sampler = "smc"`, tempered SMC, `_smc`), packaged as an arviz
InferenceData with diagnostics and provenance.

Sparse designs can give multimodal posteriors (benchmarks/README.md, SBC). The MAP fit therefore
starts from the best of many prior draws, and after sampling every MAP end point that is more
probable than half the draws yet outside all of them is recorded (`optima_outside_draws`,
provenance `map_optima_outside_draws`) and fails `diagnostics`: the sampler then missed a mode.
Tempered SMC weights such modes by their mass: on the 3-run SBC design NUTS's C_sink and beta
ranks piled at the ends (20 of 100 each, p 0.002), SMC's did not (14 and 13 of 100)."""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import time
from pathlib import Path
from typing import NamedTuple

import arviz as az
import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from .. import __version__
from .._atomic import atomic_path, refuse_overwrite
from .._params import Params
from .._validate import VARIANTS, check_choice
from ..data import TrajectorySet
from . import _programs as programs
from ._model import FIT_PARAMS, SOLVER_SETTINGS, make_batch, model

__all__ = [
    "MapResult",
    "map_fit",
    "laplace_covariance",
    "chain_starts",
    "NutsFit",
    "run_sampler",
    "SAMPLERS",
    "FitSettings",
    "calibrate",
    "diagnostics",
    "save_idata",
    "file_sha256",
]

VAR_NAMES = [*FIT_PARAMS, "sigma_model"]


class MapResult(NamedTuple):
    """A MAP fit: `values` (every site, constrained), `z` (the winning unconstrained point),
    `losses` (its potential per Adam step), `start_losses` (final potential of every start),
    `ends` (every start's end point, unconstrained, leading axis = start)."""

    values: dict
    z: dict
    losses: np.ndarray
    start_losses: np.ndarray
    ends: dict | None = None


def map_fit(model_fn, model_args, key, steps: int = 400, learning_rate: float = 0.05, n_starts: int = 8,
            n_screen: int = 256) -> MapResult:  # fmt: skip
    """Maximum a posteriori of `model_fn(*model_args)` by Adam on the unconstrained parameters,
    from `n_starts` starts run in parallel: the prior median and the `n_starts - 1` best (lowest
    potential) of `n_screen` independent prior draws. The best end point wins.

    The posterior can be multimodal, and on sparse designs the global mode can lie far from the
    prior median (simulation-based calibration on 3 runs: in about half the replicates whose
    C_sink and beta ranks fell at the ends, Adam from the true parameters reached a potential 6 to
    133 lower than the MAP from starts within +-1 of the prior median). Screening prior draws by
    their potential costs one batched evaluation, about `n_screen / n_starts` Adam steps, and
    found lower optima in all nine of those (benchmarks/README.md, SBC v5). `steps = 0` skips
    Adam: the best start is then the point estimate (enough for SMC, which starts from the prior
    and uses the MAP only for the multimodality check). It does not make the
    chains visit every mode: `optima_outside_draws` reports the ones they miss. The compiled
    programs are shared by every fit of the same shape (`_programs`)."""
    k_med, k_draw = jax.random.split(key)
    z_med = programs.prior_median_z(model_fn, model_args, k_med)
    starts = jax.tree_util.tree_map(lambda v: v[None], z_med)
    if n_starts > 1:
        draws = programs.prior_draws_z(model_fn, model_args, k_draw, max(int(n_screen), n_starts - 1))
        pe = np.asarray(programs.potential(model_fn, model_args, draws))
        best = np.argsort(np.where(np.isfinite(pe), pe, np.inf), kind="stable")[: n_starts - 1]
        picked = jax.tree_util.tree_map(lambda v: v[best], draws)
        starts = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b]), starts, picked)
    if steps > 0:
        xs, losses, final = programs.adam_map(model_fn, model_args, starts, steps, learning_rate)
    else:  # no optimisation (e.g. before SMC, which needs no MAP): the best start is the point estimate
        final = programs.potential(model_fn, model_args, starts)
        final = jnp.where(jnp.isfinite(final), final, jnp.inf)
        xs, losses = starts, final[:, None]
    best = int(jnp.argmin(final))
    z = jax.tree_util.tree_map(lambda x: x[best], xs)
    values = jax.tree_util.tree_map(
        lambda x: x[0], programs.constrain(model_fn, model_args, {k: v[None] for k, v in z.items()})
    )

    return MapResult(dict(values), z, np.asarray(losses[best]), np.asarray(final), dict(xs))


def laplace_covariance(model_fn, model_args, z: dict, eps: float = 1e-3):
    """Inverse Hessian of the potential at `z` (unconstrained, ravelled in sorted-site order), from
    central differences of its autodiff gradient at the 2 d points z +- eps e_i, evaluated in one
    batch (the solver's adjoint supports reverse mode only; `eps` is large against the adaptive
    solver's gradient noise, small against posterior widths). Eigenvalues are floored at 1e-3 of
    the largest, so a nearly flat or slightly non-convex direction gets a wide but finite scale.
    Returns None when the Hessian is not finite (then NUTS starts from the identity)."""
    flat, unravel = ravel_pytree(z)
    d = flat.size
    steps = jnp.concatenate([jnp.eye(d), -jnp.eye(d)]) * eps
    points = jax.vmap(unravel)(flat + steps)
    _, grads = programs.potential_and_grad(model_fn, model_args, points)
    g = np.asarray(jax.vmap(lambda gi: ravel_pytree(gi)[0])(grads))
    H = (g[:d] - g[d:]) / (2 * eps)
    H = 0.5 * (H + H.T)
    if not np.all(np.isfinite(H)):
        return None
    lam, vec = np.linalg.eigh(H)
    lam = np.maximum(lam, 1e-3 * lam.max())
    return (vec / lam) @ vec.T


def chain_starts(z: dict, cov, key, n_chains: int, spread: float = 1.0, jitter: float = 0.1) -> dict:
    """Dispersed starting points for `n_chains` chains (leading axis = chain): independent draws
    from the Laplace approximation N(z, spread^2 cov) at the MAP point `z` (ravelled in
    sorted-site order, as `laplace_covariance` returns it), or, without a covariance, `z` plus
    uniform noise of +-`spread` `jitter` in every unconstrained coordinate; `spread = 0` starts
    every chain at `z`. Starting every chain at the MAP would let R-hat miss a chain that cannot
    leave its start; Laplace-dispersed starts cover the posterior's bulk (NUTS falls back to `z`
    for a draw that lands where the potential is not finite)."""
    flat, unravel = ravel_pytree(z)
    d = flat.size
    if cov is None:
        step = jax.random.uniform(key, (n_chains, d), minval=-jitter, maxval=jitter) * spread
    else:
        lam, vec = np.linalg.eigh(np.asarray(cov))
        root = vec * np.sqrt(np.maximum(lam, 0.0)) * spread
        step = jax.random.normal(key, (n_chains, d)) @ jnp.asarray(root).T
    return jax.vmap(unravel)(flat + step)


def optima_outside_draws(fit: MapResult, chains: programs.Chains) -> list[dict]:
    """The MAP fit's end points that the chains did not reach: potential below the median
    potential of the draws, and a Mahalanobis distance from the draws' mean (in the draws'
    covariance, unconstrained coordinates) beyond that of every draw. A unimodal posterior has no
    such point (a point more probable than half the draws lies inside their bulk), so each one is
    a mode the chains missed, and the pooled draws are then not the posterior. Found in
    simulation-based calibration on 3 runs: replicate 3 has two optima of potential -127.4 and
    -125.9 (draws' median -124.3) past a barrier of about 145 on the straight line between them;
    the chains stayed at one, and the other lies 14 such distances from the draws' mean (every
    draw within 6.1). Returns [{"start", "potential", "distance", "draws_max_distance",
    "draws_median_potential"}]."""
    if fit.ends is None:
        return []
    n_chains, n_draws = chains.diverging.shape
    flat = lambda tree: jax.vmap(lambda t: ravel_pytree(t)[0])(tree)  # noqa: E731
    X = np.asarray(flat({k: np.asarray(v).reshape(n_chains * n_draws, *v.shape[2:]) for k, v in chains.z.items()}))
    ends = np.asarray(flat(fit.ends))
    mu, cov = X.mean(axis=0), np.cov(X.T) + 1e-12 * np.eye(X.shape[1])
    dist2 = lambda Y: np.einsum("ij,ij->i", Y - mu, np.linalg.solve(cov, (Y - mu).T).T)  # noqa: E731
    d_draws, d_ends = np.sqrt(dist2(X).max()), np.sqrt(dist2(ends))
    u_med = float(np.median(np.asarray(chains.potential_energy)))
    pot = np.asarray(fit.start_losses)
    return [{"start": int(i), "potential": float(pot[i]), "distance": float(d_ends[i]),
             "draws_max_distance": float(d_draws), "draws_median_potential": u_med}
            for i in range(len(pot)) if np.isfinite(pot[i]) and pot[i] < u_med and d_ends[i] > d_draws]  # fmt: skip


class NutsFit:
    """A finished NUTS fit: the chains (`programs.Chains`), their constrained samples (every
    latent and deterministic site, leading axes (chain, draw)) and the model they sampled.
    `get_samples` / `get_extra_fields` read like numpyro's `MCMC`."""

    def __init__(self, chains: programs.Chains, model_fn, model_args, sampler: str = "nuts"):
        self.chains, self.model_fn, self.model_args, self.sampler = chains, model_fn, model_args, sampler
        n_chains, n_draws = chains.diverging.shape
        flat = {k: np.asarray(v).reshape(n_chains * n_draws, *v.shape[2:]) for k, v in chains.z.items()}
        values = programs.constrain(model_fn, model_args, flat)
        self.samples = {k: np.asarray(v).reshape(n_chains, n_draws, *v.shape[1:]) for k, v in values.items()}

    def get_samples(self, group_by_chain: bool = False) -> dict:
        if group_by_chain:
            return dict(self.samples)
        return {k: v.reshape(-1, *v.shape[2:]) for k, v in self.samples.items()}

    def get_extra_fields(self, group_by_chain: bool = False) -> dict:
        c = self.chains
        out = {"diverging": c.diverging, "num_steps": c.num_steps, "accept_prob": c.accept_prob,
               "step_size": c.step_size, "potential_energy": c.potential_energy}  # fmt: skip
        return out if group_by_chain else {k: v.reshape(-1) for k, v in out.items()}

    def to_inference_data(self, log_likelihood=True, observed: dict | None = None, coords=None,
                          dims=None) -> az.InferenceData:  # fmt: skip
        """posterior, sample_stats (diverging, n_steps, tree_depth, acceptance_rate, step_size,
        lp), `observed` data, and the pointwise log_likelihood of every observed site
        (`log_likelihood=True`), of the named sites only (a sequence of names), or none (False)."""
        c = self.chains
        if self.sampler == "smc":  # no trajectories: the last stage's Metropolis acceptance and scale
            stats = {"diverging": c.diverging, "acceptance_rate": c.accept_prob, "step_size": c.step_size,
                     "lp": -c.potential_energy}  # fmt: skip
        else:
            stats = {"diverging": c.diverging, "n_steps": c.num_steps, "tree_depth": c.tree_depth,
                     "acceptance_rate": c.accept_prob, "step_size": c.step_size, "lp": -c.potential_energy}  # fmt: skip
        ll = None
        if log_likelihood:
            n_chains, n_draws = c.diverging.shape
            flat = self.get_samples()
            raw = programs.log_likelihood(self.model_fn, self.model_args, flat)
            names = raw if log_likelihood is True else log_likelihood
            ll = {k: np.asarray(raw[k]).reshape(n_chains, n_draws, *raw[k].shape[1:]) for k in names}
        return az.from_dict(posterior=self.samples, sample_stats=stats, log_likelihood=ll, observed_data=observed,
                            coords=coords, dims=dims)  # fmt: skip


@dataclasses.dataclass(frozen=True)
class FitSettings:
    """Sampler settings (recorded in the output's provenance)."""

    variant: str = "derived"
    smooth: float | None = 0.02
    sampler: str = "nuts"  # or "smc": tempered SMC (blackjax, `_smc`), `chains` populations of `draws` particles
    chains: int = 4
    warmup: int = 500
    draws: int = 500
    seed: int = 0
    target_accept: float = 0.9
    max_tree_depth: int = 8
    map_steps: int = 400
    map_starts: int = 16
    dense_mass: bool = True
    init_spread: float = 1.0  # chain starts: Laplace draws scaled by this (0: every chain at the MAP)
    ppc_draws: int = 100
    progress: bool = True
    solver: str = "diffrax"  # the likelihood's trajectory solver: "diffrax" or "quadrature"
    smc_ess: float = 0.5  # SMC: effective sample size kept per tempering stage, as a fraction
    smc_steps: int = 25  # SMC: random-walk Metropolis steps per particle and stage

    def __post_init__(self):
        check_choice("sampler", self.sampler, SAMPLERS, ValueError)
        check_choice("variant", self.variant, VARIANTS, ValueError)
        if not (0.0 < self.smc_ess < 1.0):
            raise ValueError(f"`smc_ess` must lie in (0, 1), got {self.smc_ess}")
        check_choice("solver", self.solver, SOLVER_SETTINGS, ValueError)
        if not (int(self.smc_steps) >= 1):
            raise ValueError(f"`smc_steps` must be >= 1, got {self.smc_steps}")


SAMPLERS = ("nuts", "smc")


def file_sha256(path) -> str:
    h = hashlib.sha256()
    p = Path(path)
    files = sorted(p.rglob("*")) if p.is_dir() else [p]
    for f in files:
        if f.is_file():
            h.update(f.read_bytes())
    return h.hexdigest()


@contextlib.contextmanager
def solver_errors_as_nan():
    """While tracing inside this context, a runtime check of the solver stack (equinox
    `error_if`, e.g. lineax refusing a non-finite input in the event root-finder's Newton solve)
    returns NaN instead of raising. Used around the fits: a leapfrog step or Adam step into a
    region where one trajectory's solve breaks down must become a rejected point (NaN potential
    = a divergence for NUTS, a skipped step for the MAP fit), not a crash of the whole fit.
    Programs traced outside it keep equinox's default (raise). equinox caches its jitted check
    per signature, so that cache is cleared on entry and exit (all of JAX's caches where equinox
    no longer exposes it)."""
    try:
        import equinox._errors as eqx_errors
    except ImportError:  # pragma: no cover - equinox internals moved; keep the default
        yield
        return
    old = getattr(eqx_errors, "EQX_ON_ERROR", None)
    if old is None:  # pragma: no cover
        yield
        return
    cached = getattr(getattr(eqx_errors, "branched_error_if_impl_jit", None), "_cached", None)
    clear = cached.clear_cache if hasattr(cached, "clear_cache") else jax.clear_caches
    clear()
    eqx_errors.EQX_ON_ERROR = "nan"
    try:
        yield
    finally:
        eqx_errors.EQX_ON_ERROR = old
        clear()


def run_sampler(model_fn, model_args, settings: FitSettings, key):
    """The fitting recipe shared by `calibrate`, the claims fit and the SBC: multi-start MAP, then
    `settings.sampler`. NUTS: a Laplace covariance at the MAP as the initial (dense) inverse mass
    matrix and `settings.chains` vectorised chains started from independent draws of that Laplace
    approximation (`chain_starts`). SMC: blackjax's tempered SMC from the sample sites' base
    densities (`_smc.smc_chains`, `settings.chains` populations of `settings.draws` particles,
    `settings.smc_steps` Metropolis steps per stage); the MAP then serves
    the multimodality check and the provenance only. Returns (NutsFit, MapResult, timings).
    The compiled programs are shared by every fit of the same model, static arguments and shapes.
    Solver breakdowns at extreme parameters are rejections, not errors (`solver_errors_as_nan`)."""
    with solver_errors_as_nan():
        return _run_sampler(model_fn, model_args, settings, key)


def _run_sampler(model_fn, model_args, settings: FitSettings, key):
    k_map, k_mcmc = jax.random.split(key)
    t0 = time.perf_counter()
    fit = map_fit(model_fn, model_args, k_map, steps=settings.map_steps, n_starts=settings.map_starts)
    nuts = settings.sampler == "nuts"
    cov = laplace_covariance(model_fn, model_args, fit.z) if (settings.dense_mass and nuts) else None
    t_map = time.perf_counter() - t0
    t0 = time.perf_counter()
    extra = {}
    if nuts:
        z_init = chain_starts(fit.z, cov, jax.random.fold_in(k_mcmc, 1), settings.chains, settings.init_spread)
        chains = programs.nuts_chains(
            model_fn, model_args, z_init, cov, k_mcmc, warmup=settings.warmup, draws=settings.draws,
            target_accept=settings.target_accept, max_tree_depth=settings.max_tree_depth,
            dense_mass=settings.dense_mass, progress=settings.progress, z_fallback=fit.z,
        )  # fmt: skip
    else:
        from ._smc import smc_chains

        res = smc_chains(model_fn, model_args, k_mcmc, chains=settings.chains, particles=settings.draws,
                         ess_target=settings.smc_ess, num_mcmc_steps=settings.smc_steps,
                         progress=settings.progress)  # fmt: skip
        chains = res.chains
        extra = {"smc_betas": [b.tolist() for b in res.betas], "smc_log_evidence": res.log_evidence.tolist(),
                 "smc_stages": res.stages.tolist(), "smc_acceptance": res.acceptance.tolist()}  # fmt: skip
    result = NutsFit(chains, model_fn, model_args, sampler=settings.sampler)
    t_sample = time.perf_counter() - t0
    timing = {"map": t_map, "sample": t_sample, "sampler": settings.sampler,
              "mass_init": "laplace" if cov is not None else ("identity" if nuts else "none (smc)"),
              "optima_outside_draws": optima_outside_draws(fit, chains), **extra}  # fmt: skip
    if nuts:
        timing["nuts"] = t_sample
    return result, fit, timing


def fit_provenance(settings: FitSettings, fit: MapResult, timing: dict, base: Params, data_files=()) -> dict:
    """Provenance attributes common to every fit: package version, data hashes, variant, smooth,
    seed, sampler settings, MAP values, mass-matrix start, wall times and the fixed parameters."""
    return {
        "sinkrise_version": __version__,
        "data_sha256": json.dumps({str(f): file_sha256(f) for f in data_files}),
        "variant": settings.variant,
        "smooth": "none" if settings.smooth is None else settings.smooth,
        "seed": settings.seed,
        "sampler": json.dumps(dataclasses.asdict(settings)),
        "map_values": json.dumps({k: float(fit.values[k]) for k in VAR_NAMES if k in fit.values}),
        "mass_matrix_init": timing["mass_init"],
        "wall_time_map_s": timing["map"],
        "wall_time_sampling_s": timing["sample"],
        **({"wall_time_nuts_s": timing["nuts"]} if "nuts" in timing else {}),
        **{k: json.dumps(v) for k, v in timing.items() if k.startswith("smc_")},
        "map_optima_outside_draws": json.dumps(timing.get("optima_outside_draws", [])),
        "base_params": json.dumps({k: float(getattr(base, k)) for k in ("R", "rho_m", "rho_b", "H", "g", "eta")}),
    }


def calibrate(data: TrajectorySet, settings: FitSettings = FitSettings(), base: Params | None = None,
              data_files=(), pad_to: int | None = None) -> az.InferenceData:  # fmt: skip
    """MAP then NUTS on `data`; returns InferenceData with posterior, sample_stats, log_likelihood
    (one value per run), posterior_predictive, observed_data and provenance attributes. Fits of
    datasets with the same number of runs and observations per run (`pad_to`, see `make_batch`)
    reuse one another's compiled programs."""
    base = Params.paper() if base is None else base
    batch = make_batch(data, base, pad_to)
    key = jax.random.PRNGKey(settings.seed)
    k_fit, k_pp = jax.random.split(key)
    args = (batch, base, settings.variant, settings.smooth)
    mcmc, fit, timing = run_sampler(model, (*args, True, settings.solver), settings, k_fit)
    samples = mcmc.get_samples()
    n = len(samples["C"])
    take = np.linspace(0, n - 1, min(settings.ppc_draws, n)).astype(int)
    thinned = {k: v[take] for k, v in samples.items()}
    pp = programs.predictive(model, (*args, False, settings.solver), thinned, k_pp)
    run_ids = [r.run_id for r in data.runs]
    # the prior and support factors are not data: LOO sees the trajectories only
    idata = mcmc.to_inference_data(log_likelihood=["h"], observed={"h": np.asarray(batch.h)}, coords={"run": run_ids},
                                   dims={"h": ["run", "obs"]})  # fmt: skip
    idata.add_groups(
        posterior_predictive={"h": np.asarray(pp["h"])[None]}, coords={"run": run_ids}, dims={"h": ["run", "obs"]}
    )
    losses, starts = fit.losses, fit.start_losses
    prov = fit_provenance(settings, fit, timing, base, data_files)
    prov |= {
        "run_ids": json.dumps([r.run_id for r in data.runs]),
        "map_final_loss": float(losses[-1]),
        "map_start_losses": json.dumps([float(x) for x in starts]),
        "ppc_draw_index": json.dumps(take.tolist()),
        "mask": json.dumps(np.asarray(batch.mask).astype(int).tolist()),
        "obs_times": json.dumps(np.asarray(batch.t).tolist()),
        "runs_meta": json.dumps(
            [
                {"run_id": r.run_id, "A": r.A, "f": r.f, "h0": r.h0, "R": r.R, "rho_m": r.rho_m, "H": float(b)}
                for r, b in zip(data.runs, np.asarray(batch.H))
            ]
        ),  # fmt: skip
    }
    for group in idata.groups():
        getattr(idata, group).attrs.update(prov)
    return idata


def diagnostics(idata: az.InferenceData, rhat_max: float = 1.01, ess_min: float = 100.0) -> tuple[bool, str, object]:
    """(passed, report text, az.summary table). Fails on R-hat >= rhat_max, bulk or tail ESS below
    `ess_min`, or any divergence."""
    names = [k for k in VAR_NAMES if k in idata.posterior]  # a claims fit has no sigma_model
    summary = az.summary(idata, var_names=names, round_to="none")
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
    missed = json.loads(idata.posterior.attrs.get("map_optima_outside_draws", "[]"))
    if missed:
        pots = ", ".join(f"{m['potential']:.1f}" for m in missed)
        far = max(m["distance"] for m in missed)
        problems.append(
            f"posterior multimodal: {len(missed)} MAP optima (potential {pots}, below the draws' median "
            f"{missed[0]['draws_median_potential']:.1f}) lie outside every draw (Mahalanobis "
            f"distance up to {far:.1f} > {missed[0]['draws_max_distance']:.1f}): the sampler missed a mode"
            + ("" if json.loads(idata.posterior.attrs.get("sampler", "{}")).get("sampler") == "smc"
               else " (tempered SMC, `--sampler smc`, samples across modes)")
        )  # fmt: skip
    passed = not problems
    head = "DIAGNOSTICS PASSED" if passed else "WARNING: DIAGNOSTICS FAILED: " + "; ".join(problems)
    text = head + "\n" + summary[["mean", "sd", "hdi_3%", "hdi_97%", "r_hat", "ess_bulk", "ess_tail"]].to_string()
    text += f"\ndivergences: {div}"
    return passed, text, summary


def save_idata(idata: az.InferenceData, path, force: bool = False) -> Path:
    """Write to netCDF atomically; refuses to overwrite unless `force`."""
    path = Path(path)
    refuse_overwrite(path, force)
    with atomic_path(path) as tmp:
        idata.to_netcdf(str(tmp), engine="h5netcdf")
    return path
