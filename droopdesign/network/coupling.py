"""Coupling impedances: an inverter's internal source behind R + jX, and where its powers are
measured.

A coupled inverter (``inverters[].coupling_r_ohm`` / ``coupling_x_ohm`` > 0) is, for every model
level, the same circuit as an inverter at an extra *internal* bus joined to its own bus (the
point of common coupling, PCC) by a line of that impedance. `expand_coupling` writes exactly
that: the internal bus ``<inverter>:internal`` (no load), the line ``<inverter>:coupling``
(no shunt B), the inverter moved onto the internal bus, and ``measure_bus`` naming the bus its
powers (and its E-PLLs' voltage and current) are measured at. The droop law acts on the
internal source voltage E; with I the coupling-branch current, the measurement point is
(`measures_at_source`, decided here once for every level, backend and evaluator):

- a plain coupling impedance (no ``[inverters.filter]``): the PCC, S_m = V_pcc·conj(I). The
  impedance is part of the inverter's output stage and the controller measures at its
  terminals; no level models the inverter behind it otherwise, so every level agrees.
- an inverter with ``[inverters.filter]``: the coupling impedance is Pogaku's output inductor
  Lc, rLc after the LC filter, and the ``inverter_dynamics`` level measures at the filter
  capacitor, S_m = v_o·conj(i_o). The ideal-source levels measure at the same point, the
  source: S_m = E·conj(I) (``measure_bus`` None, the internal bus), so that each level is the
  limit of the next (inner loops and filter made fast, the capacitor voltage is E;
  tests/test_inverter_level.py).

In ``dispatch`` mode the dispatched P, Q are those measured powers.
"""

from __future__ import annotations

from dataclasses import replace

from droopdesign.config import Config
from droopdesign.config.types import BusSpec, InverterSpec, LineSpec

INTERNAL_SUFFIX = ":internal"
COUPLING_SUFFIX = ":coupling"


def expand_coupling(config: Config) -> Config:
    """The config with every coupling impedance written as an internal bus and a line.

    Idempotent (an expanded config has no coupling left), and the identity for a config
    without coupling impedances.
    """
    if not any(inv.has_coupling for inv in config.inverters):
        return config
    taken = {b.name for b in config.buses} | {ln.name for ln in config.lines}
    buses, lines, invs = list(config.buses), list(config.lines), []
    for inv in config.inverters:
        if not inv.has_coupling:
            invs.append(inv)
            continue
        bus, line = (
            _fresh(inv.name + INTERNAL_SUFFIX, taken),
            _fresh(inv.name + COUPLING_SUFFIX, taken),
        )
        buses.append(BusSpec(name=bus, load=None))
        lines.append(
            LineSpec(
                name=line,
                from_bus=bus,
                to_bus=inv.bus,
                r_ohm=inv.coupling_r_ohm,
                x_ohm=inv.coupling_x_ohm,
                b_siemens=0.0,
            )
        )
        invs.append(
            replace(
                inv,
                bus=bus,
                measure_bus=None if measures_at_source(inv) else inv.bus,
                coupling_r_ohm=0.0,
                coupling_x_ohm=0.0,
            )
        )
    return replace(config, buses=tuple(buses), lines=tuple(lines), inverters=tuple(invs))


def measures_at_source(inv: InverterSpec) -> bool:
    """Whether the coupled inverter `inv`'s powers are measured at its internal source (the
    filter capacitor of an inverter with ``[inverters.filter]``) rather than at its PCC (the
    module docstring)."""
    return inv.has_inner_loops


def _fresh(name: str, taken: set[str]) -> str:
    out, k = name, 1
    while out in taken:
        k += 1
        out = f"{name}#{k}"
    taken.add(out)
    return out
