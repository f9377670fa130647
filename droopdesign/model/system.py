"""The droop-controlled system: network, set-points and gains, as one immutable value."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from droopdesign import names
from droopdesign._arrays import frozen
from droopdesign.config import Config
from droopdesign.network import Network, build_network


@dataclass(frozen=True)
class Gains:
    """Droop gains of every inverter (arrays of shape (n,), or (batch, n) in batched calls).

    Attributes
    ----------
    kp : ndarray
        Frequency droop gain (rad/s per W).
    kv : ndarray
        Voltage droop gain (V per var), V in the system's ``voltage_basis``.
    wf : ndarray
        Power-measurement low-pass corner (rad/s).
    """

    kp: np.ndarray
    kv: np.ndarray
    wf: np.ndarray

    def __post_init__(self) -> None:
        for name in ("kp", "kv", "wf"):
            object.__setattr__(self, name, frozen(getattr(self, name), float))


@dataclass(frozen=True)
class DroopSystem:
    """Everything the model needs, in SI units.

    Attributes
    ----------
    network : Network
    mode : {"dispatch", "droop"}
        How the operating point is found (SPEC §3).
    basis_scale : float
        c with E_basis = c·|V_LL,rms|; the model works on |V_LL,rms| internally, so the voltage
        droop gain seen by it is kv / c.
    omega_nom : float
        Nominal angular frequency (rad/s).
    p_set_w, q_set_var : ndarray, shape (n,)
        ``dispatch``: dispatched P (W), Q (var). ``droop``: set-points P0, Q0.
    e0_basis_v : ndarray, shape (n,)
        ``droop``: voltage set-points E0 in the voltage basis (V).
    omega0 : ndarray, shape (n,)
        ``droop``: frequency set-points ω0 (rad/s).
    gains : Gains
        The configured gains.
    max_residual_rel : float
        ``dispatch``: accepted power-flow residual relative to the largest dispatched |S|.
    flow_gains : Gains or None
        The droop gains whose law each inverter's steady state follows in the ``droop`` power
        flow where that is not its droop law (a grid-following unit: kp = 1/dp, kv = ∞,
        `InverterSpec.outer`'s ``flow_gains``; NaN: a steady state no droop law gives);
        None: the configured gains.
    """

    network: Network
    mode: str
    basis_scale: float
    omega_nom: float
    p_set_w: np.ndarray
    q_set_var: np.ndarray
    e0_basis_v: np.ndarray
    omega0: np.ndarray
    gains: Gains
    max_residual_rel: float
    flow_gains: Gains | None = None

    @property
    def fixed_equilibrium(self) -> bool:
        """The equilibrium does not move with the gains (``dispatch`` mode,
        `droopdesign.names.ModeInfo`)."""
        return names.fixed_equilibrium(self.mode)

    @property
    def n(self) -> int:
        """Number of inverters."""
        return self.network.n_inverters

    def with_gains(self, gains: Gains) -> DroopSystem:
        """The same system with other gains."""
        return replace(self, gains=gains)

    def state_names(self) -> tuple[str, ...]:
        """Names of the 3n states of A, per inverter [omega, e_d, e_q] (paper eq. 9)."""
        return tuple(
            f"{inv}.{s}" for inv in self.network.inverter_names for s in ("omega", "e_d", "e_q")
        )


def system_from_config(config: Config) -> DroopSystem:
    """Build the `DroopSystem` of a validated config."""
    net = build_network(config)
    invs = config.inverters
    c = config.basis_scale
    w_nom = config.system.omega_rad_s
    e0 = [i.e0_v if i.e0_v is not None else c * config.system.voltage_v for i in invs]
    w0 = [2 * np.pi * i.f0_hz if i.f0_hz is not None else w_nom for i in invs]
    return DroopSystem(
        network=net,
        mode=config.operating_point.mode,
        basis_scale=c,
        omega_nom=w_nom,
        p_set_w=frozen([i.p_w for i in invs], float),
        q_set_var=frozen([i.q_var for i in invs], float),
        e0_basis_v=frozen(e0, float),
        omega0=frozen(w0, float),
        gains=Gains(kp=[i.kp for i in invs], kv=[i.kv for i in invs], wf=[i.wf for i in invs]),
        max_residual_rel=config.operating_point.max_residual_rel,
        flow_gains=_flow_gains(config),
    )


def _flow_gains(config: Config) -> Gains | None:
    """`DroopSystem.flow_gains` of a config (None: every inverter a droop law)."""
    invs = config.inverters
    if all(i.outer is None for i in invs):
        return None
    c = config.basis_scale
    law = [(i.kp, i.kv / c) if i.outer is None else i.outer.flow_gains() for i in invs]
    return Gains(kp=[k for k, _ in law], kv=[c * v for _, v in law], wf=[i.wf for i in invs])
