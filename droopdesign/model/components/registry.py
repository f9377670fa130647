"""The registry of components and network treatments: slot → name → class (the only mapping
of a component's name to its code). Adding a component: its module in its slot's folder and
one line here."""

from __future__ import annotations

from types import MappingProxyType
from typing import Any

from droopdesign.errors import ConfigError
from droopdesign.model.components.base import SLOTS, Component
from droopdesign.model.components.filter.lc import LcFilter
from droopdesign.model.components.filter.none import NoFilter
from droopdesign.model.components.inner.ideal import Ideal
from droopdesign.model.components.inner.pi_loops import PiLoops
from droopdesign.model.components.measurement.epll import EpllSeries
from droopdesign.model.components.measurement.epll_filter import EpllFilter
from droopdesign.model.components.measurement.lowpass import Lowpass
from droopdesign.model.components.network import algebraic, dynamic
from droopdesign.model.components.outer.droop import Droop
from droopdesign.model.components.outer.grid_following import GridFollowing
from droopdesign.model.components.outer.transient_droop import TransientDroop

#: slot → {name: component class}.
COMPONENTS = MappingProxyType(
    {
        "outer": MappingProxyType(
            {
                Droop.name: Droop,
                GridFollowing.name: GridFollowing,
                TransientDroop.name: TransientDroop,
            }
        ),
        "measurement": MappingProxyType(
            {Lowpass.name: Lowpass, EpllSeries.name: EpllSeries, EpllFilter.name: EpllFilter}
        ),
        "inner": MappingProxyType({Ideal.name: Ideal, PiLoops.name: PiLoops}),
        "filter": MappingProxyType({NoFilter.name: NoFilter, LcFilter.name: LcFilter}),
    }
)
if tuple(COMPONENTS) != SLOTS:  # pragma: no cover - a registration mistake
    raise ImportError(f"component slots {tuple(COMPONENTS)} differ from {SLOTS}")

#: Network treatments: name → module with ``build(config, system, at_source, series_z, op)``.
NETWORKS = MappingProxyType({"algebraic": algebraic, "dynamic": dynamic})
#: The facts each network treatment states.
NETWORK_FACTS = MappingProxyType(
    {"algebraic": algebraic.AlgebraicNetwork.facts, "dynamic": dynamic.DynamicRLNetwork.facts}
)


def component_class(slot: str, name: str) -> type[Component]:
    """The registered component `name` of `slot`.

    Raises
    ------
    ConfigError
        An unknown slot or name (key ``model.components.<slot>``).
    """
    try:
        return COMPONENTS[slot][name]
    except KeyError:
        known = tuple(COMPONENTS.get(slot, {}))
        raise ConfigError(
            f"model.components.{slot}", f"unknown component {name!r}; the {slot} slot has {known}"
        ) from None


def network_treatment(name: str) -> Any:
    """The registered network treatment `name` (its module).

    Raises
    ------
    ConfigError
        An unknown name.
    """
    try:
        return NETWORKS[name]
    except KeyError:
        raise ConfigError(
            "model.components.network",
            f"unknown network treatment {name!r}; the treatments are {tuple(NETWORKS)}",
        ) from None
