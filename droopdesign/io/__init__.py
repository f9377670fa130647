"""Input formats: a registry of readers, each turning a file into the config document (the
nested dict of tables and arrays that `droopdesign.config` validates).

A format is one module with a ``read(path) -> dict`` function and a `Format` entry in
`FORMATS`, keyed by the file suffix; `read_document` picks it. The config layer validates what
every reader returns the same way (unknown keys, units, topology), so a reader only maps its
format's elements onto the config schema (SPEC §6) and names what it cannot map.
"""

from __future__ import annotations

import importlib
import os
import stat
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any

from droopdesign.errors import ConfigError


@dataclass(frozen=True)
class Format:
    """One input format: its name, the suffixes it claims and its reader (``module:function``,
    imported on first use so an optional dependency is needed only by its own format)."""

    name: str
    suffixes: tuple[str, ...]
    reader: str

    def read(self, path: Path) -> dict[str, Any]:
        module, func = self.reader.split(":")
        try:
            fn: Callable[[Path], dict[str, Any]] = getattr(importlib.import_module(module), func)
        except ImportError as exc:
            raise ConfigError(
                "", f"the {self.name} format needs a package that is not installed: {exc}"
            ) from None
        return fn(path)


#: The registered formats.
FORMATS = MappingProxyType({"toml": Format("toml", (".toml",), "droopdesign.io.toml:read")})


def format_for(path: str | Path) -> Format:
    """The format of `path`, by its suffix (a file with none, or an unknown one, is TOML).

    Raises
    ------
    ConfigError
        Never for TOML; reserved for formats whose reader is missing.
    """
    suffix = Path(path).suffix.lower()
    for fmt in FORMATS.values():
        if suffix in fmt.suffixes:
            return fmt
    return FORMATS["toml"]


#: Largest accepted input file (bytes); a config is a few kB, a 10,000-bus network about 2 MB.
MAX_FILE_BYTES = 10 * 1024 * 1024


def check_file(path: str | Path, *, what: str = "config file", limit: int = MAX_FILE_BYTES) -> None:
    """Refuse, before reading, what is not a regular file of at most `limit` bytes.

    A FIFO, a device such as ``/dev/zero`` or a directory would hang a reader or exhaust its
    memory; `os.stat` tells them apart without opening the file. `what` names the file in
    the message ("config file", "net file").

    Raises
    ------
    ConfigError
        The file is missing, not a regular file or too large (without the file name: the
        caller attaches it).
    """
    try:
        st = os.stat(path)
    except OSError as exc:
        raise ConfigError("", f"cannot read {what}: {exc.strerror or exc}") from None
    if not stat.S_ISREG(st.st_mode):
        kind = "a directory" if stat.S_ISDIR(st.st_mode) else _kind(st.st_mode)
        raise ConfigError("", f"{what} must be a regular file, this is {kind}")
    if st.st_size > limit:
        raise ConfigError("", f"{what} is {st.st_size} bytes, larger than the limit of {limit}")


def _kind(mode: int) -> str:
    """What a non-regular, non-directory file is, in words."""
    if stat.S_ISFIFO(mode):
        return "a pipe (FIFO)"
    if stat.S_ISSOCK(mode):
        return "a socket"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    return "not a regular file"


def read_document(path: str | Path) -> dict[str, Any]:
    """The config document of the file `path` (its format chosen by `format_for`), after
    `check_file`.

    Raises
    ------
    ConfigError
        The file cannot be read, is not a regular file of at most `MAX_FILE_BYTES`, or is not
        valid in its format (without the file name: the caller attaches it).
    """
    check_file(path)
    return format_for(path).read(Path(path))
