"""The ``phasor`` backend: the nonlinear droop model whose linearization is A, in time.

States per inverter [Δω = ω − ω* (rad/s), e_d (V), e_q (V)] in the frame rotating at the
initial equilibrium frequency ω*; the network is algebraic (quasi-static), re-reduced whenever an event
changes it. The run starts at t = 0 from the computed equilibrium; events are applied between
integration segments. Two independent implementations of the right-hand side and integrator:
``cvodes`` (a casadi SX expression integrated by SUNDIALS CVODES, BDF) and ``scipy``
(`droopdesign.model.phasor_rhs` in numpy, integrated by `scipy.integrate.solve_ivp`, DOP853).
A CVODES integrator is built once per (network, tolerances, output grid relative to the segment
start) and reused by every segment of the run with them, the gains, set-points and operating
point being its parameters; an `IntegratorCache` handed to `PhasorSimulator` keeps them across
runs too (a caller running many gains on one network, e.g. a benchmark or a sweep task, then
builds one integrator; no caller in the package does yet). There is no module-level cache: a
simulator without one builds its integrators per run.
"""

from __future__ import annotations

import hashlib
import threading
from collections import OrderedDict
from dataclasses import dataclass, fields, replace

import casadi as ca
import numpy as np
from scipy.integrate import solve_ivp

from droopdesign.config import Config, SimulationSpec
from droopdesign.errors import ConfigError
from droopdesign.model import DroopSystem, OperatingPoint, equilibrium_state, injections, phasor_rhs
from droopdesign.network import Network, build_network
from droopdesign.simulate.base import SimulationResult

#: A run whose voltage leaves this band (× nominal) is stopped and marked ``diverged``.
DIVERGENCE_PU = 3.0


@dataclass(frozen=True)
class Segment:
    """An interval with constant set-points and network.

    `load_scale` (bus, factor) and `tripped` (line names) are the network events in force,
    `network_event` the index in ``scenario.events`` of the last of them (−1: none).
    """

    t0: float
    t1: float
    p0_w: np.ndarray
    q0_var: np.ndarray
    network: Network
    load_scale: tuple[tuple[str, float], ...] = ()
    tripped: tuple[str, ...] = ()
    network_event: int = -1


def segments(
    config: Config, system: DroopSystem, op: OperatingPoint, scenario: SimulationSpec
) -> list[Segment]:
    """Split the run at the event times; each segment carries its set-points and network."""
    p0, q0 = np.array(op.p0_w), np.array(op.q0_var)
    names = system.network.inverter_names
    scale: dict[str, float] = {}
    tripped: list[str] = []
    net_event = -1
    out = []
    t = 0.0
    net = system.network
    times = sorted({ev.t_s for ev in scenario.events if ev.t_s > 0.0})
    pending = list(scenario.events)
    for t_next in [*times, scenario.t_end_s]:
        changed = False
        last = None
        for ev in [e for e in pending if e.t_s <= t]:
            last = scenario.events.index(ev)
            pending.remove(ev)
            if ev.kind in ("p_step_rel", "q_step_rel", "p_step_w", "q_step_var"):
                i = names.index(ev.target)
                arr = p0 if ev.kind.startswith("p_") else q0
                base = (op.p0_w if ev.kind.startswith("p_") else op.q0_var)[i]
                arr[i] += ev.value * abs(base) if ev.kind.endswith("_rel") else ev.value
            elif ev.kind == "load_scale":
                scale[ev.target] = ev.value
                changed, net_event = True, last
            else:
                if ev.target not in tripped:
                    tripped.append(ev.target)
                changed, net_event = True, last
        if changed:
            try:
                net = build_network(config, load_scale=scale, tripped=tripped)
            except ConfigError as exc:
                raise ConfigError(
                    f"simulation.events[{last}]",
                    f"after this event the network cannot be reduced: {exc.rule}",
                ) from None
        out.append(
            Segment(
                t,
                t_next,
                p0.copy(),
                q0.copy(),
                net,
                tuple(scale.items()),
                tuple(tripped),
                net_event,
            )
        )
        t = t_next
    return out


def segment_times(grid: np.ndarray, t0: float, t1: float) -> np.ndarray:
    """The output times in (t0, t1], ending exactly on t1 (an event time need not be on the grid)."""
    tout = grid[(grid > t0 + 1e-12) & (grid <= t1 + 1e-12)]
    if tout.size == 0 or tout[-1] < t1 - 1e-12:
        tout = np.append(tout, t1)
    return tout


