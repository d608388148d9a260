"""Which source made a result: the git commit of the checkout sinkrise runs from.

Generated reports (docs/*.md) and fitted posteriors record it, so a reader can tell whether
today's code still reproduces them (regenerate when the code that makes them changes)."""

from __future__ import annotations

import subprocess
from pathlib import Path

__all__ = ["source_commit"]


# what the scripts write into the checkout: the fit archive and the generated reports with their
# figures. A change there is a result, not a source: a fit made after another was archived in
# the same checkout (leave-one-run-out) is made by the same code.
OUTPUTS = ("inference/fits", "docs")


def source_commit(root=None) -> str:
    """The short commit hash of the git checkout holding this package (or `root`), with
    `+ uncommitted changes` appended when tracked files other than the scripts' outputs
    (`OUTPUTS`) differ from it; `unknown (not a git checkout)` for an installed copy without git
    (never raises)."""
    root = Path(__file__).resolve().parent if root is None else Path(root)
    source = [":(top)", *(f":(top,exclude){p}" for p in OUTPUTS)]
    try:
        run = dict(cwd=root, capture_output=True, text=True, timeout=10, check=True)
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], **run).stdout.strip()
        status = ["git", "status", "--porcelain", "--untracked-files=no", "--", *source]
        dirty = subprocess.run(status, **run).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown (not a git checkout)"
    return head + (" + uncommitted changes" if dirty else "")
