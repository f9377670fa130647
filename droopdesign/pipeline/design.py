"""The ``design`` job: solve, recompute from scratch, re-check, validate by simulation.

A design is reported as a success only when all of these hold:

1. the method's gains, recomputed from scratch (`run_analysis` on the config with those gains),
   meet every bound and specification (fixed slopes, bands, sharing by rating);
2. the objective's claim holds on the recomputed eigenvalues (the margin over the counted modes
   is at least what the method reported; ``region``: every counted mode in the region;
   ``place``: the placement loss);
3. the design is stable on the ``dynamic_network`` level (a ``quasi_static`` design is always
   re-checked there, since the paper's model can be badly optimistic) and, for a
   ``dynamic_network_epll`` design, on its own level over every mode (the measurement modes,
   which the objective does not count, included);
4. every validation simulation passes (phasor always; EMT when asked, and always for a
   ``quasi_static`` design; EMT with the E-PLLs, judged against the E-PLL level's A, always for
   a ``dynamic_network_epll`` design).

The phasor validation integrates the design's level (the phasor backend has all three); an
E-PLL-level design's phasor run integrates that level with the E-PLLs of ``emt_epll``, which
validates it in three phases as well.

Otherwise the status says what failed: ``infeasible`` (the method found no design meeting the
constraints; the best margin found is reported), ``check_failed``, ``unstable_dynamic`` or
``validation_failed``.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import scipy.optimize

from droopdesign import names
from droopdesign._threads import limit_blas_threads
from droopdesign.analysis import Modes
from droopdesign.analysis.levels import level_analysis
from droopdesign.config import Config, EpllSpec, EventSpec
from droopdesign.config.design import DesignSpec
from droopdesign.design.base import MethodResult, get_method
from droopdesign.design.nonaffine import with_design
from droopdesign.design.objectives import claims_of
from droopdesign.design.problem import (
    DesignProblem,
    Evaluation,
    design_problem,
    with_objective,
)
from droopdesign.errors import InputError
from droopdesign.model import operating_point, system_from_config
from droopdesign.model.dynamic_epll import epll_spec
from droopdesign.model.system import DroopSystem
from droopdesign.model.uncertainty import droop_equivalent, perturbed
from droopdesign.pipeline.analyze import Analysis, analysis_levels, run_analysis
from droopdesign.pipeline.response import (
    LinearScreen,
    ResponseSearch,
    before_after,
    linear_screen,
    performance_reasons,
    response_loss,
    response_search,
    scenario_summary,
    screened_search,
)
from droopdesign.pipeline.scenarios import (
    scenario_checks,
    scenario_margins,
    worst_case,
    worst_config,
)
from droopdesign.pipeline.simulate import SimulationRun, run_simulation

_log = logging.getLogger(__name__)
_progress = logging.getLogger("droopdesign.progress")

#: An ``emt_epll`` validation runs at least this long after the last event (s).
EPLL_SETTLE_S = 1.5
#: The least decay rate (1/s, every mode of the E-PLL level) of a ``response`` design that
#: ``emt_epll`` validates: a 2 % band reached within `EPLL_SETTLE_S` (ln 50 / 1.5 s).
EPLL_MIN_DECAY = float(np.log(50.0) / EPLL_SETTLE_S)
#: Relative tolerance of the recomputed checks.
CHECK_RTOL = 1e-6
STATUSES = ("success", "infeasible", "check_failed", "unstable_dynamic", "validation_failed")


@dataclass(frozen=True)
class Check:
    """One recomputed check: what, the value found, the rule, and whether it holds."""

    name: str
    value: float
    rule: str
    passed: bool

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return {"name": self.name, "value": self.value, "rule": self.rule, "passed": self.passed}


@dataclass(frozen=True)
class DesignRun:
    """A finished design run.

    Attributes
    ----------
    config : Config
        The config as given (its gains are the *before* design).
    designed : Config
        The config with the designed gains.
    problem : DesignProblem
    result : MethodResult
    evaluation : Evaluation
        The problem's evaluation of the returned design.
    before, after : Analysis
        Recomputed from scratch at the config's and at the designed gains (both levels).
    checks : tuple of Check
    sharing_before, sharing_after : dict
        Frequency deviation, voltage deviation and sharing errors for the load step.
    validations : tuple of SimulationRun
    validation_labels : tuple of str
        ``phasor``, ``emt`` or ``emt_epll`` per validation run.
    validations_before : tuple of SimulationRun
        The same scenarios with the config's gains (*before*), one per validation run.
    before_after : dict
        Both runs' response metrics side by side and what the design trades
        (`droopdesign.pipeline.response.before_after`).
    certificate : object or None
        The LMI certificate (`droopdesign.analysis.robust.Certificate`) when asked for.
    status : str
        One of `STATUSES`.
    reasons : tuple of str
        Why the status is not ``success`` (empty for a success).
    notes : tuple of str
        What else the reader should know (e.g. which checks could not be run).
    epll_after : dict
        Margins of the designed gains on the ``dynamic_network_epll`` level (`epll_margins`;
        for a design at that level the same numbers as `after`'s ``epll`` level).
    timings_s : dict
    scenarios : tuple of dict
        A design over ``[design]`` scenarios: per case (nominal first) the margins recomputed
        from its own config and those the problem claimed (`scenario_margins`); empty else.
    worst_scenario : str or None
        The case of least margin (validated besides the nominal system, labels ``…_worst``).
    """

    config: Config
    designed: Config
    problem: DesignProblem
    result: MethodResult
    evaluation: Evaluation
    before: Analysis
    after: Analysis
    checks: tuple[Check, ...]
    sharing_before: dict[str, Any]
    sharing_after: dict[str, Any]
    validations: tuple[SimulationRun, ...]
    certificate: Any
    status: str
    reasons: tuple[str, ...]
    timings_s: dict[str, float]
    notes: tuple[str, ...] = ()
    epll_after: dict[str, Any] | None = None
    validation_labels: tuple[str, ...] = ()
    scenarios: tuple[dict[str, Any], ...] = ()
    worst_scenario: str | None = None
    validations_before: tuple[SimulationRun, ...] = ()
    before_after: dict[str, Any] = field(default_factory=dict)

    @property
    def spec(self) -> DesignSpec:
        """The ``[design]`` table."""
        return self.problem.spec

    @property
    def gains(self) -> np.ndarray:
        """Designed (3, n): kp (rad/s per W), kv (V per var), wf (rad/s); (5, n) with the
        virtual impedance designed too: Rv (ohm), Lv (H)."""
        return np.asarray(self.evaluation.gains)[:, 0]

    @property
    def passed(self) -> bool:
        """True for a successful design."""
        return self.status == "success"


def margins(an: Analysis, level: str, min_share: float) -> tuple[float, float]:
    """(min damping, decay rate 1/s) over the counted modes of `an` at `level` (ValueError when
    `an` does not hold it)."""
    return an.level(level).modes.margins(min_share=min_share)


#: The level every design is re-checked on for the paper's measurement chain (the E-PLLs).
EPLL_LEVEL = names.judged_level(True, names.EPLL)


def epll_margins(an: Analysis, min_share: float) -> dict[str, Any]:
    """Margins on the E-PLL level (`EPLL_LEVEL`, the higher-fidelity re-check of a design)
    of the config and system `an` was made for, with the E-PLL gains the config gives
    (``[model] epll``, else ``[simulation] epll``); ``error`` when the level cannot be built.
    The level `an` already holds is used as it is."""
    config = an.config
    try:
        held = an.levels.get(EPLL_LEVEL)
        modes = (held or level_analysis(config, an.system, EPLL_LEVEL)).modes
    except InputError as exc:
        return {"error": str(exc.rule)}
    zeta, decay = modes.margins(min_share=min_share)
    sc = config.model.epll or (config.simulation.epll if config.simulation else None)
    label = "the defaults" if sc is None else f"k1 = {sc.k1:g}, ξ = {sc.xi:g}, ωn = {sc.wn_rad_s:g}"
    spec = sc or EpllSpec()
    label += f"; {spec.chain.replace('_', '-')} chain, {spec.input.replace('_', '-')} input"
    if spec.normalization != EpllSpec().normalization:
        label += f", normalized at the {spec.normalization.replace('_', ' ')}"
    if spec.combine != EpllSpec().combine:
        label += f", the phases' updates combined by their {spec.combine}"
    if spec.is_filter:  # k1 then only sets the band of wf = "epll"
        k1 = "wf/√2" if spec.combine == EpllSpec().combine else "wf/(3·√2)"
        tied = ", ωn = wf" if spec.phase_loop == names.EPLL_WF_PHASE_LOOP else ""
        label += f"; the E-PLL is the filter (k1 = {k1}{tied}, no low-pass)"
    return {
        "epll": label,
        "min_damping_counted": zeta,
        "decay_rate_counted_1_s": decay,
        "decay_rate_all_1_s": modes.decay_rate,
    }


def _placement_loss(modes: Modes, targets: tuple[complex, ...], min_share: float) -> float:
    """Σ |λ − τ|²/|τ|² over the best assignment of counted upper-half-plane modes to targets."""
    lam = np.asarray(modes.eigenvalues)
    cand = lam[modes.selected(min_share=min_share) & (lam.imag >= 0)]
    t = np.asarray(targets)
    if cand.size < t.size:
        return float("inf")
    cost = np.abs(cand[None, :] - t[:, None]) ** 2 / np.abs(t)[:, None] ** 2
    rows, cols = scipy.optimize.linear_sum_assignment(cost)
    return float(cost[rows, cols].sum())


def _ideal_shares(config: Config, system: DroopSystem) -> tuple[np.ndarray, np.ndarray, str]:
    """The ideal shares of a load change (P, Q, each summing to 1) and their basis: by
    ``rating_va`` where every inverter gives one, else by the dispatched |S| where every one is
    positive, else by the droop slopes (ΔP_i ∝ 1/kp_i, ΔQ_i ∝ 1/kv_i: what equal frequency
    and voltage deviations share); 0 for a unit that forms no grid (grid-following)."""
    ratings = [i.rating_va for i in config.inverters]
    s = np.hypot([i.p_w for i in config.inverters], [i.q_var for i in config.inverters])
    if all(r is not None for r in ratings):
        p = q = np.array(ratings, float)
        basis = "rating_va"
    elif np.all(s > 0):
        p = q = s
        basis = "dispatched |S|"
    else:
        p, q = 1.0 / np.asarray(system.gains.kp), 1.0 / np.asarray(system.gains.kv)
        basis = "droop slopes (1/kp, 1/kv)"
    forms = np.array([i.forms_grid for i in config.inverters])
    p, q = np.where(forms, p, 0.0), np.where(forms, q, 0.0)  # a grid-following unit holds P, Q
    return p / p.sum(), q / q.sum(), basis


def sharing_figures(config: Config, load_step_rel: float) -> dict[str, Any]:
    """Regulation and sharing for a step of every load by `load_step_rel`, in droop mode.

    The dispatch point becomes the equilibrium of the droop-equivalent config
    (`droopdesign.model.uncertainty.droop_equivalent`); every load is scaled by
    1 + `load_step_rel` and the new droop equilibrium solved on the network's own (unequal)
    lines. Ideal shares: `_ideal_shares`.

    Returns
    -------
    dict
        ``frequency_deviation_hz`` (new ω − nominal, Hz), ``voltage_deviation_v`` (largest
        |ΔE| of the grid-forming inverters in the voltage basis, V), ``p_sharing_error`` and ``q_sharing_error`` (largest
        |ΔP_i/ΣΔP − ideal_i| / ideal_i), ``delta_p_w``, ``delta_q_var`` per inverter, or
        ``error`` when the stepped equilibrium does not exist.
    """
    eq = droop_equivalent(config)
    base = operating_point(system_from_config(eq))
    loads = {b.name: 1.0 + load_step_rel for b in config.buses if b.load is not None}
    try:
        sys1 = system_from_config(perturbed(eq, loads, {}))
        op1 = operating_point(sys1)
    except InputError as exc:
        return {"load_step_rel": load_step_rel, "error": str(exc)}
    dp = np.asarray(op1.p_w) - np.asarray(base.p_w)
    dq = np.asarray(op1.q_var) - np.asarray(base.q_var)
    ideal_p, ideal_q, basis = _ideal_shares(config, sys1)

    def err(d: np.ndarray, ideal: np.ndarray) -> float:
        total, k = d.sum(), ideal > 0  # over the units that share (the grid-forming ones)
        return float(np.max(np.abs(d[k] / total - ideal[k]) / ideal[k])) if abs(total) > 0 else 0.0

    c = sys1.basis_scale
    forms = np.array([i.forms_grid for i in config.inverters])  # E: the droop laws' voltages
    return {
        "load_step_rel": load_step_rel,
        "frequency_deviation_hz": float((op1.omega_rad_s - sys1.omega_nom) / (2 * np.pi)),
        "voltage_deviation_v": float(np.max(np.abs(c * (np.abs(op1.e) - np.abs(base.e)))[forms])),
        "p_sharing_error": err(dp, ideal_p),
        "q_sharing_error": err(dq, ideal_q),
        "sharing_basis": basis,
        "delta_p_w": dp.tolist(),
        "delta_q_var": dq.tolist(),
    }


def validation_scenarios(config: Config, spec: DesignSpec) -> list[tuple[str, Config]]:
    """(label, config) per validation run: the config's ``[simulation]`` events (or a +10 %
    P step of the first inverter at 0.2 s); ``phasor`` at the design's level (at
    ``dynamic_network_epll`` with that level's E-PLLs, as long as ``emt_epll``), ``emt`` with the low-pass measurement A assumes, ``emt_epll`` with the E-PLLs of the
    ``dynamic_network_epll`` level (`droopdesign.model.dynamic_epll.epll_spec`: ``[model]
    epll``, else ``[simulation] epll``), run at least 1.5 s past the last event (E-PLL systems
    settle slowly) and judged against that level's A."""
    if config.simulation is not None:
        base = config.simulation
    else:
        from droopdesign.config import SimulationSpec

        ev = EventSpec(t_s=0.2, kind="p_step_rel", target=config.inverters[0].name, value=0.1)
        # judged at the configured level, as a [simulation] table without fidelity is
        base = SimulationSpec(t_end_s=0.8, dt_s=2e-4, events=(ev,), fidelity=config.model.fidelity)
    # runs measured by the level's E-PLLs settle slowly
    t_last = max((ev.t_s for ev in base.events), default=0.0)
    with_epll = replace(
        base, t_end_s=max(base.t_end_s, t_last + EPLL_SETTLE_S), epll=epll_spec(config)
    )
    out = []
    for backend in spec.validate:
        if backend == names.PHASOR:  # measured as the design's level measures
            measurement = names.level_info(spec.fidelity).measurement
            sc = replace(
                with_epll if names.measures_with_epll(measurement) else base,
                backend=names.PHASOR,
                measurement=measurement,
                fidelity=spec.fidelity,
            )
        elif backend == names.EMT:
            sc = replace(base, backend=names.EMT, measurement=names.LOWPASS)
        else:  # emt_epll: EMT measuring with the E-PLLs
            sc = replace(with_epll, backend=names.EMT, measurement=names.EPLL)
        out.append((backend, replace(config, simulation=sc)))
    return out