def _casadi_rhs(
    system: DroopSystem, op: OperatingPoint, y: np.ndarray, measure: np.ndarray | None = None
) -> tuple[ca.SX, ca.SX, ca.SX]:
    """The phasor right-hand side as casadi SX: (states x (3n), parameters p (7n), dx/dt).

    Only the network (`y`, `measure`) is built into the expression; the set-points, the gains and
    the operating point enter through p (see `_rhs_params`), so one integrator serves every run on
    the same network (`_cvodes_integrator` caches by network, not by `system` or `op`).
    """
    n = system.n
    x = ca.SX.sym("x", 3 * n)
    par = ca.SX.sym("p", 7 * n)
    w, ed, eq = x[0::3], x[1::3], x[2::3]
    gm, bm = ca.DM(y.real), ca.DM(y.imag)
    i_d = ca.mtimes(gm, ed) - ca.mtimes(bm, eq)
    i_q = ca.mtimes(bm, ed) + ca.mtimes(gm, eq)
    vd, vq = ed, eq  # measured at the sources, or at the PCCs v = M·e (`Network.measure`)
    if measure is not None:
        mr, mi = ca.DM(measure.real), ca.DM(measure.imag)
        vd = ca.mtimes(mr, ed) - ca.mtimes(mi, eq)
        vq = ca.mtimes(mi, ed) + ca.mtimes(mr, eq)
    p = vd * i_d + vq * i_q
    q = vq * i_d - vd * i_q
    mag = ca.sqrt(ed * ed + eq * eq)
    wf, kp, kv, w_shift, e0 = (par[k * n : (k + 1) * n] for k in range(2, 7))
    dw = -wf * (w + w_shift) - kp * wf * (p - par[:n])
    dmag = -wf * (mag - e0) - kv * wf * (q - par[n : 2 * n])
    ded = ed / mag * dmag - eq * w
    deq = eq / mag * dmag + ed * w
    rhs = ca.reshape(ca.horzcat(dw, ded, deq).T, 3 * n, 1)
    return x, par, rhs


def _rhs_params(system: DroopSystem, op: OperatingPoint, seg: Segment) -> np.ndarray:
    """The parameter vector p of `_casadi_rhs` for segment `seg`, shape (7n,).

    p = [P0 (W), Q0 (var), wf (rad/s), kp (rad/s per W), kv / basis_scale (V LL rms per var),
    ω − ω0 (rad/s, the frame's offset from each inverter's nominal frequency), E0 (V LL rms)].
    """
    n, g = system.n, system.gains
    parts = (
        seg.p0_w,
        seg.q0_var,
        g.wf,
        g.kp,
        g.kv / system.basis_scale,
        op.omega_rad_s - op.omega0,
        op.e0_ll_v,
    )
    return np.concatenate([np.broadcast_to(np.asarray(v, float), (n,)) for v in parts])


#: CVODES settings of the phasor backend: BDF with Newton iteration (CVODES' defaults).
#: Measured on the paper's 1 s scenario (10 001 outputs): at rtol 1e-6...1e-10 the run costs
#: the same with Adams, BDF or functional iteration (about 1.2 ms of the ~2 ms are CVODES'
#: per-output-point interpolation, the rest ~150-300 steps), and BDF is the more accurate at
#: equal tolerance (Adams' error is up to 80x larger on the outputs with a small range); Adams is
#: faster only at rtol <= 1e-12. ``max_num_steps`` only guards against runaway runs.
CVODES_OPTIONS: dict = {"max_num_steps": 1_000_000}


class IntegratorCache:
    """CVODES integrators of the phasor model kept across runs, least recently used dropped.

    Explicit state owned by its caller (e.g. one per sweep task): pass it to `PhasorSimulator`.
    Thread-safe. Entries are keyed by everything an integrator is built from (see
    `_cvodes_integrator`), so a cache never changes a result, only its cost.
    """

    def __init__(self, max_entries: int = 32) -> None:
        self._items: OrderedDict = OrderedDict()
        self._max = int(max_entries)
        self._lock = threading.Lock()

    def get(self, key: tuple) -> ca.Function | None:
        with self._lock:
            f = self._items.get(key)
            if f is not None:
                self._items.move_to_end(key)
            return f

    def put(self, key: tuple, f: ca.Function) -> None:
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


def _network_digest(net: Network) -> bytes:
    """A digest of every field of `net` (arrays by dtype, shape and bytes, also inside tuples)."""
    h = hashlib.blake2b(digest_size=20)

    def feed(v: object) -> None:
        if isinstance(v, np.ndarray):
            h.update(f"<{v.dtype.str}{v.shape}>".encode())
            h.update(np.ascontiguousarray(v).tobytes())
        elif isinstance(v, tuple | list):
            h.update(b"(")
            for item in v:
                feed(item)
            h.update(b")")
        else:
            h.update(f"{v!r};".encode())

    for field in fields(net):
        h.update(field.name.encode())
        feed(getattr(net, field.name))
    return h.digest()


