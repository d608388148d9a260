"""The `sinkrise` command-line tool.

Every user error (bad parameter, missing or malformed file, existing output without `--force`)
exits with status 2 and one line on stderr; no traceback reaches the user.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
import warnings
from pathlib import Path

__all__ = ["main", "UserError"]


class UserError(Exception):
    """An error caused by the user's input; reported as one line, exit status 2."""


class _HelpFormatter(argparse.HelpFormatter):
    """Every option's help ends with its default (where it has one and does not say it already)."""

    def _get_help_string(self, action):
        text = action.help or ""
        default = action.default
        shown = default is not None and default is not False and default != [] and default is not argparse.SUPPRESS
        if shown and "default" not in text and action.option_strings:
            text += " (default: %(default)s)"
        return text


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", _HelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message):  # one line, exit 2 (argparse's default prints the usage too)
        raise UserError(f"{self.prog}: {message}")


def _finite(name):
    def parse(text):
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"`{name}` must be a number, got {text!r}") from None
        return value

    return parse


def _check_new(path: Path, force: bool) -> Path:
    """`path`, once it is known that it may be written: not an existing file (unless `force`), and
    under a folder that exists or can be made (checked before any computation)."""
    if path.exists() and not force:
        raise UserError(f"refusing to overwrite existing {path} (use --force)")
    above = path.absolute().parent
    while not above.exists():
        above = above.parent
    if not above.is_dir():
        raise UserError(f"cannot write {path}: {above} is not a folder")
    if not os.access(above, os.W_OK | os.X_OK):
        raise UserError(f"cannot write {path}: {above} is not writable")
    return path


# the Params fields with a command-line flag (all scalar fields but g)
_CLI_FIELDS = ("R", "rho_m", "rho_b", "H", "C", "C_sink", "alpha", "beta", "eta")


def _params_from_args(args):
    from ._params import Params

    overrides = {}
    for name in _CLI_FIELDS:
        value = getattr(args, name, None)
        if value is not None:
            overrides[name] = value
    return Params.paper(**overrides)


def _add_param_args(p, default_variant="derived"):
    g = p.add_argument_group("model parameters (default: the paper's)")
    from ._params import FIELD_UNITS
    from ._registry import MODEL_NAMES

    for name in _CLI_FIELDS:
        unit = FIELD_UNITS[name]
        g.add_argument(f"--{name.replace('_', '-')}", dest=name, type=_finite(name), help=f"{name} ({unit})")
    p.add_argument("--model", "--variant", dest="variant", metavar="NAME", default=default_variant,
                   help=f"the model: {', '.join(MODEL_NAMES)}{' or both (paper and derived)' if default_variant == 'both' else ''} "
                        f"(default: {default_variant}; `--variant` is the old name)")  # fmt: skip
    p.add_argument("--smooth", type=_finite("smooth"), default=None,
                   help="logistic width of the regime switches, in units of the switch variable (default: sharp)")  # fmt: skip


def _add_grid_args(p, na, nf):
    p.add_argument("--amin", type=_finite("amin"), default=0.05, help="smallest A (m)")
    p.add_argument("--amax", type=_finite("amax"), default=0.25, help="largest A (m)")
    p.add_argument("--na", type=int, default=na, help=f"number of amplitudes (default {na})")
    p.add_argument("--fmin", type=_finite("fmin"), default=1.0, help="smallest f (Hz)")
    p.add_argument("--fmax", type=_finite("fmax"), default=20.0, help="largest f (Hz)")
    p.add_argument("--nf", type=int, default=nf, help=f"number of frequencies (default {nf})")


def _params_dict(params):
    from ._params import FIELD_UNITS

    out = {k: float(getattr(params, k)) for k in FIELD_UNITS}
    out["vc"] = {type(params.vc).__name__: {k: float(v) for k, v in vars(params.vc).items()}}
    return out


def _none_if_not_finite(x):
    x = float(x)
    return x if math.isfinite(x) else None


