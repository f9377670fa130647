"""Today's fidelity levels as named compositions (`PRESETS`), and a composition built as a
level (`ComposedLevel`: the `droopdesign.model.levels.LevelModel` attributes, A from the
exact Jacobian of the one right-hand side with its gain structure recovered,
`droopdesign.model.linear`).

| preset | network | measurement | inner, filter |
|---|---|---|---|
| ``quasi_static`` | algebraic | low-pass | ideal, none |
| ``dynamic_network`` | dynamic | low-pass | ideal, none |
| ``dynamic_network_epll`` | dynamic | E-PLLs + low-pass | ideal, none |
| ``dynamic_network_epll_filter`` | dynamic | E-PLLs as the filter | ideal, none |
| ``inverter_dynamics`` | dynamic | low-pass | PI loops, LC where the config gives them |

`LEVEL_PRESETS` maps each level to its preset (the E-PLL level to the filter variant where
``epll.filter = "epll"``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from types import MappingProxyType
from typing import Any

import numpy as np

from droopdesign import names
from droopdesign.config import Config, EpllSpec
from droopdesign.model.compose import ComposedModel, Composition, Slots, compose
from droopdesign.model.dynamic_epll import epll_spec
from droopdesign.model.linear import GainStructure, affine_basis, gain_structure, standard_parts
from droopdesign.model.operating_point import OperatingPoint
from droopdesign.model.state_matrix import AffineStateMatrix
from droopdesign.model.system import DroopSystem, Gains

DYNAMIC_NETWORK_EPLL_FILTER = "dynamic_network_epll_filter"


def _own(config: Config, slots: Sequence[Slots]) -> tuple[Slots, ...]:
    """Every inverter's `slots`, but an inverter with an outer control of its own
    (`InverterSpec.outer`, e.g. grid-following) keeps it and the default other slots (it does
    not read the droop law's measurement)."""
    return tuple(
        s if i.outer is None else Slots(outer=i.outer_component)
        for i, s in zip(config.inverters, slots, strict=True)
    )


def _uniform(network: str, **slots: str) -> Callable[[Config, int], Composition]:
    def make(config: Config, n: int) -> Composition:
        if all(i.outer is None for i in config.inverters):
            return Composition.uniform(network, n, Slots(**slots))
        return Composition(network, _own(config, [Slots(**slots)] * n))

    return make


def _inverter(config: Config, n: int) -> Composition:
    real = Slots(inner="pi_loops", filter="lc")
    slots = _own(config, [real if i.has_inner_loops else Slots() for i in config.inverters])
    return Composition("dynamic", slots, MappingProxyType({"source_voltage_output": True}))


#: preset name → (config, n) → Composition.
PRESETS: MappingProxyType[str, Callable[[Config, int], Composition]] = MappingProxyType(
    {
        names.QUASI_STATIC: _uniform("algebraic"),
        names.DYNAMIC_NETWORK: _uniform("dynamic"),
        names.DYNAMIC_NETWORK_EPLL: _uniform("dynamic", measurement="epll"),
        DYNAMIC_NETWORK_EPLL_FILTER: _uniform("dynamic", measurement="epll_filter"),
        names.INVERTER_DYNAMICS: _inverter,
    }
)


def _epll_level(spec: EpllSpec) -> str:
    if spec.is_filter:
        return DYNAMIC_NETWORK_EPLL_FILTER
    return names.DYNAMIC_NETWORK_EPLL


def _fixed(preset: str) -> Callable[[EpllSpec], str]:
    return lambda spec: preset


#: level name → the E-PLL it measures with → the preset that is that level.
LEVEL_PRESETS: MappingProxyType[str, Callable[[EpllSpec], str]] = MappingProxyType(
    {
        names.QUASI_STATIC: _fixed(names.QUASI_STATIC),
        names.DYNAMIC_NETWORK: _fixed(names.DYNAMIC_NETWORK),
        names.DYNAMIC_NETWORK_EPLL: _epll_level,
        names.INVERTER_DYNAMICS: _fixed(names.INVERTER_DYNAMICS),
    }
)
if tuple(LEVEL_PRESETS) != names.LEVEL_NAMES:  # pragma: no cover - a registration mistake
    raise ImportError(f"level presets {tuple(LEVEL_PRESETS)} differ from names.LEVELS")


def composition(preset: str, config: Config, **options: Any) -> Composition:
    """The composition of `preset` for `config` (`options`: `Composition.options`), every
    grid-forming inverter's outer control the one ``[droop] law`` names (`Config.droop_law`;
    a unit with an outer control of its own, `InverterSpec.outer`, keeps it)."""
    comp = PRESETS[preset](config, len(config.inverters))
    inverters = tuple(
        replace(s, outer=config.droop_law) if i.outer is None else s
        for i, s in zip(config.inverters, comp.inverters, strict=True)
    )
    return Composition(comp.network, inverters, MappingProxyType({**comp.options, **options}))


def composed_law(config: Config) -> bool:
    """Whether an outer control of `config` is not the paper's droop law (``[droop] law``,
    or a unit's own, e.g. grid-following), so that only a composition models it
    (`droopdesign.model.levels.build_level` builds its preset)."""
    return config.droop_law != Slots.outer or any(i.outer is not None for i in config.inverters)


@dataclass(frozen=True)
class ComposedLevel:
    """A composition as a level: the `LevelModel` attributes over a `ComposedModel`.

    Attributes
    ----------
    model : ComposedModel
    structure : GainStructure
        A's polynomial in the gains.
    basis : AffineStateMatrix
        Its evaluator form (`affine_basis`).
    parts : tuple of 4 ndarrays or None
        (a0, w, p, v) where the basis is the standard one with the inverter terms on the
        inverters' rows (`standard_parts`).
    """

    model: ComposedModel
    structure: GainStructure
    basis: AffineStateMatrix
    parts: tuple[np.ndarray, ...] | None

    @property
    def system(self) -> DroopSystem:
        return self.model.system

    @property
    def op(self) -> OperatingPoint:
        return self.model.op

    @property
    def x0(self) -> np.ndarray:
        return self.model.x0

    @property
    def state_names(self) -> tuple[str, ...]:
        return self.model.state_names

    def state_matrix(self, gains: Gains | None = None) -> np.ndarray:
        """A (1/s) at `gains` (default: the system's)."""
        g = gains or self.system.gains
        kv = np.asarray(g.kv, float) / self.system.basis_scale
        return self.basis.evaluate(np.asarray(g.kp, float), kv, np.asarray(g.wf, float))

    def affine(self) -> AffineStateMatrix:
        return self.basis

    def structural_vector(self) -> np.ndarray:
        return self.model.structural_vector()

    @property
    def extra_state_groups(self) -> tuple[str, ...]:
        """The mode group (`State.group`) of each state after the first 3n."""
        return tuple(s.group for s in self.model.states[3 * self.model.n :])

    def rhs(self, x: np.ndarray) -> np.ndarray:
        return self.model.rhs(x)


def standard_states(model: ComposedModel) -> bool:
    """The first 3n states are [Δω, e_d, e_q] per inverter (the analysis's polar frame)."""
    head = [s.name for s in model.states[: 3 * model.n]]
    return head == ["omega", "e_d", "e_q"] * model.n


@dataclass(frozen=True)
class ComposedLevelOwnFrame(ComposedLevel):
    """A `ComposedLevel` whose first 3n states are not [Δω, e_d, e_q] (the E-PLL as the
    filter: one angle per inverter): it gives its states' mode groups and its counted states
    itself, as `droopdesign.model.epll_filter.EpllFilterModel` does."""

    @property
    def state_groups(self) -> tuple[str, ...]:
        """Each state's mode group (`State.group`)."""
        return tuple(s.group for s in self.model.states)

    def participation_frame(self) -> tuple[np.ndarray, np.ndarray]:
        """(identity, the droop and voltage states' mask)."""
        g = np.array(self.state_groups)
        return np.eye(g.size), (g == "droop") | (g == "voltage")


def build_composed(
    comp: Composition, config: Config, system: DroopSystem, op: OperatingPoint | None = None
) -> ComposedLevel:
    """The `ComposedLevel` of `comp` at its equilibrium."""
    model = compose(comp, config, system, op)
    structure = gain_structure(model)
    basis = affine_basis(structure, model.n)
    kind = ComposedLevel if standard_states(model) else ComposedLevelOwnFrame
    return kind(model, structure, basis, standard_parts(basis, model.n))


def build_preset(
    preset: str,
    config: Config,
    system: DroopSystem,
    op: OperatingPoint | None = None,
    **options: Any,
) -> ComposedLevel:
    """The `ComposedLevel` of `preset` for `config` / `system` (`options`: `Composition`)."""
    return build_composed(composition(preset, config, **options), config, system, op)


def level_preset(level: str, config: Config, epll: EpllSpec | None = None) -> str:
    """The preset that is `level` for `config` measuring with `epll` (default: the config's,
    `epll_spec`; a phasor run's: its scenario's), `LEVEL_PRESETS`."""
    return LEVEL_PRESETS[level](epll_spec(config) if epll is None else epll)


__all__ = [
    "DYNAMIC_NETWORK_EPLL_FILTER",
    "LEVEL_PRESETS",
    "PRESETS",
    "ComposedLevel",
    "ComposedLevelOwnFrame",
    "build_composed",
    "build_preset",
    "composed_law",
    "composition",
    "level_preset",
]
