"""The files and folders a command is told to write, checked before anything is written.

A file target (``init PATH``, ``import -o CONFIG``) is written only where nothing is, or,
with ``--force``, over a regular file that is not one of the command's inputs; a directory,
a link, a device, a pipe or a socket is never replaced. A results folder (``--out``) must be
named by a non-empty string. ``--threads`` and ``--workers`` are capped at the CPUs this
process may run on (`cap_at_cpus`).
"""

from __future__ import annotations

import logging
import os
import stat
from collections.abc import Iterable
from pathlib import Path

from droopdesign._threads import available_cpus
from droopdesign.errors import InputError


def out_folder(value: str | None, default: Path | None, option: str = "--out") -> Path | None:
    """The results folder `value` names, `default` when it is None.

    Raises
    ------
    InputError
        `value` is an empty string (it would silently mean the default).
    """
    if value is None:
        return default
    if not value.strip():
        raise InputError(option, f"must name a folder, got {value!r}")
    return Path(value)


def _kind(mode: int) -> str:
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISLNK(mode):
        return "a symbolic link"
    if stat.S_ISFIFO(mode):
        return "a pipe (FIFO)"
    if stat.S_ISSOCK(mode):
        return "a socket"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    return "not a regular file"


def same_file(a: str | Path, b: str | Path) -> bool:
    """Whether `a` and `b` name one file (both existing: the same inode; else the same
    absolute path)."""
    try:
        return os.path.samefile(a, b)
    except OSError:
        return os.path.abspath(a) == os.path.abspath(b)


def check_target(
    path: str | Path, *, force: bool, option: str, sources: Iterable[str | Path] = ()
) -> None:
    """Refuse to write the file `path` unless it is absent, or a regular file and `force`;
    never one of `sources` (the command's inputs).

    Raises
    ------
    InputError
        Naming `option` ("" for a positional PATH), the path and the rule.
    """
    text = str(path)
    if not text.strip():
        raise InputError(option, f"must name a file, got {text!r}")
    key = f"{option} {text}" if option else text
    for src in sources:
        if same_file(path, src):
            raise InputError(key, "is the input file itself; write the config elsewhere")
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return
    except OSError as exc:
        raise InputError(key, f"cannot be checked: {exc.strerror or exc}") from None
    if stat.S_ISDIR(st.st_mode):
        raise InputError(key, "is a directory; give the config file to write")
    if not stat.S_ISREG(st.st_mode):
        raise InputError(key, f"is {_kind(st.st_mode)}, not a regular file; it is never replaced")
    if not force:
        raise InputError(key, "exists already (use --force to overwrite it)")


def cap_at_cpus(value: int | None, option: str) -> int | None:
    """`value`, or the CPUs available when it asks for more (with a one-line note)."""
    cpus = available_cpus()
    if value is None or value <= cpus:
        return value
    logging.getLogger("droopdesign").warning(
        "note: %s %d is more than the %d CPUs available; using %d", option, value, cpus, cpus
    )
    return cpus
