"""The TOML format: droopdesign's own config files (SPEC §6)."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path
from typing import Any

from droopdesign.errors import ConfigError

#: Deepest accepted nesting of arrays and inline tables (a config needs 3; the parser itself
#: recurses once per level and would exhaust the interpreter's stack a few hundred levels down).
MAX_DEPTH = 64

_NORMAL = re.compile(r"[#\"'\[\]{}]")
_BASIC_END = re.compile(r'\\.|["\n]', re.S)
_ML_BASIC_END = re.compile(r'\\.|"""', re.S)
_LITERAL_END = re.compile(r"['\n]")


def _string_end(text: str, pos: int) -> int:
    """The index just after the TOML string starting at `pos` (or the end of a broken one)."""
    quote = text[pos]
    if text.startswith(quote * 3, pos):
        if quote == "'":
            end = text.find("'''", pos + 3)
        else:
            end = -1
            for m in _ML_BASIC_END.finditer(text, pos + 3):
                if m.group() == '"""':
                    end = m.start()
                    break
        if end < 0:
            return len(text)
        end += 3
        stop = min(end + 2, len(text))  # up to two quotes before the delimiter are content
        while end < stop and text[end] == quote:
            end += 1
        return end
    pattern = _LITERAL_END if quote == "'" else _BASIC_END
    for m in pattern.finditer(text, pos + 1):
        if m.group() in (quote, "\n"):
            return m.end()
    return len(text)


def nesting_error(text: str, limit: int = MAX_DEPTH) -> int | None:
    """The line (from 1) where the brackets and braces of TOML `text` nest deeper than
    `limit`, or None; strings and comments are skipped, one pass, no recursion."""
    depth, pos = 0, 0
    while True:
        m = _NORMAL.search(text, pos)
        if m is None:
            return None
        ch, pos = m.group(), m.start()
        if ch == "#":
            nl = text.find("\n", pos)
            pos = len(text) if nl < 0 else nl
        elif ch in "\"'":
            pos = _string_end(text, pos)
        elif ch in "[{":
            depth += 1
            if depth > limit:
                return text.count("\n", 0, pos) + 1
            pos += 1
        else:
            depth = max(0, depth - 1)
            pos += 1


def loads(text: str) -> dict[str, Any]:
    """The document of TOML `text` (a leading byte-order mark, as some editors write, dropped).

    Raises
    ------
    ConfigError
        Malformed TOML, or arrays and inline tables nested deeper than `MAX_DEPTH` (key ``""``:
        the whole file).
    """
    text = text.removeprefix("\ufeff")  # a byte-order mark is no TOML statement
    line = nesting_error(text)
    if line is not None:
        raise ConfigError(
            "", f"line {line}: arrays or inline tables nested deeper than {MAX_DEPTH} levels"
        )
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("", f"malformed TOML: {exc}") from None
    except RecursionError:
        raise ConfigError("", "malformed TOML: nested too deeply") from None


def read(path: Path) -> dict[str, Any]:
    """The document of the TOML file `path` (UTF-8)."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError("", f"cannot read config file: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise ConfigError("", "config file is not valid UTF-8 text") from None
    return loads(text)
