"""Batched evaluation of the ``inverter_dynamics`` level in ``droop`` mode: every design's model
rebuilt at its own equilibrium.

The level's A is affine in the gains only where the equilibrium does not move (``dispatch``
mode); in ``droop`` mode the equilibrium moves with kp and kv, and with the virtual impedance
Rv + j·ωn·Lv in any mode (it sits in the voltage reference, `droopdesign.model.inverter_level`).
`RebuildEvaluator` therefore re-solves each design's equilibrium and re-assembles its A
(`assemble_inverter_model` on the network and inner loops built once), then gives the same
`BatchResult` as `droopdesign.analysis.batch.BatchEvaluator` (`stack_spectrum`): eigenvalues with
the structural zero first, the droop share of every mode, the counted margins. It is the
per-design path behind `droopdesign.design.scenarios.Case`: a loop over the batch, not one
vectorized product (the level's equilibrium has no batched solver).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from droopdesign import names
from droopdesign._arrays import frozen
from droopdesign.analysis.batch import (
    BatchEvaluator,
    BatchResult,
    _broadcast_gains,
    stack_spectrum,
)
from droopdesign.analysis.levels import level_evaluator
from droopdesign.config import Config
from droopdesign.errors import InputError
from droopdesign.model.components.inverter import N_INNER, InnerLoops, inner_loops
from droopdesign.model.compose import compose
from droopdesign.model.dynamic import DynamicNetwork
from droopdesign.model.inverter_level import (
    InverterModel,
    assemble_inverter_model,
    inverter_network,
)
from droopdesign.model.levels import build_level
from droopdesign.model.linear import state_matrix
from droopdesign.model.presets import composed_law, composition, level_preset
from droopdesign.model.system import DroopSystem, Gains, system_from_config


def loops_with_impedance(
    loops: InnerLoops, rv: np.ndarray | None, xv: np.ndarray | None
) -> InnerLoops:
    """`loops` with the virtual resistance `rv` (ohm) and reactance `xv` = ωn·Lv (ohm) of every
    inverter (n,) replaced where it has inner loops (None: kept)."""
    idx = np.asarray(loops.index)
    out = {}
    if rv is not None:
        out["rv"] = np.asarray(rv, float)[idx]
    if xv is not None:
        out["xv"] = np.asarray(xv, float)[idx]
    return replace(loops, **out) if out else loops


@dataclass(frozen=True)
class RebuildEvaluator:
    """The ``inverter_dynamics`` level's evaluator with every design rebuilt (module docstring).

    Attributes
    ----------
    system : DroopSystem
        The config's system (its set-points, mode and loads; the gains are the batch's).
    network : DynamicNetwork
        `inverter_network` of the config.
    loops : InnerLoops
        The config's inner loops (fixed but for the virtual impedance, see `evaluate`).
    """

    system: DroopSystem
    network: DynamicNetwork
    loops: InnerLoops

    @property
    def n_states(self) -> int:
        """The level's state count: 3 per inverter, the network's, 8 per inverter with loops."""
        net = self.network
        n_net = 2 * (len(net.current_states) + len(net.node_bus))
        return 3 * self.system.n + n_net + N_INNER * self.loops.size

    @classmethod
    def prepare(cls, config: Config, system: DroopSystem) -> RebuildEvaluator:
        """The evaluator of `config` (`system`: its `system_from_config`)."""
        return cls(system=system, network=inverter_network(config), loops=inner_loops(config))

    def model(
        self,
        gains: Gains,
        rv: np.ndarray | None = None,
        xv: np.ndarray | None = None,
    ) -> InverterModel:
        """One design's model at its own equilibrium (gains (n,) each; rv, xv (n,) ohm).

        Raises
        ------
        InputError
            No equilibrium at these gains.
        """
        loops = loops_with_impedance(self.loops, rv, xv)
        return assemble_inverter_model(self.network, loops, self.system.with_gains(gains))

    def evaluate(
        self,
        kp: np.ndarray,
        kv: np.ndarray,
        wf: np.ndarray,
        *,
        return_a: bool = True,
        count_min_share: float | None = None,
        rv: np.ndarray | None = None,
        xv: np.ndarray | None = None,
    ) -> BatchResult:
        """As `BatchEvaluator.evaluate`, each design rebuilt; `rv`, `xv` (batch, n), ohm:
        each design's virtual impedance (None: the config's). A design without an equilibrium
        (or a non-finite A) is not ok: NaN rows, as `BatchEvaluator` gives them."""
        kp, kv, wf = _broadcast_gains(self.system, kp, kv, wf)
        batch = kp.shape[0]
        a_all, vec, e_pol, ok = [], [], np.ones((batch, self.system.n), complex), []
        for b in range(batch):
            try:
                mdl = self.model(
                    Gains(kp[b], kv[b], wf[b]),
                    None if rv is None else np.asarray(rv)[b],
                    None if xv is None else np.asarray(xv)[b],
                )
                a = mdl.state_matrix()
                good = bool(np.all(np.isfinite(a)))
            except (InputError, np.linalg.LinAlgError):
                mdl, good = None, False
            if good:
                a_all.append(a)
                vec.append(np.asarray(mdl.structural_vector()))
                e_pol[b] = mdl.op.e
            else:
                a_all.append(None)
                vec.append(None)
            ok.append(good)
        m = self.n_states
        fill_v = np.ones(m)
        a_stack = np.stack([np.zeros((m, m)) if a is None else a for a in a_all])
        v_stack = np.stack([fill_v if v is None else v for v in vec])
        return stack_spectrum(
            a_stack,
            v_stack,
            np.array(ok),
            e_pol,
            return_a=return_a,
            count_min_share=count_min_share,
        )


def case_evaluator(
    config: Config, system: DroopSystem, level: str, *, rebuild: bool = False
) -> BatchEvaluator | RebuildEvaluator:
    """The batched evaluator of `level` for a design's case: `level_evaluator`, but for a level
    with inner loops in ``droop`` mode, whose batch has no vectorized equilibrium
    (`LevelInfo.droop_batch` False), or with `rebuild` (the virtual impedance designed: A not
    affine in it), the per-design `RebuildEvaluator`.

    Raises
    ------
    ConfigError
        ``droop`` mode at another level whose batch needs ``dispatch``.
    InputError
        A network or operating point the level cannot model.
    """
    info = names.level_info(level)
    if info.inner_loops and (rebuild or (not system.fixed_equilibrium and not info.droop_batch)):
        return RebuildEvaluator.prepare(config, system)
    return level_evaluator(config, system, level)


@dataclass(frozen=True)
class Rebuilt:
    """One rebuilt design: A (1/s), its structural vector and its equilibrium."""

    a: np.ndarray
    structural: np.ndarray
    op: Any

    def state_matrix(self) -> np.ndarray:
        return self.a

    def structural_vector(self) -> np.ndarray:
        return self.structural


@dataclass(frozen=True)
class ConfigRebuildEvaluator:
    """The evaluator of a design whose rebuilt parameters are a config's (the outer control's,
    ``[droop] law``): every design's config made by `configure` (its gains (k, n): kp, kv,
    wf, then the rebuilt rows) and its level's model built from it at its own equilibrium.

    Attributes
    ----------
    system : DroopSystem
        The config's system (its set-points, mode and loads; the gains are the batch's).
    level : str
        The level each design is built at (`droopdesign.model.levels.build_level`).
    configure : callable
        gains (k, n) → Config.
    rows : tuple of int
        The rows past kp, kv, wf a design moves (its rebuilt parameters' rows).
    """

    system: DroopSystem
    level: str
    configure: Any
    rows: tuple[int, ...] = ()

    def model(self, gains: np.ndarray) -> Any:
        """One design's model (gains (k, n)): A, the structural vector and the equilibrium
        (`Rebuilt`); a composition's A its exact Jacobian without its gain structure.

        Raises
        ------
        InputError
            No equilibrium at these gains.
        """
        cfg = self.configure(np.asarray(gains, float))
        system = system_from_config(cfg)
        if composed_law(cfg):
            comp = compose(composition(level_preset(self.level, cfg), cfg), cfg, system)
            return Rebuilt(frozen(state_matrix(comp)), comp.structural_vector(), comp.op)
        mdl = build_level(self.level, cfg, system)
        return Rebuilt(mdl.state_matrix(), np.asarray(mdl.structural_vector()), mdl.op)

    def evaluate(
        self,
        kp: np.ndarray,
        kv: np.ndarray,
        wf: np.ndarray,
        *,
        return_a: bool = True,
        count_min_share: float | None = None,
        rows: np.ndarray | None = None,
    ) -> BatchResult:
        """As `BatchEvaluator.evaluate`, each design rebuilt; `rows` (k − 3, batch, n): each
        design's rebuilt parameters. A design without an equilibrium is not ok (NaN rows)."""
        kp, kv, wf = _broadcast_gains(self.system, kp, kv, wf)
        batch = kp.shape[0]
        a_all, vec, e_pol, ok = [], [], np.ones((batch, self.system.n), complex), []
        for b in range(batch):
            extra = [] if rows is None else list(np.asarray(rows)[:, b])
            try:
                mdl = self.model(np.array([kp[b], kv[b], wf[b], *extra]))
                a = mdl.state_matrix()
                good = bool(np.all(np.isfinite(a)))
            except (InputError, np.linalg.LinAlgError):
                mdl, a, good = None, None, False
            a_all.append(a if good else None)
            vec.append(np.asarray(mdl.structural_vector()) if good else None)
            if good:
                e_pol[b] = mdl.op.e
            ok.append(good)
        m = next((x.shape[0] for x in a_all if x is not None), 1)
        a_stack = np.stack([np.zeros((m, m)) if a is None else a for a in a_all])
        v_stack = np.stack([np.ones(m) if v is None else v for v in vec])
        return stack_spectrum(
            a_stack,
            v_stack,
            np.array(ok),
            e_pol,
            return_a=return_a,
            count_min_share=count_min_share,
        )
