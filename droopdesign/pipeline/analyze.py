"""The ``analyze`` job: config → operating point → A → modes, margins, sensitivities, and the
comparison of the model fidelity levels (the trust verdict)."""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

import numpy as np

from droopdesign import names
from droopdesign.analysis.levels import LevelAnalysis, level_analysis
from droopdesign.analysis.modes import Modes
from droopdesign.config import Config, ModelSpec, load_config
from droopdesign.errors import ConfigError, InputError
from droopdesign.model import DroopSystem, OperatingPoint, operating_point, system_from_config


@dataclass(frozen=True)
class Trust:
    """May the quasi-static (paper's) model be trusted for this network and these gains?

    Attributes
    ----------
    trusted : bool or None
        None when the dynamic level could not be computed (`reason` says why).
    decay_quasi_static, decay_dynamic : float
        Decay rate (1/s) of the least-damped droop/voltage mode at each level.
    damping_quasi_static, damping_dynamic : float
        Minimum damping ratio over the droop/voltage modes at each level.
    relative_difference : float
        |decay_qs − decay_dyn| / |decay_dyn|.
    threshold : float
    reason : str
    level : str
        The dynamic level compared (``dynamic_network`` or ``dynamic_network_epll``).
    """

    trusted: bool | None
    decay_quasi_static: float
    decay_dynamic: float
    damping_quasi_static: float
    damping_dynamic: float
    least_damped_quasi_static: complex
    least_damped_dynamic: complex
    relative_difference: float
    threshold: float
    reason: str
    level: str = names.DEFAULT_DYNAMIC_LEVEL


@dataclass(frozen=True)
class LevelCheck:
    """One computed level's least-damped counted (droop/voltage) mode against the reference
    level's (the most faithful one the config builds: the inverter with its inner loops where
    the config gives them, else the configured level).

    Attributes
    ----------
    level : str
    least_damped : complex
        Its least-damped droop/voltage mode (1/s).
    decay_rate, min_damping : float
        Its margins over the droop/voltage modes (1/s, ratio).
    relative_difference : float
        |decay − decay_ref| / |decay_ref| (0 for the reference).
    trusted : bool or None
        Whether it may stand in for the reference here: same stability verdict and decay rate
        within ``[model] trust_threshold``; None for the reference itself.
    """

    level: str
    least_damped: complex
    decay_rate: float
    min_damping: float
    relative_difference: float
    trusted: bool | None


@dataclass(frozen=True)
class Analysis:
    """Everything ``analyze`` computes for one config.

    `levels` maps each computed level's name to its `LevelAnalysis`: the paper's quasi-static
    level always; the configured level (``[model] fidelity``); and, for the trust verdict, the
    default dynamic level when the configured one is the paper's (``[model] compare_levels``).
    The trust verdict compares the paper's level with the configured dynamic one.

    Attributes
    ----------
    op : OperatingPoint
        The quasi-static operating point (the dynamic levels hold their own equilibria).
    fidelity : str
        The level the config trusts (`primary`).
    """

    config: Config
    system: DroopSystem
    op: OperatingPoint
    levels: Mapping[str, LevelAnalysis]
    fidelity: str = names.PAPER_LEVEL
    trust: Trust | None = None
    across: tuple[LevelCheck, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "levels", MappingProxyType(dict(self.levels)))

    def level(self, name: str) -> LevelAnalysis:
        """The analysis of level `name`.

        Raises
        ------
        ValueError
            The analysis does not hold that level (never silently another one).
        """
        try:
            return self.levels[name]
        except KeyError:
            raise ValueError(f"the analysis holds no {name} level") from None

    @property
    def paper(self) -> LevelAnalysis:
        """The quasi-static (paper's) level, always computed."""
        return self.levels[names.PAPER_LEVEL]

    @property
    def a(self) -> np.ndarray:
        """Deprecated: the paper level's A whatever ``[model] fidelity`` says; use
        ``an.paper.a`` (that level) or ``an.primary.a`` (the configured level)."""
        _deprecated("a")
        return self.paper.a

    @property
    def modes(self) -> Modes:
        """Deprecated: the paper level's modes whatever ``[model] fidelity`` says; use
        ``an.paper.modes`` (that level) or ``an.primary.modes`` (the configured level)."""
        _deprecated("modes")
        return self.paper.modes

    @property
    def sensitivities(self) -> np.ndarray:
        """Deprecated: the paper level's ∂λ_k/∂(kp_i, kv_i, wf_i); use
        ``an.paper.sensitivities`` or ``an.primary.sensitivities``."""
        _deprecated("sensitivities")
        return self.paper.sensitivities  # type: ignore[return-value]

    @property
    def primary(self) -> LevelAnalysis:
        """The level named by ``[model] fidelity``."""
        return self.level(self.fidelity)


