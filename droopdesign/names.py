"""The one place for the names the tool is driven by: fidelity levels, simulation backends,
solvers and measurements, design methods and objectives, and the gains.

Everything here is plain data, importable by every layer (the config layer validates against
it; the model's level registry, `droopdesign.model.levels`, implements each `LevelInfo`). A
level's facts (what it models, which methods and modes it supports) are declared once, in
`LEVELS`; code asks them (``level_info(name).lmi``) instead of comparing level names.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType

#: The droop gains, in the order of every (…, 3) gain array: kp (rad/s per W), kv (V per var),
#: wf (rad/s).
GAIN_NAMES = ("kp", "kv", "wf")
GAIN_UNITS = MappingProxyType({"kp": "rad/s per W", "kv": "V per var", "wf": "rad/s"})

#: Power measurement models: the first-order low-pass of corner wf (the paper's A) and the
#: enhanced PLLs of the paper's simulation (eqs. 25–28) followed by that low-pass.
LOWPASS = "lowpass"
EPLL = "epll"
MEASUREMENTS = (LOWPASS, EPLL)


@dataclass(frozen=True)
class MeasurementInfo:
    """What a power measurement model is.

    Attributes
    ----------
    name : str
    epll : bool
        It runs the E-PLL chains (``[model] epll``, a scenario's ``epll``): their gains and
        states enter the model, its eigenvalues and its runs.
    title : str
    """

    name: str
    epll: bool
    title: str


#: Every measurement model's facts.
MEASUREMENT_INFO = MappingProxyType(
    {
        LOWPASS: MeasurementInfo(LOWPASS, False, "the first-order low-pass"),
        EPLL: MeasurementInfo(EPLL, True, "the E-PLLs"),
    }
)


def measures_with_epll(measurement: str) -> bool:
    """`MeasurementInfo.epll` of `measurement` (KeyError for an unknown one)."""
    return MEASUREMENT_INFO[measurement].epll


#: The E-PLL chains (``epll.chain``): two single-phase E-PLLs per inverter on the phase-a
#: voltage and current (the paper's eqs. 25–28; their estimates ripple at 2ω), or two
#: three-phase E-PLLs on the abc voltages and currents (the three phases' updates combined as
#: ``epll.combine`` says, one set of states: no double-frequency ripple, its averaged model is
#: exact).
EPLL_SINGLE_PHASE = "single_phase"
EPLL_THREE_PHASE = "three_phase"
EPLL_CHAINS = (EPLL_SINGLE_PHASE, EPLL_THREE_PHASE)
#: What each E-PLL reads (``epll.input``), voltage and current alike: the phase quantities
#: (v_a, i_a) or the line-to-line differences (v_a − v_b, i_a − i_b: √3 larger, 30° ahead).
EPLL_PHASE_INPUT = "phase"
EPLL_LINE_TO_LINE_INPUT = "line_to_line"
EPLL_INPUTS = (EPLL_PHASE_INPUT, EPLL_LINE_TO_LINE_INPUT)
#: How the E-PLL gains are normalized (``epll.normalization``): ``a0``, the voltage E-PLL by A0
#: and the current E-PLL by its input's operating-point peak (the paper's A0 names a voltage
#: only); ``operating_point``, both by their input's operating-point peak (both loops at the
#: designed ωn, ξ there; A0 unused).
EPLL_A0_NORMALIZATION = "a0"
EPLL_OP_NORMALIZATION = "operating_point"
EPLL_NORMALIZATIONS = (EPLL_A0_NORMALIZATION, EPLL_OP_NORMALIZATION)
#: What filters the E-PLLs' P and Q (``epll.filter``): the first-order low-pass of corner wf in
#: series (``lowpass``), or nothing (``epll``: the E-PLL is the filter; wf then sets both
#: E-PLLs' amplitude-loop gain k1 = wf/√2, so their amplitude trackers lag with corner wf, and
#: the droop law reads the E-PLLs' P and Q directly).
EPLL_FILTERS = (LOWPASS, EPLL)
#: How the three-phase chain combines its three phases' updates (``epll.combine``): their mean
#: (``average``) or their sum (``sum``, three times the mean: every loop gain in effect ×3).
EPLL_AVERAGE = "average"
EPLL_SUM = "sum"
EPLL_COMBINATIONS = (EPLL_AVERAGE, EPLL_SUM)
#: The phase/frequency loop's natural frequency (``epll.phase_loop``): its own key
#: (``own``: ωn = ``wn_rad_s``), or, with ``filter = "epll"``, tied to the filter corner
#: (``wf``: ωn = wf, ξ and the normalization kept).
EPLL_OWN_PHASE_LOOP = "own"
EPLL_WF_PHASE_LOOP = "wf"
EPLL_PHASE_LOOPS = (EPLL_OWN_PHASE_LOOP, EPLL_WF_PHASE_LOOP)

#: Operating-point modes (``[operating_point] mode``): the dispatched P, Q are the equilibrium
#: whatever the gains (``dispatch``), or the droop power flow solves it, moving with kp, kv and
#: the loads (``droop``).
DISPATCH = "dispatch"
DROOP = "droop"


@dataclass(frozen=True)
class ModeInfo:
    """What an operating-point mode means for the analysis.

    Attributes
    ----------
    name : str
    fixed_equilibrium : bool
        The equilibrium does not move with the gains: A is affine in them at one equilibrium,
        batches share it; otherwise every design solves its own.
    """

    name: str
    fixed_equilibrium: bool


#: Every operating-point mode's facts.
MODES = MappingProxyType({DISPATCH: ModeInfo(DISPATCH, True), DROOP: ModeInfo(DROOP, False)})
OPERATING_POINT_MODES = tuple(MODES)


def fixed_equilibrium(mode: str) -> bool:
    """`ModeInfo.fixed_equilibrium` of `mode` (KeyError for an unknown one)."""
    return MODES[mode].fixed_equilibrium


@dataclass(frozen=True)
class EventKind:
    """What one kind of scenario event (``[[simulation.events]]``) does.

    Attributes
    ----------
    name : str
        Its key in the event table.
    target : str
        What it names: ``inverter``, ``bus`` or ``line``.
    set_point : str or None
        The set-point it steps (``p`` the inverter's P0, ``q`` its Q0), or None.
    relative : bool
        A set-point step given relative to the set-point's magnitude (else in W or var).
    network : bool
        It changes the network (a load scaled, a line tripped): a new network segment.
    """

    name: str
    target: str
    set_point: str | None = None
    relative: bool = False
    network: bool = False


#: Every event kind's facts, in the order the event table lists them.
EVENT_KINDS = MappingProxyType(
    {
        "p_step_rel": EventKind("p_step_rel", "inverter", "p", relative=True),
        "q_step_rel": EventKind("q_step_rel", "inverter", "q", relative=True),
        "p_step_w": EventKind("p_step_w", "inverter", "p"),
        "q_step_var": EventKind("q_step_var", "inverter", "q"),
        "load_scale": EventKind("load_scale", "bus", network=True),
        "trip": EventKind("trip", "line", network=True),
    }
)


def event_kind(name: str) -> EventKind:
    """The `EventKind` of `name` (KeyError for an unknown one)."""
    return EVENT_KINDS[name]


#: Where the droop law's set-points P0, Q0 enter (``[droop] setpoint``): ``step``, after the
#: measurement low-pass (the paper's law ω = ω0 − kp·(P_m − P0), |E| = E0 − kv·(Q_m − Q0): a
#: set-point step moves ω and |E| at once, by kp·ΔP0 and kv·ΔQ0), or ``filtered``, before it
#: (the low-pass filters P − P0 and Q − Q0: the set-point step reaches ω and |E| with the
#: measurement's lag). The two share every A (between set-point changes the laws are the same).
SETPOINT_STEP = "step"
SETPOINT_FILTERED = "filtered"
SETPOINT_FORMS = (SETPOINT_STEP, SETPOINT_FILTERED)
#: Whether each form adds the set-points after the low-pass (code asks this, not the name).
SETPOINT_AFTER_FILTER = MappingProxyType({SETPOINT_STEP: True, SETPOINT_FILTERED: False})

#: ``[droop] law``: the outer control of every inverter, by its registered name (the component
#: `droopdesign.model.components.registry.COMPONENTS["outer"]`), with the per-inverter
#: parameters it reads from the config: key → unit (each a number ≥ 0, default 0, given in
#: ``[droop]`` for every inverter or in an ``[[inverters]]`` entry).
DROOP_LAW = "droop"
OUTER_LAWS: MappingProxyType[str, MappingProxyType[str, str]] = MappingProxyType(
    {
        DROOP_LAW: MappingProxyType({}),
        "transient_droop": MappingProxyType({"kpd": "rad/W", "kvd": "V·s/var"}),
    }
)

#: Level names (the ``[model] fidelity`` values).
QUASI_STATIC = "quasi_static"
DYNAMIC_NETWORK = "dynamic_network"
DYNAMIC_NETWORK_EPLL = "dynamic_network_epll"
INVERTER_DYNAMICS = "inverter_dynamics"


@dataclass(frozen=True)
class LevelInfo:
    """What one fidelity level models and supports (its implementation:
    `droopdesign.model.levels`).

    Attributes
    ----------
    name : str
        The ``[model] fidelity`` value.
    title : str
        How a sentence names it ("the dynamic network").
    network_dynamics : bool
        Branch currents (and node voltages) are states; the quasi-static level's network is
        algebraic.
    measurement : str
        The power measurement it models (`MEASUREMENTS`); a phasor simulation at this level
        measures with it.
    forced_validation : str or None
        The validation a design at this level always runs (what the level does not model is
        seen there): EMT for the quasi-static network, EMT with the E-PLLs for the E-PLL level.
    lmi : bool
        The LMI method and certificate run on it.
    droop_batch : bool
        Its batched evaluator (sweeps) handles ``droop`` operating-point mode.
    inner_loops : bool
        It models the inverters' LC filters and inner voltage and current loops (where the
        config gives them, ``[inverters.filter]`` / ``[inverters.control]``).
    """

    name: str
    title: str
    network_dynamics: bool
    measurement: str = LOWPASS
    forced_validation: str | None = None
    lmi: bool = True
    droop_batch: bool = True
    inner_loops: bool = False

    @property
    def epll(self) -> bool:
        """It measures with the E-PLLs (`MeasurementInfo.epll`)."""
        return MEASUREMENT_INFO[self.measurement].epll


#: Every level, from the lowest fidelity up (the order analyses and reports list them in).
LEVELS = MappingProxyType(
    {
        QUASI_STATIC: LevelInfo(
            QUASI_STATIC,
            "the quasi-static model",
            network_dynamics=False,
            forced_validation="emt",
        ),
        DYNAMIC_NETWORK: LevelInfo(DYNAMIC_NETWORK, "the dynamic network", network_dynamics=True),
        DYNAMIC_NETWORK_EPLL: LevelInfo(
            DYNAMIC_NETWORK_EPLL,
            f"the {DYNAMIC_NETWORK_EPLL} level",
            network_dynamics=True,
            measurement=EPLL,
            forced_validation="emt_epll",
            lmi=False,
            droop_batch=False,
        ),
        INVERTER_DYNAMICS: LevelInfo(
            INVERTER_DYNAMICS,
            "the inverter with its inner loops and LC filter",
            network_dynamics=True,
            lmi=False,
            droop_batch=False,
            inner_loops=True,
        ),
    }
)
LEVEL_NAMES = tuple(LEVELS)
#: The paper's level: always computed, the reference the trust verdict compares against.
PAPER_LEVEL = QUASI_STATIC
#: The level `analyze` compares the paper's with when ``[model] fidelity`` is the paper's.
DEFAULT_DYNAMIC_LEVEL = DYNAMIC_NETWORK


def level_info(name: str) -> LevelInfo:
    """The `LevelInfo` of level `name`.

    Raises
    ------
    KeyError
        `name` is not a level (the config layer rejects such a name before it gets here).
    """
    try:
        return LEVELS[name]
    except KeyError:
        raise KeyError(f"unknown fidelity level {name!r}; the levels are {LEVEL_NAMES}") from None


def levels_where(**facts: object) -> tuple[str, ...]:
    """The level names whose `LevelInfo` has every given fact, e.g. ``levels_where(lmi=True)``."""
    return tuple(
        name
        for name, info in LEVELS.items()
        if all(getattr(info, k) == v for k, v in facts.items())
    )


def judged_level(network_dynamics: bool, measurement: str) -> str:
    """The level a simulation is judged on: the lowest level with this network treatment
    (an EMT run has network dynamics) that models `measurement`, else the lowest with this
    network treatment (the quasi-static level models only the low-pass)."""
    same_net = levels_where(network_dynamics=network_dynamics)
    exact = [n for n in same_net if LEVELS[n].measurement == measurement]
    return (exact or list(same_net))[0]


#: Simulation backends, solvers and the design validations.
PHASOR = "phasor"
EMT = "emt"
SIMULATION_BACKENDS = (PHASOR, EMT)
CVODES = "cvodes"
SCIPY = "scipy"
SIMULATION_SOLVERS = (CVODES, SCIPY)
#: A design validation: a backend, EMT measuring with the E-PLLs being its own.
VALIDATION_BACKENDS = (PHASOR, EMT, "emt_epll")

#: Design methods, objectives and samplers.
DESIGN_METHODS = ("ipopt", "scipy", "optuna", "lmi")
DESIGN_OBJECTIVES = (
    "max_damping",
    "max_decay",
    "region",
    "place",
    "pareto",
    "response",
    "max_region",
)
#: How an objective is posed for a method (`ObjectiveInfo.form`): the max-min of smooth slots
#: (an epigraph), the nearest design under slot constraints, one smooth scalar, two figures
#: (a Pareto front), a time-domain search after an eigenvalue surrogate.
MAXMIN_FORM, CONSTRAINED_FORM, SCALAR_FORM, PARETO_FORM, TIME_DOMAIN_FORM = (
    "maxmin",
    "constrained",
    "scalar",
    "pareto",
    "time_domain",
)


@dataclass(frozen=True)
class ObjectiveInfo:
    """What one design objective is and which ``[design]`` keys it reads (its behaviour:
    `droopdesign.design.objectives`; code asks these facts instead of comparing names).

    Attributes
    ----------
    name : str
        The ``[design] objective`` value.
    form : str
        How it is posed (`MAXMIN_FORM`, …).
    region_keys : bool
        It reads ``sigma_min`` / ``zeta_min``.
    needs_region : bool
        It needs at least one of them.
    targets : bool
        It reads (and needs) ``targets``.
    scenarios : bool
        It takes the worst case over ``[[design.scenarios]]``.
    surrogate : bool
        A ``response`` design may start from it.
    slp : bool
        The SLP polish of a stalled IPOPT run applies (a max-min over damping or decay).
    lmi : bool
        The LMI method maximizes it.
    nominal_only : bool
        Over cases, only the nominal system enters.
    """

    name: str
    form: str
    region_keys: bool = False
    needs_region: bool = False
    targets: bool = False
    scenarios: bool = False
    surrogate: bool = False
    slp: bool = False
    lmi: bool = False
    nominal_only: bool = False


#: Every design objective's facts.
OBJECTIVES = MappingProxyType(
    {
        "max_damping": ObjectiveInfo(
            "max_damping", MAXMIN_FORM, scenarios=True, surrogate=True, slp=True
        ),
        "max_decay": ObjectiveInfo(
            "max_decay", MAXMIN_FORM, scenarios=True, surrogate=True, slp=True, lmi=True
        ),
        "region": ObjectiveInfo(
            "region", CONSTRAINED_FORM, region_keys=True, needs_region=True, scenarios=True
        ),
        "place": ObjectiveInfo("place", SCALAR_FORM, targets=True, nominal_only=True),
        "pareto": ObjectiveInfo("pareto", PARETO_FORM),
        "response": ObjectiveInfo("response", TIME_DOMAIN_FORM),
        "max_region": ObjectiveInfo(
            "max_region", MAXMIN_FORM, region_keys=True, scenarios=True, surrogate=True
        ),
    }
)
if tuple(OBJECTIVES) != DESIGN_OBJECTIVES:  # pragma: no cover - a registration mistake
    raise ImportError(f"objective facts {tuple(OBJECTIVES)} differ from {DESIGN_OBJECTIVES}")


def objective_info(name: str) -> ObjectiveInfo:
    """The `ObjectiveInfo` of objective `name` (KeyError for an unknown one; the config layer
    rejects such a name before it gets here)."""
    return OBJECTIVES[name]


def objectives_where(**facts: object) -> tuple[str, ...]:
    """The objective names whose `ObjectiveInfo` has every given fact."""
    return tuple(
        name
        for name, info in OBJECTIVES.items()
        if all(getattr(info, k) == v for k, v in facts.items())
    )


#: The max-min objectives (an epigraph over the slots of `DesignProblem.slots`).
MAXMIN_OBJECTIVES = objectives_where(form=MAXMIN_FORM)
#: The eigenvalue objectives a ``response`` design may start from (its surrogate).
RESPONSE_SURROGATES = objectives_where(surrogate=True)
OPTUNA_SAMPLERS = ("tpe", "cmaes", "nsga2", "random")

#: The figures a command writes (``--figures``): the ones its user looks at first (``main``),
#: every one (``all``), none; and their units (``--figure-units``): per unit on each unit's
#: rating, or SI.
FIGURE_SETS = ("main", "all", "none")
FIGURE_UNITS = ("pu", "si")
