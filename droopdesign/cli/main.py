"""Command-line interface (SPEC §7). Holds no numerics: it parses arguments, calls the pipeline
and the report layer, and maps errors to exit codes (0 ok, 2 bad input, 1 internal error)."""

from __future__ import annotations

import argparse
import importlib
import sys
import warnings

from droopdesign import __version__
from droopdesign.errors import DroopDesignError, InputError

#: Commands, in help order: each is a module of this package with ``add_parser(sub)`` and
#: ``run(args) -> exit code``.
COMMANDS = ("init", "analyze", "design", "simulate", "report", "sweep")


def _module(name: str):  # noqa: ANN202 - a command module
    return importlib.import_module(f"droopdesign.cli.{name}")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="droopdesign",
        description="Design and stability analysis of droop-controlled grid-forming inverters.",
    )
    p.add_argument("--version", action="version", version=f"droopdesign {__version__}")
    p.add_argument("--debug", action="store_true", help="show tracebacks of internal errors")
    sub = p.add_subparsers(dest="command", required=True)
    for name in COMMANDS:
        _module(name).add_parser(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``droopdesign`` command; returns the exit code."""
    args = _parser().parse_args(argv)
    if not args.debug:  # numerical warnings would break "one line on stderr"; results say enough
        warnings.simplefilter("ignore", RuntimeWarning)
    try:
        return _module(args.command).run(args)
    except InputError as exc:
        print(f"droopdesign: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except OSError as exc:  # an output folder that cannot be written is bad input too
        where = exc.filename or getattr(args, "out", None) or "output"
        print(
            f"droopdesign: error: --out {where}: cannot write results: {exc.strerror or exc}",
            file=sys.stderr,
        )
        return 2
    except (DroopDesignError, Exception) as exc:  # noqa: BLE001 - one line, never a traceback
        if args.debug:
            raise
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(
            f"droopdesign: internal error: {type(exc).__name__}: {msg} (rerun with --debug)",
            file=sys.stderr,
        )
        return 1


if __name__ == "__main__":
    sys.exit(main())
