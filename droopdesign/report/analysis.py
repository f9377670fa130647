"""Export an `Analysis`: a JSON object (SPEC §7), a text table and a Markdown report."""

from __future__ import annotations

from typing import Any

import numpy as np

from droopdesign import __version__
from droopdesign.analysis import GAIN_NAMES
from droopdesign.pipeline import Analysis


def _c(z: complex) -> dict[str, float]:
    return {"re": float(z.real), "im": float(z.imag)}


def analysis_dict(an: Analysis) -> dict[str, Any]:
    """The JSON object of ``analyze --json``.

    Keys: ``eigenvalues`` (objects with ``re``, ``im`` in 1/s, ``damping``, ``freq_hz`` (damped,
    |Im λ|/2π), ``natural_freq_hz``, ``structural``, ``dominant_states``), ``states``,
    ``operating_point``, ``margins``, ``participation``, ``sensitivities``, ``a_matrix``.
    """
    m, op, sysm = an.modes, an.op, an.system
    names = sysm.network.inverter_names
    eig = []
    for k, lam in enumerate(m.eigenvalues):
        eig.append(
            {
                "re": float(lam.real),
                "im": float(lam.imag),
                "damping": float(m.damping[k]),
                "freq_hz": float(m.freq_hz[k]),
                "natural_freq_hz": float(m.natural_freq_hz[k]),
                "structural": bool(m.structural[k]),
                "dominant_states": [
                    {"state": s, "participation": p} for s, p in m.dominant_states(k, 3)
                ],
            }
        )
    inverters = []
    for i, name in enumerate(names):
        inverters.append(
            {
                "name": name,
                "bus": an.config.inverters[i].bus,
                "v_ll_rms_v": float(abs(op.e[i])),
                "angle_deg": float(np.degrees(np.angle(op.e[i]))),
                "p_w": float(op.p_w[i]),
                "q_var": float(op.q_var[i]),
                "p_set_w": float(sysm.p_set_w[i]),
                "q_set_var": float(sysm.q_set_var[i]),
                "residual_p_w": float(op.residual_p_w[i]),
                "residual_q_var": float(op.residual_q_var[i]),
                "kp_rad_s_per_w": float(sysm.gains.kp[i]),
                "kv_v_per_var": float(sysm.gains.kv[i]),
                "wf_rad_s": float(sysm.gains.wf[i]),
            }
        )
    buses = [
        {"name": b, "v_ll_rms_v": float(abs(v)), "angle_deg": float(np.degrees(np.angle(v)))}
        for b, v in zip(sysm.network.bus_names, op.bus_voltages, strict=True)
    ]
    sens = []
    for k in range(m.eigenvalues.size):
        sens.append(
            {
                inv: {g: _c(an.sensitivities[k, i, j]) for j, g in enumerate(GAIN_NAMES)}
                for i, inv in enumerate(names)
            }
        )
    return {
        "droopdesign_version": __version__,
        "config": an.config.source,
        "system": an.config.system.name,
        "model": {"fidelity": "quasi_static", "voltage_basis": an.config.voltage_basis},
        "states": list(sysm.state_names()),
        "operating_point": {
            "mode": op.mode,
            "frequency_hz": op.omega_rad_s / (2 * np.pi),
            "omega_rad_s": op.omega_rad_s,
            "max_residual_w_var": float(
                max(np.max(np.abs(op.residual_p_w)), np.max(np.abs(op.residual_q_var)))
            ),
            "inverters": inverters,
            "buses": buses,
        },
        "eigenvalues": eig,
        "margins": {"min_damping": m.min_damping, "decay_rate_1_s": m.decay_rate},
        "participation_states": list(m.participation_states),
        "participation": m.participation.T.tolist(),
        "sensitivities": sens,
        "sensitivity_units": {
            "kp": "(1/s) per (rad/s/W)",
            "kv": "(1/s) per (V/var)",
            "wf": "(1/s) per (rad/s)",
        },
        "a_matrix": an.a.tolist(),
    }


