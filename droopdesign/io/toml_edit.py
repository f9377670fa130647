"""Editing a TOML config's text in place (comments, order and layout kept), with tomlkit.

Used to write a designed config back: the designed values of every inverter go into its own
``[[inverters]]`` table (a key it has keeps its place and comment; a new key goes after its
last key, before the comments that lead into the next table), everything else of the file
is left as it was.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from droopdesign.errors import ConfigError


def _set(table: Any, key: str, value: Any) -> None:
    """Set `key` of the tomlkit `table`: in place where it exists, else after its last key."""
    if key in table:
        table[key] = value
        return
    body = table.value.body
    keyed = [j for j, (k, _) in enumerate(body) if k is not None]
    if not keyed:
        table[key] = value
        return
    table.value._insert_at(keyed[-1] + 1, key, value)


def _subtable(doc: Any, inv: Any, name: str) -> Any:
    """The inverter's own table `name` (``control``, ``filter``), copied from ``[droop]`` when
    the inverter inherits it (an inverter gives both tables or takes both from there)."""
    import tomlkit

    if name not in inv:
        droop = doc.get("droop", {})
        for sub in ("filter", "control"):
            if sub not in inv:
                if sub not in droop:
                    raise ConfigError(f"inverters.{sub}", "no such table to write the design into")
                _set(inv, sub, tomlkit.parse(tomlkit.dumps({sub: droop[sub]}))[sub])
    return inv[name]


def set_inverter_values(
    text: str, values: Mapping[str, Mapping[str, float]], header: Sequence[str] = ()
) -> str:
    """`text` with inverter values replaced, everything else as it was.

    Parameters
    ----------
    text : str
        A config's TOML text.
    values : mapping
        Inverter name → {key: value}; a key is one of the inverter's own (``kp``, ``kv``,
        ``wf``) or ``table.key`` of one of its tables (``control.rv_ohm``).
    header : sequence of str
        Comment lines put on top of the text (``# `` is added).

    Raises
    ------
    ConfigError
        An inverter of `values` that the text does not name.
    """
    import tomlkit

    doc = tomlkit.parse(text)
    tables = {str(t.get("name")): t for t in doc.get("inverters", [])}
    for name, keys in values.items():
        if name not in tables:
            raise ConfigError("inverters", f"no inverter named {name!r} to write the design into")
        inv = tables[name]
        for key, value in keys.items():
            sub, _, leaf = key.rpartition(".")
            _set(_subtable(doc, inv, sub) if sub else inv, leaf, float(value))
    out = tomlkit.dumps(doc)
    lines = [f"# {h}".rstrip() for h in header]
    return "\n".join(lines) + ("\n" if lines else "") + out
