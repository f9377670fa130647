"""The one integration loop of every backend and level.

A backend poses its run as a `Problem`: the segments of the scenario (`schedule.segments`)
and, for each, a `SegmentModel` (the right-hand side as a casadi SX expression for CVODES
and as a numpy function for scipy, its parameter vector, and the map of the state at the
switching into the segment), plus the initial state and the outputs of a trajectory.
`integrate` then does the rest, the same way for all of them:

- the segments in order, the switching map applied at each segment start;
- each segment cut into pieces of at most `CHECK_S` (s), with one divergence check between
  pieces (`DIVERGENCE_PU`, `DIVERGENCE_FREQ_REL`): a diverging run stops early instead of
  driving the integrator through an exponential blow-up to the segment's end (a backend may
  give CVODES longer pieces, `Problem.cvodes_piece_s`, up to `CVODES_MAX_PIECE_S`: a CVODES
  piece is a restart);
- ``cvodes``: SUNDIALS CVODES (BDF, Newton; `CVODES_OPTIONS`) on the output times relative
  to the piece start (a non-autonomous right-hand side gets the piece start as an extra
  parameter), so one integrator serves every piece, segment and run with the same expression
  and relative grid; a backend's pieces are at most `CVODES_MAX_PIECE_S` long (each a restart,
  which costs the quasi-static level about 2x its one-call-per-segment time on the paper's
  scenario at 50 ms pieces, benchmarks/bench_simulate.py; every shipped scenario's segments
  are shorter, so they run in one call); integrators are kept in the `IntegratorCache` handed
  in (an object owned by the caller, never module state), keyed by the content of everything
  they are built from, so a cache changes the cost of a run, never its result;
- ``scipy``: DOP853, or Radau for a segment its backend marks stiff, stepped through the
  pieces of a segment without a restart (`solve_ivp`'s stepping and dense output: the pieces
  change nothing but where the check runs), with a guard far beyond the divergence band;
- bounds on the work of a run, in counts, never in time, so a verdict does not depend on the
  machine or its load (`check_run_size`, `StepBudget`): before it starts, at most
  `MAX_OUTPUT_VALUES` output values (rows × states; a larger run is refused, `InputError`);
  while it runs, at most `MAX_RUN_STEPS` CVODES steps in all (its own count after each piece)
  or `MAX_RUN_STEPS_SCIPY` scipy steps (counted one by one), and inside a CVODES piece at
  most `piece_step_limit` steps to each output time (CVODES' ``max_num_steps``). A run that
  reaches a bound ends as ``failed`` with the bound and its numbers in the message, never a
  hang; the CLI's interrupt handler still stops any run within a second or two;
- the trajectory (t, states, segment of every row) on the scenario's output grid (the extra
  points that only land on event times dropped), with its status, message and step count.
"""

from __future__ import annotations

import hashlib
import math
import threading
from collections import OrderedDict
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, fields, is_dataclass
from functools import partial

import casadi as ca
import numpy as np

from droopdesign import names
from droopdesign._arrays import frozen
from droopdesign._interrupt import raise_if_interrupted
from droopdesign.config import SimulationSpec
from droopdesign.errors import InputError
from droopdesign.simulate.schedule import Segment, output_grid, segment_times

