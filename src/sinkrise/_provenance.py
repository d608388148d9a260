"""Which source made a result: the git commit of the checkout sinkrise runs from.

Generated reports (docs/*.md) and fitted posteriors record it, so a reader can tell whether
today's code still reproduces them (regenerate when the code that makes them changes)."""

from __future__ import annotations

import subprocess
from pathlib import Path

__all__ = ["source_commit"]


def source_commit() -> str:
    """The short commit hash of the git checkout holding this package, with `+ uncommitted changes`
    appended when tracked files differ from it; `unknown (not a git checkout)` for an installed
    copy without git (never raises)."""
    root = Path(__file__).resolve().parent
    try:
        run = dict(cwd=root, capture_output=True, text=True, timeout=10, check=True)
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], **run).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], **run).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown (not a git checkout)"
    return head + (" + uncommitted changes" if dirty else "")
