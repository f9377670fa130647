"""Operating point of the droop system, in both modes of SPEC §3.

- ``dispatch`` (the paper's): each inverter's P and Q are given. The voltage magnitudes and
  angles (2n − 1 unknowns, one angle is the reference) are fitted to the 2n powers by least
  squares, because published data is rounded; the residual is reported. The set-points are then
  taken as the realized powers and voltages, so the point is an exact equilibrium of the model.
- ``droop``: set-points E0, ω0, P0, Q0 are given; the droop power flow (one common frequency ω*)
  is solved by Newton's method, vectorized over a batch of gains.

Voltages are line-to-line rms phasors (V) in a frame rotating at ω*, with the first inverter's
angle as reference.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from droopdesign import names
from droopdesign._arrays import frozen
from droopdesign.errors import OperatingPointError
from droopdesign.model.system import DroopSystem

#: An operating point whose inverter voltages leave this band (× nominal) is rejected.
VOLTAGE_BAND = (0.5, 1.5)
#: Inverters from which the dispatch power flow is solved first on the sparse, unreduced
#: network (`sparse_dispatch`); the Kron-reduced Y is dense, its Jacobian's QR O(n³).
SPARSE_MIN_INVERTERS = 200


@dataclass(frozen=True)
class OperatingPoint:
    """An exact equilibrium of the droop model.

    Attributes
    ----------
    mode : str
    e : ndarray of complex, shape (n,)
        Inverter voltage phasors (V, line-to-line rms), first inverter at angle 0.
    bus_voltages : ndarray of complex, shape (n_bus,)
    omega_rad_s : float
        Equilibrium (common) angular frequency ω* (rad/s).
    p_w, q_var : ndarray, shape (n,)
        Realized three-phase powers (W, var) at the equilibrium.
    p0_w, q0_var, e0_ll_v, omega0 : ndarray, shape (n,)
        Set-points for which this is an exact equilibrium: P0 (W), Q0 (var), E0 as a
        line-to-line rms magnitude (V), ω0 (rad/s).
    residual_p_w, residual_q_var : ndarray, shape (n,)
        ``dispatch``: dispatched minus realized power. ``droop``: the power-flow mismatch.
    iterations : int
    """

    mode: str
    e: np.ndarray
    bus_voltages: np.ndarray
    omega_rad_s: float
    p_w: np.ndarray
    q_var: np.ndarray
    p0_w: np.ndarray
    q0_var: np.ndarray
    e0_ll_v: np.ndarray
    omega0: np.ndarray
    residual_p_w: np.ndarray
    residual_q_var: np.ndarray
    iterations: int


def _matvec(a: np.ndarray, x: np.ndarray) -> np.ndarray:
    """a·x for x (..., n) and one matrix a (n, n) or one per design (batch, n, n)."""
    return x @ a.T if a.ndim == 2 else (a @ x[..., None])[..., 0]


def injections(e: np.ndarray, y: np.ndarray, measure: np.ndarray | None = None) -> np.ndarray:
    """Measured three-phase complex power S = v·conj(Y e) (VA) of each source; e: (..., n).

    v = e (the power the source injects) or, with `measure` (`Network.measure`, a coupling
    impedance), the voltages v = measure·e at the measurement points. `y` and `measure` are
    (n, n), or (batch, n, n) with one per design.
    """
    v = e if measure is None else _matvec(measure, e)
    return v * np.conj(_matvec(y, e))


def polar_jacobian(
    e: np.ndarray, y: np.ndarray, measure: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Derivatives of S = v·conj(Y e) (see `injections`) against the angles and magnitudes of e
    (`y`, `measure` one for all or one per design, as `injections`).

    Returns
    -------
    ds_dtheta, ds_dmag : ndarray of complex, shape (..., n, n)
        ``[..., i, j]`` = ∂S_i/∂θ_j (VA/rad) and ∂S_i/∂|e_j| (VA/V).
    """
    n = e.shape[-1]
    m = np.eye(n) if measure is None else measure
    cur = _matvec(y, e)
    v = e if measure is None else _matvec(measure, e)
    unit = e / np.abs(e)
    # dS_i = (M de)_i·conj(I_i) + v_i·conj((Y de)_i) with de_j = j·e_j dθ_j or unit_j d|e_j|
    ds_dtheta = 1j * (
        m * (e[..., None, :] * np.conj(cur)[..., :, None])
        - v[..., :, None] * np.conj(y * e[..., None, :])
    )
    ds_dmag = m * (unit[..., None, :] * np.conj(cur)[..., :, None]) + v[..., :, None] * np.conj(
        y * unit[..., None, :]
    )
    return ds_dtheta, ds_dmag