#: A run whose inverter voltage leaves this band (× nominal) is stopped and marked ``diverged``.
DIVERGENCE_PU = 3.0
#: A run whose frequency deviation exceeds this fraction of the nominal is marked ``diverged``.
DIVERGENCE_FREQ_REL = 0.5
#: Longest piece of a segment integrated before the divergence check (s).
CHECK_S = 0.05
#: Longest CVODES piece (s): a longer segment is integrated in pieces of this length, each a
#: restart, so the run's step budget is checked at least this often (every shipped scenario's
#: segments are shorter: one CVODES call each).
CVODES_MAX_PIECE_S = 2.0
#: CVODES' step limit to each output time (its ``max_num_steps`` counts the steps taken to reach
#: the next output time, not a call's): this many ...
STEPS_PER_OUTPUT = 5_000
#: ... plus this many per second of the output interval. Measured: the paper's EMT run takes
#: about 5,000 steps per simulated second, its phasor runs 150-1,200; the hardest legitimate
#: interval of the test suite (a restart after a load step on a network with pi sections, at
#: rtol 1e-11) 1,000-1,500 steps in 1 ms. A runaway (a set-point step of 1e6 × rating) takes
#: ever shorter steps: at this limit it stops after 2.2e5 steps, 8.6 ms after the step (at
#: 2,000 steps to an output time of 0.1 ms, 2.8e4: the steps before it grow with the limit's
#: square), a few seconds.
STEPS_PER_S = 1_000_000
#: The CVODES steps a run may take in all, every segment and piece (CVODES' own count after
#: each piece): a run that needs more ends as ``failed``. A piece is checked when it returns, so
#: a run stops within the limit of the piece that crosses the budget (`piece_step_limit` per
#: output time). The test suite's longest run takes 1.4e5 (1.2 s of EMT on a network with a pi
#: section, whose L-C resonance takes 1.2e5 steps a second at rtol 1e-8); a step of a small
#: network costs about 10 µs.
MAX_RUN_STEPS = 2_000_000
#: The same for ``scipy``, counted step by step: its steps cost 10-100 times CVODES' (the
#: numpy right-hand side called from Python, Radau's finite-difference Jacobian) and are fewer
#: (the suite's longest scipy run takes about 1,000).
MAX_RUN_STEPS_SCIPY = 100_000
#: The output values (rows × states) a run may hold: a larger run is refused before it starts
#: (20 million float64 values, 160 MB, held a few times over by the trajectory and outputs).
MAX_OUTPUT_VALUES = 20_000_000
#: The scipy path's terminal guard: this many times the divergence band.
GUARD_FACTOR = 1e3
#: CVODES settings: BDF with Newton iteration (CVODES' defaults). Measured on the paper's 1 s
#: quasi-static scenario (10 001 outputs): at rtol 1e-6...1e-10 the run costs the same with
#: Adams, BDF or functional iteration (most of it is CVODES' per-output-point interpolation, the
#: rest ~150-300 steps), and BDF is the more accurate at equal tolerance (Adams' error is up to
#: 80x larger on the outputs with a small range); Adams is faster only at rtol <= 1e-12.
#: CVODES' own warnings stay off stderr: a failure is the run's message (``max_num_steps`` is
#: set per integrator, `piece_step_limit`).
CVODES_OPTIONS: Mapping[str, object] = {"disable_internal_warnings": True}
#: From this many inverters on, a phasor model's casadi right-hand side is MX (the dense network products
#: kept as matrix products) instead of SX (expanded to scalars): CVODES' Jacobian of the SX form
#: of a dense 100-inverter network took 11.5 s to build per integrator, the MX form 0.2 s, for
#: 0.26 s instead of 0.18 s per 0.1 s simulated (results/benchmarks/study100.md). Below it the
#: SX form (every shipped config, bit for bit as before). The quasi-static and dynamic phasor
#: models use it.
MX_MIN_INVERTERS = 30
#: ``scipy`` solver: a model with an eigenvalue beyond this (rad/s; a network's fast R-L or
#: L-C modes, e.g. the resonance of a pi section) is integrated with the implicit Radau method
#: instead of DOP853 (every backend's threshold).
STIFF_RAD_S = 2e4
#: CVODES' linear solver for the MX form: its Jacobian is dense (the network's products are
#: dense matrix products), where the default sparse LU (csparse) is slow. The 100-inverter
#: feeder's dynamic phasor run (762 states, 0.6 s): 8.3 s with LAPACK's LU against the 20 s
#: wall-time limit exceeded with csparse (scipy's BDF on the numpy rhs: 0.9 s).
MX_LINEAR_SOLVER = "lapacklu"


def piece_step_limit(rel: np.ndarray) -> int:
    """CVODES' ``max_num_steps`` for a piece with outputs at `rel` (s from the piece start):
    `STEPS_PER_OUTPUT` + `STEPS_PER_S` × its longest output interval."""
    longest = float(np.max(np.diff(rel, prepend=0.0))) if rel.size else 0.0
    # (rounded first: an interval of dt_s carries the grid's rounding, 1e-4 + 1e-17)
    return int(STEPS_PER_OUTPUT + math.ceil(round(STEPS_PER_S * longest, 6)))


