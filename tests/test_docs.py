"""Every command shown in the README and the hand-written docs is checked, and the cheap ones run.

Commands are the lines of ```bash blocks and the indented `sinkrise ...` / `python ...` lines of
README.md and docs/*.md (continuations joined, comments dropped). Each `sinkrise` command is parsed
by the CLI's own parser (the command and every option exist, values have the right type); those
that take seconds (`simulate`, `phase-diagram`, `sensitivity`, `dem status`, `--version`) are run at
tiny sizes in a temporary folder. The expensive ones (calibrate, ppc, report) are run in the order
shown, at tiny sizes, by the slow `test_expensive_documented_commands_run_at_tiny_sizes`, and by
their own tests (`extended`: run by `.ci/run` after the default run):
`calibrate` + `ppc` (test_calibration.py::test_calibrate_and_ppc_end_to_end, extended; the SMC
calibrate test, extended; the claims CLI tests), `demo` (test_errors_cli.py::test_cli_demo_tiny,
extended), `dem run` / `dem campaign` (test_dem.py, test_dem_engine.py). Each `python SCRIPT`
command names a script that exists and options that the script defines. Every ```python block runs as shown. docs/cli.md is the parser's
own help, regenerated and compared."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
RUN = {"simulate", "phase-diagram", "sensitivity", "status", "--version"}
SMALL = {"--na": "2", "--nf": "2", "--t1": "10", "--draws": "4", "--warmup": "4", "--chains": "1"}
ADDED = {"phase-diagram": ("--na", "--nf", "--t1"), "sensitivity": ("--na", "--nf", "--t1"),
         "calibrate": ("--chains", "--draws", "--warmup"), "ppc": ("--na", "--nf", "--t1", "--draws")}  # fmt: skip


def tiny(argv):
    """A documented `sinkrise` command's arguments at a tiny size: the size flags it gives set to
    SMALL, the ones its command takes added, and the repository's files by absolute path (outputs
    under docs/ are left alone)."""
    args = [str(ROOT / a) if (ROOT / a).exists() and "/" in a and not a.startswith("docs/") else a for a in argv]
    for k in SMALL:
        if k in args:
            args[args.index(k) + 1] = SMALL[k]
        elif k in ADDED.get(args[0], ()):
            args += [k, SMALL[k]]
    return args


def commands():
    out = []
    for doc in DOCS:
        text = doc.read_text()
        lines, fenced, cont = [], False, False
        for line in text.splitlines():
            if line.startswith("```"):
                fenced = line.strip() == "```bash" if not fenced else False
                continue
            s = line.strip()
            if fenced or cont or (line.startswith("    ") and re.match(r"(sinkrise|python) ", s)):
                lines.append(s)
                cont = s.endswith("\\")
            else:
                cont = False
        joined, buf = [], ""
        for s in lines:
            buf += s[:-1] + " " if s.endswith("\\") else s
            if not s.endswith("\\"):
                joined.append(buf)
                buf = ""
        for cmd in joined:
            cmd = re.split(r"\s+#\s", cmd, maxsplit=1)[0].strip()
            for part in cmd.split("&&"):
                part = part.strip()
                if part.startswith(("sinkrise ", "python ")) and not part.startswith("python -"):
                    out.append((doc.name, part))
    return out


COMMANDS = commands()


def test_docs_show_commands():
    names = {d for d, _ in COMMANDS}
    assert {"README.md", "dem.md", "calibration.md"} <= names, names
    assert len(COMMANDS) >= 20


def _same_worker(doc, cmd):
    """`sinkrise sensitivity` runs here at the size test_sensitivity.py::test_sensitivity_cli uses:
    on one xdist worker the second reuses the first's compiled program (`sensitivity._grid_program`)."""
    marks = [pytest.mark.xdist_group("sensitivity")] if cmd.startswith("sinkrise sensitivity") else []
    return pytest.param(doc, cmd, marks=marks, id=f"{doc}:{cmd[:60]}")


