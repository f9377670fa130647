"""The cases a design is evaluated on: the nominal system and its ``[design]`` scenarios.

A *case* is one system the design must hold on: the config as given (``nominal``) or one of
its scenarios (`droopdesign.config.scenarios`), as its own `Config` (`scenario_config`), with
the batched evaluator of the design's level for it and the columns of the design's inverters
it keeps (an inverter out drops one). ``dispatch`` mode: the case's A is affine in the gains at
its own power flow; ``droop`` mode: every batch re-solves each design's equilibrium
(`droopdesign.analysis.batch`), which moves with kp, kv and the loads; at the
``inverter_dynamics`` level, whose equilibrium has no batched solver, each design's model is
rebuilt (`droopdesign.analysis.inverter_batch.RebuildEvaluator`).

`scenario_config` is the one place a scenario becomes a config: the design's evaluation, the
re-check from scratch and the validation of the worst scenario all go through it.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import partial

import numpy as np

from droopdesign import names as facts
from droopdesign._arrays import frozen
from droopdesign.analysis import BatchEvaluator
from droopdesign.analysis.inverter_batch import (
    ConfigRebuildEvaluator,
    RebuildEvaluator,
    case_evaluator,
)
from droopdesign.analysis.levels import level_analysis
from droopdesign.config import Config
from droopdesign.config.scenarios import ScenarioSpec
from droopdesign.design.nonaffine import (
    LV_ROW,
    RV_ROW,
    impedance_sensitivities,
    rebuild_sensitivities,
    row_of,
    with_design,
)
from droopdesign.errors import InputError
from droopdesign.model import system_from_config

#: The name of the config's own system among the cases.
NOMINAL = "nominal"


def scenario_config(config: Config, scenario: ScenarioSpec | None) -> Config:
    """`config` in `scenario` (None: `config` itself): loads scaled, the line and the inverter
    out, set-points replaced; simulation events naming an element that is out are dropped.
    The result has no ``[design]`` or ``[sweep]`` table and keeps the config's gains."""
    if scenario is None:
        return config
    s = scenario
    buses = tuple(
        b if b.load is None or s.load_scale == 1.0 else replace(b, load=b.load.scaled(s.load_scale))
        for b in config.buses
    )
    lines = tuple(ln for ln in config.lines if ln.name != s.line_out)
    new = {sp.inverter: sp for sp in s.set_points}
    inverters = []
    for inv in config.inverters:
        if inv.name == s.inverter_out:
            continue
        sp = new.get(inv.name)
        if sp is not None:
            inv = replace(
                inv,
                p_w=inv.p_w if sp.p_w is None else sp.p_w,
                q_var=inv.q_var if sp.q_var is None else sp.q_var,
            )
        inverters.append(inv)
    sim = config.simulation
    if sim is not None:
        gone = {s.line_out, s.inverter_out} - {None}
        sim = replace(sim, events=tuple(ev for ev in sim.events if ev.target not in gone))
    return replace(
        config,
        source=f"{config.source} [{s.name}]",
        buses=buses,
        lines=lines,
        inverters=tuple(inverters),
        simulation=sim,
        design=None,
        sweep=None,
    )