def _deprecated(name: str) -> None:
    """Warn that ``Analysis.<name>`` is the paper level's, not the configured level's."""
    warnings.warn(
        f"Analysis.{name} is the quasi-static (paper) level's whatever [model] fidelity says; "
        f"use .paper.{name} for that level or .primary.{name} for the configured level",
        DeprecationWarning,
        stacklevel=3,
    )


def analysis_levels(model: ModelSpec) -> tuple[str, ...]:
    """The levels `run_analysis` computes for a ``[model]`` table, lowest first: the paper's;
    the default dynamic level (the network's own re-check) unless ``compare_levels`` is off
    at the paper's level; and the configured level."""
    out = [names.PAPER_LEVEL]
    if names.level_info(model.fidelity).network_dynamics or model.compare_levels:
        out.append(names.DEFAULT_DYNAMIC_LEVEL)
    if model.fidelity not in out:
        out.append(model.fidelity)
    return tuple(out)


def compared_level(fidelity: str) -> str:
    """The level compared with the paper's: the configured one, or the default dynamic level
    when the configured one is the paper's."""
    return fidelity if names.level_info(fidelity).network_dynamics else names.DEFAULT_DYNAMIC_LEVEL


def _least_damped(modes: Modes) -> complex:
    sel = modes.selected()
    lam = np.asarray(modes.eigenvalues)[sel]
    return complex(lam[np.argmax(lam.real)]) if lam.size else complex("nan")


def trust_verdict(
    qs: Modes, dyn: Modes, threshold: float, level: str = names.DEFAULT_DYNAMIC_LEVEL
) -> Trust:
    """Compare the least-damped droop/voltage modes of the two levels.

    Not trusted either when the dynamic level's least-damped mode of all (a network or
    measurement mode the droop states barely take part in, which the quasi-static model cannot
    have) decays slower than the quasi-static margin by more than the threshold. `level` names
    the dynamic level in the verdict.
    """
    what = names.level_info(level).title
    z_qs, d_qs = qs.margins()
    z_dy, d_dy = dyn.margins()
    rel = abs(d_qs - d_dy) / max(abs(d_dy), 1e-12)
    d_all = dyn.decay_rate
    if not (np.isfinite(d_qs) and np.isfinite(d_dy)):
        trusted, reason = None, "no droop/voltage mode to compare"
    elif d_all < (1.0 - threshold) * d_qs and d_all < d_dy:
        k = int(
            np.argmax(
                np.where(np.asarray(dyn.structural), -np.inf, np.asarray(dyn.eigenvalues).real)
            )
        )
        lam = complex(dyn.eigenvalues[k])
        trusted, reason = (
            False,
            (
                f"{what} has a slower {dyn.labels[k]} mode {lam.real:.3g} ± "
                f"{abs(lam.imag):.3g}j 1/s than the quasi-static margin {d_qs:.3g} 1/s"
            ),
        )
    elif (d_qs > 0) != (d_dy > 0):
        trusted, reason = (
            False,
            (
                f"the quasi-static model says {'stable' if d_qs > 0 else 'unstable'} "
                f"(decay rate {d_qs:.3g} 1/s), {what} says "
                f"{'stable' if d_dy > 0 else 'unstable'} ({d_dy:.3g} 1/s)"
            ),
        )
    elif rel > threshold:
        trusted, reason = (
            False,
            (
                f"the quasi-static decay rate {d_qs:.3g} 1/s differs from {what}'s "
                f"{d_dy:.3g} 1/s by {rel * 100:.0f} % (> {threshold * 100:.0f} %)"
            ),
        )
    else:
        trusted, reason = (
            True,
            (f"the decay rates agree within {rel * 100:.1f} % ({d_qs:.3g} vs {d_dy:.3g} 1/s)"),
        )
    return Trust(
        trusted,
        d_qs,
        d_dy,
        z_qs,
        z_dy,
        _least_damped(qs),
        _least_damped(dyn),
        rel,
        threshold,
        reason,
        level,
    )


