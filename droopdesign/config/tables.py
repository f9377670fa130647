"""Validated values back to the tables of a config document (the TOML form), so that a value
built in Python is checked by the same reader as a file (`droopdesign.config.loader`).

Only the scenario is written back (``[simulation]`` with its ``epll`` table and events): it is
the value the jobs take from Python (`check_simulation`).
"""

from __future__ import annotations

from dataclasses import asdict
from typing import Any

from droopdesign import names
from droopdesign.config.types import EpllSpec, EventSpec, SimulationSpec


def event_table(ev: EventSpec) -> dict[str, Any]:
    """The ``[[simulation.events]]`` table of `ev` (its kind as the key, as in a file; an
    unknown kind is written as given, with its target as an inverter's, for the reader to
    refuse by name)."""
    kind = names.EVENT_KINDS.get(ev.kind)
    if kind is None:
        return {"t_s": ev.t_s, ev.kind: ev.value, "inverter": ev.target}
    value: Any = True if kind.target == "line" else ev.value  # a trip's key is a flag
    return {"t_s": ev.t_s, ev.kind: value, kind.target: ev.target}


def epll_table(spec: EpllSpec) -> dict[str, Any]:
    """The ``epll`` table of `spec` (every key given)."""
    return asdict(spec)


def simulation_table(spec: SimulationSpec) -> dict[str, Any]:
    """The ``[simulation]`` table of `spec`, every key given (its events as tables)."""
    table = {k: v for k, v in asdict(spec).items() if k not in ("epll", "events")}
    table["epll"] = epll_table(spec.epll)
    if spec.events:
        table["events"] = [event_table(ev) for ev in spec.events]
    return table
