"""The ``[design]`` table: design variables, droop specifications, objective, method (SPEC §5).

A gain is either fixed (a number: the droop slope an engineer must deliver) or a band
``[lo, hi]`` to design within; ``per_inverter`` names the gains that may differ between
inverters (the others are shared). With ``inverters[].rating_va`` given, the droop slopes can be
stated as specifications instead of gains: ``frequency_droop_hz`` (the steady-state frequency
deviation at rated power, kp_i = 2π·Δf / S_rated,i) and ``voltage_droop_v`` (the voltage
deviation at rated reactive power, kv_i = ΔV / S_rated,i); both make the inverters share power
by rating (kp_i·S_rated,i equal).

Example::

    [design]
    objective = "max_damping"     # max_damping | max_decay | region | place | pareto
    method = "ipopt"              # ipopt | scipy | optuna | lmi
    kp = 0.0005                   # rad/s per W: fixed (the paper's slope) ...
    kv = 0.0005                   # V per var
    wf = [20.0, 300.0]            # rad/s: ... or a band
    per_inverter = ["wf"]
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from droopdesign import names
from droopdesign.config.performance import PerformanceSpec, parse_performance, parse_response
from droopdesign.config.reader import MAX_MAGNITUDE, TableReader, as_number
from droopdesign.config.scenarios import NetworkNames, ScenarioSpec, parse_scenarios
from droopdesign.errors import ConfigError

DESIGN_OBJECTIVES = names.DESIGN_OBJECTIVES
DESIGN_METHODS = names.DESIGN_METHODS
OPTUNA_SAMPLERS = names.OPTUNA_SAMPLERS
VALIDATION_BACKENDS = names.VALIDATION_BACKENDS
#: The fidelity levels a design can run on.
DESIGN_FIDELITIES = names.LEVEL_NAMES
#: The levels of the LMI method and certificate.
LMI_FIDELITIES = names.levels_where(lmi=True)
#: The validation each level forces (the simulation that sees what the level models beyond
#: the phasor run: EMT for the quasi-static network, EMT with the E-PLLs for the E-PLL level).
FORCED_VALIDATION = {
    n: i.forced_validation for n, i in names.LEVELS.items() if i.forced_validation is not None
}
#: Figures a Pareto front can trade (each maximized or minimized as named in `PARETO_SENSE`).
PARETO_OBJECTIVES = ("min_damping", "decay_rate", "kp", "kv", "wf")
PARETO_SENSE = {"min_damping": 1, "decay_rate": 1, "kp": 1, "kv": 1, "wf": -1}
GAIN_NAMES = names.GAIN_NAMES
GAIN_UNITS = names.GAIN_UNITS
#: The virtual impedance's design variables (at a level with inner loops), with their units.
IMPEDANCE_UNITS = {"rv_ohm": "ohm", "lv_h": "H"}
IMPEDANCE_NAMES = tuple(IMPEDANCE_UNITS)


@dataclass(frozen=True)
class GainSpec:
    """How one gain (kp, kv or wf) enters the design.

    gain_i = ratio_i · u_k, with u the design variable (k = 0 when shared, k = i when per
    inverter) in the units of `key` (the gain's own, or Hz / V for the droop specifications).

    Attributes
    ----------
    gain : {"kp", "kv", "wf"}
    key : str
        The config key that set it (``design.kp``, ``design.frequency_droop_hz``, or
        ``inverters`` when the gain is fixed at the config's per-inverter values).
    lo, hi : tuple of float
        Bounds of u, one entry when shared, n when per inverter; lo == hi when fixed.
    ratio : tuple of float, length n
        gain_i / u_k (1 for gains given directly; 2π/S_rated,i or 1/S_rated,i for specs).
    unit : str
        Unit of u.
    """

    gain: str
    key: str
    lo: tuple[float, ...]
    hi: tuple[float, ...]
    ratio: tuple[float, ...]
    unit: str

    @property
    def fixed(self) -> bool:
        """True when the gain is not a design variable."""
        return all(a == b for a, b in zip(self.lo, self.hi, strict=True))

    @property
    def per_inverter(self) -> bool:
        """True when every inverter has its own variable."""
        return len(self.lo) > 1


@dataclass(frozen=True)
class ImpedanceSpec:
    """A parameter rebuilt per design as a design variable: the virtual impedance Rv or Lv of
    the inverters with inner loops, or a parameter of the outer control (``kpd``, ``kvd`` of
    the transient droop; every inverter).

    Attributes
    ----------
    name : {"rv_ohm", "lv_h"} or a key of `droopdesign.names.OUTER_LAWS`
    lo, hi : tuple of float
        Bounds (ohm or H), one entry when shared, one per inverter with inner loops when per
        inverter (``per_inverter``).
    inverters : tuple of int
        The inverters (indices) with inner loops, the only ones it sets.
    unit : str
    per_inverter : bool
        Every inverter with inner loops has its own variable (`lo`, `hi` one per inverter).
    """

    name: str
    lo: tuple[float, ...]
    hi: tuple[float, ...]
    inverters: tuple[int, ...]
    unit: str
    per_inverter: bool = False

    @property
    def key(self) -> str:
        """The config key that set it."""
        return f"design.{self.name}"


@dataclass(frozen=True)
class DesignSpec:
    """A validated ``[design]`` table.

    Attributes
    ----------
    objective : str
        ``max_damping`` (maximize the minimum damping ratio of the counted modes),
        ``max_decay`` (maximize −max Re λ, 1/s), ``region`` (every counted mode with
        Re λ ≤ −σ_min and ζ ≥ ζ_min, least change from the config's gains), ``place``
        (counted modes nearest to `targets`), ``pareto`` (the front of `pareto`),
        ``max_region`` (the largest scale t of the D-region Re λ ≤ −t·σ, ζ ≥ t·ζ holding every
        counted mode, its shape σ, ζ from `sigma_min`, `zeta_min` or the config's gains) or
        ``response`` (the simulated response, `response_surrogate` first).
    method : str
        Design method (registry name).
    fidelity : str
        Model level the design runs on, one of `DESIGN_FIDELITIES` (default: ``[model]
        fidelity``). At ``dynamic_network_epll`` the E-PLL measurement states are in A: the
        modes they dominate are reported, not optimized (like network modes), and the LMI
        method and certificate are not available.
    seed : int
    min_share : float
        A mode counts when the droop and voltage states carry at least this share of its
        participation; network modes no gain moves (and, at ``dynamic_network_epll``, the
        E-PLL measurement modes) are reported, not optimized.
    gains : tuple of GainSpec
        kp, kv, wf in that order.
    sigma_min : float
        ``region``: required decay rate (1/s); ``max_region``: the region's shape (0: the
        config's gains' decay rate).
    zeta_min : float
        ``region``: required damping ratio; ``max_region``: the shape (0: the config's).
    targets : tuple of complex
        ``place``: target eigenvalues (1/s), upper half-plane (conjugates implied).
    starts : int
        ``ipopt``: number of starts (the config's gains first, then Latin-hypercube points).
    trials : int
        ``optuna``: trials in the study; ``scipy``: population size factor is fixed, this is
        the maximum number of generations.
    sampler : str
        ``optuna``: tpe | cmaes | nsga2 | random (``pareto`` needs nsga2 or random).
    storage : str or None
        ``optuna``: an RDB URL (``sqlite:///x.db``) or a journal file path; None means a
        journal file in the run's output folder.
    pareto : tuple of str
        ``pareto``: the two figures traded (from `PARETO_OBJECTIVES`).
    load_step_rel : float
        Load step (fraction of every load) for the sharing and regulation figures.
    validate : tuple of str
        Simulation backends that validate the design (``phasor`` always; `FORCED_VALIDATION`
        adds ``emt`` for ``quasi_static`` and ``emt_epll`` for ``dynamic_network_epll``).
    robust_load_pct, robust_impedance_pct : float or None
        Polytope of operating points for the LMI certificate (each load ±%, each line
        impedance ±%); None: no certificate (``lmi`` method: 10 % each).
    max_vertices : int
        Largest number of polytope vertices used by the LMI certificate.
    lmi_iterations : int
        ``lmi`` method: outer iterations of the iterative LMI improvement.
    scenarios : tuple of ScenarioSpec
        The operating scenarios besides the nominal system (`droopdesign.config.scenarios`);
        the objective is the worst case over the nominal system and these.
    scenarios_skipped : tuple of str
        Generated scenarios left out, each with the reason (islanding, the nominal system).
    performance : PerformanceSpec or None
        Limits on the validation runs' response (``[design.performance]``).
    response_surrogate : str
        ``response``: the eigenvalue objective solved first (``max_region``, ``max_decay``
        or ``max_damping``).
    response_evaluations : int
        ``response``: the most simulations of the time-domain search.
    impedance : tuple of ImpedanceSpec
        The virtual impedance (``rv_ohm``, ``lv_h``) designed at a level with inner loops
        (empty: every inverter keeps its ``[inverters.control]`` values).
    """

    objective: str
    method: str
    fidelity: str
    seed: int
    min_share: float
    gains: tuple[GainSpec, GainSpec, GainSpec]
    sigma_min: float = 0.0
    zeta_min: float = 0.0
    targets: tuple[complex, ...] = ()
    starts: int = 6
    trials: int = 200
    sampler: str = "tpe"
    storage: str | None = None
    pareto: tuple[str, ...] = ("min_damping", "kp")
    load_step_rel: float = 0.1
    validate: tuple[str, ...] = ("phasor",)
    robust_load_pct: float | None = None
    robust_impedance_pct: float | None = None
    max_vertices: int = 64
    lmi_iterations: int = 8
    scenarios: tuple[ScenarioSpec, ...] = ()
    scenarios_skipped: tuple[str, ...] = ()
    performance: PerformanceSpec | None = None
    response_surrogate: str = "max_region"
    response_evaluations: int = 40
    impedance: tuple[ImpedanceSpec, ...] = ()

    def gain(self, name: str) -> GainSpec:
        """The `GainSpec` of kp, kv or wf."""
        return self.gains[("kp", "kv", "wf").index(name)]

    @property
    def n_variables(self) -> int:
        """Number of free design variables."""
        gains = sum(0 if g.fixed else len(g.lo) for g in self.gains)
        return gains + sum(len(x.lo) for x in self.impedance)


#: Largest accepted count (starts, trials, iterations, vertices).
MAX_COUNT = 10**9


def _integer(r: TableReader, name: str, default: int, lo: int, hi: int = MAX_COUNT) -> int:
    value = r.value(name, default)
    if isinstance(value, bool) or not isinstance(value, int):
        raise r.error(name, f"must be an integer, got {value!r}")
    if value < lo:
        raise r.error(name, f"must be ≥ {lo}, got {value}")
    if value > hi:
        raise r.error(name, f"must be ≤ {hi}, got {value}")
    return value


def _only(r: TableReader, applies: bool, keys: tuple[str, ...], needs: str) -> None:
    """Reject keys that the chosen objective or method would silently ignore."""
    if applies:
        return
    for k in keys:
        if r.contains(k):
            raise r.error(k, f"only used with {needs}")


#: Widest accepted band hi/lo (a wider one is almost surely a typo in an exponent).
MAX_BAND_RATIO = 1e4


def _number_or_band(r: TableReader, name: str) -> tuple[float, float] | None:
    """A positive number (fixed) or a band [lo, hi] with 0 < lo < hi; None when absent."""
    if not r.has(name):
        return None
    value = r.value(name)

    def positive(x: Any, where: str) -> float:
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            raise r.error(name, f"{where} must be a finite number, got {_short_repr(x)}")
        try:
            v = float(x)
        except OverflowError:  # an integer beyond any float
            raise r.error(name, f"{where} must be ≤ {MAX_MAGNITUDE:g}") from None
        if not math.isfinite(v):
            raise r.error(name, f"{where} must be a finite number, got {x!r}")
        if v <= 0:
            raise r.error(name, f"{where} must be > 0, got {_short_repr(x)}")
        return v  # its magnitude is checked after the band's rules (`bounded`)

    def bounded(x: float, where: str) -> float:
        if x > MAX_MAGNITUDE:
            raise r.error(name, f"{where} must be ≤ {MAX_MAGNITUDE:g}, got {x:g}")
        return x

    if isinstance(value, list):
        if len(value) != 2:
            raise r.error(name, f"a band must be [lo, hi] (2 numbers), got {len(value)} entries")
        lo, hi = positive(value[0], "lo"), positive(value[1], "hi")
        if not lo < hi:
            raise r.error(name, f"a band needs lo < hi, got [{lo:g}, {hi:g}]")
        if hi / lo > MAX_BAND_RATIO:
            raise r.error(
                name,
                f"a band wider than hi/lo = {MAX_BAND_RATIO:g} is refused, got [{lo:g}, {hi:g}]",
            )
        return bounded(lo, "lo"), bounded(hi, "hi")
    x = bounded(positive(value, "the value"), "the value")
    return x, x


def _epll_band(
    r: TableReader, g: str, band: tuple[float, float] | None
) -> tuple[float, float] | None:
    """The band of ``wf = "epll"`` (the E-PLL's, `EpllSpec.wf_band`), None for anything else."""
    if g != "wf" or not r.has(g) or r.value(g) != "epll":
        return None
    if band is None:
        raise r.error(g, "'epll' needs an E-PLL ([model] epll or [simulation] epll)")
    return band


def _short_repr(x: Any, limit: int = 80) -> str:
    text = repr(x)
    return text if len(text) <= limit else text[:limit] + "…"


def _level_and_method(
    r: TableReader, objective: str, default_fidelity: str, fidelity_levels: tuple[str, ...]
) -> tuple[str, str]:
    """``method`` and ``fidelity``, and the LMI method's and certificate's levels."""
    method = r.choice("method", DESIGN_METHODS, default="ipopt")
    fallback = default_fidelity if default_fidelity in DESIGN_FIDELITIES else "dynamic_network"
    fidelity = r.choice("fidelity", fidelity_levels, default=fallback)
    if fidelity not in DESIGN_FIDELITIES:
        raise r.error(
            "fidelity",
            f"designs run on {', '.join(DESIGN_FIDELITIES)} (a {fidelity} design is not "
            "available yet)",
        )
    if fidelity not in LMI_FIDELITIES:
        if method == "lmi":
            raise r.error(
                "method",
                f"the LMI method runs on {' or '.join(LMI_FIDELITIES)}, not {fidelity} "
                "(use ipopt, scipy or optuna)",
            )
        if r.contains("robust"):
            raise r.error(
                "robust",
                f"the LMI certificate runs on {' or '.join(LMI_FIDELITIES)}, not {fidelity}",
            )
    return method, fidelity


def _per_inverter(r: TableReader, outer: tuple[str, ...] = ()) -> list[str]:
    per_inv = r.value("per_inverter", [])
    if not isinstance(per_inv, list) or not all(isinstance(x, str) for x in per_inv):
        raise r.error("per_inverter", f"must be an array of gain names, got {per_inv!r}")
    allowed = GAIN_NAMES + IMPEDANCE_NAMES + outer
    for x in per_inv:
        if x not in allowed:
            listed = ", ".join(repr(a) for a in allowed)
            raise r.error("per_inverter", f"unknown gain {x!r} (allowed: {listed})")
    if len(set(per_inv)) != len(per_inv):
        raise r.error("per_inverter", f"lists a gain twice: {per_inv!r}")
    return per_inv


#: The droop specification that may set a gain instead of the gain itself.
_GAIN_SPEC_KEYS = {"kp": "frequency_droop_hz", "kv": "voltage_droop_v"}


def _gain_spec(
    r: TableReader,
    g: str,
    per_inv: list[str],
    inverter_gains: dict[str, tuple[float, ...]],
    ratings_va: tuple[float | None, ...],
    epll_wf_band: tuple[float, float] | None = None,
) -> GainSpec:
    """How gain `g` enters: fixed at the config's values, a number or band (``wf = "epll"``:
    `epll_wf_band`), or by a droop specification shared by rating."""
    n = len(ratings_va)
    direct = _epll_band(r, g, epll_wf_band) or _number_or_band(r, g)
    spec_key = _GAIN_SPEC_KEYS.get(g)
    via = _number_or_band(r, spec_key) if spec_key else None
    if direct is not None and via is not None:
        raise r.error(spec_key, f"give either {g} or {spec_key}, not both")
    if via is not None:
        missing = [i for i, s in enumerate(ratings_va) if s is None]
        if missing:
            raise ConfigError(
                f"inverters[{missing[0]}].rating_va",
                f"required by design.{spec_key} (the droop at rated power needs ratings)",
            )
        if g in per_inv:
            raise r.error("per_inverter", f"{spec_key} shares power by rating: {g} is shared")
        factor = 2 * math.pi if g == "kp" else 1.0
        ratio = tuple(factor / s for s in ratings_va)  # type: ignore[operator]
        unit = "Hz at rated power" if g == "kp" else "V at rated reactive power"
        return GainSpec(g, f"design.{spec_key}", (via[0],), (via[1],), ratio, unit)
    if direct is not None:
        if g in per_inv and direct[0] == direct[1]:
            raise r.error("per_inverter", f"{g} is fixed (design.{g} is a number, not a band)")
        k = n if g in per_inv else 1
        lo, hi = (direct[0],) * k, (direct[1],) * k
        return GainSpec(g, f"design.{g}", lo, hi, (1.0,) * n, GAIN_UNITS[g])
    if g in per_inv:
        raise r.error("per_inverter", f"{g} is listed but design.{g} gives no band")
    vals = inverter_gains[g]
    return GainSpec(g, "inverters", vals, vals, (1.0,) * n, GAIN_UNITS[g])


def _impedance(
    r: TableReader, per_inv: list[str], fidelity: str, inner_loops: tuple[bool, ...]
) -> tuple[ImpedanceSpec, ...]:
    """``rv_ohm`` and ``lv_h``: bands of the virtual impedance of the inverters with inner
    loops, at a level that models them."""
    out = []
    with_loops = tuple(i for i, has in enumerate(inner_loops) if has)
    for name in IMPEDANCE_NAMES:
        band = _number_or_band(r, name)
        if band is None:
            if name in per_inv:
                raise r.error("per_inverter", f"{name} is listed but design.{name} gives no band")
            continue
        if not names.level_info(fidelity).inner_loops:
            levels = ", ".join(names.levels_where(inner_loops=True))
            raise r.error(name, f"the virtual impedance is designed at {levels}, not {fidelity}")
        if not with_loops:
            raise r.error(name, "no inverter has inner loops ([inverters.control])")
        if band[0] == band[1]:
            raise r.error(
                name,
                f"must be a band [lo, hi] (a fixed value is [inverters.control] {name})",
            )
        k = len(with_loops) if name in per_inv else 1
        out.append(
            ImpedanceSpec(
                name,
                (band[0],) * k,
                (band[1],) * k,
                with_loops,
                IMPEDANCE_UNITS[name],
                per_inverter=name in per_inv,
            )
        )
    return tuple(out)


def _outer_bands(
    r: TableReader, per_inv: list[str], outer_keys: Mapping[str, str], n: int
) -> tuple[ImpedanceSpec, ...]:
    """The outer control's parameters (``[droop] law``'s keys, e.g. the transient droop's
    ``kpd``, ``kvd``) as bands [lo, hi] (lo ≥ 0) of every inverter; rebuilt per design as the
    virtual impedance is (`droopdesign.design.nonaffine`)."""
    out = []
    for name, unit in outer_keys.items():
        band = _number_or_band(r, name)
        if band is None:
            if name in per_inv:
                raise r.error("per_inverter", f"{name} is listed but design.{name} gives no band")
            continue
        if band[0] == band[1]:
            raise r.error(name, f"must be a band [lo, hi] (a fixed value is [droop] {name})")
        k = n if name in per_inv else 1
        out.append(
            ImpedanceSpec(
                name, (band[0],) * k, (band[1],) * k, tuple(range(n)), unit, name in per_inv
            )
        )
    return tuple(out)


def _objectives_with(**facts: object) -> str:
    """ "objective = 'a' or 'b'" for the objectives with `facts` (`names.objectives_where`)."""
    return "objective = " + " or ".join(repr(o) for o in names.objectives_where(**facts))


def _region(r: TableReader, objective: str) -> tuple[float, float]:
    info = names.objective_info(objective)
    _only(r, info.region_keys, ("sigma_min", "zeta_min"), _objectives_with(region_keys=True))
    _only(r, info.targets, ("targets",), _objectives_with(targets=True))
    pareto = info.form == names.PARETO_FORM
    _only(r, pareto, ("pareto",), _objectives_with(form=names.PARETO_FORM))
    sigma_min = r.number("sigma_min", default=0.0, ge=0.0)
    zeta_min = r.number("zeta_min", default=0.0, ge=0.0, le=1.0)
    if info.needs_region and not (r.contains("sigma_min") or r.contains("zeta_min")):
        raise r.error("sigma_min", f"objective {objective!r} needs sigma_min and/or zeta_min")
    return sigma_min, zeta_min


def _targets(r: TableReader, objective: str) -> tuple[complex, ...]:
    targets: list[complex] = []
    raw_t = r.value("targets", [])
    if not isinstance(raw_t, list):
        raise r.error("targets", "must be an array of [re, im] pairs (1/s)")
    for k, t in enumerate(raw_t):
        key = f"{r.key('targets')}[{k}]"
        if (
            not isinstance(t, list)
            or len(t) != 2
            or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in t)
        ):
            raise ConfigError(key, f"must be [re, im] (1/s), got {t!r}")
        if any(as_number(x) is None for x in t) or t[0] >= 0:
            raise ConfigError(key, f"must be finite with re < 0 (a stable target), got {t!r}")
        if t[1] < 0:
            raise ConfigError(key, "give the upper half-plane (im ≥ 0)")
        targets.append(complex(float(t[0]), float(t[1])))
    if names.objective_info(objective).targets and not targets:
        raise r.error(
            "targets", f"objective {objective!r} needs target eigenvalues [[re, im], ...]"
        )
    return tuple(targets)


def _search(r: TableReader, objective: str, method: str) -> dict[str, Any]:
    """The methods' search settings: starts, trials, sampler, storage, pareto."""
    out: dict[str, Any] = {
        "starts": _integer(r, "starts", 6, 1),
        "trials": _integer(r, "trials", 200, 1),
    }
    pareto = names.objective_info(objective).form == names.PARETO_FORM
    default_sampler = "nsga2" if pareto else "tpe"
    out["sampler"] = sampler = r.choice("sampler", OPTUNA_SAMPLERS, default=default_sampler)
    out["storage"] = r.string("storage", default=None, max_length=4096)
    raw_p = r.value("pareto", ["min_damping", "kp"])
    if (
        not isinstance(raw_p, list)
        or len(raw_p) != 2
        or not all(isinstance(x, str) and x in PARETO_OBJECTIVES for x in raw_p)
        or raw_p[0] == raw_p[1]
    ):
        raise r.error(
            "pareto", f"must be two different names of {PARETO_OBJECTIVES}, got {raw_p!r}"
        )
    if pareto:
        if method != "optuna":
            raise r.error("method", f"objective {objective!r} needs method = 'optuna'")
        if sampler not in ("nsga2", "random"):
            raise r.error("sampler", f"objective {objective!r} needs sampler 'nsga2' or 'random'")
    out["pareto"] = tuple(raw_p)
    return out


def _validate(r: TableReader, fidelity: str) -> tuple[str, ...]:
    raw_v = r.value("validate", ["phasor"])
    if not isinstance(raw_v, list) or not all(x in VALIDATION_BACKENDS for x in raw_v):
        raise r.error("validate", f"must be an array of {VALIDATION_BACKENDS}, got {raw_v!r}")
    validate = list(dict.fromkeys(["phasor", *raw_v]))
    forced = FORCED_VALIDATION.get(fidelity)
    if forced is not None and forced not in validate:
        # a quasi-static design is always re-checked by EMT, an E-PLL-level design by EMT with
        # the E-PLLs (judged against the E-PLL level's A)
        validate.append(forced)
    return tuple(validate)


def _robust(r: TableReader) -> dict[str, Any]:
    robust = r.table("robust", required=False)
    if robust is None:
        return {"robust_load_pct": None, "robust_impedance_pct": None, "max_vertices": 64}
    out = {
        "robust_load_pct": robust.number("load_pct", default=10.0, ge=0.0, le=90.0),
        "robust_impedance_pct": robust.number("impedance_pct", default=10.0, ge=0.0, le=90.0),
        "max_vertices": _integer(robust, "max_vertices", 64, 1),
    }
    robust.finish()
    return out


#: The objectives a scenario design can take the worst case of.
SCENARIO_OBJECTIVES = names.objectives_where(scenarios=True)


def _scenarios(
    r: TableReader, network: NetworkNames | None, objective: str, method: str
) -> tuple[tuple[ScenarioSpec, ...], tuple[str, ...]]:
    out = parse_scenarios(r, network)
    key = "scenarios" if r.contains("scenarios") else "scenario_set"
    if out[0] and not names.objective_info(objective).scenarios:
        raise r.error(key, f"scenarios need objective {', '.join(SCENARIO_OBJECTIVES)}")
    if out[0] and method == "lmi":
        raise r.error(key, "scenarios are not available with method 'lmi'")
    return out


def parse_design(
    r: TableReader,
    *,
    inverter_gains: dict[str, tuple[float, ...]],
    ratings_va: tuple[float | None, ...],
    default_fidelity: str,
    fidelity_levels: tuple[str, ...],
    network: NetworkNames | None = None,
    epll_wf_band: tuple[float, float] | None = None,
    inner_loops: tuple[bool, ...] = (),
    outer_keys: Mapping[str, str] | None = None,
) -> DesignSpec:
    """Parse a ``[design]`` table.

    Parameters
    ----------
    r : TableReader
        The ``design`` table.
    inverter_gains : dict
        kp, kv, wf of every inverter from the config (the values of gains the table leaves out).
    ratings_va : tuple
        ``inverters[].rating_va`` (None where not given).
    default_fidelity : str
        ``[model] fidelity``.
    fidelity_levels : tuple of str
        The accepted levels.
    network : NetworkNames, optional
        The config's buses, lines and inverters (for ``scenarios`` and ``scenario_set``).
    epll_wf_band : (float, float), optional
        The band of ``wf = "epll"`` (rad/s): the E-PLL's (`EpllSpec.wf_band`).
    inner_loops : tuple of bool
        Per inverter: it has inner loops (for ``rv_ohm`` and ``lv_h``).
    outer_keys : mapping of str to str, optional
        The parameters of the config's outer control (``[droop] law``,
        `droopdesign.names.OUTER_LAWS`): key → unit, each a band like ``rv_ohm``.
    """
    objective = r.choice("objective", DESIGN_OBJECTIVES, default="max_damping")
    method, fidelity = _level_and_method(r, objective, default_fidelity, fidelity_levels)
    seed = _integer(r, "seed", 0, 0, 2**63 - 1)
    min_share = r.number("count_min_share", default=0.1, gt=0.0, le=1.0)
    outer_keys = dict(outer_keys or {})
    per_inv = _per_inverter(r, tuple(outer_keys))
    gains_per_inv = [g for g in per_inv if g in GAIN_NAMES]
    gains = tuple(
        _gain_spec(r, g, gains_per_inv, inverter_gains, ratings_va, epll_wf_band)
        for g in GAIN_NAMES
    )
    impedance = _impedance(r, per_inv, fidelity, inner_loops)
    impedance += _outer_bands(r, per_inv, outer_keys, len(ratings_va))
    sigma_min, zeta_min = _region(r, objective)
    targets = _targets(r, objective)
    search = _search(r, objective, method)
    load_step = r.number("load_step_rel", default=0.1, gt=-0.9, le=2.0)
    validate = _validate(r, fidelity)
    robust = _robust(r)
    lmi_iter = _integer(r, "lmi_iterations", 8, 1)
    scenarios = _scenarios(r, network, objective, method)
    performance = parse_performance(r)
    response = parse_response(r, objective)
    r.finish()
    spec = DesignSpec(
        objective=objective,
        method=method,
        fidelity=fidelity,
        seed=seed,
        min_share=min_share,
        gains=gains,  # type: ignore[arg-type]
        sigma_min=sigma_min,
        zeta_min=zeta_min,
        targets=targets,
        load_step_rel=load_step,
        validate=validate,
        lmi_iterations=lmi_iter,
        scenarios=scenarios[0],
        scenarios_skipped=scenarios[1],
        performance=performance,
        **response,
        **search,
        **robust,
        impedance=impedance,
    )
    if spec.n_variables == 0:
        raise r.error("wf", "no design variable: give at least one gain as a band [lo, hi]")
    return spec
