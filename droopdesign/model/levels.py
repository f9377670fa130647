"""Fidelity levels as objects: one protocol, one registry.

A level is built for one config at its own equilibrium and gives what every consumer needs
(`LevelModel`): the system it was built on, the equilibrium (operating point and state), the
state names, the nonlinear right-hand side, A and its affine-in-gains parts, and the
structural vector. `LEVELS` is the only place where a level name is mapped to its
implementation; its facts (what it models and supports) are `droopdesign.names.LevelInfo`.

Adding a level: its model module (a class with the `LevelModel` attributes), one `Level` entry
here and one `LevelInfo` in `droopdesign.names`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from types import MappingProxyType
from typing import Protocol

import numpy as np

from droopdesign import names
from droopdesign._arrays import frozen
from droopdesign.config import Config
from droopdesign.errors import ConfigError
from droopdesign.model.dynamic import DynamicNetwork, build_dynamic_model, dynamic_network
from droopdesign.model.dynamic_sparse import build_dynamic_model_sparse, quasi_static_parts_sparse
from droopdesign.model.epll_filter import build_epll_level
from droopdesign.model.inverter_level import build_inverter_model
from droopdesign.model.operating_point import OperatingPoint, operating_point
from droopdesign.model.phasor import equilibrium_state, phasor_rhs
from droopdesign.model.state_matrix import (
    AffineStateMatrix,
    combine_parts,
    state_matrix_parts,
    structural_vector,
)
from droopdesign.model.system import DroopSystem, Gains


class LevelModel(Protocol):
    """What a level built for one config provides (every level's model class has these).

    Attributes
    ----------
    system : DroopSystem
        The system the level's equilibrium was solved on (its network at the equilibrium
        frequency for the dynamic levels).
    op : OperatingPoint
        The level's equilibrium.
    x0 : ndarray, shape (m,)
        The equilibrium state; the first 3n states are [Δω (rad/s), e_d (V), e_q (V)] per
        inverter.
    parts : tuple of 4 ndarrays, shape (m, m)
        (a0, w, p, v) with A = a0 + rows(wf)·w + rows(kp·wf)·p + rows(kv'·wf)·v, read-only
        (CSR matrices, and A too, from a level's sparse build: `build_level` with
        ``sparse=True``; the same equations over `droopdesign.model.array_ops.SPARSE`).
    state_names : tuple of str
    """

    system: DroopSystem
    op: OperatingPoint
    x0: np.ndarray
    parts: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
    state_names: tuple[str, ...]

    def state_matrix(self, gains: Gains | None = None) -> np.ndarray:
        """A (1/s) at `gains` (default: the system's), shape (m, m)."""
        ...

    def affine(self) -> AffineStateMatrix:
        """The per-inverter affine basis of A for batched evaluation."""
        ...

    def structural_vector(self) -> np.ndarray:
        """Right null vector of A (a common rotation of every phasor)."""
        ...

    def rhs(self, x: np.ndarray) -> np.ndarray:
        """The nonlinear dx/dt whose Jacobian at `x0` is A."""
        ...


@dataclass(frozen=True)
class QuasiStaticModel:
    """The paper's level: droop inverters on the algebraic (Kron-reduced) network.

    States [Δω, e_d, e_q] per inverter; A from `state_matrix_parts` (eqs. 9–24 with the typos
    fixed), the nonlinear model `phasor_rhs`.
    """

    system: DroopSystem
    op: OperatingPoint
    x0: np.ndarray
    parts: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
    state_names: tuple[str, ...]

    def state_matrix(self, gains: Gains | None = None) -> np.ndarray:
        g = gains or self.system.gains
        return combine_parts(self.parts, g.kp, g.kv / self.system.basis_scale, g.wf)

    def affine(self) -> AffineStateMatrix:
        net = self.system.network
        return AffineStateMatrix.at(self.op.e, net.y_reduced, net.measure)

    def structural_vector(self) -> np.ndarray:
        return structural_vector(self.op.e)

    def rhs(self, x: np.ndarray) -> np.ndarray:
        return phasor_rhs(x, self.system, self.op)


def build_quasi_static_model(
    config: Config, system: DroopSystem, op: OperatingPoint | None = None
) -> QuasiStaticModel:
    """The quasi-static model of `system` at `op` (solved when not given)."""
    op = op if op is not None else operating_point(system)
    net = system.network
    parts = state_matrix_parts(op.e.real, op.e.imag, net.y_reduced, net.measure)
    return QuasiStaticModel(
        system=system,
        op=op,
        x0=frozen(equilibrium_state(op)),
        parts=tuple(frozen(p) for p in parts),
        state_names=system.state_names(),
    )


def build_quasi_static_model_sparse(
    config: Config, system: DroopSystem, op: OperatingPoint | None = None
) -> QuasiStaticModel:
    """`build_quasi_static_model` with sparse parts (`quasi_static_parts_sparse`) when the
    level has more than ``[model] dense_max_states`` states; else the dense build itself."""
    if 3 * system.n <= config.model.dense_max_states:
        return build_quasi_static_model(config, system, op)
    op = op if op is not None else operating_point(system)
    net = system.network
    parts = quasi_static_parts_sparse(op.e, net.y_reduced, net.measure)
    return QuasiStaticModel(
        system=system,
        op=op,
        x0=frozen(equilibrium_state(op)),
        parts=parts,
        state_names=system.state_names(),
    )


def _dynamic(config: Config, system: DroopSystem, op: OperatingPoint | None = None) -> LevelModel:
    c_node = config.model.node_capacitance_f
    return build_dynamic_model(config, system, node_capacitance_f=c_node, op=op)


def _dynamic_sparse(
    config: Config, system: DroopSystem, op: OperatingPoint | None = None
) -> LevelModel:
    c_node = config.model.node_capacitance_f
    return build_dynamic_model_sparse(config, system, node_capacitance_f=c_node, op=op)


def _epll(config: Config, system: DroopSystem, op: OperatingPoint | None = None) -> LevelModel:
    return build_epll_level(config, system, node_capacitance_f=config.model.node_capacitance_f)


def _inverter(config: Config, system: DroopSystem, op: OperatingPoint | None = None) -> LevelModel:
    return build_inverter_model(config, system, node_capacitance_f=config.model.node_capacitance_f)


def _dynamic_network(config: Config) -> DynamicNetwork:
    return dynamic_network(config, config.model.node_capacitance_f)


@dataclass(frozen=True)
class Level:
    """One registered level.

    Attributes
    ----------
    info : LevelInfo
        Its facts (`droopdesign.names.LEVELS`).
    build : callable (config, system, op=None) -> LevelModel
        The model at the level's own equilibrium (`op`: the quasi-static operating point when
        already solved; the dynamic levels solve their own).
    droop_network : callable (config) -> DynamicNetwork, or None
        What the batched evaluator keeps in ``droop`` mode, where every design solves its own
        equilibrium: the level's network operators (None: the Kron-reduced network of the
        system is enough).
    build_sparse : callable (config, system, op=None) -> LevelModel, or None
        The same model with sparse parts above ``[model] dense_max_states`` states, for the
        analysis (`build_level` with ``sparse=True``); None: `build` serves.
    """

    info: names.LevelInfo
    build: Callable[..., LevelModel]
    droop_network: Callable[[Config], DynamicNetwork] | None = None
    build_sparse: Callable[..., LevelModel] | None = None

    @property
    def name(self) -> str:
        return self.info.name


#: The registry: level name → implementation (the only mapping of names to code).
LEVELS = MappingProxyType(
    {
        names.QUASI_STATIC: Level(
            names.LEVELS[names.QUASI_STATIC],
            build_quasi_static_model,
            build_sparse=build_quasi_static_model_sparse,
        ),
        names.DYNAMIC_NETWORK: Level(
            names.LEVELS[names.DYNAMIC_NETWORK],
            _dynamic,
            droop_network=_dynamic_network,
            build_sparse=_dynamic_sparse,
        ),
        names.DYNAMIC_NETWORK_EPLL: Level(names.LEVELS[names.DYNAMIC_NETWORK_EPLL], _epll),
        names.INVERTER_DYNAMICS: Level(names.LEVELS[names.INVERTER_DYNAMICS], _inverter),
    }
)
if tuple(LEVELS) != names.LEVEL_NAMES:  # pragma: no cover - a registration mistake
    raise ImportError(f"level registry {tuple(LEVELS)} differs from names.LEVELS")


def get_level(name: str) -> Level:
    """The registered level `name`.

    Raises
    ------
    ConfigError
        `name` is not a level (key ``model.fidelity``).
    """
    try:
        return LEVELS[name]
    except KeyError:
        raise ConfigError(
            "model.fidelity", f"unknown level {name!r}; the levels are {names.LEVEL_NAMES}"
        ) from None


def build_level(
    name: str,
    config: Config,
    system: DroopSystem,
    op: OperatingPoint | None = None,
    sparse: bool = False,
) -> LevelModel:
    """The model of level `name` for `config` / `system` at its own equilibrium.

    `sparse`: the level's sparse build where it has one (`Level.build_sparse`: its parts and
    A as scipy.sparse matrices above ``[model] dense_max_states`` states, for the analysis).
    A config whose ``[droop] law`` is not the paper's droop gets the level's preset with that
    outer control (`droopdesign.model.presets`: A the exact Jacobian of the composition).

    Raises
    ------
    InputError
        A network or operating point the level cannot model.
    """
    lv = get_level(name)
    from droopdesign.model import presets  # presets build on the levels' modules

    if presets.composed_law(config):  # an outer control only a composition models
        return presets.build_preset(presets.level_preset(name, config), config, system, op)
    build = lv.build_sparse if sparse and lv.build_sparse is not None else lv.build
    return build(config, system, op)
