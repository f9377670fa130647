"""An imported config's operating point against the power flow it was imported from
(`droopdesign.io.netimport.ImportResult.reference`, pandapower's ``runpp``): the largest |V|,
angle and branch-flow differences, stated by ``droopdesign import`` and warned above
`MATCH_TOL`; and whether the imported gains are stable (`stability_at_gains`), warned when not."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from droopdesign.analysis.levels import FewModesSpec, model_modes
from droopdesign.config import Config
from droopdesign.errors import InputError
from droopdesign.model import operating_point, system_from_config
from droopdesign.model.levels import build_level
from droopdesign.network.ybus import line_admittance

#: Largest accepted difference: |V| (pu), angle (rad) and branch flow (pu of the largest flow).
MATCH_TOL = 1e-6


@dataclass(frozen=True)
class PowerFlowMatch:
    """The differences of the config's operating point from the reference power flow.

    Attributes
    ----------
    dv_pu : float
        Largest ||V| − |V_ref|| (pu of the bus's nominal voltage), at bus `dv_bus`.
    dangle_deg : float
        Spread (max − min) of the angle differences (deg; the two angle references differ by
        a constant), the largest at bus `dangle_bus`.
    dflow_rel : float
        Largest |S − S_ref| of a branch's power into its from end, relative to the largest
        |S_ref|, at branch `dflow_line` ("" where the reference has no flows).
    """

    dv_pu: float
    dv_bus: str
    dangle_deg: float
    dangle_bus: str
    dflow_rel: float
    dflow_line: str
    n_buses: int
    n_lines: int

    @property
    def ok(self) -> bool:
        """Every difference within `MATCH_TOL`."""
        return (
            self.dv_pu <= MATCH_TOL
            and math.radians(self.dangle_deg) <= MATCH_TOL
            and self.dflow_rel <= MATCH_TOL
        )

    def summary(self) -> str:
        """One line: the three largest differences and where."""
        flow = (
            f", branch flows {self.dflow_rel:.2g} of the largest ({self.dflow_line})"
            if self.n_lines
            else ""
        )
        return (
            f"operating point against pandapower's power flow ({self.n_buses} buses, "
            f"{self.n_lines} branches): |V| {self.dv_pu:.2g} pu ({self.dv_bus}), angle "
            f"{self.dangle_deg:.2g}° ({self.dangle_bus}){flow}"
        )


def match_power_flow(config: Config, reference: dict[str, Any]) -> PowerFlowMatch | None:
    """The `PowerFlowMatch` of `config`'s operating point (its own level-independent power
    flow) against `reference` (`ImportResult.reference`); None where it is empty (no
    reference power flow: an island without a slack)."""
    if not reference:
        return None
    system = system_from_config(config)
    op = operating_point(system)
    names = system.network.bus_names
    v = dict(zip(names, op.bus_voltages, strict=True))
    v_sys = config.system.voltage_v
    buses = [b for b in reference["vm_pu"] if b in v]
    dv = np.array([abs(v[b]) / v_sys - reference["vm_pu"][b] for b in buses])
    da = np.array([math.degrees(np.angle(v[b])) - reference["va_deg"][b] for b in buses])
    da = np.remainder(da - da[0] + 180.0, 360.0) - 180.0
    da -= 0.5 * (da.max() + da.min())
    flows = reference.get("flow_va", {})
    df, worst_line = 0.0, ""
    if flows:
        lines = {ln.name: ln for ln in config.lines}
        scale = max(abs(complex(*s)) for s in flows.values()) or 1.0
        for name, (p, q) in flows.items():
            ln = lines[name]
            va, vb = v[ln.from_bus], v[ln.to_bus]
            i_from = line_admittance(ln)[0] @ np.array([va, vb])  # A into the from end
            err = abs(va * np.conj(i_from) - complex(p, q)) / scale
            if err > df:
                df, worst_line = err, name
    k, j = int(np.argmax(np.abs(dv))), int(np.argmax(np.abs(da)))
    return PowerFlowMatch(
        dv_pu=float(np.abs(dv).max()),
        dv_bus=buses[k],
        dangle_deg=float(np.ptp(da)),
        dangle_bus=buses[j],
        dflow_rel=float(df),
        dflow_line=worst_line,
        n_buses=len(buses),
        n_lines=len(flows),
    )


@dataclass(frozen=True)
class ImportStability:
    """The modes of an imported config's configured level (``[model] fidelity``) at the gains
    it was imported with.

    Attributes
    ----------
    level : str
        The level.
    unstable : int
        Modes with Re λ > 0 (1/s), the structural mode excluded; a pair counts twice.
    rightmost : complex
        The non-structural eigenvalue of largest real part (1/s; +Im of a pair).
    """

    level: str
    unstable: int
    rightmost: complex


def stability_at_gains(config: Config) -> ImportStability | None:
    """The `ImportStability` of `config` (its own equilibrium, the modes `analyze` computes at
    the configured level); None where that level cannot be built (``analyze`` says why)."""
    level = config.model.fidelity
    try:
        system = system_from_config(config)
        model = build_level(level, config, system, sparse=True)
        modes = model_modes(model, None, FewModesSpec.of(config), level)
    except InputError:
        return None
    lam = np.asarray(modes.eigenvalues)[~np.asarray(modes.structural)]
    if lam.size == 0:
        return None
    top = lam[int(np.argmax(lam.real))]
    return ImportStability(
        level=level,
        unstable=int(np.count_nonzero(lam.real > 0)),
        rightmost=complex(top.real, abs(top.imag)),
    )