def operating_point(system: DroopSystem) -> OperatingPoint:
    """Solve the operating point of `system` with its configured gains.

    Raises
    ------
    OperatingPointError
        If no operating point exists (no power-flow solution, or voltages outside 0.5–1.5 pu).
    """
    if system.fixed_equilibrium:
        return _dispatch(system)
    g = system.gains if system.flow_gains is None else system.flow_gains
    bad = np.flatnonzero(np.isnan(g.kp) | np.isnan(g.kv))
    if bad.size:
        raise OperatingPointError(
            f"inverters[{int(bad[0])}]",
            f"the droop power flow has no steady state for inverter "
            f"{system.network.inverter_names[int(bad[0])]!r} (a grid-following unit's Q–V "
            "support acts on its PCC voltage, which no droop law of the flow gives)",
        )
    res = solve_droop_batch(system, g.kp[None, :], g.kv[None, :])
    if not res.converged[0]:
        raise OperatingPointError(
            "operating_point",
            "the droop power flow has no solution (Newton did not converge); check the "
            "set-points p_w, q_var, e0_v, f0_hz against the loads and lines",
        )
    e = res.e[0]
    _check_band(system, e)
    s = injections(e, system.network.y_reduced, system.network.measure)
    c = system.basis_scale
    return OperatingPoint(
        mode=names.DROOP,
        e=frozen(e),
        bus_voltages=frozen(system.network.bus_voltages(e)),
        omega_rad_s=float(res.omega[0]),
        p_w=frozen(s.real),
        q_var=frozen(s.imag),
        p0_w=system.p_set_w,
        q0_var=system.q_set_var,
        e0_ll_v=frozen(system.e0_basis_v / c),
        omega0=system.omega0,
        residual_p_w=frozen(res.residual[0, : system.n]),
        residual_q_var=frozen(res.residual[0, system.n :]),
        iterations=int(res.iterations),
    )


def _check_band(system: DroopSystem, e: np.ndarray) -> None:
    pu = np.abs(e) / system.network.voltage_v
    lo, hi = VOLTAGE_BAND
    bad = np.flatnonzero((pu < lo) | (pu > hi))
    if bad.size:
        k = int(bad[0])
        raise OperatingPointError(
            f"inverters[{k}]",
            f"the operating point puts inverter {system.network.inverter_names[k]!r} at "
            f"{pu[k]:.3f} pu voltage (outside {lo}–{hi} pu): no usable operating point",
        )


def unpack_unknowns(u: np.ndarray, n: int) -> np.ndarray:
    """Voltage phasors e (..., n) of Newton unknowns u (the inverse of `droop_unknowns`)."""
    theta = np.concatenate([np.zeros(u.shape[:-1] + (1,)), u[..., : n - 1]], axis=-1)
    return u[..., n - 1 : 2 * n - 1] * np.exp(1j * theta)


def gauss_newton(
    residual: Callable[[np.ndarray], np.ndarray],
    jacobian: Callable[[np.ndarray], np.ndarray],
    u0: np.ndarray,
    max_iter: int = 30,
) -> tuple[np.ndarray, int] | None:
    """Gauss–Newton least squares from `u0` (steps by LAPACK's blocked QR, ``gelsy``); returns
    (u, iterations) once the steps, below 1e-13 of u, no longer shrink (rounding); else None.

    The dispatch power flow starts here: it reaches the solution MINPACK's Levenberg–Marquardt
    finds (to 1e-13 on the shipped configs) in fewer, BLAS-3 steps, where MINPACK's unblocked
    QR is scalar O(n³) per iteration and scipy.optimize costs 0.2 s of imports; LM is the
    fallback when Gauss–Newton fails or lands outside the dispatch's rules.
    """
    import scipy.linalg

    u = np.asarray(u0, float).copy()
    last = np.inf
    for k in range(1, max_iter + 1):
        step = scipy.linalg.lstsq(jacobian(u), residual(u), lapack_driver="gelsy")[0]
        size = float(np.linalg.norm(step))
        if not np.isfinite(size):
            return None
        if last <= 1e-13 * np.linalg.norm(u) and size >= last:
            return u, k - 1  # converged: the steps no longer shrink (rounding)
        u -= step
        last = size
    return None