def _cvodes_integrator(
    system: DroopSystem,
    op: OperatingPoint,
    net: Network,
    digest: bytes,
    rel: np.ndarray,
    rtol: float,
    atol: float,
    cache: IntegratorCache,
) -> ca.Function:
    """The CVODES integrator of the phasor model on `net`, output at the times `rel` (s, from 0).

    Cached by (number of inverters, `digest` of `net`, CVODES options and tolerances, `rel`):
    everything else enters through the parameters (`_rhs_params`). Building one (the SX
    expression and CVODES' setup, 2-3 ms for three inverters) costs more than the
    integration of the paper's 1 s scenario.
    """
    opts = {**CVODES_OPTIONS, "abstol": float(atol), "reltol": float(rtol)}
    key = (system.n, digest, repr(sorted(opts.items())), rel.tobytes())
    f = cache.get(key)
    if f is not None:
        return f
    x, par, rhs = _casadi_rhs(system, op, net.y_reduced, net.measure)
    dae = {"x": x, "p": par, "ode": rhs}
    f = ca.integrator("phasor", "cvodes", dae, 0.0, rel.tolist(), opts)  # floats, not np.float64
    cache.put(key, f)
    return f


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


class PhasorSimulator:
    """The ``phasor`` backend (see the module docstring); `solver` is ``cvodes`` or ``scipy``.

    `cache` (optional) keeps the quasi-static level's CVODES integrators across runs.
    """

    name = "phasor"

    def __init__(self, solver: str = "cvodes", cache: IntegratorCache | None = None) -> None:
        if solver not in ("cvodes", "scipy"):
            raise ValueError(f"phasor solver must be 'cvodes' or 'scipy', got {solver!r}")
        self.solver = solver
        self.cache = cache

    def run(
        self,
        config: Config,
        system: DroopSystem,
        op: OperatingPoint,
        scenario: SimulationSpec,
        initial_state: np.ndarray | None = None,
    ) -> SimulationResult:
        """Simulate `scenario` from the equilibrium `op` (or from `initial_state`, shape (3n,)).

        At ``scenario.fidelity = "dynamic_network"`` the dynamic-network model is integrated
        instead, from its own equilibrium (see `droopdesign.simulate.phasor_dynamic`), and at
        ``"dynamic_network_epll"`` the E-PLL level's (`droopdesign.simulate.phasor_epll`).
        """
        if scenario.fidelity == "dynamic_network":
            from droopdesign.simulate.phasor_dynamic import simulate_dynamic

            return simulate_dynamic(config, system, scenario, self.solver, initial_state)
        if scenario.fidelity == "dynamic_network_epll":
            from droopdesign.simulate.phasor_epll import simulate_epll

            return simulate_epll(config, system, scenario, self.solver, initial_state)
        grid = np.arange(0.0, scenario.t_end_s + 0.5 * scenario.dt_s, scenario.dt_s)
        x = equilibrium_state(op) if initial_state is None else np.asarray(initial_state, float)
        ts, xs = [np.array([0.0])], [x[None, :]]
        status, message = "ok", ""
        vmax = DIVERGENCE_PU * system.network.voltage_v
        segs_list = segments(config, system, op, scenario)
        rows = np.zeros(len(segs_list), int)  # output rows of each segment, in order
        rows[0] = 1  # the initial point
        drop = []  # rows that only land on an event time, off the output grid
        # digests of this run's networks by id, and the integrators (this run's, or kept)
        kept = self.cache if self.cache is not None else IntegratorCache()
        cache: dict = {"integrators": kept}
        for k, seg in enumerate(segs_list):
            tout = segment_times(grid, seg.t0, seg.t1)
            try:
                xk = self._integrate(system, op, seg, x, tout, scenario, cache)
            except RuntimeError as exc:
                status, message = (
                    "failed",
                    f"{self.solver} failed in [{seg.t0:g}, {seg.t1:g}] s: {str(exc).splitlines()[0]}",
                )
                break
            j = _first_diverged(xk, vmax)
            if j is not None:
                ts.append(tout[:j])
                xs.append(xk[:j])
                rows[k] += j
                status, message = (
                    "diverged",
                    f"voltage left {DIVERGENCE_PU:g} pu at t = {tout[j]:.4g} s",
                )
                break
            ts.append(tout)
            xs.append(xk)
            rows[k] += tout.size
            if tout[-1] not in grid:  # only the last point of a segment can be off the grid
                drop.append((k, int(rows.sum()) - 1))
            x = xk[-1]
        t = np.concatenate(ts)
        states = np.concatenate(xs)
        if drop:
            keep = np.ones(t.size, bool)
            for k, i in drop:
                keep[i] = False
                rows[k] -= 1
            t, states = t[keep], states[keep]
        outputs = _outputs(config, system, segs_list, rows, states, op.omega_rad_s)
        return SimulationResult(
            backend=f"phasor/{self.solver}",
            status=status,
            t_s=t,
            outputs=outputs,
            states=states,
            message=message,
        )

    def _integrate(
        self,
        system: DroopSystem,
        op: OperatingPoint,
        seg: Segment,
        x0: np.ndarray,
        tout: np.ndarray,
        scenario: SimulationSpec,
        cache: dict,
    ) -> np.ndarray:
        if self.solver == "cvodes":
            # the model is autonomous: integrate on the grid relative to the segment start, and
            # reuse the integrator for segments (and runs) with the same network and relative grid
            rel = np.round(tout - seg.t0, 12)
            digest = cache.get(id(seg.network))
            if digest is None:
                digest = cache[id(seg.network)] = _network_digest(seg.network)
            f = _cvodes_integrator(
                system,
                op,
                seg.network,
                digest,
                rel,
                scenario.rtol,
                scenario.atol,
                cache["integrators"],
            )
            return call_integrator(f, x0, _rhs_params(system, op, seg), rel.size)
        s = replace(system, network=seg.network)
        o = replace(op, p0_w=seg.p0_w, q0_var=seg.q0_var)
        sol = solve_ivp(
            lambda _t, xx: phasor_rhs(xx, s, o),
            (seg.t0, seg.t1),
            x0,
            method="DOP853",
            t_eval=tout,
            rtol=scenario.rtol,
            atol=scenario.atol,
        )
        if sol.status != 0:
            raise RuntimeError(sol.message)
        return sol.y.T