def _checks(
    problem: DesignProblem, result: MethodResult, designed: Config, after: Analysis
) -> list[Check]:
    """Bounds and specifications on the gains written into `designed`, the objective's claim
    on the eigenvalues recomputed from scratch (`after`)."""
    spec = problem.spec
    checks = []
    for g, gs in zip(("kp", "kv", "wf"), spec.gains, strict=True):
        u = np.array([getattr(inv, g) for inv in designed.inverters]) / np.asarray(gs.ratio)
        lo = np.broadcast_to(gs.lo, u.shape) if gs.per_inverter else np.full(u.shape, gs.lo[0])
        hi = np.broadcast_to(gs.hi, u.shape) if gs.per_inverter else np.full(u.shape, gs.hi[0])
        inside = bool(np.all(u >= lo * (1 - CHECK_RTOL)) and np.all(u <= hi * (1 + CHECK_RTOL)))
        rule = (
            f"= {gs.lo[0]:g} {gs.unit}"
            if gs.fixed and not gs.per_inverter
            else "= config values"
            if gs.fixed
            else f"in [{min(gs.lo):g}, {max(gs.hi):g}] {gs.unit}"
        )
        checks.append(Check(f"{gs.key} ({g})", float(np.max(np.abs(u))), rule, inside))
        if not gs.per_inverter and len(set(np.round(u, 12))) > 1:
            checks.append(Check(f"{gs.key} shared", float(np.ptp(u)), "equal for all", False))
    zeta, decay = margins(after, spec.fidelity, spec.min_share)
    shape = (problem.sigma_ref, problem.zeta_ref) if problem.objective.shaped else None
    for name, value, rule, passed in claims_of(
        spec, zeta, decay, result.loss, "counted modes", shape
    ):
        checks.append(Check(name, value, rule, bool(passed)))
    if problem.objective.info.targets:
        loss = _placement_loss(after.level(spec.fidelity).modes, spec.targets, spec.min_share)
        checks.append(
            Check(
                "placement loss (recomputed modes)",
                loss,
                f"= reported {result.loss:.6g}",
                bool(np.isfinite(loss) and abs(loss - result.loss) <= 1e-6 * max(1.0, loss)),
            )
        )
    return checks