def cmd_simulate(args):
    from . import _simulate
    from .plotting import plot_trajectory

    params = _params_from_args(args)
    plot = _check_new(Path(args.plot), args.force) if args.plot else None
    tr = _simulate.simulate(
        args.amplitude, args.frequency, args.h0, params, variant=args.variant, smooth=args.smooth,
        t1=args.t1, n_save=args.n_save, solver=args.solver,
    )  # fmt: skip
    import numpy as np

    t, h = np.asarray(tr.t), np.asarray(tr.h)
    te = float(tr.event_time)
    keep = t <= te
    t_out, h_out = list(t[keep]), list(h[keep])
    if math.isfinite(te) and (not t_out or t_out[-1] < te):
        t_out.append(te)
        h_out.append(float(h[~keep][0]) if (~keep).any() else float(h[-1]))
    result = {
        "fate": tr.fate_name,
        "event_time": _none_if_not_finite(tr.event_time),
        "equilibrium_depth": _none_if_not_finite(tr.equilibrium_depth),
        "initial_velocity": float(tr.initial_velocity),
        "t": [float(x) for x in t_out],
        "h": [float(x) for x in h_out],
        "inputs": {
            "amplitude": args.amplitude, "frequency": args.frequency, "h0": args.h0, "variant": args.variant,
            "smooth": args.smooth, "t1": args.t1, "params": _params_dict(params),
        },
        "solver_ok": bool(tr.solver_ok),
    }  # fmt: skip
    if plot is not None:
        fig = plot_trajectory(
            t_out, h_out, params, title=f"A = {args.amplitude} m, f = {args.frequency} Hz: {tr.fate_name}"
        )
        fig.savefig(plot, dpi=120)
    if args.json:
        print(json.dumps(result))
    else:
        eq, et = result["equilibrium_depth"], result["event_time"]
        print(f"fate: {result['fate']}")
        print(f"event time: {'-' if et is None else f'{et:.4g} s'}")
        print(f"equilibrium depth: {'-' if eq is None else f'{eq:.4g} m'}")
        print(f"initial velocity dh/dt(h0): {result['initial_velocity']:.4g} m/s (positive = sinking)")
    return 0


def cmd_phase_diagram(args):
    import numpy as np

    from ._phase import phase_diagram
    from .plotting import plot_phase_diagram

    params = _params_from_args(args)
    out = Path(args.out)
    variants = ["paper", "derived"] if args.variant == "both" else [args.variant]
    targets = []
    for v in variants:
        targets += [out / f"phase-{v}.nc", out / f"phase-{v}.png"]
    for path in targets:
        _check_new(path, args.force)
    out.mkdir(parents=True, exist_ok=True)
    A = np.linspace(args.amin, args.amax, args.na)
    f = np.linspace(args.fmin, args.fmax, args.nf)
    summary = {}
    for v in variants:
        ds = phase_diagram(params, v, A, f, h0=args.h0, t1=args.t1, smooth=args.smooth)
        ds.to_netcdf(out / f"phase-{v}.nc", engine="h5netcdf")
        plot_phase_diagram(ds).savefig(out / f"phase-{v}.png", dpi=120)
        counts = {name: int((ds["fate"].values == k).sum()) for k, name in enumerate(ds.attrs["fates"].split(","))}
        summary[v] = {"files": [str(out / f"phase-{v}.nc"), str(out / f"phase-{v}.png")], "fates": counts}
        if not args.json:
            print(f"{v}: wrote {out / f'phase-{v}.nc'} and .png; fates {counts}")
    if args.json:
        print(json.dumps(summary))
    return 0


def cmd_report(args):
    from .report import write_reproduction_report

    path = _check_new(Path(args.path), args.force)
    write_reproduction_report(path)
    print(f"wrote {path}")
    return 0


def _load_data(paths):
    from .data import TrajectorySet, load

    runs, attrs = [], {}
    for path in paths:
        ts = load(path)
        runs += ts.runs
        attrs[str(path)] = ts.attrs
    return TrajectorySet(runs, attrs).validate(", ".join(map(str, paths)))


@contextlib.contextmanager
def _sampler_failure_as_user_error():
    """A sampler that cannot proceed (SMC degeneracy: no prior draw fits the data), or a fit whose
    result would hold a non-finite value (`FitError`), is reported in one line, like bad input,
    not as a traceback."""
    from .calibration import FitError, SmcError

    try:
        yield
    except (SmcError, FitError) as e:
        raise UserError(str(e)) from None


