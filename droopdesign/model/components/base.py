"""Components in slots: the protocol of an inverter's components and the array modules their
equations are written over.

An inverter is composed of one component per slot (`SLOTS`): its outer control (the droop
law), its power measurement (the low-pass, the E-PLL chains), its inner control (the ideal
source, the voltage and current PI loops) and its output filter (none, the LC filter). The
network treatment (`droopdesign.model.components.network`) joins the inverters. Each component
declares, once:

- its states per inverter (`State`: name, unit, how a common rotation of every phasor moves it,
  the mode group it belongs to) and their layout in the state vector (`Component.unpack`,
  `Component.pack`; by default inverter-major, ``[s_0 of inverter 0, s_1, …, s_0 of inverter
  1, …]``);
- its parameters (`Param`: name, unit, whether it may be a design variable), valued per
  inverter from the config and the equilibrium (`Component.parameters`); two components that
  name the same parameter share it (the E-PLL filter's k1 = wf/√2 reads the droop law's wf);
- the signals it provides (`Component.outputs`) and reads (`Component.requires`), by the
  names below; the composition (`droopdesign.model.compose`) evaluates a signal when it is
  first asked for, so the order of evaluation follows from the equations themselves;
- its rates (`Component.rates`), its states at the equilibrium (`Component.initial`) and its
  reported outputs along a run (`Component.report`).

The equations take an `ArrayModule` (`NUMPY`, `numpy_columns()`, `casadi_module(ca.SX)`,
`casadi_module(ca.MX)`): elementwise arithmetic is the arrays' own (``+ − × ÷``, ``** 0.5``);
what differs between numpy and casadi (products, concatenation, cos and sin) goes through the
module, so one function gives the numpy right-hand side, the casadi one for CVODES and the
exact Jacobian (`droopdesign.model.linear`).

Per-inverter signals are arrays over the inverters of one component group (shape (r,) numpy,
(r, N) in column mode for N trajectory rows, an (r × 1) casadi column), d and q parts
separate, in the frame rotating at the equilibrium frequency ω* (the composition's `omega`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, NamedTuple

import numpy as np

#: The slots of an inverter, in the order their states follow the network's.
SLOTS = ("outer", "measurement", "inner", "filter")

#: How a common rotation of every phasor by an angle α moves a state (`State.rotation`): the d
#: and q parts of a phasor (a ``d`` state is followed by its ``q`` partner), an angle (moves by
#: α), or nothing (``""``: a magnitude, a frequency, a power).
ROT_D, ROT_Q, ROT_ANGLE, ROT_NONE = "d", "q", "angle", ""

# The signals (per inverter, V LL rms, A, W, var, rad/s): what components provide and read.
#: Δω = ω − ω* of the inverter's controller frame (rad/s), from the outer control.
DW = "dw"
#: The outer control's voltage e (the voltage reference), d and q parts (V).
E_D, E_Q = "e_d", "e_q"
#: The converter's output voltage v_i, from the inner control (V).
VI_D, VI_Q = "vi_d", "vi_q"
#: The filter-inductor current and the filter-capacitor voltage, from the LC filter (A, V).
IL_D, IL_Q, VO_D, VO_Q = "il_d", "il_q", "vo_d", "vo_q"
#: The source voltage at the inverter's network node, from the filter (V).
VS_D, VS_Q = "vs_d", "vs_q"
#: The current out of the source node into the network and the voltage where P, Q are measured,
#: from the network treatment (A, V).
IO_D, IO_Q, VM_D, VM_Q = "io_d", "io_q", "vm_d", "vm_q"
#: The powers the outer control reads, from the measurement (W, var).
P_M, Q_M = "p_m", "q_m"
#: The current a current-source unit injects where the network has no dynamics
#: (`Component.current_source`), and the source node's voltage as the network has it (A, V).
IS_D, IS_Q, VN_D, VN_Q = "is_d", "is_q", "vn_d", "vn_q"

#: Facts a component or network treatment may state (`Component.facts`) and require
#: (`Component.needs`): the network has dynamics; the inner control closes a loop on the
#: filter-capacitor voltage.
NETWORK_DYNAMICS = "network_dynamics"
VOLTAGE_LOOP = "voltage_loop"


@dataclass(frozen=True)
class State:
    """One state of a component, per inverter.

    Attributes
    ----------
    name : str
        Its local name (the state's full name is ``<prefix><inverter>.<name>``).
    unit : str
    rotation : str
        `ROT_D`, `ROT_Q`, `ROT_ANGLE` or `ROT_NONE` (module docstring): what the structural
        vector of A holds for it.
    group : str
        The mode group (`droopdesign.analysis.modes.MODE_GROUPS`) it belongs to.
    """

    name: str
    unit: str
    rotation: str = ROT_NONE
    group: str = "droop"


@dataclass(frozen=True)
class Param:
    """One parameter of a component, per inverter.

    Attributes
    ----------
    name : str
        Shared by every component that names it (one value per inverter).
    unit : str
    design : bool
        It may be a design variable (a gain the batched evaluator and the design vary).
    """

    name: str
    unit: str
    design: bool = False


@dataclass(frozen=True)
class Equilibrium:
    """The equilibrium the components initialize from (all complex, shape (n,), V LL rms and
    A, in the frame rotating at `omega`).

    Attributes
    ----------
    omega : float
        ω* (rad/s), the frame's frequency.
    op : OperatingPoint
        The power flow's equilibrium (set-points, ω0, E0).
    e : ndarray
        The outer controls' voltages (the droop voltages).
    vs, io, vm : ndarray
        The source voltages, the currents into the network, the voltages where P, Q are
        measured.
    basis_scale : float
        c with E_basis = c·|V_LL,rms| (kv' = kv / c).
    gains : Gains
        The system's configured gains (kp rad/s/W, kv V/var in the voltage basis, wf rad/s).
    inverter_names : tuple of str
    network_facts : tuple of str
        The facts of the network treatment (`NETWORK_DYNAMICS`), for `Component.bind`.
    """

    omega: float
    op: Any
    e: np.ndarray
    vs: np.ndarray
    io: np.ndarray
    vm: np.ndarray
    basis_scale: float
    gains: Any
    inverter_names: tuple[str, ...] = ()
    network_facts: tuple[str, ...] = ()


class ArrayModule:
    """The operations an equation needs beyond elementwise arithmetic, for numpy arrays.

    ``columns``: the per-inverter arrays carry a trailing axis of N trajectory rows (shape (r,
    N)) and parameters are shaped (r, 1) to broadcast against them (`param`).
    """

    def __init__(self, columns: bool = False) -> None:
        self.columns = columns

    cos = staticmethod(np.cos)
    sin = staticmethod(np.sin)
    sqrt = staticmethod(np.sqrt)

    def param(self, a: Any) -> Any:
        """A per-inverter parameter array (r,) shaped to act elementwise on the signals."""
        a = np.asarray(a)
        return a[:, None] if self.columns and a.ndim == 1 else a

    def mm(self, a: Any, b: Any) -> Any:
        """The matrix product a·b (either side a numeric matrix or an array of this module)."""
        return a @ b if isinstance(a, np.ndarray) else np.asarray(a) @ b

    def outer(self, a: Any, b: Any) -> Any:
        """(r,) × (k,) → (r, k): a column times a numeric row."""
        return np.multiply.outer(a, np.asarray(b))

    def mm_each(self, parts: Sequence[Any], mat: np.ndarray) -> list:
        """[p·mat for p in parts] (numpy: one product of the stacked parts)."""
        return list(np.asarray(parts) @ mat)

    def spread(self, a: Any, k: int) -> Any:
        """A per-inverter array (r, …) acting on (r, …, k) arrays elementwise: numpy
        broadcasts it (a trailing axis of 1), casadi repeats it k times (`outer` with ones)."""
        return np.asarray(a)[..., None]

    def cat(self, parts: Sequence[Any]) -> Any:
        """Concatenation along the first axis."""
        parts = [p for p in parts if np.shape(p)[0]]
        return np.concatenate(parts) if parts else np.zeros(0)

    def hcat(self, parts: Sequence[Any]) -> Any:
        """(r,) arrays side by side: (r, k)."""
        first = np.asarray(parts[0])
        out = np.empty(first.shape + (len(parts),), np.result_type(*parts))
        for j, p in enumerate(parts):
            out[..., j] = p
        return out

    def interleave(self, parts: Sequence[Any]) -> Any:
        """k arrays (r, …) → (r·k, …): [p_0[0], p_1[0], …, p_0[1], …] (inverter-major)."""
        try:  # the parts share one shape: one copy
            out = np.array(parts)
        except ValueError:  # ragged (a part broadcast from a scalar)
            shape = np.broadcast_shapes(*(np.shape(p) for p in parts))
            out = np.array([np.broadcast_to(p, shape) for p in parts])
        return np.swapaxes(out, 0, 1).reshape((-1,) + out.shape[2:])

    def take(self, x: Any, sl: slice) -> Any:
        """x[sl] along the first axis."""
        return x[sl]

    def gather(self, x: Any, idx: np.ndarray | None, n: int) -> Any:
        """x[idx] of a per-inverter array over all n inverters (idx None: all, in order)."""
        return x if idx is None else x[idx]

    def scatter(self, parts: Sequence[tuple[np.ndarray | None, Any]], n: int) -> Any:
        """The (n, …) array with each (idx, values) placed at its inverters, zeros elsewhere
        (idx None: all, in order)."""
        if len(parts) == 1 and parts[0][0] is None:
            return parts[0][1]
        shape = np.shape(parts[0][1])[1:]
        dtype = np.result_type(*[np.asarray(v) for _, v in parts])
        out = np.zeros((n,) + shape, dtype)
        for idx, val in parts:
            out[idx] = val
        return out


class CasadiModule(ArrayModule):
    """The same operations on casadi SX or MX columns (shape (r × 1), or (r × N))."""

    def __init__(self, ca: Any, sym: Any) -> None:
        super().__init__(columns=False)
        self.ca, self.sym = ca, sym

    def cos(self, x: Any) -> Any:  # type: ignore[override]
        return self.ca.cos(x)

    def sin(self, x: Any) -> Any:  # type: ignore[override]
        return self.ca.sin(x)

    def sqrt(self, x: Any) -> Any:  # type: ignore[override]
        return self.ca.sqrt(x)

    def param(self, a: Any) -> Any:
        return a if isinstance(a, self.sym) else self.ca.DM(np.asarray(a, float))

    def mm(self, a: Any, b: Any) -> Any:
        a = self.ca.DM(np.asarray(a, float)) if isinstance(a, np.ndarray) else a
        b = self.ca.DM(np.asarray(b, float)) if isinstance(b, np.ndarray) else b
        return self.ca.mtimes(a, b)

    def outer(self, a: Any, b: Any) -> Any:
        row = self.ca.DM(np.atleast_2d(np.asarray(b, float)))
        return self.ca.mtimes(a, row)

    def spread(self, a: Any, k: int) -> Any:
        return self.outer(a, np.ones(k))

    def mm_each(self, parts: Sequence[Any], mat: np.ndarray) -> list:
        return [self.mm(p, mat) for p in parts]

    def cat(self, parts: Sequence[Any]) -> Any:
        return self.ca.vertcat(*parts)

    def hcat(self, parts: Sequence[Any]) -> Any:
        return self.ca.horzcat(*parts)

    def interleave(self, parts: Sequence[Any]) -> Any:
        k = len(parts)
        r = parts[0].shape[0]
        return self.ca.reshape(self.ca.horzcat(*parts).T, r * k, 1)

    def take(self, x: Any, sl: slice) -> Any:
        start, stop, step = sl.indices(x.shape[0])
        if start >= stop:
            return self.sym(0, 1)
        return x[start:stop:step]

    def gather(self, x: Any, idx: np.ndarray | None, n: int) -> Any:
        if idx is None:
            return x
        return self.ca.mtimes(self._selection(idx, n), x)

    def scatter(self, parts: Sequence[tuple[np.ndarray | None, Any]], n: int) -> Any:
        if len(parts) == 1 and parts[0][0] is None:
            return parts[0][1]
        out = 0
        for idx, val in parts:
            out = out + self.ca.mtimes(self._selection(idx, n).T, val)
        return out

    def _selection(self, idx: np.ndarray, n: int) -> Any:
        """The sparse (r × n) matrix picking the inverters `idx`."""
        rows = list(range(len(idx)))
        return self.ca.DM.triplet(rows, [int(k) for k in idx], [1.0] * len(idx), len(idx), n)


#: numpy arrays, one state vector.
NUMPY = ArrayModule()


def numpy_columns() -> ArrayModule:
    """numpy arrays over N trajectory rows (the state as an (m, N) array)."""
    return ArrayModule(columns=True)


def casadi_module(sym: Any) -> CasadiModule:
    """The casadi module for symbols of type `sym` (``casadi.SX`` or ``casadi.MX``)."""
    import casadi

    return CasadiModule(casadi, sym)


class Context(NamedTuple):
    """What a component group's equations see (a named tuple: made at every evaluation of a
    group, so it costs no more than a tuple).

    Attributes
    ----------
    xp : ArrayModule
    states : list
        Its states (`Component.unpack` of its block).
    params : mapping
        Its parameters by name, each shaped by ``xp.param`` over its inverters.
    omega : float
        ω* (rad/s).
    signal : callable
        name → the signal at its inverters (evaluated on first use).
    memo : dict
        This evaluation's scratch space for the group (a component's intermediate results
        shared by its `outputs` and `rates`, e.g. the PI loops' references).
    """

    xp: ArrayModule
    states: list
    params: Mapping[str, Any]
    omega: float
    signal: Callable[[str], Any]
    memo: dict = {}  # noqa: RUF012 - always given a fresh dict by the evaluations


class Component:
    """Base of every inverter component (module docstring): the defaults of the protocol.

    Class attributes
    ----------------
    slot, name : str
        Its slot (`SLOTS`) and its registry name.
    prefix : str
        Prefix of its states' names (``epll:``, ``inner:``, ``filter:``, or none).
    params : tuple of Param
    provides, requires : tuple of str
        The signals it gives and reads.
    facts, needs : tuple of str
        Facts it states and facts it needs from the other components of its inverter or from
        the network treatment (`NETWORK_DYNAMICS`, `VOLTAGE_LOOP`).
    measured_at_source : bool
        A filter after which the power is measured at the source node (the filter output),
        not at the point of common coupling.
    lowpass : bool
        A measurement the outer control's first-order low-pass of corner wf follows.
    reads_options : tuple of str
        The composition options (`Composition.options`) it reads.
    forms_grid : bool
        An outer control that forms the grid (a voltage and frequency of its own, the droop
        law); a composition needs one (`droopdesign.model.compose.check`).
    current_source : bool
        On a network without dynamics the unit is a current source: it gives the current it
        injects (`IS_D`, `IS_Q`) and the network the voltage of its node (`VN_D`, `VN_Q`);
        its own `E_D`, `E_Q` there are not the network's input (the grid-following unit,
        whose filter inductor's current is algebraic there).
    aliases : mapping
        Outputs that are another signal unchanged (output → signal; the ideal source's
        v_i = e): its `outputs` return exactly these, and a precomputed evaluation copies them
        without calling it.
    """

    slot: ClassVar[str] = ""
    name: ClassVar[str] = ""
    prefix: ClassVar[str] = ""
    params: ClassVar[tuple[Param, ...]] = ()
    provides: ClassVar[tuple[str, ...]] = ()
    requires: ClassVar[tuple[str, ...]] = ()
    facts: ClassVar[tuple[str, ...]] = ()
    needs: ClassVar[tuple[str, ...]] = ()
    measured_at_source: ClassVar[bool] = False
    lowpass: ClassVar[bool] = False
    reads_options: ClassVar[tuple[str, ...]] = ()
    forms_grid: ClassVar[bool] = True
    current_source: ClassVar[bool] = False
    aliases: ClassVar[Mapping[str, str]] = {}

    def __repr__(self) -> str:
        """Its class (a component without fields; a dataclass component has its fields'):
        stable, so that it enters an integrator's cache key by content."""
        return f"{type(self).__name__}()"

    @classmethod
    def from_config(
        cls, config: Any, idx: np.ndarray, inverters: Sequence[Any], options: Mapping[str, Any]
    ) -> Component:
        """The component for the inverters `idx` of `config` (`inverters`: each one's
        components, slot → class; the composition's `options`, e.g. another E-PLL than the
        config's)."""
        return cls()

    @classmethod
    def variant(cls, classes: Mapping[str, Any]) -> Any:
        """What splits a slot's inverters into groups beyond the component's name, from the
        inverter's components (slot → class; e.g. the droop law's form after its
        measurement); None: nothing."""
        return None

    @classmethod
    def misfit(cls, classes: Mapping[str, Any]) -> str | None:
        """Why it does not fit the inverter's other components (slot → class) beyond a
        missing signal or fact (`requires`, `needs`), or None: it fits."""
        return None

    def bind(self, eq: Equilibrium) -> Component:
        """The component with what it fixes at the equilibrium (e.g. a quadrature at ω*)."""
        return self

    @property
    def states(self) -> tuple[State, ...]:
        """Its states per inverter, in local order."""
        return ()

    def series_impedance(self, config: Any, idx: np.ndarray) -> np.ndarray | None:
        """An inner control's steady-state series impedance (ohm, complex (r,)) from the outer
        control's voltage e to the source node (its virtual impedance), or None."""
        return None

    def parameters(self, config: Any, idx: np.ndarray, eq: Equilibrium) -> dict[str, Any]:
        """Its parameters' values at its inverters, each shape (r,)."""
        return {}

    def initial(self, idx: np.ndarray, eq: Equilibrium, params: Mapping[str, Any]) -> np.ndarray:
        """Its states at the equilibrium, shape (r, len(states)) (the block in `pack` order
        is made from it by `pack_values`)."""
        return np.zeros((len(idx), 0))

    def outputs(self, ctx: Context) -> dict[str, Any]:
        """Its provided signals."""
        return {}

    def rates(self, ctx: Context) -> list:
        """d/dt of its states, in local order."""
        return []

    def report(
        self, rows: np.ndarray, t_s: np.ndarray, params: Mapping[str, Any], omega: float
    ) -> dict[str, np.ndarray]:
        """Its outputs along a run: local name → (N, r), from its block's rows (N, r·k)."""
        return {}

    def jump(
        self, block: np.ndarray, before: Mapping[str, Any], after: Mapping[str, Any]
    ) -> np.ndarray | None:
        """Its block just after its parameters change from `before` to `after` (each (r,),
        e.g. a set-point step), or None: its states are continuous (numpy)."""
        return None

    # --- layout (inverter-major by default) ---
    def block_size(self, r: int) -> int:
        """The number of states of a group of r inverters."""
        return r * len(self.states)

    def unpack(self, xp: ArrayModule, block: Any, r: int) -> list:
        """The states of the group's block, in local order."""
        k = len(self.states)
        if isinstance(block, np.ndarray) and block.ndim == 1:
            return list(block.reshape(r, k).T)  # k strided views
        return [xp.take(block, slice(j, r * k, k)) for j in range(k)]

    def pack(self, xp: ArrayModule, rates: Sequence[Any], r: int) -> Any:
        """The block of `rates` (local order)."""
        return xp.interleave(rates) if rates else xp.cat([])

    def pack_values(self, values: np.ndarray) -> np.ndarray:
        """The block of `initial`'s values (r, k) (numpy)."""
        return np.asarray(values, float).reshape(-1)

    def block_states(self, inverter_names: Sequence[str]) -> list[tuple[str, State]]:
        """(full name, State) of every state of the block, in block order."""
        return [(f"{self.prefix}{inv}.{s.name}", s) for inv in inverter_names for s in self.states]