def run_design(config: Config, workdir: Path | None = None, *, simulate: bool = True) -> DesignRun:
    """Design, re-check and validate (see the module docstring).

    Parameters
    ----------
    config : Config
        With a ``[design]`` table.
    workdir : Path, optional
        Folder for files the method keeps (the optuna journal).
    simulate : bool
        Run the validation simulations (False only for tests of the design step itself; the
        status is then at best ``validation_failed``, never success).
    """
    try:
        return _run_design(config, workdir, simulate)
    except InputError as exc:
        raise exc.with_file(config.source) from None


@dataclass
class _Findings:
    """What a design run has found so far: the first failure sets the status, every failure
    adds a reason; notes are what else the reader should know (local to one run)."""

    status: str = "success"
    reasons: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def fail(self, status: str, reason: str) -> None:
        if self.status == "success":
            self.status = status
        self.reasons.append(reason)


def _recheck_model(config: Config, spec: DesignSpec) -> Config:
    """`config` whose analysis holds every level the run judges: the paper's and the default
    dynamic level whatever ``[model]`` says (the claim is checked at the design's level and a
    quasi-static design is re-checked on the dynamic one), and the design's level."""
    model = replace(config.model, compare_levels=True)
    if spec.fidelity not in analysis_levels(model):
        model = replace(model, fidelity=spec.fidelity)
    return replace(config, model=model)