def check_run_size(problem_states: int, scenario: SimulationSpec) -> None:
    """Refuse a run whose outputs would exceed `MAX_OUTPUT_VALUES`, before it starts.

    Parameters
    ----------
    problem_states : int
        The run's state count.
    scenario : SimulationSpec

    Raises
    ------
    InputError
        On ``simulation.dt_s``, with the rows, states and the bound.
    """
    rows = int(output_grid(scenario).size)
    values = rows * int(problem_states)
    if values > MAX_OUTPUT_VALUES:
        # the rows that fit are t_end_s / dt_s + 1; the step rounded up to 3 digits
        dt = scenario.t_end_s / max(MAX_OUTPUT_VALUES // int(problem_states) - 1, 1)
        digits = 10.0 ** (math.floor(math.log10(dt)) - 2)
        raise InputError(
            "simulation.dt_s",
            f"the run would hold {rows} output rows × {problem_states} states = {values:.3g} "
            f"values, above the bound of {MAX_OUTPUT_VALUES:.3g}: raise dt_s to at least "
            f"{math.ceil(dt / digits) * digits:.3g} s or shorten t_end_s",
        )


class StepBudget:
    """The solver steps of one run against its budget (owned by one `integrate` call).

    Parameters
    ----------
    solver : {"cvodes", "scipy"}
        Whose budget: `MAX_RUN_STEPS` or `MAX_RUN_STEPS_SCIPY`.
    """

    def __init__(self, solver: str) -> None:
        cvodes = solver == names.CVODES
        self.solver = solver
        self.name = "MAX_RUN_STEPS" if cvodes else "MAX_RUN_STEPS_SCIPY"
        self.limit = int(MAX_RUN_STEPS if cvodes else MAX_RUN_STEPS_SCIPY)
        self.used = 0

    def add(self, steps: int) -> None:
        """Count `steps` more."""
        self.used += int(steps)

    @property
    def spent(self) -> bool:
        """Whether the run has taken more steps than its budget."""
        return self.used > self.limit

    def reason(self, t_s: float) -> str:
        """The failed run's reason, stopped at `t_s` (s)."""
        return (
            f"step bound reached: {self.used} {self.solver} steps by t = {t_s:.4g} s, above the "
            f"{self.limit} a run may take (integrate.{self.name}): stopped"
        )


class IntegratorCache:
    """CVODES integrators kept across runs, least recently used dropped.

    Explicit state owned by its caller (e.g. one per sweep task): pass it to a simulator.
    Thread-safe. Entries are keyed by everything an integrator is built from (`integrate`),
    so a cache never changes a result, only its cost.
    """

    def __init__(self, max_entries: int = 32) -> None:
        self._items: OrderedDict = OrderedDict()
        self._max = int(max_entries)
        self._lock = threading.Lock()

    def get(self, key: tuple) -> object | None:
        with self._lock:
            f = self._items.get(key)
            if f is not None:
                self._items.move_to_end(key)
            return f

    def put(self, key: tuple, f: object) -> None:
        with self._lock:
            self._items[key] = f
            while len(self._items) > self._max:
                self._items.popitem(last=False)

    def clear(self) -> None:
        """Forget every integrator (the next run builds its own, e.g. for timing)."""
        with self._lock:
            self._items.clear()

    def __len__(self) -> int:
        return len(self._items)


def content_digest(*objects: object) -> bytes:
    """A digest of `objects`: arrays by dtype, shape and bytes, dataclasses field by field,
    tuples, lists and mappings item by item, anything else by its repr."""
    h = hashlib.blake2b(digest_size=20)

    def feed(v: object) -> None:
        if isinstance(v, np.ndarray):
            h.update(f"<{v.dtype.str}{v.shape}>".encode())
            h.update(np.ascontiguousarray(v).tobytes())
        elif is_dataclass(v) and not isinstance(v, type):
            h.update(f"{type(v).__name__}{{".encode())
            for field in fields(v):
                h.update(field.name.encode())
                feed(getattr(v, field.name))
            h.update(b"}")
        elif isinstance(v, tuple | list):
            h.update(b"(")
            for item in v:
                feed(item)
            h.update(b")")
        elif isinstance(v, Mapping):
            h.update(b"{")
            for key, item in v.items():
                feed(key)
                feed(item)
            h.update(b"}")
        else:
            h.update(f"{v!r};".encode())

    for obj in objects:
        feed(obj)
    return h.digest()


def call_integrator(
    f: ca.Function, x0: np.ndarray, p: np.ndarray, n_out: int, stats: dict | None = None
) -> np.ndarray:
    """Evaluate a casadi integrator into numpy memory (no DM conversion): shape (n_out, n_x);
    `stats` (optional) is updated with the call's solver statistics (``nsteps``, ...).

    Raises
    ------
    RuntimeError
        If the integrator fails (casadi's message).
    """
    x0 = np.ascontiguousarray(x0, dtype=float)
    p = np.ascontiguousarray(p, dtype=float)
    out = np.zeros((n_out, x0.size))  # row-major (n_out, n_x) is casadi's column-major (n_x, n_out)
    buf, evaluate = f.buffer()
    buf.set_arg(f.name_in().index("x0"), memoryview(x0))
    buf.set_arg(f.name_in().index("p"), memoryview(p))
    buf.set_res(f.name_out().index("xf"), memoryview(out))
    evaluate()  # raises RuntimeError when CVODES fails
    if stats is not None:
        stats.update(buf.stats())
    return out


@dataclass(frozen=True)
class CasadiRhs:
    """A right-hand side dx/dt = ode(t, x, p) as casadi SX.

    Attributes
    ----------
    x, p, ode : SX
        States, parameters and dx/dt.
    t : SX or None
        The time symbol (s) of a non-autonomous right-hand side (EMT's carrier angle ω*·t);
        None when dx/dt does not depend on t.
    """

    x: ca.SX
    p: ca.SX
    ode: ca.SX
    t: ca.SX | None = None


@dataclass(frozen=True)
class SegmentModel:
    """A backend's model on one segment.

    Attributes
    ----------
    key : bytes
        Digest of everything `casadi` builds its expression from, besides `params` (with the
        relative grid and the CVODES options, the integrator's cache key).
    casadi : callable
        () → `CasadiRhs` with parameters p of the size of `params` (called on a cache miss).
    numpy : callable
        (t (s), x) → dx/dt, the independent numpy right-hand side (``scipy``).
    params : ndarray
        The parameter vector p of this segment.
    enter : callable or None
        x → x: the state's jump at the switching into this segment (None: continuous).
    stiff : bool
        ``scipy`` integrates with Radau instead of DOP853.
    watch : callable or None
        State rows (N, m) → (voltage magnitudes (V), frequency deviations (rad/s)), each (N, n),
        on this segment, where they depend on its parameters (the E-PLL as the filter in EMT:
        Δω and |E| are the algebraic droop law of the segment's set-points); None: the
        problem's `Problem.watch`.
    """

    key: bytes
    casadi: Callable[[], CasadiRhs]
    numpy: Callable[[float, np.ndarray], np.ndarray]
    params: np.ndarray
    enter: Callable[[np.ndarray], np.ndarray] | None = None
    stiff: bool = False
    watch: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "params", frozen(self.params, float))


