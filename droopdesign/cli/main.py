"""Command-line interface (SPEC §7). Holds no numerics: it parses arguments, calls the pipeline
and the report layer, and maps errors to exit codes (docs/cli.md, "Exit codes"): 0 ok, 1 internal
error, 2 bad input, 3 a ``fail`` verdict or no validated design, 130 interrupted (SIGINT or
SIGTERM)."""

from __future__ import annotations

import argparse
import importlib
import os
import re
import signal
import sys
import warnings
from pathlib import Path

from droopdesign import __version__
from droopdesign._interrupt import InterruptHandler
from droopdesign._text import one_line
from droopdesign._threads import limit_blas_threads
from droopdesign.cli.logs import add_global_arguments, merge_global_arguments, setup_logging
from droopdesign.cli.paths import cap_at_cpus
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


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line (the option and the rule, and where the
    help is), exit code 2, instead of the usage block."""

    def error(self, message: str) -> None:  # type: ignore[override]
        text = " ".join(message.split())
        self.exit(2, f"droopdesign: error: {text} (see {self.prog} --help)\n")


def _parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="droopdesign",
        description="Design and stability analysis of droop-controlled grid-forming inverters.",
    )
    p.add_argument("--version", action="version", version=f"droopdesign {__version__}")
    add_global_arguments(p, after_command=False)
    sub = p.add_subparsers(dest="command", required=True)
    for name in COMMANDS:
        _module(name).add_parser(sub)
        add_global_arguments(sub.choices[name], after_command=True)
    return p


def _parse(argv: list[str] | None) -> argparse.Namespace:
    """The parsed command line, the global options given after the command folded in."""
    parser = _parser()
    args = parser.parse_args(argv)
    conflict = merge_global_arguments(args)
    if conflict is not None:
        parser.error(conflict)
    return args


def _run(args: argparse.Namespace) -> int:
    """The command's exit code; errors mapped to exit codes with one line on stderr."""
    try:
        setup_logging(args)
        if args.threads is not None and args.threads < 1:
            raise InputError("--threads", f"must be a whole number ≥ 1, got {args.threads}")
        with limit_blas_threads(cap_at_cpus(args.threads, "--threads")):  # restored at the end
            return _module(args.command).run(args)
    except InputError as exc:
        print(f"droopdesign: error: {one_line(str(exc))}", file=sys.stderr)
        return exc.exit_code
    except BrokenPipeError:  # the reader of stdout went away (`| head`): its results are saved
        _detach_stdout()
        where = getattr(args, "out_dir", None) or getattr(args, "out", None)
        saved = f"; the results are in {where}" if where and str(where) != "-" else ""
        print(f"droopdesign: error: standard output was closed early{saved}", file=sys.stderr)
        return 2
    except OSError as exc:  # an output that cannot be written is bad input too
        print(f"droopdesign: error: {one_line(_write_error(args, exc))}", file=sys.stderr)
        return 2
    except (DroopDesignError, Exception) as exc:  # noqa: BLE001 - one line, never a traceback
        if args.debug:
            raise
        msg = one_line(str(exc).splitlines()[0]) if str(exc).strip() else type(exc).__name__
        print(
            f"droopdesign: internal error: {type(exc).__name__}: {msg} (rerun with --debug)",
            file=sys.stderr,
        )
        return 1


#: The option that names a command's output, where it is not ``--out``.
_OUT_OPTIONS = {"init": "PATH", "import": "-o"}


def _write_error(args: argparse.Namespace, exc: OSError) -> str:
    """One line for an output that cannot be written: the option and the path the user gave
    (the file of ``init``/``import -o``, the folder of ``--out``; never an internal temporary
    or marker) and the reason."""
    option = _OUT_OPTIONS.get(args.command, "--out")
    if option == "--out":  # the run's folder, as given or by default (`out_dir`, if known yet)
        given = getattr(args, "out_dir", None) or getattr(args, "out", None)
    else:
        given = getattr(args, "path" if args.command == "init" else "out", None)
    where = given or _user_path(exc.filename) or "the output"
    return f"{option} {where}: cannot write results: {exc.strerror or exc}"


def _user_path(name: object) -> str | None:
    """`name` with an atomic write's temporary (``.<file>.<random>.tmp``) shown as the file
    it stands for."""
    if not name:
        return None
    p = Path(str(name))
    m = re.fullmatch(r"\.(.+)\.[^.]+\.tmp", p.name)
    return str(p.with_name(m.group(1))) if m else str(p)


def _detach_stdout() -> None:
    """Point stdout at /dev/null, so that the interpreter's final flush of a closed pipe
    prints nothing."""
    try:
        null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(null, sys.stdout.fileno())
        os.close(null)
    except (OSError, ValueError):
        pass


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``droopdesign`` command; returns the exit code.

    SIGINT and SIGTERM end any command with one line on stderr and exit code 130. As the
    command's own process (`argv` None) it does not return: it runs the exit handlers
    (`atexit`: log files flushed, worker pools joined) and ends the process (`_exit_now`),
    without the interpreter's teardown of its modules, which took 1.5 s after a sweep and
    during which a SIGTERM killed the process with no message (Python no longer handles
    signals then); a signal during the exit handlers is one line and exit code 130.
    """
    code = _main(argv)
    if argv is None:
        _exit_now(code)
    return code


def _main(argv: list[str] | None) -> int:
    """The command's exit code, with the interrupt handler installed around it."""
    handler = InterruptHandler().install()
    try:
        args = _parse(argv)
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
        if argv is None:
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, _interrupted_while_exiting)


def _flush() -> None:
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass


def _exit_now(code: int) -> None:
    """End the process with `code` as the interpreter would (its threads joined, its `atexit`
    handlers run, stdout and stderr flushed), less the teardown of its modules."""
    import atexit
    import threading

    shutdown = getattr(threading, "_shutdown", None)  # what the interpreter's exit calls first
    if shutdown is not None:
        shutdown()
    atexit._run_exitfuncs()
    _flush()
    os._exit(code)


def _interrupted_while_exiting(signum: int, frame: object) -> None:
    """A signal after the command ended: one line, exit code 130 at once."""
    _flush()
    try:
        os.write(2, b"droopdesign: interrupted while exiting (the command had already ended)\n")
    finally:
        os._exit(EXIT_INTERRUPTED)


if __name__ == "__main__":
    sys.exit(main())
