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
    """The ``[[simulation.events]]`` table of `ev` (its kind as the key, as in a file). An
    unknown kind names its target ``inverter``, so that the reader refuses the kind by its own
    rule (one line naming the key), not a KeyError here."""
    value: Any = True if ev.kind == "trip" else ev.value
    kind = names.EVENT_KINDS.get(ev.kind)
    return {"t_s": ev.t_s, ev.kind: value, kind.target if kind else "inverter": ev.target}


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