@dataclass(frozen=True)
class Trajectory:
    """A run on the scenario's output grid.

    Attributes
    ----------
    t_s : ndarray, shape (N,)
        Output times (s).
    states : ndarray, shape (N, m)
    segment : ndarray of int, shape (N,)
        The segment of each row (an event time belongs to the segment it ends).
    status : {"ok", "failed", "diverged"}
    message : str
    steps : int
        The solver steps the run took (`StepBudget`; a failed CVODES piece's are not counted).
    """

    t_s: np.ndarray
    states: np.ndarray
    segment: np.ndarray
    status: str
    message: str
    steps: int = 0

    def __post_init__(self) -> None:
        for name in ("t_s", "states", "segment"):
            object.__setattr__(self, name, frozen(getattr(self, name)))


@dataclass(frozen=True)
class Problem:
    """A run as a backend poses it to `integrate`.

    Attributes
    ----------
    name : str
        Name of its casadi integrators (part of their cache key).
    segments : sequence of Segment
        The scenario's segments (`schedule.segments`).
    models : sequence of SegmentModel
        The model on each segment.
    x0 : ndarray, shape (m,)
        The state at t = 0.
    n : int
        Number of inverters: the first 3n states are [Δω (rad/s), e_d, e_q (V)] per inverter
        (`polar` False) or [Δω, |E| (V), δ (rad)] (`polar` True), what the divergence check
        reads.
    polar : bool
    v_nom_v : float
        Nominal voltage (V, line-to-line rms) of the divergence band.
    omega_nom : float
        Nominal angular frequency (rad/s) of the frequency band.
    outputs : callable
        `Trajectory` → the named outputs (`SimulationResult.outputs`).
    cvodes_piece_s : float
        Longest CVODES piece (s): CVODES restarts at every piece start (default `CHECK_S`;
        ``inf``: a segment in one piece, checked at its end). scipy, which steps through the
        pieces without a restart, always checks every `CHECK_S`.
    watch : callable or None
        State rows (N, m) → (voltage magnitudes (V), frequency deviations (rad/s)), each (N, n),
        what the divergence check reads, for a state vector whose first 3n states are not the
        droop states above (a composition, `droopdesign.simulate.composed_phasor`); None: those.
    state_names : tuple of str
        The states' names (`SimulationResult.state_names`; empty where the backend gives
        none).
    """

    name: str
    segments: Sequence[Segment]
    models: Sequence[SegmentModel]
    x0: np.ndarray
    n: int
    polar: bool
    v_nom_v: float
    omega_nom: float
    outputs: Callable[[Trajectory], dict[str, np.ndarray]]
    cvodes_piece_s: float = CHECK_S
    watch: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]] | None = None
    state_names: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "x0", frozen(self.x0, float))
        object.__setattr__(self, "segments", tuple(self.segments))
        object.__setattr__(self, "models", tuple(self.models))


