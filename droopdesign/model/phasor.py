"""The nonlinear phasor model whose linearization at an equilibrium is `state_matrix`.

State x (length 3n), per inverter [Δω_i = ω_i − ω* (rad/s), e_d,i (V), e_q,i (V)], the
voltage phasor in a frame rotating at the equilibrium frequency ω* (so x is exactly the state of
A, not only its deviation; keeping ω relative to ω* also keeps integrator tolerances meaningful).
The network is algebraic (quasi-static): I = Y_red·e; the droop law sees the power measured at
each inverter's measurement point, S = v·conj(I) with v = e or, behind a coupling impedance,
the PCC voltage v = M·e (`Network.measure`).
"""

from __future__ import annotations

import numpy as np

from droopdesign.model.components.droop import droop_law
from droopdesign.model.operating_point import OperatingPoint, injections
from droopdesign.model.system import DroopSystem


def equilibrium_state(op: OperatingPoint) -> np.ndarray:
    """The state vector of an operating point, shape (3n,)."""
    x = np.empty(3 * op.e.size)
    x[0::3] = 0.0
    x[1::3] = op.e.real
    x[2::3] = op.e.imag
    return x


def phasor_rhs(x: np.ndarray, system: DroopSystem, op: OperatingPoint) -> np.ndarray:
    """dx/dt of the nonlinear droop model with `system`'s gains and `op`'s set-points.

    Parameters
    ----------
    x : ndarray, shape (3n,)
    system : DroopSystem
        Supplies the network and the gains (kp rad/s/W, kv V/var in the voltage basis, wf rad/s).
    op : OperatingPoint
            Supplies the set-points P0, Q0, E0 (LL rms), ω0 and the frame frequency ω*.
    """
    s = injections(x[1::3] + 1j * x[2::3], system.network.y_reduced, system.network.measure)
    out = np.empty_like(x)
    out[0::3], out[1::3], out[2::3] = droop_law(system, op).cartesian_rates(
        x[0::3], x[1::3], x[2::3], s.real, s.imag
    )
    return out
