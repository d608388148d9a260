"""Bad input gives a clear error naming the parameter and range; the CLI exits 2 with one line on
stderr and never overwrites a result; --json output has the documented keys."""

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest
import xarray as xr

import sinkrise as sr
from sinkrise.cli import main


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(amplitude=0.0), r"`amplitude` must be in \(0, 1\) m, got 0 \(below the bed depth H\)"),
        (dict(amplitude=-0.1), "`amplitude`"),
        (dict(amplitude=1e9), r"`amplitude` must be in \(0, 1\) m, got 1e\+09 \(below the bed depth H\)"),
        (dict(amplitude=0.5, params=sr.Params.paper(H=0.4)), r"`amplitude` must be in \(0, 0.4\) m"),
        (dict(frequency=0.0), r"`frequency` must be in \(0, inf\) Hz"),
        (dict(frequency=math.nan), "`frequency` must be finite"),
        (dict(h0=0.06), r"`h0` must be in \(0.06, 0.94\) m"),
        (dict(h0=0.99), "`h0`"),
        (dict(params=sr.Params.paper(rho_m=math.nan)), "`rho_m` must be finite"),
        (dict(params=sr.Params.paper(rho_b=-1725.0)), r"`rho_b` must be in \(0, inf\) kg/m\^3"),
        (dict(params=sr.Params.paper(beta=1.5)), r"`beta` must be in \(0, 1\]"),
        (dict(params=sr.Params.paper(vc=sr.SaturatingVc(v_inf=-1.0))), "`vc.v_inf`"),
        (dict(params=sr.Params.paper(H=0.1)), "`H` must exceed 2 R"),
        (dict(variant="printed"), "`variant` must be one of paper, derived, speed, amplitude, speed-amplitude"),
        (dict(smooth=-0.1), "`smooth`"),
    ],
)
def test_simulate_rejects_bad_input(kwargs, match):
    args = dict(amplitude=0.1, frequency=5.0, h0=0.5)
    args.update(kwargs)
    with pytest.raises(sr.ParameterError, match=match):
        sr.simulate(**args)


def test_grid_rejects_bad_input():
    with pytest.raises(sr.ParameterError, match="`frequency`"):
        sr.simulate_grid([0.1, 0.2], [1.0, -2.0], 0.5)


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "sinkrise.cli", *args], capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize(
    "args,needle",
    [
        (["simulate", "-A", "0", "-f", "3"], "`amplitude` must be in (0, 1) m"),
        (["simulate", "-A", "1e9", "-f", "3"], "`amplitude` must be in (0, 1) m, got 1e+09 (below the bed depth H)"),
        (["sensitivity", "--out", "/dev/null/x"], "cannot write /dev/null/x/sensitivity.nc: /dev/null is not a folder"),
        (["simulate", "-A", "0.1", "-f", "-3"], "`frequency`"),
        (["simulate", "-A", "0.1", "-f", "3", "--h0", "1.5"], "`h0` must be in (0.06, 0.94) m"),
        (["simulate", "-A", "0.1", "-f", "nan"], "`frequency` must be finite"),
        (["simulate", "-A", "0.1", "-f", "3", "--rho-b", "-1"], "`rho_b`"),
        (["simulate", "-A", "0.1", "-f", "3", "--variant", "nope"], "`--model`"),
        (["simulate", "-A", "abc", "-f", "3"], "`amplitude` must be a number"),
        (["simulate", "-f", "3"], "required"),
        (["frobnicate"], "invalid choice"),
    ],
)
def test_cli_bad_input_exit_2_one_line(args, needle):
    proc = run_cli(*args)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr


