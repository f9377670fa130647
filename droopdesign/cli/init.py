"""``droopdesign init [PATH]``: write a commented example config (the paper's case I)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

#: Where ``init`` writes without a PATH.
DEFAULT_PATH = "droopdesign.toml"


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the ``init`` command."""
    i = sub.add_parser(
        "init",
        help="write a commented example config (the paper's case I, every table and key)",
        description="Write a commented example config: the reference paper's case I with "
        "every table, each key commented with its unit and default (docs/config.md describes "
        "them all). It loads and analyzes as written.",
    )
    i.add_argument(
        "path",
        nargs="?",
        default=DEFAULT_PATH,
        metavar="PATH",
        help=f"file to write (default {DEFAULT_PATH}; - writes to standard output)",
    )
    i.add_argument("--force", action="store_true", help="overwrite PATH if it exists")


def run(args: argparse.Namespace) -> int:
    """Run ``init``; returns the exit code."""
    from droopdesign._files import write_atomic
    from droopdesign.cli.paths import check_target
    from droopdesign.config.example import EXAMPLE_TOML

    if args.path == "-":
        sys.stdout.write(EXAMPLE_TOML)
        return 0
    path = Path(args.path)
    check_target(path, force=args.force, option="")
    write_atomic(path, EXAMPLE_TOML)
    sys.stdout.write(
        f"wrote {path}: the paper's case I, every table commented; try droopdesign analyze {path}\n"
    )
    return 0
