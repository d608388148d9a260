"""docs/cli.md: every command's `--help`, generated from the parser (do not edit the file by hand).

    python -m sinkrise._cli_reference docs/cli.md

`tests/test_docs.py` fails when docs/cli.md differs from what this makes, so the reference never
goes stale."""

from __future__ import annotations

import argparse
import os
import sys

INTRO = """# The `sinkrise` command line

Generated from the parser by `python -m sinkrise._cli_reference docs/cli.md` (do not edit; a test
fails when it is stale). Every command exits with status 2 and one line on stderr for bad input
(a non-physical parameter, a missing or malformed file, an output that exists without `--force`)
and never overwrites a result file unless told to. Units are SI; `--json` prints one JSON object
where a script would want the output. Worked examples: README.md, docs/calibration.md, docs/dem.md.
"""


def _subparsers(parser):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            yield from action.choices.items()


def reference_markdown() -> str:
    from .cli import build_parser

    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = "100"  # argparse wraps to the terminal: a fixed width, the same everywhere
    try:
        parser = build_parser()
        parts = [INTRO, "## `sinkrise`", "", "```text", parser.format_help().rstrip(), "```", ""]
        for name, sub in _subparsers(parser):
            parts += [f"## `sinkrise {name}`", "", "```text", sub.format_help().rstrip(), "```", ""]
            for sname, ssub in _subparsers(sub):
                parts += [f"### `sinkrise {name} {sname}`", "", "```text", ssub.format_help().rstrip(), "```", ""]
    finally:
        if old is None:
            os.environ.pop("COLUMNS", None)
        else:
            os.environ["COLUMNS"] = old
    return "\n".join(parts)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        print("usage: python -m sinkrise._cli_reference docs/cli.md", file=sys.stderr)
        return 2
    from ._atomic import write_text

    write_text(argv[0], reference_markdown())
    print(f"wrote {argv[0]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
