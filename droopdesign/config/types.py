"""Validated configuration values (frozen; built only by `droopdesign.config.load_config`)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

from droopdesign import names
from droopdesign.config.design import DesignSpec
from droopdesign.config.inverter import InverterControlSpec, InverterFilterSpec
from droopdesign.config.sweep import SweepSpec

#: Scale c with E_basis = c * |V_line-to-line-rms| for each supported ``voltage_basis``.
VOLTAGE_BASIS_SCALE: dict[str, float] = {
    "line_to_line_rms": 1.0,
    "phase_rms": 1.0 / math.sqrt(3.0),
    "phase_peak": math.sqrt(2.0) / math.sqrt(3.0),
}

OPERATING_POINT_MODES = names.OPERATING_POINT_MODES
FIDELITY_LEVELS = names.LEVEL_NAMES


@dataclass(frozen=True)
class ModelSpec:
    """The ``[model]`` table: which small-signal model `analyze` (and later design) trusts.

    Attributes
    ----------
    fidelity : str
        ``dynamic_network`` (default): lines and loads as R-L branches with their dynamics;
        ``quasi_static``: the paper's algebraic network; ``dynamic_network_epll``: the
        dynamic network with the averaged dynamics of the EMT backend's E-PLLs in the power
        measurement (docs/epll_model.md). `analyze` computes the quasi-static level and the
        configured dynamic one and compares them.
    node_capacitance_f : float or None
        Shunt capacitance (F) the dynamic levels add at every bus without an inverter; None
        (the default, key absent): no fictitious capacitance, the buses without a source and
        without pi-section capacitance are eliminated exactly (algebraic node voltages, one
        branch current fewer per inductive cut set; `droopdesign.model.elimination`).
    trust_threshold : float
        The quasi-static model is flagged as not trustworthy when its decay rate of the
        least-damped droop/voltage mode differs from the dynamic one by more than this fraction.
    compare_levels : bool
        With ``fidelity = "quasi_static"``: also compute the dynamic level for the trust verdict
        (default true; false saves its dense eigen-decomposition on very large networks).
    epll : EpllSpec or None
        ``[model] epll``: the E-PLL gains of the ``dynamic_network_epll`` level; None when not
        given (the level then takes ``[simulation] epll``, else the `EpllSpec` defaults).
    epll_harmonics : int
        Ripple harmonics (of twice the equilibrium frequency) per E-PLL state at the
        ``dynamic_network_epll`` level, 0–3 (default 1; 0 is the first-order average).
    dense_max_states : int
        A level with more states than this is analysed on the few-modes path: only its
        rightmost `few_modes` modes, by shift-invert Arnoldi with a certificate that none right
        of them is missed (`droopdesign.analysis.fewmodes`); at most this many, the dense
        eigen-decomposition of every mode (default 700: where the dense decomposition stops
        being faster on one BLAS thread, 610–688 states of results/benchmarks/scale.md's
        feeders).
    few_modes : int
        Modes computed on the few-modes path (default 60; more when the certificate needs it).
    dense_memory_gib : float
        GiB a dense eigen-decomposition may take (about 136 bytes per entry of A: 4 GiB is
        5600 states); a level whose few-modes search cannot certify its modes falls back to
        it within this bound and is refused, by name and size, above it (default 4).
    """

    fidelity: str = "dynamic_network"
    node_capacitance_f: float | None = None
    trust_threshold: float = 0.2
    compare_levels: bool = True
    epll: EpllSpec | None = None
    epll_harmonics: int = 1
    dense_max_states: int = 700
    few_modes: int = 60
    dense_memory_gib: float = 4.0


@dataclass(frozen=True)
class SystemSpec:
    """The ``[system]`` table.

    Attributes
    ----------
    name : str
    frequency_hz : float
        Nominal frequency f0 (Hz); line reactances are given at this frequency.
    voltage_v : float
        Nominal line-to-line rms voltage (V); constant-impedance loads are sized at it.
    """

    name: str
    frequency_hz: float
    voltage_v: float

    @property
    def omega_rad_s(self) -> float:
        """Nominal angular frequency 2*pi*f0 (rad/s)."""
        return 2.0 * math.pi * self.frequency_hz


@dataclass(frozen=True)
class LoadSpec:
    """A constant-impedance load: it draws p_w (W, ≥ 0) and q_var (var) at the line-to-line
    rms voltage v_v (V; None: the system's nominal voltage), y = conj(S)/v_v²
    (`droopdesign.network.ybus.load_admittances`)."""

    p_w: float
    q_var: float
    v_v: float | None = None

    def scaled(self, factor: float) -> LoadSpec:
        """The load with its admittance times `factor` (P and Q alike, the same `v_v`)."""
        return replace(self, p_w=self.p_w * factor, q_var=self.q_var * factor)


@dataclass(frozen=True)
class BusSpec:
    """One ``[[buses]]`` entry."""

    name: str
    load: LoadSpec | None


@dataclass(frozen=True)
class LineSpec:
    """One ``[[lines]]`` entry: series R + jX per phase (ohm), optional total shunt B (S) and
    an ideal transformer of turns ratio `ratio` at the `from` end (v_from = ratio·v, with v the
    voltage at the pi section's from terminal; 1: none), so a transformer at an off-nominal
    tap is one line."""

    name: str
    from_bus: str
    to_bus: str
    r_ohm: float
    x_ohm: float
    b_siemens: float
    ratio: float = 1.0


@dataclass(frozen=True)
class InverterSpec:
    """One ``[[inverters]]`` entry with its gains resolved against ``[droop]``.

    Attributes
    ----------
    p_w, q_var : float
        ``dispatch`` mode: the dispatched three-phase P (W) and Q (var).
        ``droop`` mode: the droop set-points P0 (W) and Q0 (var).
    kp : float
        Frequency droop gain (rad/s per W), > 0.
    kv : float
        Voltage droop gain (V per var, V in the configured voltage basis), > 0.
    wf : float
        Power-measurement low-pass corner (rad/s), > 0.
    e0_v : float or None
        ``droop`` mode voltage set-point E0 in the voltage basis (V); None means nominal.
    f0_hz : float or None
        ``droop`` mode frequency set-point (Hz); None means the system frequency.
    rating_va : float or None
        Rated apparent power (VA); used by the design's droop specifications and power
        sharing by rating (rated P = rated Q = rating_va).
    coupling_r_ohm, coupling_x_ohm : float
        Optional coupling impedance R + jX per phase (ohm, X at the nominal frequency) between
        the inverter's internal voltage source (the E of the droop law) and its bus, the point
        of common coupling (PCC) where P, Q (and the E-PLLs' voltage and current) are
        measured; with `filter` given, the output inductor Lc after the LC filter, and P, Q
        are measured at the source (the filter capacitor; `droopdesign.network.coupling`).
        0 and 0 (the default): the source sits at the bus.
    measure_bus : str or None
        Not a config key: set by `droopdesign.network.expand_coupling`, which moves a coupled
        inverter onto an internal bus and names here the bus its powers are measured at (the
        PCC). None: measured at its own bus (with a filter: the internal bus, the source).
    filter, control : InverterFilterSpec and InverterControlSpec, or None
        The LC filter and the inner voltage and current loops (``[inverters.filter]``,
        ``[inverters.control]``, `droopdesign.config.inverter`), modelled by the
        ``inverter_dynamics`` level; None (both): the ideal source behind the droop law.
    outer : object or None
        The spec of an outer control other than the droop law (`droopdesign.config.inverter`;
        its ``component`` names the registered component, its ``forms_grid`` whether it forms
        the grid); None: the droop law, whose gains are kp, kv, wf.
    outer_params : tuple of (str, float)
        The parameters of the outer control ``[droop] law`` names, (key, value) in the law's
        key order (`droopdesign.names.OUTER_LAWS`; e.g. the transient droop's ``kpd``, ``kvd``);
        `outer_param` reads one.
    """

    name: str
    bus: str
    p_w: float
    q_var: float
    kp: float
    kv: float
    wf: float
    e0_v: float | None = None
    f0_hz: float | None = None
    rating_va: float | None = None
    coupling_r_ohm: float = 0.0
    coupling_x_ohm: float = 0.0
    measure_bus: str | None = None
    filter: InverterFilterSpec | None = None
    control: InverterControlSpec | None = None
    outer: Any = None

    @property
    def outer_component(self) -> str:
        """The registry name of its outer control (``droop`` without an `outer` spec)."""
        return "droop" if self.outer is None else str(self.outer.component)

    @property
    def forms_grid(self) -> bool:
        """It forms the grid (a voltage and frequency of its own): the droop law does."""
        return self.outer is None or bool(self.outer.forms_grid)

    outer_params: tuple[tuple[str, float], ...] = ()

    def outer_param(self, key: str) -> float:
        """The outer control's parameter `key` (`outer_params`; 0 where not given)."""
        return dict(self.outer_params).get(key, 0.0)

    @property
    def has_inner_loops(self) -> bool:
        """The entry gives its LC filter and inner loops (the ``inverter_dynamics`` level)."""
        return self.filter is not None

    @property
    def has_coupling(self) -> bool:
        """A coupling impedance separates the source from the bus (see the attributes)."""
        return self.coupling_r_ohm > 0 or self.coupling_x_ohm > 0


@dataclass(frozen=True)
class OperatingPointSpec:
    """The ``[operating_point]`` table.

    Attributes
    ----------
    mode : {"dispatch", "droop"}
    max_residual_rel : float
        ``dispatch`` mode: largest accepted power-flow residual, as a fraction of the largest
        dispatched apparent power; a larger one means the dispatch has no solution.
    """

    mode: str = "dispatch"
    max_residual_rel: float = 0.05


SIMULATION_BACKENDS = names.SIMULATION_BACKENDS
SIMULATION_SOLVERS = names.SIMULATION_SOLVERS
MEASUREMENTS = names.MEASUREMENTS
EPLL_CHAINS = names.EPLL_CHAINS
EPLL_FILTERS = names.EPLL_FILTERS
EPLL_INPUTS = names.EPLL_INPUTS
EPLL_NORMALIZATIONS = names.EPLL_NORMALIZATIONS
EPLL_COMBINATIONS = names.EPLL_COMBINATIONS
EPLL_PHASE_LOOPS = names.EPLL_PHASE_LOOPS
EVENT_KINDS = tuple(names.EVENT_KINDS)


@dataclass(frozen=True)
class EventSpec:
    """One ``[[simulation.events]]`` entry: at `t_s`, change one thing.

    Attributes
    ----------
    t_s : float
        Event time (s), 0 ≤ t_s < t_end_s.
    kind : str
        ``p_step_rel`` / ``q_step_rel``: the inverter's P0 / Q0 set-point changes by `value` times
        the magnitude of its value at the operating point (0.1 = +10 %); ``p_step_w`` / ``q_step_var``: by `value`
        W / var; ``load_scale``: the bus's load is scaled by `value`; ``trip``: the line opens.
    target : str
        Inverter name (set-point steps), bus name (load_scale) or line name (trip).
    value : float
    """

    t_s: float
    kind: str
    target: str
    value: float


@dataclass(frozen=True)
class EpllSpec:
    """Enhanced-PLL parameters (paper §III): A0·k3 = 2·ξ·ωn, A0·k2 = ωn².

    Attributes
    ----------
    a0_v : float
        Design amplitude A0 (V): the peak of the measured signal at which the phase/frequency
        loop has the design ξ and ωn (its averaged loop is s² + x̂·k3·s + x̂·k2 for an input of
        peak x̂). The paper's 480·√2 is a line-to-line peak; on the phase voltage it measures
        (peak 480·√(2/3) = 392 V) the loop then runs at ωn ≈ 152 rad/s, ξ ≈ 0.65. Use
        480·√(2/3) for the design values on the phase voltage.
    k1 : float
        Amplitude-loop gain (1/s).
    xi : float
        Damping ratio ξ of the phase/frequency loop.
    wn_rad_s : float
        Natural frequency ωn of the phase/frequency loop (rad/s).
    chain : str
        ``single_phase`` (default, the paper's: one E-PLL on the phase-a voltage and one on the
        phase-a current per inverter, estimates rippling at 2ω) or ``three_phase`` (one
        E-PLL on the abc voltages and one on the abc currents, each combining the three
        phases' updates as `combine` says: no double-frequency ripple);
        `droopdesign.names.EPLL_CHAINS`.
    input : str
        What both E-PLLs read: ``phase`` (default: v_a and i_a) or ``line_to_line`` (v_a − v_b
        and i_a − i_b, √3 larger and 30° ahead; the 30° cancel in P + jQ, which is then
        Â_v·Â_i·e^{j(φ̂_v − φ̂_i)}). With ``line_to_line`` the paper's A0 = 480·√2 is the peak
        of the voltage read.
    normalization : str
        ``a0`` (default: the voltage E-PLL's k2, k3 by A0, the current E-PLL's by its input's
        operating-point peak) or ``operating_point`` (both by their input's operating-point
        peak, A0 unused).
    filter : str
        ``lowpass`` (default: P and Q from the E-PLLs pass the droop law's low-pass of corner
        wf) or ``epll`` (the E-PLL is the filter: no low-pass, the droop law reads the E-PLLs'
        P and Q, and wf sets both E-PLLs' amplitude-loop gain k1 = wf/√2 (÷ 3 with ``combine =
        "sum"``), replacing `k1`);
        ``epll`` needs ``chain = "three_phase"``; `droopdesign.names.EPLL_FILTERS`.
    combine : str
        How the ``three_phase`` chain combines the three phases' updates: ``average`` (default,
        their mean) or ``sum`` (their sum: every loop gain in effect ×3); ``sum`` needs
        ``chain = "three_phase"``; `droopdesign.names.EPLL_COMBINATIONS`.
    phase_loop : str
        The phase/frequency loop's natural frequency: ``own`` (default, ωn = `wn_rad_s`) or,
        with ``filter = "epll"``, ``wf`` (ωn = each inverter's wf, the filter corner: the
        phase loop's bandwidth tied to the amplitude loops'; ξ and the normalization kept,
        `wn_rad_s` unused); `droopdesign.names.EPLL_PHASE_LOOPS`.
    """

    a0_v: float = 480.0 * math.sqrt(2.0)
    k1: float = 200.0
    xi: float = 0.85
    wn_rad_s: float = 200.0
    chain: str = names.EPLL_SINGLE_PHASE
    input: str = names.EPLL_PHASE_INPUT
    normalization: str = names.EPLL_A0_NORMALIZATION
    filter: str = names.LOWPASS
    combine: str = names.EPLL_AVERAGE
    phase_loop: str = names.EPLL_OWN_PHASE_LOOP

    @property
    def is_filter(self) -> bool:
        """The E-PLL is the power filter (``filter = "epll"``: no low-pass after it)."""
        return self.filter == names.EPLL

    def wf_band(self) -> tuple[float, float]:
        """The ``[design] wf = "epll"`` band (rad/s): [√2·k1/10, √2·k1], up to the E-PLL's own
        amplitude bandwidth (its averaged amplitude tracker is the first-order lag of corner
        √2·k1), down to a tenth of it. With ``filter = "epll"`` the design's wf is that
        bandwidth itself (k1 = wf/√2), searched over the same band around the configured k1."""
        hi = math.sqrt(2.0) * self.k1
        return hi / 10.0, hi

    @property
    def k2(self) -> float:
        """Frequency-loop gain ωn²/A0."""
        return self.wn_rad_s**2 / self.a0_v

    @property
    def k3(self) -> float:
        """Phase-loop gain 2ξωn/A0."""
        return 2.0 * self.xi * self.wn_rad_s / self.a0_v


@dataclass(frozen=True)
class SimulationSpec:
    """The ``[simulation]`` table: a scenario for a nonlinear time-domain run.

    Attributes
    ----------
    backend : str
        Simulator name: ``phasor`` or ``emt``.
    solver : str
        ``cvodes`` (casadi/SUNDIALS, the fast path) or ``scipy`` (solve_ivp, the independent one).
    measurement : str
        ``emt`` only: ``lowpass`` (instantaneous three-phase p, q through the first-order low-pass
        at wf, what A assumes) or ``epll`` (the paper's enhanced PLLs, then the low-pass).
    fidelity : str
        ``phasor``: the model it integrates, ``quasi_static`` (algebraic network, the model of
        the quasi-static A), ``dynamic_network`` (R-L branch dynamics, the model of the dynamic
        A) or ``dynamic_network_epll`` (that network with the generalized-averaged E-PLL
        measurement of ``epll``, the model of the E-PLL level's A). ``emt``: the level whose A
        judges the run. In a config it defaults to ``[model] fidelity``.
    epll : EpllSpec
    t_end_s, dt_s : float
        End time and output step (s); the run starts at t = 0 from the computed equilibrium.
    rtol, atol : float
        Integrator tolerances (atol in state units: rad/s, V and, for ``emt``, A).
    events : tuple of EventSpec
        In time order.
    """

    backend: str = "phasor"
    solver: str = "cvodes"
    measurement: str = "lowpass"
    fidelity: str = "quasi_static"
    epll: EpllSpec = EpllSpec()
    t_end_s: float = 1.0
    dt_s: float = 5e-4
    rtol: float = 1e-8
    atol: float = 1e-6
    events: tuple[EventSpec, ...] = ()


@dataclass(frozen=True)
class Config:
    """A validated droopdesign configuration.

    Attributes
    ----------
    source : str
        Where it was read from (used in messages).
    voltage_basis : str
        Quantity E in the voltage droop law (see `VOLTAGE_BASIS_SCALE`).
    setpoint : {"step", "filtered"}
        ``[droop] setpoint``: where P0, Q0 enter the droop law, after the measurement low-pass
        (``step``, the paper's law) or before it (``filtered``); `droopdesign.names.SETPOINT_FORMS`.
    droop_law : str
        ``[droop] law``: every inverter's outer control (`droopdesign.names.OUTER_LAWS`).
    source_text : str or None
        The text the config was parsed from when it came from a string or standard input
        (no file to re-read for the record's hash); None for a file. Not compared.
    """

    source: str
    system: SystemSpec
    voltage_basis: str
    operating_point: OperatingPointSpec
    buses: tuple[BusSpec, ...]
    lines: tuple[LineSpec, ...]
    inverters: tuple[InverterSpec, ...]
    simulation: SimulationSpec | None = None
    model: ModelSpec = ModelSpec()
    design: DesignSpec | None = None
    sweep: SweepSpec | None = None
    setpoint: str = names.SETPOINT_STEP
    droop_law: str = names.DROOP_LAW
    source_text: str | None = field(default=None, compare=False, repr=False)

    def with_gains(self, kp: Sequence[float], kv: Sequence[float], wf: Sequence[float]) -> Config:
        """The same config with every inverter's gains replaced.

        kp in rad/s per W, kv in V per var (voltage basis), wf in rad/s; one value per inverter.
        """
        n = len(self.inverters)
        gains = [tuple(float(x) for x in g) for g in (kp, kv, wf)]
        if any(len(g) != n for g in gains):
            raise ValueError(f"with_gains needs {n} values per gain")
        invs = tuple(
            replace(inv, kp=gains[0][i], kv=gains[1][i], wf=gains[2][i])
            for i, inv in enumerate(self.inverters)
        )
        return replace(self, inverters=invs)

    @property
    def basis_scale(self) -> float:
        """c in E_basis = c * |V_LL,rms| for this config's voltage basis."""
        return VOLTAGE_BASIS_SCALE[self.voltage_basis]