def _first_diverged(xk: np.ndarray, vmax: float) -> int | None:
    """The first row of `xk` (states, shape (N, 3n)) that is not finite or has some |e| > `vmax`
    (V), or None when every row is fine."""
    m2 = xk[:, 1::3] ** 2 + xk[:, 2::3] ** 2
    finite = np.isfinite(xk)
    if finite.all() and m2.max() <= vmax * vmax:
        return None
    return int(np.argmax(~finite.all(axis=1) | ~(m2 <= vmax * vmax).all(axis=1)))


def _outputs(
    config: Config,
    system: DroopSystem,
    segs: list[Segment],
    seg_rows: np.ndarray,
    states: np.ndarray,
    omega_frame: float,
) -> dict[str, np.ndarray]:
    """The named output signals of `states` (see `SimulationResult`).

    `seg_rows` (one per segment of `segs`) counts the consecutive rows of `states` that belong to
    each segment; `omega_frame` (rad/s) is the frame's frequency.
    """
    e = states[:, 1::3] + 1j * states[:, 2::3]
    s = np.empty_like(e)
    s_load = np.empty((e.shape[0], len(system.network.bus_names)), complex)
    start = 0
    for seg, count in zip(segs, seg_rows, strict=True):
        rows, start = slice(start, start + count), start + count
        if count == 0:
            continue
        er = e[rows]
        s[rows] = injections(er, seg.network.y_reduced, seg.network.measure)
        vb = np.zeros((count, s_load.shape[1]), complex)
        vb[:, seg.network.inverter_bus] = er
        vb[:, seg.network.other_bus] = er @ seg.network.recover.T
        s_load[rows] = (vb.real**2 + vb.imag**2) * np.conj(seg.network.load_admittance)
    out: dict[str, np.ndarray] = {}
    f_hz = (states[:, 0::3] + omega_frame) / (2 * np.pi)
    v_ll = np.abs(e)
    for i, name in enumerate(system.network.inverter_names):
        out[f"{name}.f_hz"] = f_hz[:, i]
        out[f"{name}.v_ll_v"] = v_ll[:, i]
        out[f"{name}.p_w"] = s[:, i].real
        out[f"{name}.q_var"] = s[:, i].imag
    for k, bus in enumerate(config.buses):
        if bus.load is not None:
            out[f"load@{bus.name}.p_w"] = s_load[:, k].real
            out[f"load@{bus.name}.q_var"] = s_load[:, k].imag
    return out
