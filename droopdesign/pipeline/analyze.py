"""The ``analyze`` job: config → operating point → A → modes, margins, sensitivities, and the
comparison of the model fidelity levels (the trust verdict)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from droopdesign._arrays import frozen
from droopdesign.analysis import Modes, eigen_sensitivities, modal_analysis
from droopdesign.analysis.sensitivity import dynamic_eigen_sensitivities
from droopdesign.config import Config, load_config
from droopdesign.errors import ConfigError, InputError
from droopdesign.model import (
    DroopSystem,
    OperatingPoint,
    operating_point,
    state_matrix,
    system_from_config,
)
from droopdesign.model.dynamic import DynamicModel, build_dynamic_model
from droopdesign.model.dynamic_epll import EpllModel, build_epll_model

#: The levels with network dynamics, computed as a `DynamicAnalysis`.
DYNAMIC_LEVELS = ("dynamic_network", "dynamic_network_epll")


@dataclass(frozen=True)
class DynamicAnalysis:
    """The ``dynamic_network`` or ``dynamic_network_epll`` level of one config.

    Attributes
    ----------
    model : DynamicModel or EpllModel
        Its equilibrium, state names and affine A.
    a : ndarray, shape (m, m)
    modes : Modes
        Labelled ``droop``, ``voltage``, ``network`` or ``measurement``.
    sensitivities : ndarray of complex, shape (m, n, 3) or None
        ∂λ/∂(kp_i, kv_i, wf_i); in ``droop`` mode with the motion of the equilibrium (e*, ω*
        and the network at ω*) included. None only at ``dynamic_network_epll`` in ``droop``
        mode (not available yet).
    """

    model: DynamicModel | EpllModel
    a: np.ndarray
    modes: Modes
    sensitivities: np.ndarray | None
    level: str = "dynamic_network"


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
    level: str = "dynamic_network"


@dataclass(frozen=True)
class Analysis:
    """Everything ``analyze`` computes for one config.

    `a`, `modes` and `sensitivities` are the quasi-static (paper's) level, always computed;
    `dynamic` is the ``dynamic_network`` level when the network can be modelled at it, `epll`
    the ``dynamic_network_epll`` level when the config names it; `fidelity` names the level the
    config trusts (`primary_modes`), and the trust verdict compares the quasi-static level with
    the configured dynamic one (`primary_dynamic`).

    Attributes
    ----------
    a : ndarray, shape (3n, 3n)
        Quasi-static state matrix in the states ``system.state_names()``.
    sensitivities : ndarray of complex, shape (3n, n, 3)
        ∂λ_k/∂(kp_i, kv_i, wf_i), see `droopdesign.analysis.eigen_sensitivities`.
    """

    config: Config
    system: DroopSystem
    op: OperatingPoint
    a: np.ndarray
    modes: Modes
    sensitivities: np.ndarray
    fidelity: str = "quasi_static"
    dynamic: DynamicAnalysis | None = None
    trust: Trust | None = None
    epll: DynamicAnalysis | None = None

    @property
    def primary_dynamic(self) -> DynamicAnalysis | None:
        """The configured dynamic level (None for ``quasi_static``)."""
        if self.fidelity == "dynamic_network_epll":
            return self.epll
        return self.dynamic if self.fidelity == "dynamic_network" else None

    @property
    def primary_modes(self) -> Modes:
        """The modes of the level named by ``[model] fidelity``."""
        dyn = self.primary_dynamic
        return self.modes if dyn is None else dyn.modes

    @property
    def primary_sensitivities(self) -> np.ndarray | None:
        """The sensitivities of that level (None where not available)."""
        dyn = self.primary_dynamic
        return self.sensitivities if dyn is None else dyn.sensitivities

    @property
    def primary_states(self) -> tuple[str, ...]:
        """The state names of that level."""
        dyn = self.primary_dynamic
        return self.system.state_names() if dyn is None else dyn.model.state_names


def dynamic_analysis(
    config: Config, system: DroopSystem, level: str = "dynamic_network"
) -> DynamicAnalysis:
    """One dynamic level (``dynamic_network`` or ``dynamic_network_epll``) of `config`: its
    model at its own equilibrium, A, the labelled modes and ∂λ/∂gains (in ``droop`` mode with
    the motion of the equilibrium; not at ``dynamic_network_epll`` in ``droop`` mode).

    Raises
    ------
    InputError
        A network or operating point the level cannot model.
    """
    c_node = config.model.node_capacitance_f
    if level == "dynamic_network_epll":
        dm: DynamicModel | EpllModel = build_epll_model(config, system, node_capacitance_f=c_node)
    else:
        dm = build_dynamic_model(config, system, node_capacitance_f=c_node)
    a = dm.state_matrix()
    n = system.n
    modes = modal_analysis(
        a,
        dm.op.e,
        system.network.inverter_names,
        structural=dm.structural_vector(),
        extra_states=dm.state_names[3 * n :],
    )
    sens = None
    if system.mode == "dispatch":  # the equilibrium does not move with the gains
        g = system.gains
        left, right = np.asarray(modes.left), np.asarray(modes.right)
        rows = 3 * n  # the gain parts live on the inverters' rows only

        def per_inverter(x: np.ndarray) -> np.ndarray:
            """w_kᴴ·X_i·v_k for every inverter i (n, m): one product over the inverter rows."""
            contrib = left[:rows].conj() * (np.asarray(x)[:rows] @ right)
            return contrib.reshape(n, 3, -1).sum(axis=1)

        s_w, s_p, s_v = (per_inverter(x) for x in dm.parts[1:])
        c = system.basis_scale
        sens = np.empty((a.shape[0], n, 3), complex)
        sens[:, :, 0] = (g.wf[:, None] * s_p).T
        sens[:, :, 1] = (g.wf[:, None] / c * s_v).T
        sens[:, :, 2] = (s_w + g.kp[:, None] * s_p + (g.kv / c)[:, None] * s_v).T
        sens[np.asarray(modes.structural)] = 0.0
        sens = frozen(sens)
    elif isinstance(dm, DynamicModel):  # droop mode: e*, ω* and the network at ω* move
        sens = dynamic_eigen_sensitivities(system, dm, modes)
    return DynamicAnalysis(model=dm, a=frozen(a), modes=modes, sensitivities=sens, level=level)


def _least_damped(modes: Modes) -> complex:
    sel = modes.selected()
    lam = np.asarray(modes.eigenvalues)[sel]
    return complex(lam[np.argmax(lam.real)]) if lam.size else complex("nan")


def trust_verdict(qs: Modes, dyn: Modes, threshold: float, level: str = "dynamic_network") -> Trust:
    """Compare the least-damped droop/voltage modes of the two levels.

    Not trusted either when the dynamic level's least-damped mode of all (a network or
    measurement mode the droop states barely take part in, which the quasi-static model cannot
    have) decays slower than the quasi-static margin by more than the threshold. `level` names
    the dynamic level in the verdict.
    """
    what = "the dynamic network" if level == "dynamic_network" else f"the {level} level"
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
    """Analyze a validated config at every available fidelity level.

    Raises
    ------
    InputError
        With the config's file attached, if no operating point exists, or if ``[model]
        fidelity`` is a dynamic level and the network has an element that level cannot model.
    """
    try:
        system = system_from_config(config)
        op = operating_point(system)
    except InputError as exc:
        raise exc.with_file(config.source) from None
    g = system.gains
    a = state_matrix(
        op.e,
        system.network.y_reduced,
        g.kp,
        g.kv / system.basis_scale,
        g.wf,
        system.network.measure,
    )
    if not np.all(np.isfinite(a)):
        raise ConfigError(
            "droop",
            "the state matrix is not finite: a gain or network value is out of range",
            config.source,
        )
    modes = modal_analysis(a, op.e, system.network.inverter_names)
    dynamic, trust, epll = None, None, None
    level = config.model.fidelity if config.model.fidelity in DYNAMIC_LEVELS else "dynamic_network"
    try:
        if config.model.compare_levels:
            dynamic = dynamic_analysis(config, system)
            if level == "dynamic_network_epll":
                epll = dynamic_analysis(config, system, level)
    except InputError as exc:
        if config.model.fidelity in DYNAMIC_LEVELS:
            rule = f"{exc.rule} — or set [model] fidelity = 'quasi_static'"
            raise ConfigError(exc.key, rule, config.source) from None
        trust = Trust(
            None,
            *([float("nan")] * 4),
            complex("nan"),
            complex("nan"),
            float("nan"),
            config.model.trust_threshold,
            f"dynamic level not computed: {exc.rule}",
        )
    compared = epll if level == "dynamic_network_epll" else dynamic
    if compared is not None:
        trust = trust_verdict(modes, compared.modes, config.model.trust_threshold, level)
    return Analysis(
        config=config,
        system=system,
        op=op,
        a=frozen(a),
        modes=modes,
        sensitivities=eigen_sensitivities(system, op, modes),
        fidelity=config.model.fidelity,
        dynamic=dynamic,
        trust=trust,
        epll=epll,
    )


def analyze_file(path: str | Path) -> Analysis:
    """Load `path` and analyze it."""
    return run_analysis(load_config(path))
