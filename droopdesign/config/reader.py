"""A strict reader for one TOML table: typed getters that record every allowed key.

Every getter takes a key, checks type, finiteness and range, and raises `ConfigError` naming the
dotted key path and the rule. `finish()` rejects keys nobody asked for, suggesting the closest
allowed key ("did you mean").
"""

from __future__ import annotations

import copy
import difflib
import math
from collections.abc import Callable, Iterator, Sequence
from contextvars import ContextVar
from typing import Any

from droopdesign._text import bad_character
from droopdesign.errors import ConfigError

_MISSING = object()

#: Largest magnitude of any number in a config: every physical quantity droopdesign reads
#: (W, var, V, Hz, ohm, S, s, gains) lies far inside it, and squares and products of such
#: numbers stay finite in double precision.
MAX_MAGNITUDE = 1e12
#: Longest accepted name (of a system, bus, line, inverter) or other string value, in characters.
MAX_NAME_LENGTH = 200


def as_number(value: Any) -> float | None:
    """`value` as a float when it is a TOML number (not a boolean), finite and within
    ±`MAX_MAGNITUDE`; None otherwise (integers too large for a float included)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    if isinstance(value, int) and abs(value) > MAX_MAGNITUDE:
        return None
    x = float(value)
    return x if math.isfinite(x) and abs(x) <= MAX_MAGNITUDE else None


def control_character(text: str) -> str | None:
    """The first character of `text` refused in names (`droopdesign._text.bad_character`:
    controls such as tab, newline, NUL, DEL, the line and paragraph separators, and invisible
    format characters such as bidi overrides and zero-width spaces), shown as an escape like
    ``'\\x00'``; None when it has none."""
    bad = bad_character(text)
    return None if bad is None else bad[0]


_TYPE_NAMES = {
    bool: "a boolean",
    int: "an integer",
    float: "a float",
    str: "a string",
    dict: "a table",
    list: "an array",
}


def _describe(value: Any) -> str:
    for t, name in _TYPE_NAMES.items():
        if type(value) is t:
            shown = _short(value) if not isinstance(value, (dict, list)) else ""
            return f"{name} {shown}".strip()
    return type(value).__name__


class TableReader:
    """Typed, strict access to one TOML table.

    Parameters
    ----------
    data : dict
        The parsed table.
    path : str
        Dotted key path of this table, used in messages (``""`` for the document root).
    """

    def __init__(self, data: dict[str, Any], path: str = "") -> None:
        self._data = data
        self._path = path
        self._allowed: list[str] = []

    # -- helpers -----------------------------------------------------------------------------
    def key(self, name: str) -> str:
        """Dotted path of `name` inside this table (a name with control characters, or one
        longer than `MAX_NAME_LENGTH`, shown escaped and cut, so a message stays one line)."""
        shown = _shown_key(name)
        return f"{self._path}.{shown}" if self._path else shown

    def error(self, name: str, rule: str) -> ConfigError:
        """A `ConfigError` for key `name` of this table."""
        return ConfigError(self.key(name), rule)

    def contains(self, name: str) -> bool:
        """Whether `name` is present, without allowing it."""
        return name in self._data

    def keys(self) -> tuple[str, ...]:
        """The keys present in the table (none of them marked as allowed)."""
        return tuple(self._data)

    def has(self, name: str) -> bool:
        """Whether `name` is present (and marks it as allowed)."""
        self._allow(name)
        return name in self._data

    def _allow(self, name: str) -> None:
        self._allowed.append(name)
        watch = _WATCH.get()
        if watch is not None and self.key(name) == watch[0]:
            watch[1].append(name)

    def _missing(self, name: str) -> ConfigError:
        """Error for a missing required key. A close key present that no getter has asked for
        yet is named as its misspelling (`MissingKeyError`; `resolve_missing` tells that from
        a valid key read later)."""
        close = difflib.get_close_matches(
            name, [k for k in self._data if k != name and k not in self._allowed], n=1, cutoff=0.6
        )
        if close:
            return MissingKeyError(self, name, close[0])
        return self.error(name, "required key is missing")

    def _present(self, name: str, default: Any) -> bool:
        self._allow(name)
        if name in self._data:
            return True
        if default is _MISSING:
            raise self._missing(name)
        return False

    def _get(self, name: str, default: Any) -> Any:
        self._allow(name)
        if name in self._data:
            return self._data[name]
        if default is _MISSING:
            raise self._missing(name)
        return default

    def value(self, name: str, default: Any = _MISSING) -> Any:
        """The raw value of `name` (marks it as allowed); for keys of more than one type."""
        return self._get(name, default)

    def expect(self, names: Sequence[str]) -> None:
        """Declare the allowed keys up front and reject any other key now."""
        for name in names:
            self._allow(name)
        self.finish()

    # -- typed getters -----------------------------------------------------------------------
    def number(
        self,
        name: str,
        default: Any = _MISSING,
        *,
        gt: float | None = None,
        ge: float | None = None,
        le: float | None = None,
    ) -> float:
        """A finite float (integers accepted) obeying the given bounds."""
        if not self._present(name, default):
            return default
        value = self._data[name]
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.error(name, f"must be a number, got {_describe(value)}")
        if isinstance(value, int) and abs(value) > MAX_MAGNITUDE:
            raise self.error(name, f"must be within ±{MAX_MAGNITUDE:g}, got {value}")
        value = float(value)
        if not math.isfinite(value):
            raise self.error(name, f"must be a finite number, got {value}")
        if abs(value) > MAX_MAGNITUDE:
            raise self.error(name, f"must be within ±{MAX_MAGNITUDE:g}, got {value:g}")
        if gt is not None and not value > gt:
            raise self.error(name, f"must be > {gt:g}, got {value:g}")
        if ge is not None and not value >= ge:
            raise self.error(name, f"must be ≥ {ge:g}, got {value:g}")
        if le is not None and not value <= le:
            raise self.error(name, f"must be ≤ {le:g}, got {value:g}")
        return value

    def boolean(self, name: str, default: Any = _MISSING) -> bool:
        """A TOML boolean."""
        if not self._present(name, default):
            return default
        value = self._data[name]
        if not isinstance(value, bool):
            raise self.error(name, f"must be true or false, got {_describe(value)}")
        return value

    def string(
        self,
        name: str,
        default: Any = _MISSING,
        *,
        nonempty: bool = True,
        max_length: int | None = MAX_NAME_LENGTH,
    ) -> str:
        """A string without control characters, non-empty unless told otherwise and at most
        `max_length` characters long (None: any length)."""
        if not self._present(name, default):
            return default
        value = self._data[name]
        if not isinstance(value, str):
            raise self.error(name, f"must be a string, got {_describe(value)}")
        bad = bad_character(value)
        if bad is not None:
            raise self.error(name, f"{bad[1]}, got {bad[0]}")
        if nonempty and not value.strip():
            raise self.error(name, "must be a non-empty string")
        if max_length is not None and len(value) > max_length:
            raise self.error(name, f"must be at most {max_length} characters, got {len(value)}")
        return value

    def choice(self, name: str, choices: Sequence[str], default: Any = _MISSING) -> str:
        """One of `choices`, with a "did you mean" for near misses."""
        if not self._present(name, default):
            return default
        value = self._data[name]
        if not isinstance(value, str):
            raise self.error(name, f"must be one of {_quote(choices)}, got {_describe(value)}")
        if value not in choices:
            hint = _did_you_mean(value, choices)
            raise self.error(name, f"must be one of {_quote(choices)}, got {_short(value)}{hint}")
        return value

    def table(self, name: str, *, required: bool = True) -> TableReader | None:
        """A sub-table as a new reader (``None`` when optional and absent)."""
        if required and name not in self._data:
            self._allow(name)
            if self._missing(name).key != self.key(name):
                raise self._missing(name)
            raise self.error(name, f"required table [{self.key(name)}] is missing")
        value = self._get(name, None)
        if value is None:
            return None
        if not isinstance(value, dict):
            raise self.error(name, f"must be a table, got {_describe(value)}")
        return TableReader(value, self.key(name))

    def tables(self, name: str, *, required: bool = True) -> Iterator[TableReader]:
        """The entries of an array of tables (``[[name]]``) as readers, in file order."""
        if required and name not in self._data:
            self._allow(name)
            raise self.error(name, f"at least one [[{self.key(name)}]] entry is required")
        value = self._get(name, [])
        if not isinstance(value, list):
            raise self.error(
                name, f"must be an array of tables ([[{name}]]), got {_describe(value)}"
            )
        for i, item in enumerate(value):
            if not isinstance(item, dict):
                raise ConfigError(
                    f"{self.key(name)}[{i}]", f"must be a table, got {_describe(item)}"
                )
            yield TableReader(item, f"{self.key(name)}[{i}]")

    def finish(self) -> None:
        """Reject every key of this table that no getter asked for."""
        for name in self._data:
            if name not in self._allowed:
                hint = _did_you_mean(name, self._allowed)
                allowed = _quote(sorted(set(self._allowed)))
                raise self.error(name, f"unknown key{hint} (allowed here: {allowed})")


#: While `resolve_missing` re-reads a document: (the dotted key it watches, the names asked).
_WATCH: ContextVar[tuple[str, list[str]] | None] = ContextVar("_WATCH", default=None)


class MissingKeyError(ConfigError):
    """A required key is missing and a close key is present that no getter had asked for
    when it was found missing: shown as that key's misspelling ("did you mean"), until
    `resolve_missing` finds the close key is a valid one read later.

    Attributes
    ----------
    table : dict
        The table the key is missing from.
    name, near : str
        The missing key, and the close key present.
    missing_key, near_key : str
        Their dotted paths.
    """

    def __init__(self, reader: TableReader, name: str, near: str) -> None:
        super().__init__(reader.key(near), f"unknown key; did you mean {name!r}?")
        self.table = reader._data
        self.name, self.near = name, near
        self.missing_key, self.near_key = reader.key(name), reader.key(near)

    def plain(self) -> ConfigError:
        """The error of the missing key alone."""
        return ConfigError(self.missing_key, "required key is missing")


def resolve_missing(
    exc: MissingKeyError, document: dict[str, Any], parse: Callable[[dict[str, Any]], Any]
) -> ConfigError:
    """Tell a misspelt key from a valid sibling of a missing one: `parse` a copy of
    `document` with the missing key given the close key's value, watching whether a getter
    asks for the close key. It is a misspelling (`exc` stands) when none does and the table
    refuses it as unknown; otherwise the error is the missing key alone."""
    memo: dict[int, Any] = {}
    doc = copy.deepcopy(document, memo)
    table = memo.get(id(exc.table))
    if not isinstance(table, dict) or exc.near not in table:
        return exc.plain()
    table[exc.name] = copy.deepcopy(table[exc.near])
    asked: list[str] = []
    token = _WATCH.set((exc.near_key, asked))
    try:
        parse(doc)
    except ConfigError as retry:
        if not asked and retry.key == exc.near_key and retry.rule.startswith("unknown key"):
            return exc
    finally:
        _WATCH.reset(token)
    return exc.plain()


def _short(value: Any, limit: int = 80) -> str:
    """``repr(value)``, cut to about `limit` characters (a message quotes a value, not a file)."""
    text = repr(value)
    return text if len(text) <= limit else text[:limit] + "…"


def _shown_key(name: str) -> str:
    """`name` as a message shows it: as is when printable, else its escaped repr; cut at
    `MAX_NAME_LENGTH` characters."""
    printable = name and control_character(name) is None and name.strip() == name
    shown = name if printable else repr(name)
    return shown if len(shown) <= MAX_NAME_LENGTH else shown[:MAX_NAME_LENGTH] + "…"


def _quote(names: Sequence[str]) -> str:
    return ", ".join(repr(n) for n in names)


def _did_you_mean(name: str, candidates: Sequence[str]) -> str:
    close = difflib.get_close_matches(name, list(candidates), n=1, cutoff=0.6)
    return f"; did you mean {close[0]!r}?" if close else ""