def cmd_calibrate(args):
    from ._atomic import write_text
    from ._model import Model
    from ._registry import MODELS
    from ._validate import check_choice
    from .calibration import (
        LIKELIHOODS,
        SAMPLERS,
        SMC_KERNELS,
        SOLVER_SETTINGS,
        FitSettings,
        calibrate,
        diagnostics,
        save_idata,
    )

    out = _check_new(Path(args.out), args.force)
    report = _check_new(out.with_suffix(".txt"), args.force)
    _check_fit_sizes(args)
    check_choice("--model", args.variant, tuple(MODELS), UserError)
    if bool(args.data) == bool(args.claims):
        raise UserError("give either trajectory DATA files or `--claims FILE`, not both or neither")
    smooth = None if args.smooth == 0 else args.smooth
    check_choice("--sampler", args.sampler, SAMPLERS, UserError)
    check_choice("--solver", args.solver, SOLVER_SETTINGS, UserError)
    check_choice("--likelihood", args.likelihood, LIKELIHOODS, UserError)
    check_choice("--switch", args.switch, Model.SWITCHES, UserError)
    if args.claims and args.likelihood != "iid":
        raise UserError("`--likelihood` applies to trajectory data; a claims fit has its own likelihood")
    if args.sampler == "smc" and args.draws < 2:
        raise UserError(f"`--draws` (SMC particles per population) must be an integer >= 2, got {args.draws}")
    if args.smc_steps is not None and args.sampler != "smc":
        raise UserError("`--smc-steps` applies to `--sampler smc` only")
    if args.smc_steps is not None and args.smc_steps < 1:
        raise UserError(f"`--smc-steps` (Metropolis steps per particle and stage) must be an integer >= 1, "
                        f"got {args.smc_steps}")  # fmt: skip
    if args.smc_kernel is not None and args.sampler != "smc":
        raise UserError("`--smc-kernel` applies to `--sampler smc` only")
    if args.smc_kernel is not None:
        check_choice("--smc-kernel", args.smc_kernel, SMC_KERNELS, UserError)
    smc = {} if args.smc_steps is None else {"smc_steps": args.smc_steps}
    smc |= {} if args.smc_kernel is None else {"smc_kernel": args.smc_kernel}

    def say(text):  # with --json, stdout holds the JSON object only
        print(text, file=sys.stderr if args.json else sys.stdout)

    settings = FitSettings(variant=args.variant, smooth=smooth, sampler=args.sampler, chains=args.chains,
                           warmup=args.warmup, draws=args.draws, seed=args.seed, progress=not args.quiet,
                           solver=args.solver, likelihood=args.likelihood, switch=args.switch,
                           map_starts=args.map_starts,
                           map_steps=args.map_steps, **smc)  # fmt: skip
    if args.claims:
        from .calibration import calibrate_claims, fate_check, load_claims

        claims = load_claims(args.claims)
        say(
            f"calibrating to the claims in {args.claims} ({args.variant} variant, {args.chains} chains x {args.draws} draws)"
        )
        with _sampler_failure_as_user_error():
            idata = calibrate_claims(claims, settings, claims_file=args.claims)
        passed, text, _ = diagnostics(idata)
        if "fates" in claims:
            rows = fate_check(idata, claims, n_draws=min(100, args.chains * args.draws))
            agree = sum(r["agrees"] for r in rows)
            text += f"\nposterior predictive modal fate agrees with the claim at {agree}/{len(rows)} frequencies:\n"
            text += "\n".join(f"  f = {r['f']:g} Hz: claim {r['claim']}, modal {r['modal']} "
                               f"(P surface {r['p_surface']:.2f}, equilibrium {r['p_equilibrium']:.2f}, "
                               f"bottom {r['p_bottom']:.2f}, moving {r['p_moving']:.2f})" for r in rows)  # fmt: skip
    else:
        data = _load_data(args.data)
        say(f"calibrating {len(data)} runs ({args.variant} variant, {args.chains} chains x {args.draws} draws)")
        with _sampler_failure_as_user_error():
            idata = calibrate(data, settings, data_files=args.data)
        passed, text, _ = diagnostics(idata)
    save_idata(idata, out, force=args.force)
    write_text(report, text + "\n")
    if args.json:
        post = idata.posterior
        q = {k: [float(x) for x in post[k].quantile([0.05, 0.5, 0.95]).values] for k in post.data_vars
             if post[k].ndim == 2}  # fmt: skip
        print(json.dumps({"posterior": str(out), "report": str(report), "diagnostics_passed": bool(passed),
                          "quantiles_5_50_95": q}))  # fmt: skip
    else:
        print(text)
        print(f"wrote {out} and {report}")
    if not passed:
        print("sinkrise: WARNING: the fit failed its diagnostics; do not trust this posterior", file=sys.stderr)
    return 0


