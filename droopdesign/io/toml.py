"""The TOML format: droopdesign's own config files (SPEC §6)."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from droopdesign.errors import ConfigError


def loads(text: str) -> dict[str, Any]:
    """The document of TOML `text`.

    Raises
    ------
    ConfigError
        Malformed TOML (key ``""``: the whole file).
    """
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("", f"malformed TOML: {exc}") from None


def read(path: Path) -> dict[str, Any]:
    """The document of the TOML file `path` (UTF-8)."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError("", f"cannot read config file: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise ConfigError("", "config file is not valid UTF-8 text") from None
    return loads(text)