@dataclass(frozen=True)
class Case:
    """One system a design is evaluated on.

    Attributes
    ----------
    name : str
        ``nominal`` or the scenario's name.
    config : Config
        The case's config (`scenario_config`), at the config's gains.
    evaluator : BatchEvaluator or RebuildEvaluator
        The design level's batched evaluator for it (`case_evaluator`: at a level with inner
        loops in ``droop`` mode every design rebuilt at its own equilibrium).
    columns : ndarray of int
        The design's inverters (indices into the config's) the case keeps, in its order.
    """

    name: str
    config: Config
    evaluator: BatchEvaluator | RebuildEvaluator | ConfigRebuildEvaluator
    columns: np.ndarray

    def gains(self, gains: np.ndarray) -> np.ndarray:
        """The case's gains (3, batch, n_case) of the design's (3, batch, n)."""
        return np.asarray(gains)[:, :, self.columns]

    def with_gains(self, gains: np.ndarray) -> Config:
        """The case's config at one design's gains (3, n) of the design's inverters (5, n:
        with the virtual impedance Rv, Lv, `droopdesign.design.nonaffine`)."""
        return with_design(self.config, np.asarray(gains)[:, self.columns])

    def modes(
        self, gains: np.ndarray, min_share: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(eigenvalues (batch, m), droop share (batch, m), ok (batch,)) of a batch of designs
        (gains (3, batch, n)); column 0 is the structural mode (share NaN), rows not ok NaN."""
        g = self.gains(gains)
        extra = {}
        if isinstance(self.evaluator, ConfigRebuildEvaluator):  # outer parameters designed
            extra = {"rows": g[RV_ROW:]}
        elif g.shape[0] > RV_ROW:  # the virtual impedance designed: a RebuildEvaluator
            extra = {"rv": g[RV_ROW], "xv": self.config.system.omega_rad_s * g[LV_ROW]}
        res = self.evaluator.evaluate(
            g[0], g[1], g[2], return_a=False, count_min_share=min_share, **extra
        )
        return np.asarray(res.eigenvalues), np.asarray(res.droop_share), np.asarray(res.ok)

    def sensitivities(self, gains: np.ndarray, level: str) -> tuple[np.ndarray, np.ndarray]:
        """(eigenvalues (m,), ∂λ/∂g (m, n_case, k)) of one design (gains (k, n)) at `level`,
        recomputed from the case's config at those gains (the equilibrium re-solved; in
        ``droop`` mode its motion enters by the implicit-function theorem,
        `droopdesign.analysis.sensitivity`)."""
        cfg = self.with_gains(gains)
        system = system_from_config(cfg)
        la = level_analysis(cfg, system, level)
        sens = np.asarray(la.sensitivities)
        g = np.asarray(gains)[:, self.columns]
        if isinstance(self.evaluator, ConfigRebuildEvaluator):  # and ∂λ/∂(rebuilt rows)
            imp = rebuild_sensitivities(self.evaluator, g, la.modes)
            sens = np.concatenate([sens, imp], axis=2)
        elif g.shape[0] > RV_ROW:  # and ∂λ/∂(Rv, Lv): (m, n_case, 5)
            imp = impedance_sensitivities(self.evaluator, g, la.modes)
            sens = np.concatenate([sens, imp], axis=2)
        return np.asarray(la.modes.eigenvalues), sens


def build_cases(config: Config, level: str) -> tuple[Case, ...]:
    """The nominal case and one per ``[design]`` scenario of `config`, at `level`.

    Raises
    ------
    InputError
        A case whose network or operating point the level cannot model (its message names
        the scenario).
    """
    spec = config.design
    scenarios = () if spec is None else spec.scenarios
    names = [inv.name for inv in config.inverters]
    rebuild = spec is not None and bool(spec.impedance)
    out = []
    for sc in (None, *scenarios):
        cfg = scenario_config(config, sc)
        try:
            system = system_from_config(cfg)
            if rebuild and not facts.level_info(level).inner_loops:  # the outer's parameters
                rows = tuple(row_of(cfg, sp.name) for sp in spec.impedance)
                ev = ConfigRebuildEvaluator(system, level, partial(with_design, cfg), rows)
            else:
                ev = case_evaluator(cfg, system, level, rebuild=rebuild)
        except InputError as exc:
            if sc is None:
                raise
            raise type(exc)(exc.key, f"scenario {sc.name!r}: {exc.rule}") from None
        cols = np.array([names.index(inv.name) for inv in cfg.inverters], int)
        out.append(Case(NOMINAL if sc is None else sc.name, cfg, ev, frozen(cols)))
    return tuple(out)
