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
  give CVODES longer pieces, `Problem.cvodes_piece_s`: a CVODES piece is a restart);
- ``cvodes``: SUNDIALS CVODES (BDF, Newton; `CVODES_OPTIONS`, at most `MAX_STEPS` steps per
  `CHECK_S` of a piece, so a piece needing more is a failed run, not a long wait; each piece
  a restart, which costs the quasi-static level about 2x its one-call-per-segment time on the
  paper's scenario, benchmarks/bench_simulate.py) on the output times
  relative to the piece start (a non-autonomous right-hand side gets the piece start as an
  extra parameter), so one integrator serves every piece, segment and run with the same
  expression and relative grid; integrators are kept in the `IntegratorCache` handed in (an
  object owned by the caller, never module state), keyed by the content of everything they
  are built from, so a cache changes the cost of a run, never its result;
- ``scipy``: DOP853, or Radau for a segment its backend marks stiff, stepped through the
  pieces of a segment without a restart (`solve_ivp`'s stepping and dense output: the pieces
  change nothing but where the check runs), with a guard far beyond the divergence band;
- a wall-time bound per run (`wall_limit_s`: `WALL_S_PER_SIM_S` per simulated second, at
  least `WALL_FLOOR_S`): a run that needs longer (a step of 1e6 × rated power) ends as a
  ``failed`` run with the reason, never a hang. The bound is a SIGALRM timer, so it applies
  where the run is on the main thread (the CLI, process-pool sweep workers); CVODES checks
  Python's signals at its steps, so the timer stops it mid-call;
- the trajectory (t, states, segment of every row) on the scenario's output grid (the extra
  points that only land on event times dropped), with its status and message.
