"""The `sinkrise` command-line tool.

Every user error (bad parameter, missing or malformed file, existing output without `--force`)
exits with status 2 and one line on stderr; no traceback reaches the user.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

__all__ = ["main", "UserError"]


class UserError(Exception):
    """An error caused by the user's input; reported as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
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
    if path.exists() and not force:
        raise UserError(f"refusing to overwrite existing {path} (use --force)")
    return path


def _params_from_args(args):
    from ._params import Params

    overrides = {}
    for name in ("R", "rho_m", "rho_b", "H", "C", "C_sink", "alpha", "beta", "eta"):
        value = getattr(args, name, None)
        if value is not None:
            overrides[name] = value
    return Params.paper(**overrides)


def _add_param_args(p, default_variant="derived"):
    g = p.add_argument_group("model parameters (default: the paper's)")
    for name, unit in (("R", "m"), ("rho_m", "kg/m^3"), ("rho_b", "kg/m^3"), ("H", "m"), ("C", "N/m"),
                       ("C_sink", "s^2/kg"), ("alpha", "rad"), ("beta", "1"), ("eta", "1")):  # fmt: skip
        g.add_argument(f"--{name.replace('_', '-')}", dest=name, type=_finite(name), help=f"{name} ({unit})")
    p.add_argument("--variant", default=default_variant, help=f"paper or derived (default: {default_variant})")
    p.add_argument("--smooth", type=_finite("smooth"), default=None, help="logistic width of regime switches")


def _params_dict(params):
    out = {}
    for k in ("R", "rho_m", "rho_b", "H", "g", "C", "C_sink", "alpha", "beta", "eta"):
        out[k] = float(getattr(params, k))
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
        t1=args.t1, n_save=args.n_save,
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
    for v in variants:
        ds = phase_diagram(params, v, A, f, h0=args.h0, t1=args.t1, smooth=args.smooth)
        ds.to_netcdf(out / f"phase-{v}.nc", engine="h5netcdf")
        plot_phase_diagram(ds).savefig(out / f"phase-{v}.png", dpi=120)
        counts = {name: int((ds["fate"].values == k).sum()) for k, name in enumerate(ds.attrs["fates"].split(","))}
        print(f"{v}: wrote {out / f'phase-{v}.nc'} and .png; fates {counts}")
    return 0


def cmd_report(args):
    from .report import write_reproduction_report

    path = _check_new(Path(args.path), args.force)
    write_reproduction_report(path)
    print(f"wrote {path}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="sinkrise", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    s = sub.add_parser("simulate", help="one trajectory h(t)")
    s.add_argument("--amplitude", "-A", type=_finite("amplitude"), required=True, help="A (m)")
    s.add_argument("--frequency", "-f", type=_finite("frequency"), required=True, help="f (Hz)")
    s.add_argument("--h0", type=_finite("h0"), default=0.5, help="initial depth (m), default 0.5")
    s.add_argument("--t1", type=_finite("t1"), default=60.0, help="end time (s), default 60")
    s.add_argument("--n-save", dest="n_save", type=int, default=301, help="save points (default 301)")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.add_argument("--plot", help="write a PNG of h(t)")
    s.add_argument("--force", action="store_true", help="overwrite an existing plot")
    _add_param_args(s)
    s.set_defaults(func=cmd_simulate)

    p = sub.add_parser("phase-diagram", help="initial velocity and fate over (A, f)")
    p.add_argument("--out", default="results", help="output directory (default: results)")
    p.add_argument("--h0", type=_finite("h0"), default=0.5)
    p.add_argument("--t1", type=_finite("t1"), default=60.0)
    p.add_argument("--amin", type=_finite("amin"), default=0.05)
    p.add_argument("--amax", type=_finite("amax"), default=0.25)
    p.add_argument("--na", type=int, default=41)
    p.add_argument("--fmin", type=_finite("fmin"), default=1.0)
    p.add_argument("--fmax", type=_finite("fmax"), default=20.0)
    p.add_argument("--nf", type=int, default=39)
    p.add_argument("--force", action="store_true", help="overwrite existing outputs")
    _add_param_args(p, default_variant="both")
    p.set_defaults(func=cmd_phase_diagram)

    r = sub.add_parser("report", help="regenerate the reproduction report (docs/reproduction.md)")
    r.add_argument("path", nargs="?", default="docs/reproduction.md")
    r.add_argument("--force", action="store_true")
    r.set_defaults(func=cmd_report)
    return parser


def main(argv=None) -> int:
    from ._params import ParameterError

    try:
        args = build_parser().parse_args(argv)
        if getattr(args, "variant", None) not in (None, "both", "paper", "derived"):
            raise ParameterError(f"`variant` must be one of paper, derived; got {args.variant!r}")
        for name in ("na", "nf", "n_save"):
            if getattr(args, name, 2) < 2:
                raise ParameterError(f"`{name}` must be an integer >= 2, got {getattr(args, name)}")
        from ._simulate import enable_x64

        enable_x64()  # the CLI is an entry point: float64 for every solve
        return args.func(args)
    except (UserError, ParameterError, ValueError, FileNotFoundError) as e:
        print(f"sinkrise: error: {e}".replace("sinkrise: error: sinkrise", "sinkrise"), file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