def _solution_findings(
    found: _Findings, spec: DesignSpec, result: MethodResult, checks: list[Check]
) -> None:
    if result.violation > 1e-6 or not np.isfinite(result.loss):
        found.fail(
            "infeasible",
            f"no design meets the {spec.objective} constraints (best violation "
            f"{result.violation:.3g}); the best margin found is reported",
        )
    for c in checks:
        if not c.passed:
            found.fail("check_failed", f"check failed: {c.name} = {c.value:.6g}, rule {c.rule}")


def _response_findings(found: _Findings, problem: DesignProblem, result: MethodResult) -> None:
    """A note when the time-domain search found no design that settles faster with the
    guarded figures held: which figures block it and the gains the design does not vary."""
    binding = result.info.get("response_binding") or {}
    if not binding:
        return
    varied = {n.partition("[")[0] for n in problem.variables.names}
    fixed = [g for g in names.GAIN_NAMES if g not in varied]
    figs = ", ".join(f"{k} (×{v:.4f})" for k, v in binding.items())
    lever = f"{', '.join(fixed)} (fixed here)" if fixed else "a gain beyond kp, kv, wf"
    found.notes.append(
        "the response search found no gains that settle faster with the overshoot, ISE and "
        f"frequency peak held: the fastest-settling design tried made {figs} worse; the lever "
        f"it lacks: {lever}"
    )