def _eig_rows(an: Analysis) -> list[list[str]]:
    m = an.modes
    rows = []
    for k, lam in enumerate(m.eigenvalues):
        sign = "+" if lam.imag >= 0 else "-"
        lam_s = f"{lam.real:10.4f} {sign} {abs(lam.imag):9.4f}i"
        if m.structural[k]:
            rows.append([f"λ{k + 1}", lam_s, "—", "—", "structural (common angle)"])
            continue
        dom = ", ".join(f"{s} {p:.2f}" for s, p in m.dominant_states(k, 2))
        rows.append([f"λ{k + 1}", lam_s, f"{m.damping[k]:.4f}", f"{m.freq_hz[k]:.3f}", dom])
    return rows


def _table(header: list[str], rows: list[list[str]], markdown: bool) -> str:
    if markdown:
        lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        lines += ["| " + " | ".join(r) + " |" for r in rows]
        return "\n".join(lines)
    widths = [max(len(h), *(len(r[j]) for r in rows)) for j, h in enumerate(header)]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    lines = [fmt.format(*header), fmt.format(*("-" * w for w in widths))]
    lines += [fmt.format(*r) for r in rows]
    return "\n".join(line.rstrip() for line in lines)


def _op_rows(an: Analysis) -> list[list[str]]:
    op = an.op
    return [
        [
            name,
            f"{abs(op.e[i]):.3f}",
            f"{np.degrees(np.angle(op.e[i])):.4f}",
            f"{op.p_w[i]:.1f}",
            f"{op.q_var[i]:.1f}",
            f"{op.residual_p_w[i]:.3g} / {op.residual_q_var[i]:.3g}",
        ]
        for i, name in enumerate(an.system.network.inverter_names)
    ]


_EIG_HEADER = ["mode", "eigenvalue (1/s)", "damping", "freq (Hz)", "dominant states"]
_OP_HEADER = ["inverter", "|V| (V LL rms)", "angle (deg)", "P (W)", "Q (var)", "residual P/Q"]


def analysis_text(an: Analysis) -> str:
    """A readable report: operating point, eigenvalue table (like the paper's Table II), margins."""
    op = an.op
    head = (
        f"{an.config.system.name} ({an.config.source})\n"
        f"operating point: {op.mode} mode, f = {op.omega_rad_s / (2 * np.pi):.6f} Hz, "
        f"model quasi_static, voltage basis {an.config.voltage_basis}\n"
    )
    return (
        head
        + "\n"
        + _table(_OP_HEADER, _op_rows(an), False)
        + "\n\n"
        + _table(_EIG_HEADER, _eig_rows(an), False)
        + f"\n\nmin damping ratio {an.modes.min_damping:.4f}, decay rate "
        + f"{an.modes.decay_rate:.4f} 1/s (structural mode excluded)\n"
    )


def analysis_markdown(an: Analysis) -> str:
    """The same report as Markdown, with the eigenvalue sensitivities of every mode."""
    m = an.modes
    names = an.system.network.inverter_names
    sens_header = ["mode"] + [f"∂Re λ/∂{g} {inv}" for inv in names for g in GAIN_NAMES]
    sens_rows = []
    for k in range(m.eigenvalues.size):
        if m.structural[k]:
            continue
        sens_rows.append(
            [f"λ{k + 1}"]
            + [f"{an.sensitivities[k, i, j].real:.4g}" for i in range(len(names)) for j in range(3)]
        )
    op = an.op
    return (
        f"# Analysis: {an.config.system.name}\n\n"
        f"Config `{an.config.source}`; droopdesign {__version__}; model quasi_static; "
        f"voltage basis `{an.config.voltage_basis}`.\n\n"
        f"## Operating point ({op.mode} mode, f = {op.omega_rad_s / (2 * np.pi):.6f} Hz)\n\n"
        + _table(_OP_HEADER, _op_rows(an), True)
        + "\n\n## Eigenvalues\n\n"
        + _table(_EIG_HEADER, _eig_rows(an), True)
        + f"\n\nMinimum damping ratio **{m.min_damping:.4f}**, decay rate "
        + f"**{m.decay_rate:.4f} 1/s** (structural mode excluded).\n\n"
        + "## Eigenvalue sensitivities (real part)\n\n"
        + "Units: (1/s) per (rad/s/W) for kp, per (V/var) for kv, per (rad/s) for wf.\n\n"
        + _table(sens_header, sens_rows, True)
        + "\n"
    )
