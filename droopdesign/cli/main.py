"""Command-line interface (SPEC §7). Holds no numerics: it parses arguments, calls the pipeline
and the report layer, and maps errors to exit codes (README, "Exit codes"): 0 ok, 1 internal
error, 2 bad input, 3 a ``fail`` verdict or no validated design, 130 interrupted (SIGINT or
SIGTERM)."""

from __future__ import annotations

import argparse
import importlib
import sys
import warnings

from droopdesign import __version__
from droopdesign._interrupt import InterruptHandler
from droopdesign._threads import limit_blas_threads
from droopdesign.cli.logs import add_log_arguments, setup_logging
from droopdesign.errors import DroopDesignError, InputError

#: Commands, in help order: each is a module of this package with ``add_parser(sub)`` and
#: ``run(args) -> exit code``.
COMMANDS = ("init", "import", "analyze", "design", "simulate", "report", "sweep")

#: A command whose module name differs from it (``import`` is a Python keyword).
_MODULES = {"import": "import_"}

#: Exit code of an interrupted command (128 + SIGINT, the shell's convention).
EXIT_INTERRUPTED = 130


def _module(name: str):  # noqa: ANN202 - a command module
    return importlib.import_module(f"droopdesign.cli.{_MODULES.get(name, name)}")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="droopdesign",
        description="Design and stability analysis of droop-controlled grid-forming inverters.",
    )
    p.add_argument("--version", action="version", version=f"droopdesign {__version__}")
    p.add_argument("--debug", action="store_true", help="show tracebacks of internal errors")
    p.add_argument(
        "--threads",
        type=int,
        metavar="N",
        help="BLAS threads (default 1, or the count OPENBLAS_NUM_THREADS / OMP_NUM_THREADS set)",
    )
    sub = p.add_subparsers(dest="command", required=True)
    for name in COMMANDS:
        _module(name).add_parser(sub)
        add_log_arguments(sub.choices[name])
    return p


def _run(args: argparse.Namespace) -> int:
    """The command's exit code; errors mapped to exit codes with one line on stderr."""
    try:
        setup_logging(args)
        if args.threads is not None and args.threads < 1:
            raise InputError("--threads", f"must be a whole number ≥ 1, got {args.threads}")
        with limit_blas_threads(args.threads):  # restored when the command ends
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


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``droopdesign`` command; returns the exit code.

    SIGINT and SIGTERM end any command with one line on stderr and exit code 130.
    """
    handler = InterruptHandler().install()
    try:
        args = _parser().parse_args(argv)
        if not args.debug:  # numerical warnings would break "one line on stderr"
            warnings.simplefilter("ignore", RuntimeWarning)
        code = _run(args)
        handler.disarm()
        if handler.hit and code != EXIT_INTERRUPTED:  # swallowed by native code, then ended
            print("droopdesign: interrupted", file=sys.stderr)
            return EXIT_INTERRUPTED
        return code
    except KeyboardInterrupt:
        handler.disarm()
        print("droopdesign: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        handler.restore()


if __name__ == "__main__":
    sys.exit(main())