def _dynamic_findings(found: _Findings, spec: DesignSpec, after: Analysis) -> None:
    """The re-check on the default dynamic level (every design's network dynamics)."""
    level = names.DEFAULT_DYNAMIC_LEVEL
    own_network = names.level_info(spec.fidelity).network_dynamics
    dyn = after.levels.get(level)
    if dyn is None:
        if not own_network:
            found.fail(
                "check_failed", f"the {level} level cannot model this network: not re-checked"
            )
        return
    dyn_all = dyn.modes.decay_rate
    if not (dyn_all > 0):
        found.fail(
            "unstable_dynamic",
            f"the designed gains are unstable on the {level} level (decay rate {dyn_all:.4g} 1/s)"
            + ("" if own_network else " although the quasi-static model calls them stable"),
        )


def _epll_findings(found: _Findings, spec: DesignSpec, epll: dict[str, Any]) -> None:
    """The re-check on the E-PLL level: a failure for a design at that level, a note else."""
    if spec.fidelity == EPLL_LEVEL:
        if not epll["decay_rate_all_1_s"] > 0:
            found.fail(
                "unstable_dynamic",
                f"the designed gains are unstable on the {EPLL_LEVEL} level (decay rate "
                f"{epll['decay_rate_all_1_s']:.4g} 1/s over every mode, the measurement modes "
                "the objective does not count included)",
            )
    elif "error" in epll:
        found.notes.append(f"not re-checked on {EPLL_LEVEL}: {epll['error']}")
    elif not epll["decay_rate_all_1_s"] > 0:
        found.notes.append(
            f"on the {EPLL_LEVEL} level (the E-PLLs of {epll['epll']}) the designed "
            f"gains are unstable (a mode grows at {-epll['decay_rate_all_1_s']:.3g} 1/s): the "
            "design holds for the low-pass measurement it was made for (and EMT with it), not "
            "with these E-PLLs (docs/measurement_finding.md: which chains are stable)"
        )


