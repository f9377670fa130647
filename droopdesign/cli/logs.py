"""The global options (``-q/--quiet``, ``-v/--verbose``, ``--log-file``, ``--threads``,
``--debug``), accepted before or after the command, and the logging they set up.

Messages go to the ``droopdesign`` logger. By default only warnings and errors reach stderr;
``-v`` adds the run's steps (INFO), ``-vv`` debugging detail, ``-q`` leaves only errors.
Progress lines (logger ``droopdesign.progress``: design starts and trials, simulation
segments) are shown on a terminal (stderr a tty) unless ``-q``, and with ``-v`` anywhere.
``--log-file PATH`` writes every message (DEBUG and up, with times) to PATH as well.
"""

from __future__ import annotations

import argparse
import logging
import os
import re
import stat
import sys
from types import MappingProxyType

from droopdesign._text import one_line
from droopdesign.errors import InputError

#: The package's logger; `PROGRESS` is its child for progress lines.
LOGGER = "droopdesign"
PROGRESS = "droopdesign.progress"


#: The global options' destinations and their values when not given. Each is accepted before
#: the command and after it (`add_global_arguments`); `merge_global_arguments` combines them.
GLOBAL_DEFAULTS = MappingProxyType(
    {"quiet": False, "verbose": 0, "log_file": None, "threads": None, "debug": False}
)
#: The prefix of a global option's destination when it is given after the command.
_AFTER = "after_command_"


def add_global_arguments(parser: argparse.ArgumentParser, *, after_command: bool) -> None:
    """Add ``-q``, ``-v``, ``--log-file``, ``--threads`` and ``--debug`` to `parser`: the
    program's parser (`after_command` False) or a command's (True; stored apart, so that a
    value given after the command is not lost to the one given before it)."""
    pre = _AFTER if after_command else ""

    def default(name: str) -> object:
        return argparse.SUPPRESS if after_command else GLOBAL_DEFAULTS[name]

    g = parser.add_argument_group("global options (before or after the command)")
    level = g.add_mutually_exclusive_group()
    level.add_argument(
        "-q",
        "--quiet",
        dest=pre + "quiet",
        action="store_true",
        default=default("quiet"),
        help="print only errors and the one-line result",
    )
    level.add_argument(
        "-v",
        "--verbose",
        dest=pre + "verbose",
        action="count",
        default=default("verbose"),
        help="log the run's steps (-vv: more)",
    )
    g.add_argument(
        "--log-file",
        dest=pre + "log_file",
        metavar="PATH",
        default=default("log_file"),
        help="also write every log message to PATH",
    )
    g.add_argument(
        "--threads",
        dest=pre + "threads",
        type=int,
        metavar="N",
        default=default("threads"),
        help="BLAS threads (default 1, or the count OPENBLAS_NUM_THREADS / OMP_NUM_THREADS set)",
    )
    g.add_argument(
        "--debug",
        dest=pre + "debug",
        action="store_true",
        default=default("debug"),
        help="show tracebacks of internal errors",
    )


def merge_global_arguments(args: argparse.Namespace) -> str | None:
    """Fold the global options given after the command into `args` (``-v`` counts add up,
    a value after the command wins over one before it); returns the argparse-style error of
    ``-q`` together with ``-v`` (wherever each was given), else None."""
    for name in GLOBAL_DEFAULTS:
        if not hasattr(args, _AFTER + name):
            continue
        after = getattr(args, _AFTER + name)
        delattr(args, _AFTER + name)
        if name == "verbose":
            after += args.verbose
        elif name in ("quiet", "debug"):
            after = after or getattr(args, name)
        setattr(args, name, after)
    if args.quiet and args.verbose:
        return "argument -v/--verbose: not allowed with argument -q/--quiet"
    return None


def _stderr_level(args: argparse.Namespace) -> int:
    if getattr(args, "quiet", False):
        return logging.ERROR
    verbose = getattr(args, "verbose", 0) or 0
    return logging.DEBUG if verbose >= 2 else logging.INFO if verbose == 1 else logging.WARNING


class _OneLine(logging.Formatter):
    """A record as one printable line (`droopdesign._text.one_line`)."""

    def format(self, record: logging.LogRecord) -> str:
        return one_line(super().format(record))


class _ProgressFilter(logging.Filter):
    """Lets progress records through on a terminal even below the handler's level."""

    def __init__(self, level: int, show_progress: bool) -> None:
        super().__init__()
        self.level = level
        self.show_progress = show_progress

    def filter(self, record: logging.LogRecord) -> bool:
        if record.name.startswith(PROGRESS):
            return self.show_progress or record.levelno >= self.level
        return record.levelno >= self.level


#: The start of every line a droopdesign log file holds (the file handler's format).
LOG_LINE = re.compile(
    r"\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3} (DEBUG|INFO|WARNING|ERROR|CRITICAL) droopdesign[.:]"
)
#: The options whose values are a command's input or output files.
_FILE_OPTIONS = {"config": "CONFIG", "source": "SOURCE", "path": "PATH", "out": "-o"}


def check_log_file(path: str, args: argparse.Namespace) -> None:
    """Refuse a ``--log-file`` that is a file the command reads or writes, that is not a
    regular file, or that exists, is not empty, and does not start like a droopdesign log.

    Raises
    ------
    InputError
        Naming ``--log-file``, the path and the rule.
    """
    from droopdesign.cli.paths import same_file

    if not path.strip():
        raise InputError("--log-file", f"must name a file, got {path!r}")
    key = f"--log-file {path}"
    for attr, what in _FILE_OPTIONS.items():
        other = getattr(args, attr, None)
        if isinstance(other, str) and other not in ("", "-") and same_file(path, other):
            raise InputError(key, f"is the command's {what} file; log elsewhere")
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return
    except OSError as exc:
        raise InputError(key, f"cannot be read: {exc.strerror or exc}") from None
    if not stat.S_ISREG(st.st_mode):
        raise InputError(key, "is not a regular file (a link, folder, pipe or device)")
    if st.st_size == 0:
        return
    try:
        with open(path, encoding="utf-8", errors="replace") as f:
            head = f.readline(4096)
    except OSError as exc:
        raise InputError(key, f"cannot be read: {exc.strerror or exc}") from None
    if LOG_LINE.match(head) is None:
        raise InputError(
            key, "exists and is not a droopdesign log; it is only appended to when it is one"
        )


def setup_logging(args: argparse.Namespace) -> None:
    """Configure the ``droopdesign`` logger from the command's options.

    Raises
    ------
    InputError
        ``--log-file`` cannot be opened.
    """
    logger = logging.getLogger(LOGGER)
    for h in list(logger.handlers):
        logger.removeHandler(h)
        h.close()
    logger.setLevel(logging.DEBUG)
    logger.propagate = False
    level = _stderr_level(args)
    tty = bool(getattr(sys.stderr, "isatty", lambda: False)())
    show = not getattr(args, "quiet", False) and (tty or level <= logging.INFO)
    err = logging.StreamHandler(sys.stderr)
    err.setLevel(logging.DEBUG)
    err.addFilter(_ProgressFilter(level, show))
    err.setFormatter(_OneLine("droopdesign: %(message)s"))
    logger.addHandler(err)
    path = getattr(args, "log_file", None)
    if path is not None:
        check_log_file(path, args)
        try:
            fh = logging.FileHandler(path, encoding="utf-8")
        except OSError as exc:
            raise InputError(f"--log-file {path}", f"cannot open: {exc.strerror or exc}") from None
        fh.setLevel(logging.DEBUG)
        fh.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
        logger.addHandler(fh)