def test_cli_error_stays_one_line_on_arviz_daily_notice(tmp_path):
    # arviz >= 0.23 warns on its first import of each day (stamp in the user cache); an empty
    # cache makes that import the first of the day
    env = dict(os.environ, XDG_CACHE_HOME=str(tmp_path / "cache"))
    cmd = [
        sys.executable,
        "-m",
        "sinkrise.cli",
        "calibrate",
        str(tmp_path / "missing.csv"),
        "--out",
        str(tmp_path / "p.nc"),
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "missing.csv" in lines[0], proc.stderr


def test_cli_quiets_arviz_only_while_a_command_runs(capsys):
    """The CLI's filter for arviz's daily notice ends with the command (`cli._quiet_arviz_notice`):
    a library user who calls `main` keeps the notice for their own later imports."""
    import warnings

    def arviz_filters():
        return [f for f in warnings.filters if f[1] is not None and "ArviZ" in f[1].pattern]

    with warnings.catch_warnings():  # without the test session's own filter for it (pyproject.toml)
        for f in arviz_filters():
            warnings.filters.remove(f)
        assert main(["simulate", "-A", "0.1", "-f", "3", "--t1", "1", "--n-save", "2"]) == 0
        assert arviz_filters() == []
    capsys.readouterr()


def test_cli_simulate_json_and_plot(tmp_path, capsys):
    plot = tmp_path / "traj.png"
    assert (
        main(["simulate", "--amplitude", "0.1", "--frequency", "12", "--h0", "0.5", "--json", "--plot", str(plot)]) == 0
    )
    out = json.loads(capsys.readouterr().out)
    for key in ("fate", "event_time", "equilibrium_depth", "initial_velocity", "t", "h", "inputs"):
        assert key in out
    assert out["fate"] in sr.FATES and out["initial_velocity"] > 0
    assert out["inputs"]["amplitude"] == 0.1 and out["inputs"]["variant"] == "derived"
    assert len(out["t"]) == len(out["h"]) and out["t"][-1] == pytest.approx(out["event_time"])
    assert plot.stat().st_size > 1000
    before = plot.read_bytes()
    assert main(["simulate", "-A", "0.1", "-f", "3", "--plot", str(plot)]) == 2  # refuses to overwrite
    assert plot.read_bytes() == before
    assert "refusing to overwrite" in capsys.readouterr().err


def test_cli_phase_diagram_small(tmp_path, capsys):
    out = tmp_path / "pd"
    args = ["phase-diagram", "--out", str(out), "--na", "4", "--nf", "5", "--t1", "20"]
    assert main(args) == 0
    for v in ("paper", "derived"):
        ds = xr.open_dataset(out / f"phase-{v}.nc", engine="h5netcdf")
        assert ds["initial_velocity"].shape == (4, 5)
        assert set(np.unique(ds["fate"].values)) <= {0, 1, 2, 3}
        assert ds.attrs["variant"] == v
        direct = sr.phase_diagram(
            variant=v, amplitudes=ds["amplitude"].values, frequencies=ds["frequency"].values, t1=20.0
        )
        np.testing.assert_allclose(ds["initial_velocity"].values, direct["initial_velocity"].values)
        ds.close()
        assert (out / f"phase-{v}.png").exists()
    assert main(args) == 2  # existing outputs are not overwritten
    capsys.readouterr()
    assert main([*args, "--force", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)  # one JSON object, nothing else on stdout
    assert set(summary) == {"paper", "derived"} and sum(summary["paper"]["fates"].values()) == 20


def test_every_option_says_what_it_is():
    """--help of every command: each option has a help text, and one with a default shows it."""
    import argparse

    from sinkrise.cli import build_parser

    def parsers(p, name="sinkrise"):
        yield name, p
        for a in p._actions:
            if isinstance(a, argparse._SubParsersAction):
                for n, sub in a.choices.items():
                    yield from parsers(sub, f"{name} {n}")

    for name, p in parsers(build_parser()):
        text = p.format_help()
        for a in p._actions:
            if isinstance(a, argparse._SubParsersAction) or a.dest == "help":
                continue
            assert a.help, f"{name}: {a.option_strings or a.dest} has no help"
            if a.option_strings and a.default not in (None, False, []) and a.default is not argparse.SUPPRESS:
                assert "default" in p._get_formatter()._get_help_string(a), (name, a.option_strings)
        assert "usage:" in text


def test_cli_version():
    import sinkrise

    proc = run_cli("--version")
    assert proc.returncode == 0 and proc.stdout.strip() == f"sinkrise {sinkrise.__version__}"


@pytest.mark.extended
@pytest.mark.xdist_group("demo-fit")  # before the calibrate notebook, which makes the same fit (test_notebooks.py)
def test_cli_demo_tiny(tmp_path):
    """The main job (the README's first command) at a tiny size: every promised file, a page that
    links them and states the diagnostics (and, for this unconverged run, says to run longer), and
    no overwrite of an existing folder. Its time is compiling the 12-run fit, PPC and sensitivity
    programs (372 s beside two other jobs at full XLA optimisation); the calibrate
    notebook's tiny fit is the same fit and loads them from the session's compilation cache."""
    from sinkrise.cli import main

    out = tmp_path / "demo"
    args = ["demo", str(out), "--chains", "1", "--warmup", "10", "--draws", "10", "--na", "2", "--nf", "2",
            "--ppc-draws", "2", "--map-starts", "2", "--map-steps", "20", "--quiet"]  # fmt: skip
    assert main(args) == 0
    for name in ("posterior.nc", "ppc-plane.png", "ppc-runs.png", "sensitivity.png", "trace.png", "pair.png", "posterior.png",
                 "loo-pit.png", "index.html"):  # fmt: skip
        assert (out / name).stat().st_size > 0, name
    page = (out / "index.html").read_text()
    assert "Diagnostics:" in page and all(f'src="{n}"' in page for n in ("ppc-plane.png", "loo-pit.png"))
    assert "FAILED" in page and "run longer" in page  # 1 x (10 + 10) draws cannot pass, and the page says so
    assert "h0 = 0.305 m, bed depth H = 0.6" in page  # the maps are drawn in the runs' own set-up
    assert main(args) == 2  # an existing folder is not overwritten


def test_map_options_are_checked(tmp_path, capsys):
    """`--map-starts` / `--map-steps` (calibrate and demo) and FitSettings refuse values that
    cannot be a MAP fit, naming the option, before anything is written."""
    from sinkrise.calibration import FitSettings

    assert main(["calibrate", "x.nc", "--map-steps", "-1", "--out", str(tmp_path / "p.nc")]) == 2
    assert "`--map-steps` must be an integer >= 0, got -1" in capsys.readouterr().err
    assert main(["demo", str(tmp_path / "d"), "--map-starts", "0"]) == 2
    assert "`--map-starts` must be an integer >= 1, got 0" in capsys.readouterr().err
    assert not (tmp_path / "d").exists() and not (tmp_path / "p.nc").exists()
    with pytest.raises(ValueError, match="`map_starts` must be an integer >= 1"):
        FitSettings(map_starts=0)
    with pytest.raises(ValueError, match="`map_steps` must be an integer >= 0"):
        FitSettings(map_steps=-2)


def test_calibrate_and_demo_default_to_the_documented_model():
    """`sinkrise calibrate` and `sinkrise demo` fit `DEFAULT_MODEL` when no --model is given, a
    registered model that the README names; the Python API's FitSettings keeps `derived`."""
    import re
    from pathlib import Path

    from sinkrise.calibration import FitSettings
    from sinkrise.cli import build_parser
    from sinkrise.demo import run_demo

    parser = build_parser()
    assert sr.DEFAULT_MODEL in sr.MODELS
    assert parser.parse_args(["calibrate", "x.nc", "--out", "p.nc"]).variant == sr.DEFAULT_MODEL
    assert parser.parse_args(["demo", "out"]).variant == sr.DEFAULT_MODEL
    assert run_demo.__defaults__[1] == sr.DEFAULT_MODEL
    assert FitSettings().variant == "derived"
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    assert re.search(rf"default model of `calibrate` \(and `demo`\) is `{sr.DEFAULT_MODEL}`", readme)