def _certificate(
    found: _Findings, spec: DesignSpec, result: MethodResult, designed: Config, gains: np.ndarray
) -> Any:
    """The LMI certificate over the polytope `[design] robust` names, or the one the method
    worked on (a method whose result carries its polytope); None when neither is given."""
    load_pct, imp_pct = spec.robust_load_pct, spec.robust_impedance_pct
    if load_pct is None:  # the method's own polytope, if it has one
        load_pct, imp_pct = result.info.get("load_pct"), result.info.get("impedance_pct")
    if load_pct is None:
        return None
    from droopdesign.analysis.robust import certify, polytope_matrices

    poly = polytope_matrices(
        designed,
        gains[0],
        gains[1],
        gains[2],
        load_pct=load_pct,
        impedance_pct=imp_pct or 0.0,
        level=spec.fidelity,
        max_vertices=spec.max_vertices,
        seed=spec.seed,
    )
    certificate = certify(poly)
    if certificate.status != "certified":
        found.fail(
            "check_failed",
            f"the LMI certificate over loads ±{load_pct:g} %, impedances ±{imp_pct or 0:g} % "
            f"is {certificate.status} (σ {certificate.sigma:.4g} 1/s)",
        )
    elif "certified_sigma_history_1_s" in result.info:  # the method claims a certified σ
        claim = result.info["certified_sigma_history_1_s"][-1]
        if certificate.sigma < claim * (1 - 2e-2):
            found.fail(
                "check_failed",
                f"the recomputed certificate proves σ {certificate.sigma:.4g} 1/s, less than "
                f"the method's claim {claim:.4g}",
            )
    return certificate


def _validations(
    found: _Findings, designed: Config, spec: DesignSpec, worst: str | None = None
) -> tuple[list[SimulationRun], list[str]]:
    """The validation runs of `designed` and, when `worst` names a scenario, of that scenario
    (labels ``<backend>_worst``)."""
    runs: list[SimulationRun] = []
    labels: list[str] = []
    worst_cfg = None if worst is None else worst_config(designed, spec, worst)
    systems = [(designed, "", "")]
    if worst_cfg is not None:
        systems.append((worst_cfg, "_worst", f" (worst scenario {worst!r})"))
    for system, suffix, what in systems:
        for label, cfg in validation_scenarios(system, spec):
            run = run_simulation(cfg)
            runs.append(run)
            labels.append(label + suffix)
            if not run.verdict.passed:
                found.fail(
                    "validation_failed",
                    f"{label} validation{what} failed: " + "; ".join(run.verdict.reasons),
                )
            for reason in performance_reasons(spec.performance, label + suffix, run.verdict):
                found.fail("validation_failed", reason)
    return runs, labels


def _shape(problem: DesignProblem) -> tuple[float, float]:
    """The D-region's shape (σ 1/s, ζ) of a ``max_region`` problem."""
    return (problem.sigma_ref, problem.zeta_ref)


def _scenario_rows(
    problem: DesignProblem, result: MethodResult, evaluation: Evaluation, designed: Config
) -> tuple[list[dict[str, Any]], list[Check]]:
    """Per scenario the recomputed and claimed margins, and the worst case's checks."""
    spec = problem.spec
    if not spec.scenarios:
        return [], []
    rows = scenario_margins(designed, spec, np.asarray(evaluation.case_margins)[0])
    checks = [
        Check(*c[:3], bool(c[3])) for c in scenario_checks(rows, spec, result.loss, _shape(problem))
    ]
    return rows, checks


def _before_runs(
    config: Config, spec: DesignSpec, worst: str | None, first: SimulationRun | None = None
) -> list[SimulationRun]:
    """The validation scenarios with the config's own gains (the *before* of the record),
    of the nominal system and, when `worst` names a scenario, of that scenario; `first`: the
    nominal system's first one, already run (the ``response`` search's yardstick)."""
    systems = [config]
    worst_cfg = None if worst is None else worst_config(config, spec, worst)
    if worst_cfg is not None:
        systems.append(worst_cfg)
    cfgs = [cfg for c in systems for _, cfg in validation_scenarios(c, spec)]
    return [
        first if j == 0 and first is not None else run_simulation(cfg) for j, cfg in enumerate(cfgs)
    ]