def integrate(
    problem: Problem,
    scenario: SimulationSpec,
    solver: str,
    cache: IntegratorCache | None = None,
) -> Trajectory:
    """Integrate `problem` through its segments (module docstring).

    Parameters
    ----------
    problem : Problem
    scenario : SimulationSpec
        Output grid (t_end_s, dt_s, s) and tolerances (rtol, atol).
    solver : {"cvodes", "scipy"}
    cache : IntegratorCache, optional
        CVODES integrators kept across runs; default: this run's own.
    """
    cache = IntegratorCache() if cache is None else cache
    check_run_size(problem.x0.size, scenario)
    grid = output_grid(scenario)
    budget = StepBudget(solver)
    x = np.array(problem.x0, float)
    ts, xs, idx = [np.array([0.0])], [x[None, :]], [np.zeros(1, int)]
    status, message = "ok", ""
    for k, (seg, model) in enumerate(zip(problem.segments, problem.models, strict=True)):
        if model.enter is not None:
            x = model.enter(x)
        t_k, x_k, status, message = _segment(
            problem, model, seg, x, grid, scenario, solver, cache, budget
        )
        ts.append(t_k)
        xs.append(x_k)
        idx.append(np.full(t_k.size, k))
        if status != "ok":
            break
        x = x_k[-1] if t_k.size else x

    t = np.concatenate(ts)
    keep = np.isin(t, grid)  # drop the extra points that only landed on event times
    return Trajectory(
        t_s=t[keep],
        states=np.concatenate(xs)[keep],
        segment=np.concatenate(idx)[keep],
        status=status,
        message=message,
        steps=budget.used,
    )


class _StepBoundReached(Exception):
    """Raised by the scipy stepper when the run's `StepBudget` is spent."""


def _segment(
    problem: Problem,
    model: SegmentModel,
    seg: Segment,
    x: np.ndarray,
    grid: np.ndarray,
    scenario: SimulationSpec,
    solver: str,
    cache: IntegratorCache,
    budget: StepBudget,
) -> tuple[np.ndarray, np.ndarray, str, str]:
    """One segment from `x`, piece by piece: (times, states, status, message); the run's
    steps are counted in `budget`, and a run that has spent it ends as failed."""
    if solver == names.CVODES:
        step = partial(_cvodes_piece, problem.name, model, scenario, cache, budget)
        piece_s = min(problem.cvodes_piece_s, CVODES_MAX_PIECE_S)
    else:
        t_bound = max(seg.t1, float(segment_times(grid, seg.t0, seg.t1)[-1]))
        step = _ScipySegment(problem, model, x, seg.t0, t_bound, scenario, budget).advance
        piece_s = CHECK_S
    ts, xs = [np.empty(0)], [np.empty((0, x.size))]
    for t0, t1 in _pieces(seg, piece_s):
        tout = segment_times(grid, t0, t1)
        try:
            xk = step(x, t0, tout)
        except _StepBoundReached:
            t_last = float(ts[-1][-1]) if ts[-1].size else t0
            return np.concatenate(ts), np.concatenate(xs), "failed", budget.reason(t_last)
        except RuntimeError as exc:
            raise_if_interrupted()  # CVODES fails its step on a SIGINT: not a failed run
            reason = f"{solver} failed in [{t0:g}, {t1:g}] s: {_reason(exc)}"
            return np.concatenate(ts), np.concatenate(xs), "failed", reason
        j = _first_bad_row(problem, model, xk, tout.size)
        if j is not None:
            ts.append(tout[:j])
            xs.append(xk[:j])
            reason = (
                f"voltage left {DIVERGENCE_PU:g} pu or frequency left "
                f"{DIVERGENCE_FREQ_REL:g} × nominal at t = {tout[min(j, tout.size - 1)]:.4g} s"
            )
            return np.concatenate(ts), np.concatenate(xs), "diverged", reason
        ts.append(tout)
        xs.append(xk)
        x = xk[-1]
        if budget.spent:  # a CVODES piece's rows are kept, then the run stops
            return np.concatenate(ts), np.concatenate(xs), "failed", budget.reason(t1)
    return np.concatenate(ts), np.concatenate(xs), "ok", ""


