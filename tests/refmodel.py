"""An independent reference formulation of the droop model, for tests only.

It shares no numerics with the package: the full bus admittance matrix is built here from the
raw TOML document (no Kron reduction: the load-only buses' voltages are solved from KCL at every
evaluation), the states are polar, x_i = [θ_i (rad), P_m,i (W), Q_m,i (var)] (angle and the two
filtered power measurements), and S = V·conj(I) is evaluated in complex arithmetic:

    ω_i   = ω0_i − kp_i·(P_m,i − P0_i)            dθ_i/dt   = ω_i − ω*
    |V_i| = (E0_i − kv_i·(Q_m,i − Q0_i)) / c       dP_m,i/dt = wf_i·(P_i − P_m,i)
                                                   dQ_m,i/dt = wf_i·(Q_i − Q_m,i)

Its Jacobian is similar to A (a change of state variables), so their eigenvalues agree.

An inverter with ``coupling_r_ohm`` / ``coupling_x_ohm`` is a source at an extra bus behind that
impedance, its powers measured at its own bus: S = V_bus·conj(I_coupling).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import linear_sum_assignment

BASIS = {"line_to_line_rms": 1.0, "phase_rms": 1 / math.sqrt(3), "phase_peak": math.sqrt(2 / 3)}


class ReferenceModel:
    """Polar-state droop model from a raw config document and per-inverter set-points."""

    def __init__(self, doc: dict, p0, q0, e0_basis, w0, w_star) -> None:
        names = [b["name"] for b in doc["buses"]]
        idx = {n: k for k, n in enumerate(names)}
        nb = len(names)
        y = np.zeros((nb, nb), complex)
        for ln in doc.get("lines", []):
            a, b = idx[ln["from"]], idx[ln["to"]]
            ys = 1 / complex(ln["r_ohm"], ln["x_ohm"])
            sh = 0.5j * ln.get("b_siemens", 0.0)
            y[a, a] += ys + sh
            y[b, b] += ys + sh
            y[a, b] -= ys
            y[b, a] -= ys
        v2 = doc["system"]["voltage_v"] ** 2
        for k, b in enumerate(doc["buses"]):
            if "load" in b:
                y[k, k] += (b["load"]["p_w"] - 1j * b["load"]["q_var"]) / v2
        droop = doc.get("droop", {})
        invs = doc["inverters"]
        self.meas = np.array([idx[i["bus"]] for i in invs])
        src = []
        for i in invs:
            zc = complex(i.get("coupling_r_ohm", 0.0), i.get("coupling_x_ohm", 0.0))
            if zc == 0:
                src.append(idx[i["bus"]])
                continue
            k = y.shape[0]  # the source's own bus, behind the coupling impedance
            y = np.pad(y, ((0, 1), (0, 1)))
            b = idx[i["bus"]]
            y[k, k] += 1 / zc
            y[b, b] += 1 / zc
            y[k, b] -= 1 / zc
            y[b, k] -= 1 / zc
            src.append(k)
        self.inv = np.array(src)
        self.other = np.array([k for k in range(y.shape[0]) if k not in set(self.inv)], int)
        self.y = y
        self.kp = np.array([i.get("kp", droop.get("kp")) for i in invs])
        self.kv = np.array([i.get("kv", droop.get("kv")) for i in invs])
        self.wf = np.array([i.get("wf", droop.get("wf")) for i in invs])
        self.c = BASIS[droop.get("voltage_basis", "line_to_line_rms")]
        self.p0, self.q0 = np.asarray(p0), np.asarray(q0)
        self.e0, self.w0, self.w_star = np.asarray(e0_basis), np.asarray(w0), w_star

    def powers(self, v_inv: np.ndarray) -> np.ndarray:
        """S at the inverter buses, with KCL solved at the load-only buses."""
        v = np.zeros(self.y.shape[0], complex)
        v[self.inv] = v_inv
        if self.other.size:
            yoo = self.y[np.ix_(self.other, self.other)]
            yoi = self.y[np.ix_(self.other, self.inv)]
            v[self.other] = np.linalg.solve(yoo, -yoi @ v_inv)
        cur = self.y @ v
        return v[self.meas] * np.conj(cur[self.inv])

    def rhs(self, x: np.ndarray) -> np.ndarray:
        th, pm, qm = x[0::3], x[1::3], x[2::3]
        w = self.w0 - self.kp * (pm - self.p0)
        mag = (self.e0 - self.kv * (qm - self.q0)) / self.c
        s = self.powers(mag * np.exp(1j * th))
        out = np.empty_like(x)
        out[0::3] = w - self.w_star
        out[1::3] = self.wf * (s.real - pm)
        out[2::3] = self.wf * (s.imag - qm)
        return out

    def state_at(self, v_inv: np.ndarray) -> np.ndarray:
        s = self.powers(v_inv)
        x = np.empty(3 * v_inv.size)
        x[0::3], x[1::3], x[2::3] = np.angle(v_inv), s.real, s.imag
        return x


def central_jacobian(f, x: np.ndarray, steps: np.ndarray) -> np.ndarray:
    """Fourth-order central-difference Jacobian of f at x with per-variable steps."""
    cols = []
    for k in range(x.size):
        h = np.zeros_like(x)
        h[k] = steps[k]
        cols.append((8 * (f(x + h) - f(x - h)) - (f(x + 2 * h) - f(x - 2 * h))) / (12 * steps[k]))
    return np.stack(cols, axis=1)


def match(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pair the eigenvalues of a and b (Hungarian matching); returns (a, b) reordered."""
    cost = np.abs(a[:, None] - b[None, :])
    r, c = linear_sum_assignment(cost)
    return a[r], b[c]
