"""Compositions: a network treatment and, per inverter, one component per slot, assembled into
one model (its right-hand side for numpy and for casadi from the same code, its equilibrium
state, state names, structural vector and the outputs of a run).

A `Composition` names the network treatment (``algebraic`` or ``dynamic``, the registry
`droopdesign.model.components.registry.NETWORKS`) and each inverter's `Slots`. `compose`
builds it for a config: the inverters of a slot with the same component form a group whose
equations run vectorized over them; the network's equilibrium is solved (behind the inner
controls' series impedances); each component takes its parameters and states there.

State vector (`ComposedModel.x0`): the outer controls' states (per inverter in config order
for one group: [Δω, e_d, e_q] with the low-pass), then the network's, then the measurements',
the inner controls' and the filters' (each group's block in its component's layout, the groups
of a slot by their first inverter). A signal (`droopdesign.model.components.base`) is
evaluated when first asked for, so a component's equations are written once and the order of
evaluation follows from them; an algebraic loop is refused.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from functools import cached_property
from types import MappingProxyType
from typing import Any

import numpy as np

from droopdesign._arrays import frozen
from droopdesign.errors import ConfigError
from droopdesign.model.components import base
from droopdesign.model.components.base import (
    NUMPY,
    SLOTS,
    ArrayModule,
    Component,
    Context,
    Equilibrium,
    State,
    casadi_module,
    numpy_columns,
)
from droopdesign.model.components.registry import (
    COMPONENTS,
    NETWORK_FACTS,
    component_class,
    network_treatment,
)
from droopdesign.model.operating_point import OperatingPoint

#: The signals the network treatment gives (from every inverter's source voltage, and the
#: currents of the current-source units where it has no dynamics).
NETWORK_SIGNALS = (base.IO_D, base.IO_Q, base.VM_D, base.VM_Q, base.VN_D, base.VN_Q)
#: The network's signals that are its states alone at the inverters where an R-L branch carries
#: the current (`ComposedModel.state_currents`): asked for there, they need no source voltage.
STATE_CURRENTS = (base.IO_D, base.IO_Q)
#: The order of the state vector: the outer controls, the network, then the other slots.
LAYOUT = ("outer", "network", "measurement", "inner", "filter")


@dataclass(frozen=True)
class Slots:
    """The components of one inverter, by registry name (`COMPONENTS`)."""

    outer: str = "droop"
    measurement: str = "lowpass"
    inner: str = "ideal"
    filter: str = "none"

    def name(self, slot: str) -> str:
        """The component in `slot`."""
        return getattr(self, slot)


@dataclass(frozen=True)
class Composition:
    """A network treatment and the `Slots` of every inverter (config order).

    `options`: what the components read besides the config (``epll``: an `EpllSpec` other than
    the config's, e.g. a scenario's; ``epll_harmonics``; ``epll_current_peak_a`` and
    ``epll_voltage_peak_v``: the E-PLL normalization of a run's initial equilibrium;
    ``source_voltage_output``: a run reports every inverter's source voltage, `report`).
    """

    network: str
    inverters: tuple[Slots, ...]
    options: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))

    def __post_init__(self) -> None:
        known = {"source_voltage_output"}.union(
            *(c.reads_options for slot in COMPONENTS.values() for c in slot.values())
        )
        unknown = sorted(set(self.options) - known)
        if unknown:
            raise ValueError(f"unknown composition options {unknown}; known: {sorted(known)}")
        object.__setattr__(self, "options", MappingProxyType(dict(self.options)))
        object.__setattr__(self, "inverters", tuple(self.inverters))

    @classmethod
    def uniform(cls, network: str, n: int, slots: Slots, **options: Any) -> Composition:
        """Every one of `n` inverters with the same `slots`."""
        return cls(network, (slots,) * n, MappingProxyType(options))


@dataclass(frozen=True)
class Group:
    """The inverters of one slot with the same component, and their block of states.

    `sel` is `idx`, or None where the group is every inverter in order (no gathering)."""

    slot: str
    idx: np.ndarray
    component: Component
    offset: int
    size: int
    sel: np.ndarray | None = None


def check(composition: Composition, inverter_names: Sequence[str]) -> None:
    """Refuse a composition whose components lack a signal or a fact they need, or do not
    fit the inverter's other components (`Component.misfit`).

    Raises
    ------
    ConfigError
        Naming the slot, the component, the inverter and what is missing.
    """
    net_facts = set(NETWORK_FACTS[_treatment_name(composition.network)])
    outer = [component_class("outer", s.outer) for s in composition.inverters]
    if not any(cls.forms_grid for cls in outer):
        raise ConfigError(
            "model.components.outer",
            f"no inverter's outer control forms the grid ({', '.join(sorted({c.name for c in outer}))}"
            "): an island needs at least one grid-forming unit",
        )
    for inv, slots in zip(inverter_names, composition.inverters, strict=True):
        classes = _classes(slots)
        given = set(NETWORK_SIGNALS).union(*(c.provides for c in classes.values()))
        facts = net_facts.union(*(c.facts for c in classes.values()))
        for slot, cls in classes.items():
            missing = [x for x in cls.requires if x not in given]
            missing += [x for x in cls.needs if x not in facts]
            why = cls.misfit(classes)
            if why is not None:
                raise ConfigError(
                    f"model.components.{slot}", f"{cls.name!r} on inverter {inv!r} {why}"
                )
            if missing:
                raise ConfigError(
                    f"model.components.{slot}",
                    f"{cls.name!r} on inverter {inv!r} needs {', '.join(missing)}, which no "
                    f"component of that inverter nor the {composition.network} network gives",
                )
        if not {base.VS_D, base.VS_Q} <= given:  # pragma: no cover - every filter gives it
            raise ConfigError("model.components.filter", f"inverter {inv!r} has no source")


def _treatment_name(name: str) -> str:
    network_treatment(name)  # raises for an unknown name
    return name


def _classes(slots: Slots) -> dict[str, type[Component]]:
    """slot → the registered component class of an inverter's `slots`."""
    return {s: component_class(s, slots.name(s)) for s in SLOTS}


def _slot_groups(composition: Composition) -> list[tuple[str, str, np.ndarray]]:
    """(slot, component name, inverters) of every group, slot by slot."""
    out = []
    classes = [_classes(s) for s in composition.inverters]
    for slot in SLOTS:
        keys: dict[tuple, list[int]] = {}
        for k, cls_k in enumerate(classes):
            cls = cls_k[slot]
            keys.setdefault((cls.name, cls.variant(cls_k)), []).append(k)
        out += [(slot, key[0], np.array(idx, int)) for key, idx in keys.items()]
    return out


def compose(
    composition: Composition, config: Any, system: Any, op: OperatingPoint | None = None
) -> ComposedModel:
    """The model of `composition` for `config` / `system` at its own equilibrium (module
    docstring); `op`: the quasi-static operating point when already solved.

    Raises
    ------
    ConfigError
        A composition that does not fit together (`check`), a component the config does not
        give (e.g. PI loops without ``[inverters.control]``), a network the treatment cannot
        model.
    """
    names = system.network.inverter_names
    if len(composition.inverters) != len(names):
        raise ValueError(f"{len(composition.inverters)} inverters' slots for {len(names)}")
    check(composition, names)
    opts = composition.options
    made = [
        (
            slot,
            idx,
            component_class(slot, name).from_config(
                config, idx, [_classes(composition.inverters[k]) for k in idx], opts
            ),
        )
        for slot, name, idx in _slot_groups(composition)
    ]
    at_source = np.zeros(len(names), bool)
    current = np.zeros(len(names), bool)
    zv = None
    for _slot, idx, comp in made:
        at_source[idx] |= comp.measured_at_source
        current[idx] |= comp.current_source
        z = comp.series_impedance(config, idx)
        if z is not None:
            zv = np.zeros(len(names), complex) if zv is None else zv
            zv[idx] = z
    treat, sys_w, eq, net_x0 = network_treatment(composition.network).build(
        config, system, at_source, zv, op, current_rows=current
    )
    eq = replace(eq, network_facts=tuple(treat.facts))
    made = [(slot, idx, comp.bind(eq)) for slot, idx, comp in made]
    params, units = _parameters(config, made, eq, len(names))
    return _assemble(composition, treat, sys_w, eq, net_x0, made, params, units, names)


def _parameters(
    config: Any, made: list, eq: Equilibrium, n: int
) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """Every parameter's values over the n inverters (0 where an inverter has none), and its
    unit; a parameter named by two components is one (the same values, the same unit)."""
    values: dict[str, np.ndarray] = {}
    units: dict[str, str] = {}
    for _slot, idx, comp in made:
        specs = {p.name: p for p in comp.params}
        for name, val in comp.parameters(config, idx, eq).items():
            unit = specs[name].unit
            if units.setdefault(name, unit) != unit:
                raise ValueError(f"parameter {name!r} in {units[name]} and in {unit}")
            arr = values.setdefault(name, np.full(n, np.nan))
            val = np.broadcast_to(np.asarray(val, float), idx.shape)
            known = ~np.isnan(arr[idx])
            if np.any(known & (arr[idx] != val)):
                raise ValueError(f"parameter {name!r} has two values at one inverter")
            arr[idx] = val
    return {k: frozen(np.nan_to_num(v, nan=0.0)) for k, v in values.items()}, units


def _assemble(
    composition: Composition,
    treat: Any,
    sys_w: Any,
    eq: Equilibrium,
    net_x0: np.ndarray,
    made: list,
    params: dict[str, np.ndarray],
    units: dict[str, str],
    names: Sequence[str],
) -> ComposedModel:
    """The `ComposedModel`: the groups laid out in `LAYOUT` order, x0 and the state names."""
    groups, blocks, states, off = [], [], [], 0
    for slot in LAYOUT:
        if slot == "network":
            net_offset = off
            blocks.append(np.asarray(net_x0, float))
            states += treat.block_states()
            off += treat.n_states
            continue
        for _, idx, comp in sorted((m for m in made if m[0] == slot), key=lambda m: m[1][0]):
            size = comp.block_size(idx.size)
            sub = {k: v[idx] for k, v in params.items()}
            blocks.append(comp.pack_values(comp.initial(idx, eq, sub)))
            states += comp.block_states([names[int(k)] for k in idx])
            full = idx.size == len(names) and bool(np.all(idx == np.arange(idx.size)))
            sel = None if full else frozen(idx)
            groups.append(Group(slot, frozen(idx), comp, off, size, sel))
            off += size
    return ComposedModel(
        composition=composition,
        network=treat,
        groups=tuple(groups),
        net_offset=net_offset,
        system=sys_w,
        op=eq.op,
        eq=eq,
        omega=eq.omega,
        params=MappingProxyType(params),
        units=MappingProxyType(units),
        x0=frozen(np.concatenate(blocks)),
        state_names=tuple(nm for nm, _ in states),
        states=tuple(s for _, s in states),
    )


@dataclass(frozen=True)
class ComposedModel:
    """A composition built for one config at its equilibrium (module docstring).

    Attributes
    ----------
    network : AlgebraicNetwork or DynamicRLNetwork
        The network treatment with its operators.
    groups : tuple of Group
    net_offset : int
        Where the network's states start.
    system : DroopSystem
        The system the equilibrium was solved on (its network at ω* for the dynamic one).
    op : OperatingPoint
    eq : Equilibrium
    omega : float
        ω* (rad/s), the frame's frequency.
    params : mapping
        Every parameter by name, shape (n,) (`param_names` order in the casadi vector).
    units : mapping
        Their units.
    x0 : ndarray, shape (m,)
    state_names : tuple of str
    states : tuple of State
    """

    composition: Composition
    network: Any
    groups: tuple[Group, ...]
    net_offset: int
    system: Any
    op: OperatingPoint
    eq: Equilibrium
    omega: float
    params: Mapping[str, np.ndarray]
    units: Mapping[str, str]
    x0: np.ndarray
    state_names: tuple[str, ...]
    states: tuple[State, ...]

    @cached_property
    def n(self) -> int:
        """The number of inverters."""
        return len(self.composition.inverters)

    @property
    def param_names(self) -> tuple[str, ...]:
        """The parameters in the order of the casadi parameter vector."""
        return tuple(self.params)

    def with_network(self, network: Any) -> ComposedModel:
        """The model on another segment's network treatment (same state layout)."""
        return replace(self, network=network)

    def with_params(self, **values: np.ndarray) -> ComposedModel:
        """The model with some parameters replaced (e.g. a segment's set-points p0, q0)."""
        new = dict(self.params)
        for k, v in values.items():
            if k not in new:
                raise KeyError(f"no parameter {k!r}; the parameters are {self.param_names}")
            new[k] = frozen(np.broadcast_to(np.asarray(v, float), (self.n,)))
        return replace(self, params=MappingProxyType(new))

    def param_vector(self) -> np.ndarray:
        """The casadi parameter vector p (`param_names` order, n entries each)."""
        return np.concatenate([np.asarray(self.params[k], float) for k in self.param_names])

    def rhs(self, x: np.ndarray) -> np.ndarray:
        """dx/dt (numpy) of the nonlinear model whose Jacobian at `x0` is A (the
        precomputed `_Plan` where every group spans every inverter)."""
        plan = self._plan
        if plan is not None:
            return plan.rhs(np.asarray(x))
        return _Evaluation(self, NUMPY, np.asarray(x), self.params).rates()

    @cached_property
    def _plan(self) -> _Plan | None:
        """The numpy evaluation order of a composition whose every group spans all inverters
        in order (None otherwise: the general `_Evaluation`)."""
        if any(g.sel is not None for g in self.groups) or self.network.current_rows is not None:
            return None
        ev = _Evaluation(self, NUMPY, np.asarray(self.x0), self.params)
        ev.order = []
        ev.rates()
        if -2 in ev.order:  # the network's currents from its states alone: the general path
            return None
        return _Plan(self, tuple(ev.order))

    def casadi_rhs(self, sym: Any, params: Mapping[str, Any] | None = None) -> tuple:
        """(x, p, dx/dt) as casadi `sym` (``casadi.SX`` or ``casadi.MX``); p the vector of
        `param_vector`, or, with `params` (name → symbol of shape (n, 1)), their vertcat."""
        xp = casadi_module(sym)
        x = sym.sym("x", self.x0.size)
        if params is None:
            p = sym.sym("p", self.n * len(self.params))
            params = {k: p[j * self.n : (j + 1) * self.n] for j, k in enumerate(self.params)}
        else:
            p = xp.cat([params[k] for k in self.param_names])
        return x, p, _Evaluation(self, xp, x, params).rates()

    def signals(self, states: np.ndarray, wanted: Sequence[str]) -> dict[str, np.ndarray]:
        """The signals `wanted` (each (n, N)) along state rows `states` (N, m)."""
        ev = _Evaluation(self, numpy_columns(), np.asarray(states, float).T, self.params)
        return {w: ev.signal(w) for w in wanted}

    @cached_property
    def providers(self) -> dict[str, list[int]]:
        """Signal → the groups that give it."""
        out: dict[str, list[int]] = {}
        for j, g in enumerate(self.groups):
            for name in g.component.provides:
                out.setdefault(name, []).append(j)
        return out

    @cached_property
    def _wiring(self) -> dict[tuple[str, int | None], tuple[tuple[int, ...], bool]]:
        return {}

    def wiring(self, name: str, consumer: int | None) -> tuple[tuple[int, ...], bool]:
        """(the groups that give `name` at the inverters of group `consumer` (None: all),
        whether that is one group on exactly those inverters).

        Raises
        ------
        KeyError
            No group gives it there (`check` refuses such a composition).
        """
        key = (name, consumer)
        if key not in self._wiring:
            want = (
                set(range(self.n)) if consumer is None else set(self.groups[consumer].idx.tolist())
            )
            found = tuple(
                j for j in self.providers.get(name, ()) if want & set(self.groups[j].idx.tolist())
            )
            if not found or want - set().union(*(self.groups[j].idx.tolist() for j in found)):
                raise KeyError(f"no component gives the signal {name!r} at every inverter")
            exact = len(found) == 1 and set(self.groups[found[0]].idx.tolist()) == want
            self._wiring[key] = (found, exact)
        return self._wiring[key]

    def state_currents(self, j: int) -> bool:
        """Group `j` reads i_o from the network's states alone: the network has the current of
        each of its inverters as a state (`state_current_rows`), so a component whose source
        voltage depends on i_o (a current loop) forms no algebraic loop."""
        if j not in self._state_currents:
            rows = np.asarray(self.network.state_current_rows, bool)
            self._state_currents[j] = bool(rows[self.groups[j].idx].all())
        return self._state_currents[j]

    @cached_property
    def _state_currents(self) -> dict[int, bool]:
        return {}

    @cached_property
    def numpy_group_params(self) -> tuple[dict[str, np.ndarray], ...]:
        """Every group's parameters at its inverters (numpy, `params`)."""
        return tuple(
            {p.name: NUMPY.gather(self.params[p.name], g.sel, self.n) for p in g.component.params}
            for g in self.groups
        )

    @property
    def jumps(self) -> bool:
        """Some component's states may jump when its parameters change (`Component.jump`)."""
        return any(type(g.component).jump is not Component.jump for g in self.groups)

    def parameter_jump(self, x: np.ndarray, before: ComposedModel) -> np.ndarray | None:
        """The state just after the switching from `before`'s parameters to this model's
        (`Component.jump` of every group), or None where no component's states jump."""
        out, jumped = np.array(x, float), False
        pairs = zip(before.numpy_group_params, self.numpy_group_params, strict=True)
        for g, (old, new) in zip(self.groups, pairs, strict=True):
            block = g.component.jump(out[g.offset : g.offset + g.size], old, new)
            if block is not None:
                out[g.offset : g.offset + g.size] = block
                jumped = True
        return out if jumped else None

    def structural_vector(self) -> np.ndarray:
        """Right null vector of A: every phasor rotated by a common angle (`State.rotation`)."""
        x0 = np.asarray(self.x0)
        v = np.zeros_like(x0)
        for j, s in enumerate(self.states):
            if s.rotation == base.ROT_D:
                v[j] = -x0[j + 1]
            elif s.rotation == base.ROT_Q:
                v[j] = x0[j - 1]
            elif s.rotation == base.ROT_ANGLE:
                v[j] = 1.0
        return v

    def report(self, states: np.ndarray, t_s: np.ndarray) -> dict[str, np.ndarray]:
        """The named outputs of state rows `states` (N, m) at times `t_s` (s) on this model's
        network: per inverter ``.f_hz``, ``.v_ll_v`` (|e|), ``.p_w``, ``.q_var`` (at the
        measurement point), ``.vo_ll_v`` (|v_s|, the source node's voltage) where a filter
        has its own or the option ``source_voltage_output`` asks, and the components' own;
        the loads' ``.p_w``, ``.q_var``."""
        sig = self.signals(states, (base.DW, base.E_D, base.E_Q))
        sig |= self.signals(states, NETWORK_SIGNALS)
        out: dict[str, np.ndarray] = {}
        p = sig[base.VM_D] * sig[base.IO_D] + sig[base.VM_Q] * sig[base.IO_Q]
        q = sig[base.VM_Q] * sig[base.IO_D] - sig[base.VM_D] * sig[base.IO_Q]
        names = self.system.network.inverter_names
        for i, name in enumerate(names):
            out[f"{name}.f_hz"] = (sig[base.DW][i] + self.omega) / (2 * np.pi)
            out[f"{name}.v_ll_v"] = np.hypot(sig[base.E_D][i], sig[base.E_Q][i])
            out[f"{name}.p_w"], out[f"{name}.q_var"] = p[i], q[i]
        rows = np.asarray(states, float)
        for g in self.groups:
            sub = {k: v[g.idx] for k, v in self.params.items()}
            block = rows[:, g.offset : g.offset + g.size]
            for key, val in g.component.report(block, t_s, sub, self.omega).items():
                for j, k in enumerate(g.idx):
                    out[f"{names[int(k)]}.{key}"] = val[:, j]
        vs = (sig[base.VN_D] + 1j * sig[base.VN_Q]).T  # the source nodes' voltages
        if self.composition.options.get("source_voltage_output") or any(
            g.component.measured_at_source for g in self.groups
        ):
            for i, name in enumerate(names):
                out[f"{name}.vo_ll_v"] = np.abs(vs[:, i])
        net = rows[:, self.net_offset : self.net_offset + self.network.n_states]
        return out | self.network.report(vs, net)


class _Evaluation:
    """One evaluation of a model's equations at a state (numpy or casadi): the signals on
    first use, then every group's rates (`ComposedModel.rhs`)."""

    def __init__(self, model: ComposedModel, xp: ArrayModule, x: Any, params: Mapping) -> None:
        self.model, self.xp, self.x, self.params = model, xp, x, params
        self.cache: dict[str, Any] = {}
        self.outputs: dict[int, dict[str, Any]] = {}
        self.busy: set[int] = set()
        self.contexts: dict[int, Context] = {}
        #: where given, the groups' outputs (their index; −1 the network's) in the order
        #: they were computed (`ComposedModel._plan`).
        self.order: list[int] | None = None
        own = xp is NUMPY and params is model.params
        self.group_params = model.numpy_group_params if own else None

    def _block(self, offset: int, size: int) -> Any:
        return self.xp.take(self.x, slice(offset, offset + size))

    def context(self, j: int) -> Context:
        """The equations' view of group `j` at this state (made once per evaluation)."""
        ctx = self.contexts.get(j)
        if ctx is None:
            ctx = self.contexts[j] = self._context(j)
        return ctx

    def _context(self, j: int) -> Context:
        g, xp, n = self.model.groups[j], self.xp, self.model.n
        states = g.component.unpack(xp, self._block(g.offset, g.size), g.idx.size)
        if self.group_params is not None:
            params = self.group_params[j]
        else:
            params = {
                p.name: xp.param(xp.gather(self.params[p.name], g.sel, n))
                for p in g.component.params
            }
        return Context(xp, states, params, self.model.omega, lambda s: self.signal(s, j), {})

    def signal(self, name: str, consumer: int | None = None) -> Any:
        """The signal `name` at the inverters of group `consumer` (None: all n), from only the
        groups that give it there (so a group's signals may feed another's at other
        inverters without a loop)."""
        xp, model = self.xp, self.model
        sel = None if consumer is None else model.groups[consumer].sel
        if name in STATE_CURRENTS and consumer is not None and model.state_currents(consumer):
            key = ("states", name)
            if key not in self.cache:
                net = model.network
                block = self._block(model.net_offset, net.n_states)
                cur = net.state_currents(xp, block)
                self.cache.update({("states", k): v for k, v in cur.items()})
                if self.order is not None:
                    self.order.append(-2)
            return xp.gather(self.cache[key], sel, model.n)
        if name in NETWORK_SIGNALS:
            if name not in self.cache:
                net = model.network
                vs = (self.signal(base.VS_D), self.signal(base.VS_Q))
                block = self._block(model.net_offset, net.n_states)
                if net.current_rows is not None:
                    self.cache.update(net.outputs(xp, vs, block, self._injected()))
                else:
                    self.cache.update(net.outputs(xp, vs, block))
                if self.order is not None:
                    self.order.append(-1)
            return xp.gather(self.cache[name], sel, model.n)
        providers, exact = model.wiring(name, consumer)
        if exact:
            return self._group_outputs(providers[0])[name]
        key = (name, providers)
        if key not in self.cache:
            parts = [(model.groups[j].sel, self._group_outputs(j)[name]) for j in providers]
            self.cache[key] = xp.scatter(parts, model.n)
        return xp.gather(self.cache[key], sel, model.n)

    def _injected(self) -> tuple[Any, Any]:
        """The current-source units' currents (`Component.current_source`) over all n
        inverters, zero at the others (d, q parts)."""
        model = self.model
        return tuple(
            self.xp.scatter(
                [
                    (model.groups[j].idx, self._group_outputs(j)[name])
                    for j in model.providers[name]
                ],
                model.n,
            )
            for name in (base.IS_D, base.IS_Q)
        )

    def _group_outputs(self, j: int) -> dict[str, Any]:
        if j not in self.outputs:
            g = self.model.groups[j]
            if j in self.busy:
                raise ConfigError(
                    f"model.components.{g.slot}",
                    f"{g.component.name!r}: its signals depend on themselves (an algebraic loop)",
                )
            self.busy.add(j)
            self.outputs[j] = g.component.outputs(self.context(j))
            self.busy.discard(j)
            if self.order is not None:
                self.order.append(j)
        return self.outputs[j]

    def rates(self) -> Any:
        """dx/dt in the state vector's order (the groups are in `LAYOUT` order: the network's
        block after the outer controls')."""
        xp, blocks, networked = self.xp, [], False
        for j, g in enumerate(self.model.groups):
            if not networked and g.slot != "outer":
                blocks.append(self._network_rates())
                networked = True
            if g.size:
                blocks.append(g.component.pack(xp, g.component.rates(self.context(j)), g.idx.size))
        if not networked:
            blocks.append(self._network_rates())
        return xp.cat([b for b in blocks if b is not None])

    def _network_rates(self) -> Any:
        net = self.model.network
        if not net.n_states:
            return None
        vs = (self.signal(base.VS_D), self.signal(base.VS_Q))
        return net.rates(self.xp, vs, self._block(self.model.net_offset, net.n_states))


class _Plan:
    """The numpy right-hand side of a composition whose every group spans all inverters in
    order: the groups' outputs in a fixed order (recorded once from `_Evaluation`, whose
    completion order is a topological order of the signals) into one flat signal table, then
    every group's rates; no per-signal lookups of providers."""

    def __init__(self, model: ComposedModel, order: tuple[int, ...]) -> None:
        self.model, self.order = model, order
        self.params = model.numpy_group_params
        net = model.network
        self.net_slice = slice(model.net_offset, model.net_offset + net.n_states)
        self.slices = [slice(g.offset, g.offset + g.size) for g in model.groups]
        outer = [j for j, g in enumerate(model.groups) if g.slot == "outer"]
        self.rest = [j for j, g in enumerate(model.groups) if g.slot != "outer" and g.size]
        self.outer = [j for j in outer if model.groups[j].size]
        self.aliased = {
            j: tuple(g.component.aliases.items())
            for j, g in enumerate(model.groups)
            if g.component.aliases and not g.size
        }

    def rhs(self, x: np.ndarray) -> np.ndarray:
        model, xp = self.model, NUMPY
        groups, net = model.groups, model.network
        sig: dict[str, Any] = {}
        get = sig.__getitem__
        ctxs = [
            None
            if j in self.aliased
            else Context(
                xp,
                g.component.unpack(xp, x[sl], g.idx.size) if g.size else [],
                self.params[j],
                model.omega,
                get,
                {},
            )
            for j, (g, sl) in enumerate(zip(groups, self.slices, strict=True))
        ]
        block, net_rates = x[self.net_slice], None
        for j in self.order:
            if j < 0:
                out, net_rates = net.joint((sig[base.VS_D], sig[base.VS_Q]), block)
                sig.update(out)
            elif j in self.aliased:
                for name, source in self.aliased[j]:
                    sig[name] = sig[source]
            else:
                sig.update(groups[j].component.outputs(ctxs[j]))
        parts = [self._rates(j, ctxs[j]) for j in self.outer]
        if net.n_states:
            if net_rates is None:  # the network's outputs were never asked for
                net_rates = net.rates(xp, (sig[base.VS_D], sig[base.VS_Q]), block)
            parts.append(net_rates)
        parts += [self._rates(j, ctxs[j]) for j in self.rest]
        return np.concatenate(parts) if parts else np.zeros(0)

    def _rates(self, j: int, ctx: Context) -> np.ndarray:
        comp = self.model.groups[j].component
        return comp.pack(NUMPY, comp.rates(ctx), self.model.groups[j].idx.size)