def run_analysis(config: Config) -> Analysis:
    """Analyze a validated config at the paper's level, the configured one and (for the trust
    verdict) the compared dynamic level.

    Raises
    ------
    InputError
        With the config's file attached, if no operating point exists, or if ``[model]
        fidelity`` is a dynamic level and the network has an element that level cannot model.
    """
    try:
        system = system_from_config(config)
        op = operating_point(system)
        paper = level_analysis(config, system, names.PAPER_LEVEL, op)
    except InputError as exc:
        raise exc.with_file(config.source) from None
    levels = {names.PAPER_LEVEL: paper}
    fidelity = config.model.fidelity
    dynamic = names.level_info(fidelity).network_dynamics
    compared = compared_level(fidelity)
    wanted = analysis_levels(config.model)[1:]
    trust = None
    try:
        for name in wanted:
            levels[name] = level_analysis(config, system, name, op)
    except InputError as exc:
        if dynamic:
            rule = f"{exc.rule} — or set [model] fidelity = '{names.PAPER_LEVEL}'"
            raise ConfigError(exc.key, rule, config.source) from None
        trust = _untrusted(config, f"dynamic level not computed: {exc.rule}")
    if compared in levels:
        trust = trust_verdict(
            paper.modes, levels[compared].modes, config.model.trust_threshold, compared
        )
    reference = _add_inner_loop_levels(config, system, levels) or fidelity
    return Analysis(
        config=config,
        system=system,
        op=op,
        levels=levels,
        fidelity=fidelity,
        trust=trust,
        across=levels_across(levels, reference, config.model.trust_threshold),
    )


def _add_inner_loop_levels(
    config: Config, system: DroopSystem, levels: dict[str, LevelAnalysis]
) -> str | None:
    """Where the config gives inverters inner loops, the levels that model them (added to
    `levels`; one that cannot be built is left out): the last is the reference."""
    if not any(inv.has_inner_loops for inv in config.inverters):
        return None
    built = None
    for name in names.levels_where(inner_loops=True):
        if name not in levels:
            try:
                levels[name] = level_analysis(config, system, name)
            except InputError:
                continue
        built = name
    return built


def levels_across(
    levels: Mapping[str, LevelAnalysis], reference: str, threshold: float
) -> tuple[LevelCheck, ...]:
    """Every computed level's least-damped counted mode against `reference`'s (`LevelCheck`),
    in the order of `names.LEVELS`."""
    if reference not in levels:
        return ()
    _, d_ref = levels[reference].modes.margins()
    out = []
    for name in names.LEVEL_NAMES:
        if name not in levels:
            continue
        modes = levels[name].modes
        z, d = modes.margins()
        rel = abs(d - d_ref) / max(abs(d_ref), 1e-12)
        same = (d > 0) == (d_ref > 0) and bool(np.isfinite(d) and np.isfinite(d_ref))
        trusted = None if name == reference else bool(same and rel <= threshold)
        out.append(LevelCheck(name, _least_damped(modes), d, z, rel, trusted))
    return tuple(out)


def _untrusted(config: Config, reason: str) -> Trust:
    nan = float("nan")
    return Trust(
        None, nan, nan, nan, nan, complex(nan), complex(nan), nan,
        config.model.trust_threshold, reason,
    )  # fmt: skip


def analyze_file(path: str | Path) -> Analysis:
    """Load `path` and analyze it."""
    return run_analysis(load_config(path))