def _pieces(seg: Segment, piece_s: float) -> list[tuple[float, float]]:
    """`seg` cut into consecutive pieces of at most `piece_s` (s)."""
    out = []
    a = seg.t0
    while a < seg.t1 - 1e-12:
        t1 = seg.t1 if seg.t1 - a <= piece_s * (1 + 1e-9) else a + piece_s
        out.append((a, t1))
        a = t1
    return out


def _reason(exc: Exception) -> str:
    """The last non-empty line of a solver's message (CVODES' own reason)."""
    lines = [ln for ln in str(exc).strip().splitlines() if ln.strip()]
    return lines[-1] if lines else repr(exc)


def _magnitudes(problem: Problem, x: np.ndarray) -> np.ndarray:
    """The inverter voltage magnitudes (V), shape (N, n), of the state rows `x` (N, m)."""
    n = problem.n
    if problem.polar:
        return np.abs(x[:, 1 : 3 * n : 3])
    return np.hypot(x[:, 1 : 3 * n : 3], x[:, 2 : 3 * n : 3])


def _watch_of(problem: Problem, model: SegmentModel) -> Callable | None:
    """The divergence check's view of the states on `model`'s segment: the segment's own
    `SegmentModel.watch`, else the problem's, else None (the droop states come first)."""
    return model.watch if model.watch is not None else problem.watch


def _watched(problem: Problem, model: SegmentModel, x: np.ndarray) -> np.ndarray:
    """The inverter voltage magnitudes (V), shape (N, n), of finite state rows `x` (N, m) on
    `model`'s segment, by its watch (`_watch_of`) where it has one."""
    watch = _watch_of(problem, model)
    if watch is None:
        return _magnitudes(problem, x)
    if not np.all(np.isfinite(x)):
        return np.full((x.shape[0], problem.n), np.inf)
    return watch(x)[0]


def _first_bad_row(problem: Problem, model: SegmentModel, xk: np.ndarray, n_out: int) -> int | None:
    """The first row of `xk` (states on `model`'s segment) that is not finite, has an inverter
    voltage above `DIVERGENCE_PU` × nominal or a frequency deviation above
    `DIVERGENCE_FREQ_REL` × nominal; the row count of `xk` when it has fewer than the `n_out`
    requested (the scipy guard stopped it); None when every row is fine."""
    finite = np.isfinite(xk).all(axis=1)
    watch = _watch_of(problem, model)
    if watch is None:
        mag, dw = _magnitudes(problem, xk), xk[:, 0 : 3 * problem.n : 3]
    else:
        mag, dw = watch(np.where(finite[:, None], xk, 0.0))
    bad = (
        ~finite
        | ~(mag <= DIVERGENCE_PU * problem.v_nom_v).all(axis=1)
        | ~(np.abs(dw) <= DIVERGENCE_FREQ_REL * problem.omega_nom).all(axis=1)
    )
    if bad.any():
        return int(np.argmax(bad))
    return xk.shape[0] if xk.shape[0] < n_out else None