def cmd_ppc(args):
    import arviz as az
    import numpy as np

    from .calibration import is_posterior, observed_rise, ppc_plane, runs_of
    from .plotting import plot_ppc_plane, plot_run_bands

    src = Path(args.posterior)
    if not src.exists():
        raise UserError(f"{src}: file not found")
    out = Path(args.out)
    targets = [out / "ppc-plane.nc", out / "ppc-plane.png", out / "ppc-runs.png"]
    targets_arviz = [out / n for n in ("trace.png", "pair.png", "posterior.png", "loo-pit.png")]
    for t in targets + targets_arviz:
        _check_new(t, args.force)
    try:
        idata = az.from_netcdf(str(src))
        if not is_posterior(idata):
            raise KeyError("it records no fixed parameters (constant_data)")
    except Exception as e:  # noqa: BLE001 -- a file that is not a sinkrise posterior
        raise UserError(f"{src}: not a sinkrise posterior ({type(e).__name__}: {e})") from None
    out.mkdir(parents=True, exist_ok=True)
    setup = {} if args.bed_depth is None else {"H": args.bed_depth}
    ds = ppc_plane(idata, np.linspace(args.amin, args.amax, args.na), np.linspace(args.fmin, args.fmax, args.nf),
                   h0=args.h0, t1=args.t1, n_draws=args.draws, setup=setup)  # fmt: skip
    ds.to_netcdf(targets[0], engine="h5netcdf")
    runs = runs_of(idata)
    if runs:
        runs = [dict(r, v_obs=v) for r, v in zip(runs, observed_rise(idata))]
    plot_ppc_plane(ds, runs).savefig(targets[1], dpi=110)
    if runs:  # a trajectory fit: bands against every run (a claims fit has no runs)
        plot_run_bands(idata).savefig(targets[2], dpi=110)
    else:
        targets = targets[:2]
    from .plotting import write_arviz_plots

    targets += write_arviz_plots(idata, out)
    print(f"wrote {', '.join(map(str, targets))}")
    return 0


def cmd_dem_run(args):
    from . import data as data_mod
    from .dem import preset, runner
    from .dem.campaign import run_id
    from .dem.dataset import trajectory_run

    overrides = dict(kv.split("=", 1) for kv in args.set)
    cfg = preset(args.preset, **{k: type(getattr(preset(args.preset), k))(v) for k, v in overrides.items()})
    out = _check_new(Path(args.out), args.force) if args.out else None
    work = Path(args.workdir)
    rid = run_id(cfg, args.amplitude, args.frequency)
    res = runner.run(cfg, args.amplitude, args.frequency, args.duration, work / rid, bed=runner.settle(cfg, work / "bed"),
                     nprocs=args.np, chunk_time=args.chunk,
                     progress=lambda t, T: print(f"{rid}: {t:.2f}/{T:g} s simulated", flush=True))  # fmt: skip
    print(
        f"{rid}: {res.end} after {res.series['t'][-1]:.3f} s; depth {res.series['depth'][0]:.3f} -> {res.series['depth'][-1]:.3f} m"
    )
    if out is not None:
        meta = dict(res.meta, run_id=rid, end=res.end)
        ts = data_mod.TrajectorySet([trajectory_run(meta, res.series)])
        data_mod.save(ts, out, overwrite=args.force)
        print(f"wrote {out}")
    return 0