def _sparse_jacobians(
    ybus: Any, v: np.ndarray, ib: np.ndarray, other: np.ndarray
) -> tuple[np.ndarray, Any, np.ndarray, Any]:
    """(S, J, g, G) of the unreduced dispatch power flow at the bus voltages `v` (V): the
    inverters' powers S (VA), their real Jacobian J over the unknowns (`sparse_dispatch`),
    Kirchhoff's mismatch g (A) at the `other` buses and its Jacobian G (sparse)."""
    import scipy.sparse as sp

    nb, no = v.size, other.size
    cur = ybus @ v
    mag = np.abs(v[ib])
    rows = np.concatenate([ib[1:], ib, other, other])
    vals = np.concatenate([1j * v[ib[1:]], v[ib] / mag, np.ones(no), np.full(no, 1j)])
    d = sp.csr_matrix((vals, (rows, np.arange(rows.size))), shape=(nb, rows.size))
    yd = (ybus @ d).tocsr()
    js = sp.diags(np.conj(cur[ib])) @ d[ib] + sp.diags(v[ib]) @ yd[ib].conjugate()
    s = v[ib] * np.conj(cur[ib])
    g = cur[other]
    return (
        s,
        sp.vstack([js.real, js.imag]).tocsr(),
        np.concatenate([g.real, g.imag]),
        sp.vstack([yd[other].real, yd[other].imag]).tocsr(),
    )


def sparse_dispatch(system: DroopSystem, max_iter: int = 30) -> tuple[np.ndarray, int] | None:
    """The dispatch power flow by Gauss–Newton on the sparse, unreduced network: unknowns the
    inverters' angles (less the first) and magnitudes and the other buses' voltages (V),
    min ‖S − S_set‖² subject to Kirchhoff's current law at the buses without an inverter
    and the other buses put back on it (the Kron recovery) after each step, so each step is
    the dense path's Gauss–Newton step on the reduced problem, here one sparse LU of the KKT
    system [[I, −J, 0], [Jᵀ, 0, Gᵀ], [0, G, 0]] where the dense path's QR is O(n³).

    Returns
    -------
    (u, iterations) or None
        u the dense path's unknowns (angles less the first, magnitudes; `unpack_unknowns`),
        None when it does not converge or the network has coupling impedances.
    """
    import scipy.sparse as sp
    import scipy.sparse.linalg as sla

    net = system.network
    if net.measure is not None:
        return None
    ybus = sp.csr_matrix(np.asarray(net.ybus))
    ib, other = np.asarray(net.inverter_bus), np.asarray(net.other_bus)
    n = ib.size
    target = np.asarray(system.p_set_w) + 1j * np.asarray(system.q_set_var)
    e = np.full(n, net.voltage_v, complex)
    v = net.bus_voltages(e)
    last = np.inf
    for k in range(1, max_iter + 1):
        s, jac, g, gcon = _sparse_jacobians(ybus, v, ib, other)
        r = np.concatenate([(s - target).real, (s - target).imag])
        nu = jac.shape[1]
        kkt = sp.bmat(
            [[sp.identity(2 * n), -jac, None], [jac.T, None, gcon.T], [None, gcon, None]],
            format="csc",
        )
        rhs = np.concatenate([r, np.zeros(nu), -g])
        try:
            du = sla.splu(kkt).solve(rhs)[2 * n : 2 * n + nu]
        except RuntimeError:  # singular
            return None
        size = float(np.linalg.norm(du))
        u_now = np.concatenate([np.angle(v[ib[1:]]), np.abs(v[ib])])
        if not np.isfinite(size):
            return None
        if last <= 1e-13 * np.linalg.norm(u_now) and size >= last:
            return u_now, k - 1
        theta = np.angle(v[ib]) + np.concatenate([[0.0], du[: n - 1]])
        # the other buses back on Kirchhoff's law (the Kron recovery): the reduced GN step
        v = net.bus_voltages((np.abs(v[ib]) + du[n - 1 : 2 * n - 1]) * np.exp(1j * theta))
        last = size
    return None


