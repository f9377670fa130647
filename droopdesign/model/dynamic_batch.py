"""The ``dynamic_network`` level for a batch of designs in ``droop`` mode.

In ``droop`` mode the equilibrium of the dynamic level moves with the gains: every design has
its own frequency ω*, hence its own network at ω* (reactances ω*·L, node shunts j·ω*·C, see
`droopdesign.model.dynamic`). This module solves a whole batch of such equilibria together and
assembles each design's state matrix, in vectorized numpy.

The network operator of `linear_network` is affine in the frame frequency ω: with
z = (e, ξ, v_node) (ξ: the R-L currents that are states, the others eliminated with the buses
without a source and without capacitance), d(ξ, v_node)/dt = F(ω)·z with F(ω) = F0 + ω·F1, and
the inverter currents i_inv = H·z and measurement voltages v_meas = M·z (`LinearNetwork.m`: e
itself, or the PCC voltage behind a coupling impedance, a state or an eliminated bus's
algebraic voltage, in which the j·ω·L·i terms cancel) do not depend on ω. All four are kept
here in real, interleaved (re, im) form.

Equilibrium, per design. At a given ω the network states are at steady state, F(ω)·z = 0, so
z = Z(ω)·e with Z = [I; −F_x⁻¹·F_e] (F_e, F_x: F's columns on e and on the other states). This
is the Kron reduction of the network at ω onto the inverter sources: i_inv = Y(ω)·e with
Y = H·Z (the Kron-reduced bus admittance at ω when M selects e) and v_meas = M·Z·e. Since the
ω-part of F_x is −j·ω/ε·I (every state current and node voltage carries its own j·ω term),
one eigendecomposition F0_x = V·Λ·V⁻¹ per network gives X(ω) = V·diag(1/(j·ω/ε − λ))·V⁻¹·F_e
for every design without a solve (a batched solve where V is ill-conditioned). The droop
power flow (one common frequency ω*) is then, in W and var,

    (ω0_i − ω*)/kp_i = P_i − P0_i,    (E0_i − |e_i|)/kv'_i = Q_i − Q0_i,    S = v_meas·conj(i_inv)

solved by a vectorized Newton iteration per design (unknowns: angles of inverters 2..n, all
magnitudes, ω*) with Y(ω) frozen, inside the fixed-point iteration on ω of
`droopdesign.model.dynamic.dynamic_operating_point` (same start ω_nom, same stopping rule
|Δω| ≤ 1e-12·ω, same Newton tolerances). A design whose power flow fails (Newton does not
converge, a voltage leaves `VOLTAGE_BAND`, the frequency iteration does not settle, a singular
network) is marked not converged; nothing raises.

State matrix, per design, in the state order of `build_dynamic_model` ([Δω, e_d, e_q] per
inverter, then the interleaved network states): the network rows are realify(F(ω*)) in state
coordinates; the inverter rows are those of `build_dynamic_model` with
P + jQ = v_meas·conj(i_inv) linearized around the design's equilibrium. The assembly uses real
arithmetic and sqrt only, so a complex dtype may carry complex-step perturbations (used by the
eigenvalue sensitivities of `droopdesign.analysis.sensitivity`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from droopdesign._arrays import frozen
from droopdesign.model.components.droop import droop_linear_parts, power_linearization
from droopdesign.model.dynamic import DynamicNetwork, linear_network, realify, state_to_z
from droopdesign.model.operating_point import solve_droop_newton, unpack_unknowns
from droopdesign.model.state_matrix import combine_parts
from droopdesign.model.system import DroopSystem

#: Fixed-point iterations on ω* at most (as `dynamic_operating_point`).
MAX_FREQUENCY_ITER = 20
#: The frequency iteration stops where |ω_new − ω| ≤ this × ω.
FREQUENCY_RTOL = 1e-12


@dataclass(frozen=True)
class DynamicOperators:
    """Operators of a dynamic network, affine in the frame frequency ω.

    Complex forms (z = (e, x), x = (ξ, v_node)) serve the steady state and the power flow;
    real interleaved (re, im) forms serve the state matrix.

    Attributes
    ----------
    network : DynamicNetwork
    n, n_rl, n_node : int
        Inverters, current states ξ (R-L branch currents less the eliminated ones) and
        capacitor nodes.
    m : int
        States of the dynamic A: 3n + 2·(n_rl + n_node).
    fe0, fe1, fx0, fx1 : ndarray of complex
        F(ω) = [fe0 + ω·fe1 | fx0 + ω·fx1], shapes (nx, n) and (nx, nx), nx = n_rl + n_node
        (rows equilibrated: scaling a row of F·z = 0 does not change its solution).
    he, hx, me, mx : ndarray of complex
        i_inv = he·e + hx·x and v_meas = me·e + mx·x.
    resolvent : tuple of 3 ndarrays or None
        (λ, V, V⁻¹·F_e) where F_x(ω) = F0_x − j·ω/ε·I (the network this package builds): then
        x = V·diag(1/(j·ω/ε − λ))·V⁻¹·F_e·e, with no solve per design. None where F_x has
        another form or V is ill-conditioned (a solve per design then).
    epsilon : float
    f0, f1 : ndarray, shape (2·nx, 2·size)
        Real form of F(ω) = f0 + ω·f1 (1/s; f1 in 1/rad), unscaled, size = n + nx.
    h, meas : ndarray, shape (2n, 2·size)
        Real forms of i_inv = H·z and v_meas = M·z.
    kz : ndarray, shape (2·size, m)
        z from the state vector (`state_to_z`).
    """

    network: DynamicNetwork
    n: int
    n_rl: int
    n_node: int
    m: int
    fe0: np.ndarray
    fe1: np.ndarray
    fx0: np.ndarray
    fx1: np.ndarray
    he: np.ndarray
    hx: np.ndarray
    me: np.ndarray | None
    mx: np.ndarray | None
    resolvent: tuple[np.ndarray, np.ndarray, np.ndarray] | None
    epsilon: float
    f0: np.ndarray
    f1: np.ndarray
    h: np.ndarray
    meas: np.ndarray
    kz: np.ndarray

    @classmethod
    def from_network(cls, net: DynamicNetwork) -> DynamicOperators:
        """The operators of `net`, from `linear_network` at three frequencies.

        Raises
        ------
        NotImplementedError
            If F is not affine in ω or H, M depend on ω (a network element this module does not
            know about).
        """
        w = net.omega_nom
        lins = [linear_network(net, x) for x in (0.0, w, 2.0 * w)]
        n, n_rl, k = lins[1].n, lins[1].n_rl, lins[1].n_node
        size = n + n_rl + k
        f0 = lins[0].f
        f1 = (lins[1].f - f0) / w
        scale = max(float(np.max(np.abs(lins[1].f), initial=0.0)), 1.0)
        meas = [lin.m for lin in lins]
        affine = np.allclose(lins[2].f, f0 + 2.0 * w * f1, rtol=0, atol=1e-12 * scale)
        constant = all(
            np.array_equal(x.h, lins[1].h) and np.array_equal(mx, meas[1])
            for x, mx in zip(lins, meas, strict=True)
        )
        if not (affine and constant):
            raise NotImplementedError(
                "the batched dynamic_network level needs F affine in ω and H, M independent of ω"
            )
        row = np.max(np.abs(lins[1].f), axis=1, initial=0.0)
        d = (1.0 / np.where(row > 0, row, 1.0))[:, None]
        fe0, fe1, fx0, fx1 = d * f0[:, :n], d * f1[:, :n], d * f0[:, n:], d * f1[:, n:]
        resolvent = _resolvent(f0[:, n:], f1[:, :n], f1[:, n:], f0[:, :n], net.epsilon)
        m = 3 * n + 2 * (n_rl + k)
        sel_e = np.zeros((n, size), complex)
        sel_e[:, :n] = np.eye(n)
        meas_is_e = bool(np.array_equal(meas[1], sel_e))
        return cls(
            network=net,
            n=n,
            n_rl=n_rl,
            n_node=k,
            m=m,
            fe0=frozen(fe0),
            fe1=frozen(fe1),
            fx0=frozen(fx0),
            fx1=frozen(fx1),
            he=frozen(lins[1].h[:, :n]),
            hx=frozen(lins[1].h[:, n:]),
            me=None if meas_is_e else frozen(meas[1][:, :n]),
            mx=None if meas_is_e else frozen(meas[1][:, n:]),
            resolvent=resolvent,
            epsilon=net.epsilon,
            f0=frozen(realify(f0)),
            f1=frozen(realify(f1)),
            h=frozen(realify(lins[1].h)),
            meas=frozen(realify(meas[1])),
            kz=frozen(state_to_z(n, m)),
        )

    # ------------------------------------------------------------------ steady state
    def steady_state(self, omega: np.ndarray) -> np.ndarray:
        """X(ω) (..., nx, n), complex, with x = X·e at steady state, F(ω)·z = 0.

        `omega` (rad/s), real, shape (...). Singular networks give NaN.
        """
        omega = np.asarray(omega, float)
        nx, n = self.fe0.shape
        if nx == 0:
            return np.zeros(omega.shape + (0, n), complex)
        if self.resolvent is not None:
            lam, v, q = self.resolvent
            with np.errstate(divide="ignore", invalid="ignore"):
                g = 1.0 / (1j * omega[..., None] / self.epsilon - lam)  # (..., nx)
            return (v * g[..., None, :]) @ q
        w = omega[..., None, None]
        return -_solve(self.fx0 + w * self.fx1, self.fe0 + w * self.fe1)

    def steady_state_derivative(self, omega: float, x: np.ndarray) -> np.ndarray:
        """dX/dω (s/rad × X's unit) at X = `steady_state(omega)`, one design: (nx, n).

        From F(ω)·Z(ω) = 0 with Z = [I; X]: F_x·dX/dω = −(F1_e + F1_x·X).
        """
        if x.shape[0] == 0:
            return x
        fx = self.fx0 + omega * self.fx1
        return -np.linalg.solve(fx, self.fe1 + self.fx1 @ x)

    def reduced(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """Complex Y (..., n, n) with i_inv = Y·e and M_e (..., n, n) with v_meas = M_e·e.

        M_e is None where the measurement is e itself.
        """
        y = self.he + self.hx @ x
        return y, None if self.me is None else self.me + self.mx @ x

    def equilibrium_z(self, x: np.ndarray, e: np.ndarray) -> np.ndarray:
        """z = (e, X·e) real interleaved (..., 2·size) from complex e (..., n)."""
        return interleave(np.concatenate([e, _matvec(x, e)], axis=-1))

    # ------------------------------------------------------------------ state matrix
    def powers(self, zr: np.ndarray) -> tuple[np.ndarray, ...]:
        """(P, Q, i_d, i_q, v_d, v_q) of S = v_meas·conj(i_inv) at z, each (..., n).

        In W, var, A, V; z real interleaved (..., 2·size).
        """
        cur = zr @ self.h.T
        v = zr @ self.meas.T
        i_d, i_q, v_d, v_q = cur[..., 0::2], cur[..., 1::2], v[..., 0::2], v[..., 1::2]
        return v_d * i_d + v_q * i_q, v_q * i_d - v_d * i_q, i_d, i_q, v_d, v_q

    def inverter_rows(
        self, zr: np.ndarray, kp: np.ndarray, kv_ll: np.ndarray, wf: np.ndarray
    ) -> np.ndarray:
        """The inverters' 3n rows of A at equilibrium z (..., 2·size): (..., 3n, m).

        kp (rad/s per W), kv_ll = kv / basis scale (V per var), wf (rad/s), each (..., n).
        Real arithmetic and sqrt only (complex-step safe).
        """
        n = self.n
        _, _, i_d, i_q, v_d, v_q = self.powers(zr)
        hx = self.h @ self.kz
        mx = self.meas @ self.kz
        hd, hq, md, mq = hx[0::2], hx[1::2], mx[0::2], mx[1::2]

        def col(a: np.ndarray) -> np.ndarray:
            return a[..., :, None]

        jp, jq = power_linearization(col(v_d), col(v_q), col(i_d), col(i_q), hd, hq, md, mq)
        ed, eq = zr[..., 0 : 2 * n : 2], zr[..., 1 : 2 * n : 2]
        return combine_parts(droop_linear_parts(ed, eq, jp, jq), kp, kv_ll, wf)

    def network_rows(self) -> tuple[np.ndarray, np.ndarray]:
        """(R0, R1) with the network rows of A = R0 + ω·R1, each (2·(n_rl + n_node), m)."""
        return self.f0 @ self.kz, self.f1 @ self.kz

    def state_matrices(
        self,
        omega: np.ndarray,
        zr: np.ndarray,
        kp: np.ndarray,
        kv_ll: np.ndarray,
        wf: np.ndarray,
    ) -> np.ndarray:
        """A (..., m, m) at frequencies `omega` (...,) (rad/s) and equilibria `zr` (..., 2·size)."""
        r0, r1 = self.network_rows()
        inv = self.inverter_rows(zr, kp, kv_ll, wf)
        net = r0 + np.asarray(omega)[..., None, None] * r1
        net = np.broadcast_to(net, inv.shape[:-2] + net.shape[-2:])
        return np.concatenate([inv, net], axis=-2)

    def structural_vector(self, zr: np.ndarray) -> np.ndarray:
        """Right null vector of A: every phasor rotated by the same angle, (..., m)."""
        n = self.n
        out = np.zeros(zr.shape[:-1] + (self.m,))
        out[..., 1 : 3 * n : 3] = -zr[..., 1 : 2 * n : 2]
        out[..., 2 : 3 * n : 3] = zr[..., 0 : 2 * n : 2]
        out[..., 3 * n :: 2] = -zr[..., 2 * n + 1 :: 2]
        out[..., 3 * n + 1 :: 2] = zr[..., 2 * n :: 2]
        return out

    def state_vector(self, zr: np.ndarray) -> np.ndarray:
        """The equilibrium state x0 (..., m) of z (Δω = 0)."""
        n = self.n
        out = np.zeros(zr.shape[:-1] + (self.m,), zr.dtype)
        out[..., 1 : 3 * n : 3] = zr[..., 0 : 2 * n : 2]
        out[..., 2 : 3 * n : 3] = zr[..., 1 : 2 * n : 2]
        out[..., 3 * n :] = zr[..., 2 * n :]
        return out

    # ------------------------------------------------------------------ droop power flow
    def droop_residual(
        self,
        system: DroopSystem,
        zr: np.ndarray,
        mag: np.ndarray,
        omega: np.ndarray,
        kp: np.ndarray,
        kv_ll: np.ndarray,
    ) -> np.ndarray:
        """The droop power-flow mismatch [W; var] (..., 2n) at z, |e| (V) and ω* (rad/s).

        Real arithmetic (complex-step safe); `mag` is passed apart so that |e| need not be
        recomputed from z.
        """
        p, q, *_ = self.powers(zr)
        e0 = system.e0_basis_v / system.basis_scale
        fp = (system.omega0 - np.asarray(omega)[..., None]) / kp - (p - system.p_set_w)
        fq = (e0 - mag) / kv_ll - (q - system.q_set_var)
        return np.concatenate([fp, fq], axis=-1)


@dataclass(frozen=True)
class DynamicDroopBatch:
    """Equilibria of the dynamic level for a batch of gains (``droop`` mode).

    Attributes
    ----------
    e : ndarray of complex, shape (batch, n)
        Inverter source voltages (V, LL rms), first inverter at angle 0.
    omega : ndarray, shape (batch,)
        ω* (rad/s).
    z : ndarray, shape (batch, 2·size)
        The network's equilibrium z = (e, ξ, v_node), real interleaved, at ω*.
    converged : ndarray of bool, shape (batch,)
        Newton and the frequency iteration converged and every |e| lies in `VOLTAGE_BAND`.
    residual : ndarray, shape (batch, 2n)
        Final droop mismatch [P (W); Q (var)] at the network of the last frequency iterate.
    iterations : int
        Frequency (fixed-point) iterations used.
    """

    e: np.ndarray
    omega: np.ndarray
    z: np.ndarray
    converged: np.ndarray
    residual: np.ndarray
    iterations: int


def solve_dynamic_droop_batch(
    system: DroopSystem,
    ops: DynamicOperators,
    kp: np.ndarray,
    kv: np.ndarray,
    *,
    max_iter: int = MAX_FREQUENCY_ITER,
) -> DynamicDroopBatch:
    """The dynamic-level equilibria of a batch of designs in ``droop`` mode (module docstring).

    Parameters
    ----------
    system : DroopSystem
        Set-points E0, ω0, P0, Q0 and the voltage basis (its network is not used).
    ops : DynamicOperators
    kp : ndarray, shape (batch, n)
        Frequency droop gains (rad/s per W).
    kv : ndarray, shape (batch, n)
        Voltage droop gains (V per var, voltage basis).
    max_iter : int
        Frequency iterations at most.
    """
    kp = np.asarray(kp, float)
    kv_ll = np.asarray(kv, float) / system.basis_scale
    batch, n = kp.shape
    omega = np.full(batch, float(system.omega_nom))
    u = np.full((batch, 2 * n), np.nan)
    res = np.full((batch, 2 * n), np.nan)
    x_all = np.full((batch, ops.fe0.shape[0], n), np.nan, complex)
    done = np.zeros(batch, bool)
    failed = np.zeros(batch, bool)
    iterations = 0
    for it in range(max_iter):
        idx = np.flatnonzero(~done & ~failed)
        if idx.size == 0:
            break
        iterations += 1
        with np.errstate(all="ignore"):
            x = ops.steady_state(omega[idx])
            y, meas = ops.reduced(x)
        good = np.isfinite(y).all(axis=(1, 2))
        if meas is not None:
            good &= np.isfinite(meas).all(axis=(1, 2))
        y = np.where(good[:, None, None], y, np.eye(n))
        meas = None if meas is None else np.where(good[:, None, None], meas, np.eye(n))
        sol_u, f, ok, _ = solve_droop_newton(
            system, kp[idx], kv_ll[idx], y, meas, None if it == 0 else u[idx]
        )
        ok &= good
        w_new = sol_u[:, -1]
        settled = ok & (np.abs(w_new - omega[idx]) <= FREQUENCY_RTOL * omega[idx])
        u[idx], res[idx], x_all[idx] = sol_u, f, x
        omega[idx] = np.where(ok, w_new, omega[idx])
        failed[idx[~ok]] = True
        done[idx[settled]] = True
    ok = done & ~failed
    e = np.where(ok[:, None], unpack_unknowns(np.where(ok[:, None], u, 0.0), n), np.nan)
    w = np.where(ok, omega, np.nan)
    # the network states at the last frequency iterate (within FREQUENCY_RTOL of ω*, as in
    # `dynamic_operating_point`, whose Kron recovery uses that iterate's network)
    z = np.where(ok[:, None], ops.equilibrium_z(np.where(ok[:, None, None], x_all, 0), e), np.nan)
    return DynamicDroopBatch(
        e=frozen(e),
        omega=frozen(w),
        z=frozen(z),
        converged=frozen(ok),
        residual=frozen(res),
        iterations=iterations,
    )


def _resolvent(
    fx0: np.ndarray, fe1: np.ndarray, fx1: np.ndarray, fe0: np.ndarray, eps: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """(λ, V, V⁻¹·F_e) of F_x(ω) = F0_x − j·ω/ε·I, or None (see `DynamicOperators`)."""
    nx = fx0.shape[0]
    if nx == 0:
        return None
    scale = np.max(np.abs(fx1))
    if np.max(np.abs(fe1), initial=0.0) > 1e-12 * scale or not np.allclose(
        fx1, -1j / eps * np.eye(nx), rtol=0, atol=1e-9 / eps
    ):
        return None
    lam, v = np.linalg.eig(fx0)
    if not np.all(np.isfinite(lam)) or np.linalg.cond(v) > 1e6:
        return None
    return frozen(lam), frozen(v), frozen(np.linalg.solve(v, fe0))


def interleave(e: np.ndarray) -> np.ndarray:
    """Real interleaved (re, im) form (..., 2n) of complex (..., n)."""
    out = np.empty(e.shape[:-1] + (2 * e.shape[-1],))
    out[..., 0::2], out[..., 1::2] = e.real, e.imag
    return out


def _matvec(a: np.ndarray, x: np.ndarray) -> np.ndarray:
    return (a @ x[..., None])[..., 0]


def _solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve a[k]·x[k] = b[k] (matrix right-hand sides); singular systems give NaN."""
    try:
        return np.linalg.solve(a, b)
    except np.linalg.LinAlgError:
        out = np.full(np.broadcast_shapes(a.shape[:-2], b.shape[:-2]) + b.shape[-2:], np.nan)
        out = out.astype(np.result_type(a, b))
        a_b = np.broadcast_to(a, out.shape[:-2] + a.shape[-2:])
        b_b = np.broadcast_to(b, out.shape)
        for k in np.ndindex(out.shape[:-2]):
            try:
                out[k] = np.linalg.solve(a_b[k], b_b[k])
            except np.linalg.LinAlgError:
                pass
        return out