def cmd_dem_campaign(args):
    from .dem.campaign import CampaignFailed, load_spec, run_campaign
    from .dem.dataset import build_dataset
    from .dem.engine import connect

    def rebuild(records):
        paths = build_dataset(records, args.out, name=args.name)
        print(f"dataset updated: {', '.join(map(str, paths))}", flush=True)

    if args.cores < 1:
        raise UserError(f"`--cores` must be an integer >= 1, got {args.cores}")
    spec = load_spec(args.spec)  # a bad spec is an error before any engine starts
    records = Path(args.records) if args.records else Path(args.workdir) / "records"
    nprocs = int(spec.get("nprocs", 1))
    client, close = connect(args.scheduler, args.cluster, args.cluster_config, n_workers=max(1, args.cores // nprocs))
    try:
        done = run_campaign(args.spec, args.workdir, cores=args.cores, log=sys.stdout, on_record=rebuild,
                            records=records, client=client, progress_bar=not args.quiet)  # fmt: skip
    except CampaignFailed as e:
        print(f"sinkrise: campaign incomplete: {e}", file=sys.stderr)
        return 1
    finally:
        close()
    if done:
        rebuild(records)
    print(f"{len(done)} runs finished")
    return 0


def cmd_dem_status(args):
    from .dem.campaign import campaign_status

    records = Path(args.records)
    if not records.is_dir():
        raise UserError(f"{records}: no such records folder")
    st = campaign_status(records, args.spec)
    if args.json:
        print(json.dumps(st, indent=1))
        return 0
    print(f"done ({len(st['done'])}): {', '.join(st['done']) or '-'}")
    for rid, info in st["running"]:
        flag = " (stale: its process is gone; the next campaign takes it over)" if info.get("stale") else ""
        print(f"running: {rid} on {info.get('host')} pid {info.get('pid')}{flag}")
    for rid, reason in st["failed"]:
        print(f"failed: {rid}: {reason}")
    if args.spec:
        print(f"pending ({len(st['pending'])}): {', '.join(st['pending']) or '-'}")
    return 0


def cmd_sensitivity(args):
    import numpy as np

    from .sensitivity import OUTPUTS, plot_elasticities, sensitivity_grid

    out = Path(args.out)
    targets = [out / "sensitivity.nc"] + [out / f"elasticity-{o}.png" for o in OUTPUTS]
    for t in targets:
        _check_new(t, args.force)
    params = _params_from_args(args)
    from ._validate import check_params, check_variant

    check_variant(args.variant)
    check_params(params)
    ds = sensitivity_grid(params, np.linspace(args.amin, args.amax, args.na), np.linspace(args.fmin, args.fmax, args.nf),
                          h0=args.h0, variant=args.variant, smooth=args.smooth, t1=args.t1)  # fmt: skip
    out.mkdir(parents=True, exist_ok=True)
    ds.to_netcdf(targets[0], engine="h5netcdf")
    for o, t in zip(OUTPUTS, targets[1:]):
        plot_elasticities(ds, o).savefig(t, dpi=100)
    print(f"wrote {', '.join(map(str, targets))}")
    return 0


def _map_options(parser, starts: int):
    """The MAP's settings, shared by `calibrate` and `demo` (small values make tiny test fits)."""
    parser.add_argument("--map-starts", type=int, default=starts,
                        help="MAP starts: the prior median and the best of 256 screened prior draws")  # fmt: skip
    parser.add_argument("--map-steps", type=int, default=400,
                        help="Adam steps of every MAP start, each end then polished by L-BFGS (0: no optimisation)")  # fmt: skip


def _check_fit_sizes(args):
    """The sampler's and the MAP's sizes shared by `calibrate` and `demo`, named as options."""
    for name in ("chains", "draws", "warmup", "map_starts"):
        if getattr(args, name) < 1:
            raise UserError(f"`--{name.replace('_', '-')}` must be an integer >= 1, got {getattr(args, name)}")
    if args.map_steps < 0:
        raise UserError(f"`--map-steps` must be an integer >= 0, got {args.map_steps}")


def cmd_demo(args):
    from .demo import run_demo

    _check_fit_sizes(args)
    with _sampler_failure_as_user_error():
        run_demo(args.out, model=args.variant, chains=args.chains, warmup=args.warmup, draws=args.draws,
                 seed=args.seed, grid=(args.na, args.nf), ppc_draws=args.ppc_draws, progress=not args.quiet,
                 force=args.force, solver=args.solver, map_starts=args.map_starts,
                 map_steps=args.map_steps)  # fmt: skip
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="sinkrise",
        description=__doc__.splitlines()[0],
        epilog="Compiled programs are kept on disk for the next command (JAX's compilation cache, in "
        "$SINKRISE_CACHE_DIR or ~/.cache/sinkrise/jax; SINKRISE_CACHE_DIR=off turns it off). NUTS chains "
        "run in parallel, one group per CPU core the command may use (JAX_NUM_CPU_DEVICES=1: all on one).",
    )
    from . import __version__
    from ._options import SOLVERS

    parser.add_argument("--version", action="version", version=f"sinkrise {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    s = sub.add_parser("simulate", help="one trajectory h(t)")
    s.add_argument("--amplitude", "-A", type=_finite("amplitude"), required=True, help="A (m)")
    s.add_argument("--frequency", "-f", type=_finite("frequency"), required=True, help="f (Hz)")
    s.add_argument("--h0", type=_finite("h0"), default=0.5, help="initial depth (m)")
    s.add_argument("--t1", type=_finite("t1"), default=60.0, help="end time (s)")
    s.add_argument("--n-save", dest="n_save", type=int, default=301, help="save points (default 301)")
    s.add_argument(
        "--solver",
        choices=SOLVERS,
        default="diffrax",
        help="diffrax (Tsit5 with events, default) or quadrature (t(h) integrated and inverted)",
    )
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.add_argument("--plot", help="write a PNG of h(t)")
    s.add_argument("--force", action="store_true", help="overwrite an existing plot")
    _add_param_args(s)
    s.set_defaults(func=cmd_simulate)

    p = sub.add_parser("phase-diagram", help="initial velocity and fate over (A, f)")
    p.add_argument("--out", default="results", help="output directory (default: results)")
    p.add_argument("--h0", type=_finite("h0"), default=0.5, help="initial depth of every trajectory (m)")
    p.add_argument("--t1", type=_finite("t1"), default=60.0, help="end time of every trajectory (s)")
    p.add_argument("--json", action="store_true", help="print one JSON object: files written and fate counts")
    _add_grid_args(p, na=41, nf=39)
    p.add_argument("--force", action="store_true", help="overwrite existing outputs")
    _add_param_args(p, default_variant="both")
    p.set_defaults(func=cmd_phase_diagram)

    c = sub.add_parser("calibrate", help="Bayesian calibration (MAP + NUTS) to trajectory data")
    c.add_argument("data", nargs="*", help="datasets (.nc or CSV directories)")
    c.add_argument("--claims", help="fit to a paper's claims instead (e.g. data/paper_claims.json)")
    from ._model import DEFAULT_SWITCH
    from ._registry import DEFAULT_MODEL, MODEL_NAMES

    c.add_argument(
        "--model",
        "--variant",
        dest="variant",
        metavar="NAME",
        default=DEFAULT_MODEL,
        help=f"the model to calibrate: {', '.join(MODEL_NAMES)} (default: {DEFAULT_MODEL}, the best on the DEM "
        "validation runs; README)",
    )
    c.add_argument("--smooth", type=_finite("smooth"), default=0.02, help="switch width for NUTS (0 = sharp)")
    c.add_argument("--switch", default=DEFAULT_SWITCH,
                   help="the smooth model's A/B switch: soft (default: smooth where A w = v_c(h)) or clipped "
                        "(the form of older fits, which record it: a square-root cusp in dh/dt there; "
                        "docs/equations.md)")  # fmt: skip
    c.add_argument("--sampler", default="nuts",
                   help="nuts (default) or smc: tempered SMC for multimodal posteriors; chains = populations, "
                        "draws = particles per population, no warmup")  # fmt: skip
    c.add_argument("--smc-steps", type=int, default=None,
                   help="SMC: Metropolis moves (random-walk steps, or HMC moves with --smc-kernel hmc) per "
                        "particle and tempering stage (default: 25); more move the particles further per "
                        "stage, at proportional cost")  # fmt: skip
    c.add_argument("--smc-kernel", default=None,
                   help="SMC: the moves, rw (random-walk Metropolis, default) or hmc (HMC with gradients, "
                        "10 leapfrog steps a move, step sizes tuned per particle; a few moves a stage, "
                        "e.g. --smc-steps 5)")  # fmt: skip
    c.add_argument("--solver", default="quadrature",  # calibration.DEFAULT_SOLVER (tested)
                   help="the likelihood's trajectory solver: quadrature (t(h) integrated and inverted, "
                        "default: with the soft switch a DEM fit is ~3x faster than with diffrax, same "
                        "posterior; benchmarks/README.md) or diffrax (time stepping)")  # fmt: skip
    c.add_argument("--likelihood", default="iid",
                   help="error model of a trajectory: iid (independent, default), ou (errors correlated in "
                        "time, an Ornstein-Uhlenbeck process with fitted correlation time tau_noise) or rate "
                        "(independent errors, each run's dh/dt scaled by its own e^b, b ~ N(0, sigma_rate^2))")  # fmt: skip
    c.add_argument("--chains", type=int, default=4, help="NUTS chains (SMC: particle populations)")
    c.add_argument("--draws", type=int, default=500, help="draws per chain after warm-up (SMC: particles)")
    c.add_argument("--warmup", type=int, default=500, help="NUTS warm-up (adaptation) steps per chain")
    c.add_argument("--seed", type=int, default=0, help="random seed of the MAP starts and the sampler")
    _map_options(c, starts=16)
    c.add_argument("--out", required=True, help="posterior InferenceData (.nc); a .txt report goes beside it")
    c.add_argument("--force", action="store_true", help="overwrite an existing posterior and report")
    c.add_argument("--json", action="store_true",
                   help="print one JSON object: files, diagnostics passed, posterior medians and 90 %% intervals")  # fmt: skip
    c.add_argument("--quiet", action="store_true", help="no progress bar")
    c.set_defaults(func=cmd_calibrate)

    from ._registry import DEFAULT_MODEL, MODEL_NAMES

    m = sub.add_parser("demo", help="the main job: calibrate a model to the bundled DEM runs and write a report")
    m.add_argument("out", help="output folder (refused if it exists, unless --force)")
    m.add_argument(
        "--model",
        dest="variant",
        metavar="NAME",
        default=DEFAULT_MODEL,
        help=f"the model: {', '.join(MODEL_NAMES)} (default: {DEFAULT_MODEL})",
    )
    m.add_argument("--chains", type=int, default=2, help="NUTS chains (default 2)")
    m.add_argument("--warmup", type=int, default=500, help="NUTS warm-up per chain (default 500)")
    m.add_argument("--draws", type=int, default=500, help="NUTS draws per chain (default 500)")
    m.add_argument("--seed", type=int, default=0, help="random seed of the fit")
    _map_options(m, starts=8)
    m.add_argument("--na", type=int, default=9, help="amplitudes of the maps (default 9)")
    m.add_argument("--nf", type=int, default=10, help="frequencies of the maps (default 10)")
    m.add_argument("--ppc-draws", type=int, default=20, help="posterior draws per map cell (default 20)")
    m.add_argument("--solver", choices=SOLVERS, default="quadrature",  # as calibrate's
                   help="the likelihood's trajectory solver (as for calibrate; default quadrature)")  # fmt: skip
    m.add_argument("--quiet", action="store_true", help="no progress bars")
    m.add_argument("--force", action="store_true", help="write into an existing folder")
    m.set_defaults(func=cmd_demo)

    q = sub.add_parser("ppc", help="posterior predictive checks over (A, f) and per run")
    q.add_argument("posterior", help="a posterior written by `sinkrise calibrate` (.nc)")
    q.add_argument("--out", default="ppc", help="output folder")
    q.add_argument("--h0", type=_finite("h0"), default=None,
                   help="initial depth of the plane's trajectories, m (default: the fitted runs' median h0; 0.5 m "
                        "for a claims fit)")  # fmt: skip
    q.add_argument(
        "--bed-depth",
        type=_finite("bed-depth"),
        default=None,
        help="bed depth H of the plane, m (default: the fitted runs' own)",
    )
    q.add_argument("--t1", type=_finite("t1"), default=60.0, help="end time of the plane's trajectories (s)")
    _add_grid_args(q, na=21, nf=20)
    q.add_argument("--draws", type=int, default=50, help="posterior draws per map cell")
    q.add_argument("--force", action="store_true", help="overwrite existing outputs")
    q.set_defaults(func=cmd_ppc)

    d = sub.add_parser("dem", help="LIGGGHTS DEM runs")
    dsub = d.add_subparsers(dest="dem_command", required=True, parser_class=_Parser)
    dr = dsub.add_parser("run", help="one DEM run (settles a bed first, resumes an interrupted run)")
    dr.add_argument(
        "--preset", default="lab", help="box and grains: lab (0.8 x 0.25 m, bed 0.6 m) or paper (1 x 0.5 m, bed 1 m)"
    )
    dr.add_argument("--amplitude", "-A", type=_finite("amplitude"), required=True, help="A (m)")
    dr.add_argument("--frequency", "-f", type=_finite("frequency"), required=True, help="f (Hz)")
    dr.add_argument("--duration", type=_finite("duration"), default=8.0, help="simulated time (s)")
    dr.add_argument("--np", type=int, default=1, help="MPI ranks")
    dr.add_argument("--chunk", type=_finite("chunk"), default=0.5, help="restart chunk length (s)")
    dr.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE", help="override a preset field")
    dr.add_argument("--workdir", default="dem-work", help="LIGGGHTS working folder (restart files, logs)")
    dr.add_argument("--out", help="write the trajectory (sinkrise data format, .nc or CSV directory)")
    dr.add_argument("--force", action="store_true", help="overwrite an existing --out")
    dr.set_defaults(func=cmd_dem_run)
    dc = dsub.add_parser("campaign", help="run a campaign spec (JSON), resumable")
    dc.add_argument("spec", help="campaign spec (JSON: preset, runs, duration; see data/dem/campaign-lab.json)")
    dc.add_argument("--workdir", default="dem-work", help="LIGGGHTS working folder (beds, restart chunks)")
    dc.add_argument("--out", default="data/dem", help="folder of the packaged dataset files")
    dc.add_argument("--name", default="lab", help="dataset name: NAME-trajectories.nc and NAME-ao.nc")
    dc.add_argument("--cores", type=int, default=2, help="cores to use (runs at once = CORES // nprocs)")
    dc.add_argument("--records", help="where finished runs are kept (default WORKDIR/records)")
    dc.add_argument("--scheduler", default="local",
                    help="local (default: a Dask LocalCluster of CORES // nprocs workers), none (serial, in this "
                         "process), or the address of a running Dask scheduler (tcp://host:8786)")  # fmt: skip
    dc.add_argument("--cluster", help="start a cluster through dask-jobqueue: slurm or pbs (needs --cluster-config)")
    dc.add_argument("--cluster-config", help="TOML file: queue, cores, memory, walltime, jobs, ranks_per_run")
    dc.add_argument("--quiet", action="store_true", help="no progress bar")
    dc.set_defaults(func=cmd_dem_campaign)
    ds = dsub.add_parser("status", help="a campaign's runs: done, running, failed (and pending with --spec)")
    ds.add_argument("records", help="the campaign's records folder")
    ds.add_argument("--spec", help="the campaign spec, to list the runs not started")
    ds.add_argument("--json", action="store_true", help="print one JSON object")
    ds.set_defaults(func=cmd_dem_status)

    z = sub.add_parser("sensitivity", help="derivatives and elasticities over (A, f) by autodiff")
    z.add_argument("--out", default="sensitivity", help="output folder")
    z.add_argument("--h0", type=_finite("h0"), default=0.5, help="initial depth (m)")
    z.add_argument("--t1", type=_finite("t1"), default=60.0, help="end time (s)")
    _add_grid_args(z, na=9, nf=10)
    z.add_argument("--force", action="store_true", help="overwrite existing outputs")
    _add_param_args(z)
    z.set_defaults(func=cmd_sensitivity)

    r = sub.add_parser("report", help="regenerate the reproduction report (docs/reproduction.md)")
    r.add_argument("path", nargs="?", default="docs/reproduction.md", help="where to write the report")
    r.add_argument("--force", action="store_true", help="overwrite an existing report")
    r.set_defaults(func=cmd_report)
    return parser


@contextlib.contextmanager
def _quiet_arviz_notice():
    """While a command runs, silence arviz's once-a-day FutureWarning on import (arviz >= 0.23:
    "ArviZ is undergoing a major refactor ..."), which is addressed to library users and would
    otherwise be the CLI's stderr on the first run of each day. A filter for this one message
    rather than importing arviz up front, so that only the commands that use arviz import it (its
    import is ~1.8 s of a `sinkrise simulate`'s ~5 s). Nothing else is filtered, and the filter
    ends with the command: library imports after it keep the notice."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r"\s*ArviZ is undergoing a major refactor", category=FutureWarning)
        yield


def main(argv=None) -> int:
    from ._params import ParameterError
    from ._registry import MODELS
    from ._validate import check_choice

    try:
        args = build_parser().parse_args(argv)
        if getattr(args, "variant", None) not in (None, "both"):
            check_choice("--model", args.variant, tuple(MODELS))
        for name in ("na", "nf", "n_save"):
            if getattr(args, name, 2) < 2:
                raise ParameterError(f"`{name}` must be an integer >= 2, got {getattr(args, name)}")
        from ._simulate import enable_x64

        enable_x64()  # the CLI is an entry point: float64 for every solve
        from ._devices import use_cpu_devices

        use_cpu_devices()  # NUTS chains spread over this process's cores (`_devices`)
        from ._compile_cache import enable_compilation_cache

        enable_compilation_cache()  # compiled programs kept on disk for the next command (`_compile_cache`)
        with _quiet_arviz_notice():
            return args.func(args)
    except (UserError, ParameterError, ValueError, FileNotFoundError, FileExistsError) as e:
        print(f"sinkrise: error: {e}".replace("sinkrise: error: sinkrise", "sinkrise"), file=sys.stderr)
        return 2
    except OSError as e:  # a file system that refuses a write the checks could not foresee
        print(f"sinkrise: error: cannot write {e.filename}: {e.strerror}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
