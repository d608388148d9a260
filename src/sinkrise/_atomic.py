"""Atomic file output, shared by every writer of results (datasets, posteriors, reports, DEM
records): a file is written to a temporary sibling and moved into place with one `os.replace`,
so a reader never sees a half-written file and an interrupted write leaves the old file (or
none) and no temporary behind."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path

__all__ = ["atomic_path", "write_text", "refuse_overwrite"]


@contextlib.contextmanager
def atomic_path(path) -> Iterator[Path]:
    """Yield a temporary path beside `path` (same suffix, so writers that add or check one
    behave); when the block ends without an exception it replaces `path`, otherwise it is removed.
    Parent folders are created."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.stem}.tmp{path.suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_text(path, text: str) -> Path:
    """Write `text` to `path` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return Path(path)


def refuse_overwrite(path, force: bool, hint: str = "use --force") -> None:
    """Raise FileExistsError when `path` exists and `force` is not set: no result file is
    overwritten unasked."""
    if Path(path).exists() and not force:
        raise FileExistsError(f"refusing to overwrite existing {path} ({hint})")