"""

from __future__ import annotations

import hashlib
import signal
import threading
from collections import OrderedDict
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, fields, is_dataclass
from functools import partial

import casadi as ca
import numpy as np
from scipy.integrate import DOP853, Radau

from droopdesign import names
from droopdesign._arrays import frozen
from droopdesign._interrupt import raise_if_interrupted, restore_stderr, silence_stderr
from droopdesign.config import SimulationSpec
from droopdesign.simulate.schedule import Segment, output_grid, segment_times

#: A run whose inverter voltage leaves this band (× nominal) is stopped and marked ``diverged``.
DIVERGENCE_PU = 3.0
#: A run whose frequency deviation exceeds this fraction of the nominal is marked ``diverged``.
DIVERGENCE_FREQ_REL = 0.5
#: Longest piece of a segment integrated before the divergence check (s).
CHECK_S = 0.05
#: CVODES step limit per piece of `CHECK_S` (a longer piece gets as many per `CHECK_S`).
MAX_STEPS = 100_000
#: The scipy path's terminal guard: this many times the divergence band.
GUARD_FACTOR = 1e3
#: CVODES settings: BDF with Newton iteration (CVODES' defaults). Measured on the paper's 1 s
#: quasi-static scenario (10 001 outputs): at rtol 1e-6...1e-10 the run costs the same with
#: Adams, BDF or functional iteration (most of it is CVODES' per-output-point interpolation, the
#: rest ~150-300 steps), and BDF is the more accurate at equal tolerance (Adams' error is up to
#: 80x larger on the outputs with a small range); Adams is faster only at rtol <= 1e-12.
CVODES_OPTIONS: Mapping[str, object] = {"max_num_steps": MAX_STEPS}
#: From this many inverters on, a phasor model's casadi right-hand side is MX (the dense network products
#: kept as matrix products) instead of SX (expanded to scalars): CVODES' Jacobian of the SX form
#: of a dense 100-inverter network took 11.5 s to build per integrator, the MX form 0.2 s, for
#: 0.26 s instead of 0.18 s per 0.1 s simulated (results/benchmarks/study100.md). Below it the
#: SX form (every shipped config, bit for bit as before). The quasi-static and dynamic phasor
#: models use it.
MX_MIN_INVERTERS = 30
#: CVODES' linear solver for the MX form: its Jacobian is dense (the network's products are
#: dense matrix products), where the default sparse LU (csparse) is slow. The 100-inverter
#: feeder's dynamic phasor run (762 states, 0.6 s): 8.3 s with LAPACK's LU against the 20 s
#: wall-time limit exceeded with csparse (scipy's BDF on the numpy rhs: 0.9 s).
MX_LINEAR_SOLVER = "lapacklu"

#: Wall-time bound of a run (s): this many seconds per simulated second (`t_end_s`) ...
WALL_S_PER_SIM_S = 20.0
#: ... and at least this many (s).
WALL_FLOOR_S = 20.0


def wall_limit_s(scenario: SimulationSpec) -> float:
    """The wall-time bound (s) of a run of `scenario`: `WALL_S_PER_SIM_S` × t_end_s, at
    least `WALL_FLOOR_S`."""
    return max(WALL_FLOOR_S, WALL_S_PER_SIM_S * float(scenario.t_end_s))


class WallTimeExceeded(Exception):
    """Raised by `WallClock`'s timer in the running code when a run's bound has passed."""


class WallClock:
    """A SIGALRM timer of `limit_s` seconds (on the main thread; elsewhere it never fires).

    Use as a context manager; `expired` tells whether it fired. Its handler raises
    `WallTimeExceeded` once (inside CVODES that fails the step: `_segment` then reads
    `expired`).
    """

    def __init__(self, limit_s: float) -> None:
        self.limit_s = float(limit_s)
        self.expired = False
        self._old: object = None
        self._armed = False
        self._saved_fd: int | None = None

    def _fire(self, signum: int, frame: object) -> None:
        if not self.expired:
            self.expired = True
            # CVODES prints its own failure on stderr: the verdict says it
            self._saved_fd = silence_stderr()
            raise WallTimeExceeded(f"wall-time limit of {self.limit_s:g} s exceeded")

    def __enter__(self) -> WallClock:
        if threading.current_thread() is threading.main_thread() and hasattr(signal, "SIGALRM"):
            self._old = signal.signal(signal.SIGALRM, self._fire)
            signal.setitimer(signal.ITIMER_REAL, self.limit_s)
            self._armed = True
        return self

    def __exit__(self, *exc: object) -> None:
        restore_stderr(self._saved_fd)
        self._saved_fd = None
        if self._armed:
            signal.setitimer(signal.ITIMER_REAL, 0.0)
            signal.signal(signal.SIGALRM, self._old)  # type: ignore[arg-type]
            self._armed = False

    def reason(self) -> str:
        """The failed run's reason."""
        return (
            f"wall-time limit of {self.limit_s:g} s exceeded ({WALL_S_PER_SIM_S:g} s per "
            f"simulated second, at least {WALL_FLOOR_S:g} s): stopped"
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


def call_integrator(f: ca.Function, x0: np.ndarray, p: np.ndarray, n_out: int) -> np.ndarray:
    """Evaluate a casadi integrator into numpy memory (no DM conversion): shape (n_out, n_x).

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
    """

    key: bytes
    casadi: Callable[[], CasadiRhs]
    numpy: Callable[[float, np.ndarray], np.ndarray]
    params: np.ndarray
    enter: Callable[[np.ndarray], np.ndarray] | None = None
    stiff: bool = False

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
    """

    t_s: np.ndarray
    states: np.ndarray
    segment: np.ndarray
    status: str
    message: str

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
    grid = output_grid(scenario)
    x = np.array(problem.x0, float)
    ts, xs, idx = [np.array([0.0])], [x[None, :]], [np.zeros(1, int)]
    status, message = "ok", ""
    with WallClock(wall_limit_s(scenario)) as clock:
        for k, (seg, model) in enumerate(zip(problem.segments, problem.models, strict=True)):
            try:
                if model.enter is not None:
                    x = model.enter(x)
                t_k, x_k, status, message = _segment(
                    problem, model, seg, x, grid, scenario, solver, cache, clock
                )
            except WallTimeExceeded:  # fired in Python code, between solver calls
                t_k, x_k, status, message = np.empty(0), np.empty((0, x.size)), "failed", ""
            if clock.expired and status != "ok":
                message = clock.reason()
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
    )


def _segment(
    problem: Problem,
    model: SegmentModel,
    seg: Segment,
    x: np.ndarray,
    grid: np.ndarray,
    scenario: SimulationSpec,
    solver: str,
    cache: IntegratorCache,
    clock: WallClock,
) -> tuple[np.ndarray, np.ndarray, str, str]:
    """One segment from `x`, piece by piece: (times, states, status, message); a piece
    stopped by `clock` ends it as failed (raised as `WallTimeExceeded` in Python code)."""
    if solver == names.CVODES:
        step = partial(_cvodes_piece, problem.name, model, scenario, cache)
    else:
        t_bound = max(seg.t1, float(segment_times(grid, seg.t0, seg.t1)[-1]))
        step = _ScipySegment(problem, model, x, seg.t0, t_bound, scenario).advance
    ts, xs = [np.empty(0)], [np.empty((0, x.size))]
    piece_s = problem.cvodes_piece_s if solver == names.CVODES else CHECK_S
    for t0, t1 in _pieces(seg, piece_s):
        tout = segment_times(grid, t0, t1)
        try:
            xk = step(x, t0, tout)
        except (RuntimeError, WallTimeExceeded) as exc:
            raise_if_interrupted()  # CVODES fails its step on a SIGINT: not a failed run
            if clock.expired:
                return np.concatenate(ts), np.concatenate(xs), "failed", clock.reason()
            reason = f"{solver} failed in [{t0:g}, {t1:g}] s: {_reason(exc)}"
            return np.concatenate(ts), np.concatenate(xs), "failed", reason
        j = _first_bad_row(problem, xk, tout.size)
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


def _first_bad_row(problem: Problem, xk: np.ndarray, n_out: int) -> int | None:
    """The first row of `xk` that is not finite, has an inverter voltage above `DIVERGENCE_PU`
    × nominal or a frequency deviation above `DIVERGENCE_FREQ_REL` × nominal; the row count
    of `xk` when it has fewer than the `n_out` requested (the scipy guard stopped it); None
    when every row is fine."""
    dw = xk[:, 0 : 3 * problem.n : 3]
    bad = (
        ~np.isfinite(xk).all(axis=1)
        | ~(_magnitudes(problem, xk) <= DIVERGENCE_PU * problem.v_nom_v).all(axis=1)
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
    x0: np.ndarray,
    t0: float,
    tout: np.ndarray,
) -> np.ndarray:
    """The states at `tout` (rows) of one piece from `x0` at `t0` (s), by CVODES.

    Raises
    ------
    RuntimeError
        When CVODES fails.
    """
    rel = np.round(tout - t0, 12)
    f, timed = _cvodes(name, model, rel, scenario, cache)
    p = np.append(model.params, t0) if timed else model.params
    return call_integrator(f, x0, p, rel.size)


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
    ) -> None:
        method = Radau if model.stiff else DOP853
        self._solver = method(
            model.numpy, t0, np.array(x0, float), t_bound, rtol=scenario.rtol, atol=scenario.atol
        )
        self._dense: Callable | None = None
        self._problem = problem
        self._v_guard = GUARD_FACTOR * DIVERGENCE_PU * problem.v_nom_v
        self._stopped = False

    def advance(self, _x0: np.ndarray, _t0: float, tout: np.ndarray) -> np.ndarray:
        """The states at `tout` (rows; the piece's output times, after the previous piece's).

        Raises
        ------
        RuntimeError
            When the solver fails.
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
            message = s.step()
            if s.status == "failed":
                raise RuntimeError(message)
            self._dense = s.dense_output()
            self._stopped = bool(np.max(_magnitudes(self._problem, s.y[None, :])) > self._v_guard)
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
    opts["max_num_steps"] = int(MAX_STEPS * max(1.0, np.ceil(float(rel[-1]) / CHECK_S - 1e-9)))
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