def _cvodes_piece(
    name: str,
    model: SegmentModel,
    scenario: SimulationSpec,
    cache: IntegratorCache,
    budget: StepBudget,
    x0: np.ndarray,
    t0: float,
    tout: np.ndarray,
) -> np.ndarray:
    """The states at `tout` (rows) of one piece from `x0` at `t0` (s), by CVODES; its steps
    counted in `budget`.

    Raises
    ------
    RuntimeError
        When CVODES fails (its step limit to an output time translated, `piece_step_limit`).
    """
    rel = np.round(tout - t0, 12)
    f, timed = _cvodes(name, model, rel, scenario, cache)
    p = np.append(model.params, t0) if timed else model.params
    stats: dict = {}
    try:
        out = call_integrator(f, x0, p, rel.size, stats)
    except RuntimeError as exc:
        if "CV_TOO_MUCH_WORK" not in str(exc):
            raise
        raise RuntimeError(
            f"more than {piece_step_limit(rel)} steps to one output time (step bound: "
            f"integrate.STEPS_PER_OUTPUT = {STEPS_PER_OUTPUT} + STEPS_PER_S = {STEPS_PER_S} "
            "per second of the output interval)"
        ) from None
    budget.add(stats.get("nsteps", 0))
    return out


class _ScipySegment:
    """One segment's scipy solver (DOP853, or Radau when stiff), advanced piece by piece
    without a restart: `solve_ivp`'s stepping and dense output, so the pieces of a segment
    give `solve_ivp`'s result over the whole segment. A step whose inverter voltage exceeds
    `GUARD_FACTOR` × the divergence band ends the segment (its rows stop short)."""

    def __init__(
        self,
        problem: Problem,
        model: SegmentModel,
        x0: np.ndarray,
        t0: float,
        t_bound: float,
        scenario: SimulationSpec,
        budget: StepBudget,
    ) -> None:
        from scipy.integrate import DOP853, Radau  # the scipy solver only (0.3 s of imports)

        method = Radau if model.stiff else DOP853
        self._solver = method(
            model.numpy, t0, np.array(x0, float), t_bound, rtol=scenario.rtol, atol=scenario.atol
        )
        self._dense: Callable | None = None
        self._problem = problem
        self._model = model
        self._v_guard = GUARD_FACTOR * DIVERGENCE_PU * problem.v_nom_v
        self._stopped = False
        self._budget = budget

    def advance(self, _x0: np.ndarray, _t0: float, tout: np.ndarray) -> np.ndarray:
        """The states at `tout` (rows; the piece's output times, after the previous piece's).

        Raises
        ------
        RuntimeError
            When the solver fails.
        _StepBoundReached
            When the run's step budget is spent.
        """
        s, rows, i = self._solver, [np.empty((0, self._solver.n))], 0
        while i < tout.size:
            if self._dense is not None:
                j = int(np.searchsorted(tout, s.t, side="right"))
                if j > i:
                    rows.append(self._dense(tout[i:j]).T)
                    i = j
                    continue
            if self._stopped or s.status != "running":
                break
            self._budget.add(1)
            if self._budget.spent:
                raise _StepBoundReached
            message = s.step()
            if s.status == "failed":
                raise RuntimeError(message)
            self._dense = s.dense_output()
            watched = _watched(self._problem, self._model, s.y[None, :])
            self._stopped = bool(np.max(watched) > self._v_guard)
        return np.concatenate(rows)


def _cvodes(
    name: str,
    model: SegmentModel,
    rel: np.ndarray,
    scenario: SimulationSpec,
    cache: IntegratorCache,
) -> tuple[ca.Function, bool]:
    """The CVODES integrator of `model` with outputs at `rel` (s from the piece start), from
    `cache` or built and kept there, and whether it takes the piece start as a last parameter.

    Building one (the SX expression and CVODES' setup, milliseconds) can cost more than a
    short run's integration.
    """
    opts = {**CVODES_OPTIONS, "abstol": float(scenario.atol), "reltol": float(scenario.rtol)}
    opts["max_num_steps"] = piece_step_limit(rel)
    key = (name, model.key, repr(sorted(opts.items())), rel.tobytes())
    hit = cache.get(key)
    if hit is not None:
        return hit
    rhs = model.casadi()
    if isinstance(rhs.x, ca.MX):  # the large networks' form: its Jacobian is dense
        opts["linear_solver"] = MX_LINEAR_SOLVER
    dae = {"x": rhs.x, "p": rhs.p, "ode": rhs.ode}
    if rhs.t is not None:
        start = type(rhs.t).sym("t_start")  # SX or MX, as the expression
        ode = ca.substitute(rhs.ode, rhs.t, rhs.t + start)
        dae = {"t": rhs.t, "x": rhs.x, "p": ca.vertcat(rhs.p, start), "ode": ode}
    f = ca.integrator(name, "cvodes", dae, 0.0, rel.tolist(), opts)  # floats, not np.float64
    entry = (f, rhs.t is not None)
    cache.put(key, entry)
    return entry