@pytest.mark.parametrize("doc,cmd", [_same_worker(d, c) for d, c in COMMANDS])
def test_documented_command(doc, cmd, tmp_path, monkeypatch):
    argv = shlex.split(cmd.replace("$USER", "user"))
    if argv[0] == "python":
        script = ROOT / argv[1]
        assert script.is_file(), f"{doc}: {argv[1]} does not exist"
        source = script.read_text()
        for opt in (a.split("=")[0] for a in argv[2:] if a.startswith("--")):
            assert f'"{opt}"' in source, f"{doc}: {argv[1]} has no option {opt}"
        return
    from sinkrise.cli import build_parser, main

    argv = argv[1:]
    build_parser().parse_args(argv)  # raises UserError (one line) on an unknown command or option
    if not RUN & set(argv[:2]) or (argv[:2] == ["dem", "status"] and not (ROOT / argv[2]).is_dir()):
        return
    small = tiny(argv)
    monkeypatch.chdir(tmp_path)
    if argv[0] == "--version":
        with pytest.raises(SystemExit) as e:
            main(small)
        assert e.value.code == 0
        return
    assert main(small) == 0, f"{doc}: {' '.join(small)}"


def test_cli_reference_is_current():
    from sinkrise._cli_reference import reference_markdown

    assert (ROOT / "docs" / "cli.md").read_text() == reference_markdown(), (
        "docs/cli.md is stale: python -m sinkrise._cli_reference docs/cli.md"
    )


def test_data_format_example_loads(tmp_path):
    """The CSV example of docs/data-format.md is a valid dataset."""
    from sinkrise import data

    text = (ROOT / "docs" / "data-format.md").read_text()
    block = text.split("    runs.csv")[1].split("\n\n")[0].splitlines()[1:]
    col = len("    runs.csv                                   ") - 4
    left = [ln[4:][:col].rstrip() for ln in block if ln[4:][:col].strip()]
    right = [ln[4:][col:].strip() for ln in block if ln[4:][col:].strip()]
    (tmp_path / "runs.csv").write_text("\n".join(left) + "\n")
    (tmp_path / "samples.csv").write_text("\n".join(right) + "\n")
    ts = data.load(tmp_path)
    assert ts.runs[0].run_id == "slow" and list(ts.runs[0].h) == [0.5, 0.47]


EXPENSIVE = {"calibrate", "ppc", "report"}
ELSEWHERE = {"demo": "test_errors_cli.py::test_cli_demo_tiny", "dem": "test_dem.py, test_dem_engine.py"}


@pytest.mark.slow
@pytest.mark.parametrize("doc", sorted({d for d, _ in COMMANDS}))
def test_expensive_documented_commands_run_at_tiny_sizes(doc, tmp_path, monkeypatch):
    """The documented commands that take minutes (calibrate, ppc, report, and the scripts they need
    first), run in the order shown, each at a tiny size, in one folder per document (slow: about a
    fit's compilation per calibrate command; `python -m pytest -m slow tests/test_docs.py`)."""
    import subprocess
    import sys

    from sinkrise.cli import main

    monkeypatch.chdir(tmp_path)
    ran = 0
    for d, cmd in COMMANDS:
        argv = shlex.split(cmd)
        if d != doc or argv[0] == "sinkrise" and argv[1] not in EXPENSIVE:
            continue
        if argv[0] == "python":
            if argv[1] == "inference/make_synthetic.py":  # the data the calibrate commands read
                subprocess.run([sys.executable, str(ROOT / argv[1]), *argv[2:]], check=True, capture_output=True)
            continue
        args = tiny(argv[1:])
        if args[0] == "report":
            args = ["report", str(tmp_path / "reproduction.md")]
        if args[0] == "calibrate":
            args += ["--quiet"]
        assert main(args) == 0, f"{doc}: {' '.join(args)}"
        ran += 1
    assert ran or doc not in ("README.md", "calibration.md"), doc


def _python_blocks():
    for doc in DOCS:
        for k, block in enumerate(re.findall(r"```python\n(.*?)```", doc.read_text(), flags=re.S)):
            yield pytest.param(block, id=f"{doc.name}-{k}")


@pytest.mark.parametrize("block", list(_python_blocks()))
def test_documented_python_runs(block, tmp_path, monkeypatch):
    """Every ```python block of the README and the docs runs as shown (in a temporary folder, with
    the repository's data files by absolute path)."""
    import sinkrise as sr
    from sinkrise.calibration import MECHANISM_PRIORS

    monkeypatch.chdir(tmp_path)
    # a block may register a model or a prior (docs/extending.md): the registries are restored after it
    models, priors = dict(sr.MODELS), dict(MECHANISM_PRIORS)
    try:
        exec(compile(block.replace('"data/', f'"{ROOT}/data/'), "<doc>", "exec"), {})
    finally:
        sr.MODELS.clear()
        sr.MODELS.update(models)
        MECHANISM_PRIORS.clear()
        MECHANISM_PRIORS.update(priors)