def _dispatch(system: DroopSystem) -> OperatingPoint:
    n = system.n
    y, meas = system.network.y_reduced, system.network.measure
    pd, qd = system.p_set_w, system.q_set_var

    def residual(u: np.ndarray) -> np.ndarray:
        s = injections(unpack_unknowns(u, n), y, meas)
        return np.concatenate([s.real - pd, s.imag - qd])

    def jacobian(u: np.ndarray) -> np.ndarray:
        dth, dmag = polar_jacobian(unpack_unknowns(u, n), y, meas)
        return np.block([[dth.real[:, 1:], dmag.real], [dth.imag[:, 1:], dmag.imag]])

    u0 = np.concatenate([np.zeros(n - 1), np.full(n, system.network.voltage_v)])
    scale = float(np.max(np.abs(pd + 1j * qd)))

    def fits(u: np.ndarray) -> bool:
        """A usable solution: finite, meets the dispatch's residual rule, inside the band."""
        if not np.all(np.isfinite(u)):
            return False
        e = unpack_unknowns(u, n)
        pu = np.abs(e) / system.network.voltage_v
        worst = np.max(np.abs(residual(u))) if u.size else 0.0
        lo, hi = VOLTAGE_BAND
        return bool(worst <= system.max_residual_rel * scale and np.all((pu >= lo) & (pu <= hi)))

    found = sparse_dispatch(system) if n >= SPARSE_MIN_INVERTERS else None
    if found is None or not fits(found[0]):
        found = gauss_newton(residual, jacobian, u0)
    if found is None or not fits(found[0]):  # Levenberg–Marquardt, more robust from afar
        from scipy.optimize import least_squares  # 0.2 s of imports: only when needed

        sol = least_squares(
            residual, u0, jac=jacobian, method="lm", x_scale="jac", xtol=1e-15, ftol=1e-15,
            gtol=1e-15,
        )  # fmt: skip
        found = (sol.x, int(sol.nfev))
    x, nfev = found
    e = unpack_unknowns(x, n)
    s = injections(e, y, meas)
    r = np.concatenate([pd - s.real, qd - s.imag])
    worst = int(np.argmax(np.abs(r)))
    if not np.all(np.isfinite(x)) or np.abs(r[worst]) > system.max_residual_rel * scale:
        k = worst % n
        what = "p_w" if worst < n else "q_var"
        unit = "W" if worst < n else "var"
        raise OperatingPointError(
            f"inverters[{k}].{what}",
            f"the dispatch has no power-flow solution: the best fit misses inverter "
            f"{system.network.inverter_names[k]!r} by {r[worst]:.4g} {unit} "
            f"(> operating_point.max_residual_rel = {system.max_residual_rel:g} of the largest "
            f"dispatched |S| = {scale:.4g} VA)",
        )
    _check_band(system, e)
    return OperatingPoint(
        mode=names.DISPATCH,
        e=frozen(e),
        bus_voltages=frozen(system.network.bus_voltages(e)),
        omega_rad_s=system.omega_nom,
        p_w=frozen(s.real),
        q_var=frozen(s.imag),
        p0_w=frozen(s.real),
        q0_var=frozen(s.imag),
        e0_ll_v=frozen(np.abs(e)),
        omega0=frozen(np.full(n, system.omega_nom)),
        residual_p_w=frozen(r[:n]),
        residual_q_var=frozen(r[n:]),
        iterations=nfev,
    )


@dataclass(frozen=True)
class DroopBatch:
    """Result of a batched droop power flow.

    Attributes
    ----------
    e : ndarray of complex, shape (batch, n)
    omega : ndarray, shape (batch,)
        Common frequency ω* (rad/s).
    converged : ndarray of bool, shape (batch,)
        Newton converged and every voltage lies in `VOLTAGE_BAND`.
    residual : ndarray, shape (batch, 2n)
        Final mismatch [P (W); Q (var)].
    iterations : int
    """

    e: np.ndarray
    omega: np.ndarray
    converged: np.ndarray
    residual: np.ndarray
    iterations: int


def solve_droop_batch(
    system: DroopSystem, kp: np.ndarray, kv: np.ndarray, *, max_iter: int = 50
) -> DroopBatch:
    """Solve the droop power flow for a batch of gains with one vectorized Newton iteration.

    Unknowns per design: the angles of inverters 2..n, all voltage magnitudes, and ω*. Equations:
    (ω0_i − ω*)/kp_i = P_i − P0_i and (E0_i − c·|e_i|)/kv_i = Q_i − Q0_i (in W and var).

    Parameters
    ----------
    system : DroopSystem
    kp : ndarray, shape (batch, n)
        Frequency droop gains (rad/s per W).
    kv : ndarray, shape (batch, n)
        Voltage droop gains (V per var, in the system's voltage basis).
    max_iter : int
        Newton iterations at most.
    """
    kp = np.asarray(kp, float)
    kv_ll = np.asarray(kv, float) / system.basis_scale
    u, f, ok, iterations = solve_droop_newton(
        system, kp, kv_ll, system.network.y_reduced, system.network.measure, max_iter=max_iter
    )
    n = kp.shape[1]
    e, w = unpack_unknowns(u, n), u[:, 2 * n - 1]
    return DroopBatch(
        e=frozen(e),
        omega=frozen(w),
        converged=frozen(ok),
        residual=frozen(f),
        iterations=iterations,
    )