def _simulated(
    found: _Findings,
    config: Config,
    designed: Config,
    spec: DesignSpec,
    sharing: list[dict[str, Any]],
    timings: dict[str, float],
    worst: str | None,
    first: SimulationRun | None = None,
) -> tuple[list[SimulationRun], list[str], list[SimulationRun], dict[str, Any]]:
    """The validation runs of the design, the same scenarios with the config's gains (`first`:
    the first of them, already run), and the record's before/after comparison."""
    t0 = time.perf_counter()
    _progress.info("design: validating by simulation (%s)", ", ".join(spec.validate))
    validations, labels = _validations(found, designed, spec, worst)
    timings["validation_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    before_runs = _before_runs(config, spec, worst, first)
    timings["before_s"] = time.perf_counter() - t0
    compared = before_after(
        tuple(labels),
        tuple(r.verdict for r in before_runs),
        tuple(r.verdict for r in validations),
        sharing[0],
        sharing[1],
    )
    return validations, labels, before_runs, compared


def _time_domain(spec: DesignSpec) -> bool:
    """A ``response`` design: a time-domain search after its eigenvalue surrogate."""
    return names.objective_info(spec.objective).form == names.TIME_DOMAIN_FORM


def _response_result(
    config: Config, problem: DesignProblem, eigen: MethodResult
) -> tuple[MethodResult, SimulationRun]:
    """The time-domain search of a ``response`` design and its yardstick, the first validation
    scenario's run with the config's gains; the surrogate's design and the config's gains are
    the starts. Screened by the linear step response where the scenario allows it
    (`droopdesign.pipeline.response.screened_search`), else COBYLA on the simulations
    (`droopdesign.pipeline.response.response_search`)."""
    spec = problem.spec
    label, cfg = validation_scenarios(config, spec)[0]
    # one BLAS thread: the screen's arithmetic, and so the COBYLA path it steers, the same
    # whatever the caller's thread count (the command line runs one, a notebook may run many)
    with limit_blas_threads(1):
        return _yardstick_and_search(label, cfg, problem, eigen)


def _yardstick_and_search(
    label: str, cfg: Config, problem: DesignProblem, eigen: MethodResult
) -> tuple[MethodResult, SimulationRun]:
    """`_response_result` of the first validation scenario `cfg` (`label`)."""
    spec = problem.spec
    reference = run_simulation(cfg)
    if reference.verdict.metrics is None:
        raise InputError(
            "design.objective",
            f"the {label} run with the config's gains failed: no yardstick for 'response'",
        )
    starts = {"surrogate": np.asarray(eigen.z), "config": np.asarray(problem.z_nominal)}
    search = _search(cfg, spec, problem.variables, reference, starts)
    info = dict(eigen.info) | {
        "surrogate": spec.response_surrogate,
        "surrogate_loss": eigen.loss,
        "surrogate_z": np.asarray(eigen.z).tolist(),
        "response_start": search.start,
        "response_start_losses": search.start_losses,
        "response_reference": search.reference,
        "response_scenario": label,
        "response_simulations": search.evaluations,
        "response_screened": search.screened,
        "response_search": search.how,
        "response_ratios": search.ratios,
        "response_binding": search.binding_guards(),
    }
    result = replace(
        eigen,
        z=search.z,
        loss=search.loss,
        violation=0.0,
        history=search.history,
        evaluations=eigen.evaluations + search.evaluations,
        message=f"{eigen.message}; then {search.evaluations} {label} simulations "
        f"({search.how}, from the {search.start}'s gains): response loss {search.loss:.4f}",
        info=info,
    )
    return result, reference


#: Relative difference below which a design's gains are the config's (the unit box's map and
#: its inverse round to ~1e-15): its run is the yardstick's own.
SAME_GAINS_RTOL = 1e-12


def _search(
    cfg: Config,
    spec: DesignSpec,
    variables: Any,
    reference: SimulationRun,
    starts: dict[str, np.ndarray],
) -> ResponseSearch:
    """The response search of scenario config `cfg` (the config's gains) from `starts`, its
    yardstick `reference`: screened by the linear step response (`linear_screen`) where the
    scenario allows it, else COBYLA on the simulations (the record says why)."""
    ref = reference.verdict.metrics.summary()
    # the E-PLL level's forced validation (emt_epll) asked for: the design must pass it too
    with_epll = names.level_info(EPLL_LEVEL).forced_validation in spec.validate

    def margin(z: np.ndarray) -> float:
        """The E-PLL level's decay beyond its minimum (≥ 0: the emt_epll validation can
        pass; 0 without it)."""
        if not with_epll:
            return 0.0
        trial = with_design(cfg, variables.gains(z[None])[:, 0])
        decay = level_analysis(trial, system_from_config(trial), EPLL_LEVEL).modes.decay_rate
        return float(decay - EPLL_MIN_DECAY) if np.isfinite(decay) else -1e3

    def simulate(z: np.ndarray) -> dict[str, Any] | None:
        return scenario_summary(with_design(cfg, variables.gains(z[None])[:, 0]), reference)

    def trial(z: np.ndarray) -> tuple[dict[str, Any] | None, float]:
        m = margin(z)
        return (simulate(z), 0.0) if m >= 0 else (None, m)

    screen = linear_screen(cfg, reference, variables.gains, variables.d)
    if isinstance(screen, LinearScreen):
        return _screened(screen, variables, reference, starts, spec, (simulate, margin))
    search = response_search(trial, starts, ref, spec.response_evaluations)
    return replace(search, how=f"{search.how} (no linear screen: {screen})")


def _screened(
    screen: LinearScreen,
    variables: Any,
    reference: SimulationRun,
    starts: dict[str, np.ndarray],
    spec: DesignSpec,
    runs: tuple[Callable, Callable],
) -> ResponseSearch:
    """`screened_search` from `starts` with `runs` (simulate, margin), the config's gains' run
    known where the config start is the config's gains (to the unit box's rounding): the
    yardstick's own run."""
    ref = reference.verdict.metrics.summary()
    g = reference.system.gains
    z = np.clip(np.asarray(starts["config"], float), 0.0, 1.0)
    own = np.stack([g.kp, g.kv, g.wf])
    same = np.allclose(variables.gains(z[None])[:, 0], own, rtol=SAME_GAINS_RTOL, atol=0.0)
    known = {z.tobytes(): ref} if same else {}
    return screened_search(screen, *runs, starts, ref, spec.response_evaluations, known)


def _response_check(
    spec: DesignSpec, result: MethodResult, compared: dict[str, Any]
) -> Check | None:
    """``response``: the claimed loss, recomputed from the validation verdicts (the design's
    and the config's gains' runs of the same scenario, each judged with its own predicted
    steps); None for another objective or without simulations."""
    label = result.info.get("response_scenario")
    rec = compared.get("runs", {}).get(label, {})
    if not _time_domain(spec) or "after" not in rec:
        return None
    loss = response_loss(rec["after"], rec["before"])
    return Check(
        f"response loss ({label} validation vs the config's gains)",
        loss,
        f"≤ claimed {result.loss:.6g} (+2 %)",
        bool(loss <= result.loss * 1.02 + 1e-9),
    )


def _run_design(config: Config, workdir: Path | None, simulate: bool) -> DesignRun:
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    problem = design_problem(config)
    spec = problem.spec
    time_domain = _time_domain(spec)
    eigen = with_objective(problem, spec.response_surrogate) if time_domain else problem
    method = get_method(spec.method, eigen.spec.objective if time_domain else spec.objective)
    timings["setup_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    _log.info("design: %s, objective %s, %d variables", spec.method, spec.objective, problem.d)
    result = method.solve(eigen, workdir=workdir)
    timings["solve_s"] = time.perf_counter() - t0
    first = None  # the response search's yardstick: the first before run
    if time_domain:
        t0 = time.perf_counter()
        result, first = _response_result(config, problem, result)
        timings["response_search_s"] = time.perf_counter() - t0
    _log.info("design: %s (%.2f s); re-checking", result.message, timings["solve_s"])

    t0 = time.perf_counter()
    evaluation = problem.evaluate(result.z)
    gains = np.asarray(evaluation.gains)[:, 0]
    designed = with_design(config, gains)
    before = run_analysis(_recheck_model(config, spec))
    after = run_analysis(_recheck_model(designed, spec))
    checks = _checks(problem, result, designed, after)
    scenarios, more = _scenario_rows(problem, result, evaluation, designed)
    checks += more
    worst = worst_case(scenarios, spec, _shape(problem))["name"] if scenarios else None
    sharing = [sharing_figures(c, spec.load_step_rel) for c in (config, designed)]
    timings["recheck_s"] = time.perf_counter() - t0

    found = _Findings()
    _solution_findings(found, spec, result, checks)
    _response_findings(found, problem, result)
    _dynamic_findings(found, spec, after)
    epll = epll_margins(after, spec.min_share)
    _epll_findings(found, spec, epll)
    t0 = time.perf_counter()
    certificate = _certificate(found, spec, result, designed, gains)
    if certificate is not None:
        timings["certificate_s"] = time.perf_counter() - t0

    sims = (
        _simulated(found, config, designed, spec, sharing, timings, worst, first)
        if simulate
        else None
    )
    if sims is None and found.status == "success":
        found.fail("validation_failed", "not validated by simulation")
    validations, labels, before_runs, compared = sims or ([], [], [], {})
    check = _response_check(spec, result, compared)
    if check is not None:
        checks.append(check)
        if not check.passed:
            found.fail(
                "check_failed", f"check failed: {check.name} = {check.value:.6g}, rule {check.rule}"
            )
    return DesignRun(
        config=config,
        designed=designed,
        problem=problem,
        result=result,
        evaluation=evaluation,
        before=before,
        after=after,
        checks=tuple(checks),
        sharing_before=sharing[0],
        sharing_after=sharing[1],
        validations=tuple(validations),
        certificate=certificate,
        status=found.status,
        reasons=tuple(found.reasons),
        timings_s=timings,
        notes=tuple(found.notes),
        epll_after=epll,
        validation_labels=tuple(labels),
        scenarios=tuple(scenarios),
        worst_scenario=worst,
        validations_before=tuple(before_runs),
        before_after=compared,
    )
