"""The calibration package has a public face: the CLI, `inference/`, `benchmarks/` and the
notebooks use only public names (issue 14), so the underscored modules can change freely."""

import ast
import json
import re
from pathlib import Path

import sinkrise.calibration as cal

ROOT = Path(__file__).resolve().parents[1]


def _imports(source: str):
    """(module, names) of every import statement in `source`."""
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.ImportFrom):
            yield ("." * node.level) + (node.module or ""), [a.name for a in node.names]
        elif isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, []


def _private(module: str, names) -> bool:
    parts = [p for p in module.lstrip(".").split(".") if p]
    return any(p.startswith("_") for p in parts) or any(n.startswith("_") for n in names)


def _sources():
    for folder in ("inference", "benchmarks"):
        for path in sorted((ROOT / folder).glob("*.py")):
            yield path, path.read_text()
    for path in sorted((ROOT / "notebooks").glob("*.ipynb")):
        cells = json.loads(path.read_text())["cells"]
        code = "\n".join("".join(c["source"]) for c in cells if c["cell_type"] == "code")
        yield path, "\n".join(line for line in code.splitlines() if not line.lstrip().startswith(("%", "!")))


def test_scripts_and_notebooks_import_nothing_private():
    bad = []
    for path, source in _sources():
        for module, names in _imports(source):
            if module.startswith("sinkrise") and _private(module, names):
                bad.append(f"{path.relative_to(ROOT)}: {module} {names}")
    assert not bad, bad


def test_cli_uses_the_calibration_package_only_through_its_public_names():
    source = (ROOT / "src" / "sinkrise" / "cli.py").read_text()
    bad = [(m, n) for m, n in _imports(source) if re.match(r"\.calibration\._|\.calibration$", m) and _private(m, n)]
    bad += [(m, n) for m, n in _imports(source) if m.startswith(".calibration._")]
    assert not bad, bad


def test_every_exported_name_resolves():
    for name in cal.__all__:
        assert getattr(cal, name) is not None, name
    assert {"calibrate", "FitSettings", "smc_chains", "programs", "ppc_plane", "sbc"} <= set(cal.__all__)


def test_source_commit_names_this_checkout():
    """Reports and fits record the commit that made them: the checkout's HEAD (short hash), with
    a note when tracked files differ, and a plain 'unknown' outside git rather than an error."""
    import subprocess

    import sinkrise

    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout
    got = sinkrise.source_commit()
    if not head.strip():  # a copy without git history
        assert got == "unknown (not a git checkout)"
        return
    assert got.split(" ")[0] == head.strip()
    assert got == head.strip() or got.endswith("+ uncommitted changes")


def test_source_commit_counts_code_not_the_scripts_outputs(tmp_path):
    """A change to the fit archive or a generated report (what the scripts write into the
    checkout) leaves the commit clean; a change to a tracked source or data file marks it."""
    import subprocess

    from sinkrise._provenance import OUTPUTS, source_commit

    def git(*args):
        return subprocess.run(["git", *args], cwd=tmp_path, capture_output=True, text=True, check=True).stdout

    files = {"src/pkg/a.py": "x = 1\n", "data/runs.csv": "t,h\n", **{f"{p}/out.txt": "1\n" for p in OUTPUTS}}
    for name, text in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    git("init", "-q")
    git("add", "-A")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q", "-m", "x")
    head = git("rev-parse", "--short", "HEAD").strip()
    inner = tmp_path / "src" / "pkg"  # from inside the package, as the installed code asks
    for p in OUTPUTS:
        (tmp_path / p / "out.txt").write_text("2\n")
    (tmp_path / "untracked.py").write_text("")
    assert source_commit(inner) == head
    for name in ("src/pkg/a.py", "data/runs.csv"):
        (tmp_path / name).write_text("changed\n")
        assert source_commit(inner) == f"{head} + uncommitted changes", name
        git("checkout", "-q", "--", name)
    assert source_commit(tmp_path / "nowhere") == "unknown (not a git checkout)"