def solve_droop_newton(
    system: DroopSystem,
    kp: np.ndarray,
    kv_ll: np.ndarray,
    y: np.ndarray,
    measure: np.ndarray | None,
    u0: np.ndarray | None = None,
    max_iter: int = 50,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """The droop power flow of `system`'s set-points on the network maps `y`, `measure`.

    Parameters
    ----------
    kp, kv_ll : ndarray, shape (batch, n)
        Frequency droop gains (rad/s per W) and voltage droop gains against the LL rms
        magnitude (V per var).
    y, measure : ndarray of complex
        Kron-reduced admittance (S) and measurement map (`Network.measure`, or None), (n, n)
        for every design or (batch, n, n) one per design.
    u0 : ndarray, shape (batch, 2n), optional
        Warm start (default: flat voltages at E0, ω* balancing the flat-start load).

    Returns
    -------
    u, f, ok, iterations
        Newton unknowns (`droop_unknowns`), mismatch [W; var], converged (voltages within
        `VOLTAGE_BAND` included) and the iterations taken.
    """
    batch, n = kp.shape
    e0 = np.broadcast_to(system.e0_basis_v / system.basis_scale, (batch, n))
    w0 = system.omega0
    v_nom = system.network.voltage_v
    s_base = v_nom**2 * np.max(np.abs(y), axis=(-2, -1))[..., None]
    # per-equation tolerance (W, var): 1e-10 of the power scale, but never below what one ulp
    # of ω or |e| means after division by a (tiny) gain
    eps = np.finfo(float).eps
    tol = np.concatenate(
        [
            np.maximum(1e-10 * s_base, 8 * eps * np.abs(w0) / kp),
            np.maximum(1e-10 * s_base, 8 * eps * np.abs(e0) / kv_ll),
        ],
        axis=1,
    )
    if u0 is None:
        # flat voltages at E0, frequency balancing the flat-start load
        p_flat = injections(e0.astype(complex), y, measure).real.sum(axis=1)
        inv_kp = 1.0 / kp
        w_init = ((w0 * inv_kp).sum(axis=1) - (p_flat - system.p_set_w.sum())) / inv_kp.sum(axis=1)
        u = np.concatenate([np.zeros((batch, n - 1)), e0, w_init[:, None]], axis=1)
    else:
        u = np.array(u0, float)
    u, f, norm, iterations = damped_newton(
        u,
        tol,
        lambda uu: droop_mismatch(system, uu, kp, kv_ll, y, measure),
        lambda uu, ff: _batched_solve(droop_jacobian(system, uu, kp, kv_ll, y, measure), -ff),
        max_iter,
    )
    pu = np.abs(unpack_unknowns(u, n)) / v_nom
    ok = (norm <= 1.0) & np.all((pu > VOLTAGE_BAND[0]) & (pu < VOLTAGE_BAND[1]), axis=1)
    return u, f, ok, iterations


def damped_newton(
    u: np.ndarray,
    tol: np.ndarray,
    mismatch: Callable[[np.ndarray], np.ndarray],
    newton_step: Callable[[np.ndarray, np.ndarray], np.ndarray],
    max_iter: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Vectorized damped Newton for a batch of independent systems F(u) = 0.

    Per design the Newton step is halved (at most 30 times) until the scaled mismatch
    max|F|/tol decreases; a design is done when it is ≤ 1, and the iteration stops when every
    design is done or none improves.

    Parameters
    ----------
    u : ndarray, shape (batch, k)
        Initial unknowns.
    tol : ndarray, shape (batch, k) or (k,)
        Per-equation tolerance, in the units of F.
    mismatch : callable
        u (batch, k) → F (batch, k); non-finite values mark a failed evaluation.
    newton_step : callable
        (u, F) → the Newton step (batch, k); NaN rows where it cannot be solved.
    max_iter : int

    Returns
    -------
    u, f, norm, iterations
        Final unknowns, mismatch, scaled mismatch max|F|/tol (converged where ≤ 1; inf where
        it was never finite) and the iterations taken.
    """
    with np.errstate(all="ignore"):
        f = mismatch(u)
    norm = np.max(np.abs(f) / tol, axis=1)
    norm = np.where(np.isfinite(norm), norm, np.inf)
    batch = u.shape[0]
    iterations = 0
    for _ in range(max_iter):
        iterations += 1
        active = norm > 1.0
        if not active.any():
            break
        with np.errstate(all="ignore"):
            step = newton_step(u, f)
        alpha = np.ones(batch)
        for _ in range(30):  # backtracking per design
            trial = u + alpha[:, None] * step
            with np.errstate(all="ignore"):
                f_trial = mismatch(trial)
                n_trial = np.max(np.abs(f_trial) / tol, axis=1)
            worse = ~(n_trial < norm) & active & np.isfinite(step).all(axis=1)
            if not worse.any():
                break
            alpha = np.where(worse, alpha / 2, alpha)
        improved = (n_trial < norm) & active
        u = np.where(improved[:, None], trial, u)
        f = np.where(improved[:, None], f_trial, f)
        norm = np.where(improved, n_trial, norm)
        if not improved[active].any():
            break
    return u, f, norm, iterations


def droop_unknowns(e: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """Newton unknowns u = [θ_2..θ_n (rad), |e_1|..|e_n| (V), ω* (rad/s)] of a batch."""
    theta = np.angle(e * np.conj(e[:, :1]))
    return np.concatenate([theta[:, 1:], np.abs(e), np.asarray(omega)[:, None]], axis=1)


def droop_mismatch(
    system: DroopSystem,
    u: np.ndarray,
    kp: np.ndarray,
    kv_ll: np.ndarray,
    y: np.ndarray | None = None,
    measure: np.ndarray | None = None,
) -> np.ndarray:
    """Droop power-flow mismatch F(u), shape (batch, 2n): [W; var].

    F_P = (ω0 − ω*)/kp − (P − P0),  F_Q = (E0 − |e|)/kv' − (Q − Q0), E0 and kv' against the
    line-to-line rms magnitude. On `system`'s network, or with `y` given on the maps `y`,
    `measure` (as `injections`; e.g. one network per design).
    """
    n = system.n
    if y is None:
        y, measure = system.network.y_reduced, system.network.measure
    e, w = unpack_unknowns(u, n), u[:, 2 * n - 1]
    s = injections(e, y, measure)
    e0 = system.e0_basis_v / system.basis_scale
    fp = (system.omega0 - w[:, None]) / kp - (s.real - system.p_set_w)
    fq = (e0 - np.abs(e)) / kv_ll - (s.imag - system.q_set_var)
    return np.concatenate([fp, fq], axis=1)


def droop_jacobian(
    system: DroopSystem,
    u: np.ndarray,
    kp: np.ndarray,
    kv_ll: np.ndarray,
    y: np.ndarray | None = None,
    measure: np.ndarray | None = None,
) -> np.ndarray:
    """∂F/∂u of `droop_mismatch` (same network arguments), shape (batch, 2n, 2n)."""
    n = system.n
    batch = u.shape[0]
    if y is None:
        y, measure = system.network.y_reduced, system.network.measure
    dth, dmag = polar_jacobian(unpack_unknowns(u, n), y, measure)
    jac = np.zeros((batch, 2 * n, 2 * n))
    jac[:, :n, : n - 1] = -dth.real[:, :, 1:]
    jac[:, :n, n - 1 : 2 * n - 1] = -dmag.real
    jac[:, :n, -1] = -1.0 / kp
    jac[:, n:, : n - 1] = -dth.imag[:, :, 1:]
    jac[:, n:, n - 1 : 2 * n - 1] = -dmag.imag - np.eye(n) / kv_ll[:, :, None]
    return jac


def _batched_solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve a[k] x[k] = b[k]; singular systems give NaN rows instead of raising."""
    try:
        return np.linalg.solve(a, b[..., None])[..., 0]
    except np.linalg.LinAlgError:
        out = np.full_like(b, np.nan)
        for k in range(a.shape[0]):
            try:
                out[k] = np.linalg.solve(a[k], b[k])
            except np.linalg.LinAlgError:
                pass
        return out
