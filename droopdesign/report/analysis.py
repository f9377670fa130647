"""Export an `Analysis`: a JSON object (SPEC §7), a text table and a Markdown report."""

from __future__ import annotations

import io
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse

from droopdesign import __version__, names
from droopdesign.analysis import GAIN_NAMES, Modes
from droopdesign.model.descriptor import Descriptor
from droopdesign.pipeline import Analysis
from droopdesign.pipeline.analyze import compared_level
from droopdesign.report.files import dumps, write_atomic
from droopdesign.report.provenance import config_record

#: Modes listed in a record (per level) unless the full record is asked for: the structural
#: one, every unstable one, then the least-damped counted (droop/voltage) modes, then the rest
#: in order of real part; the others are summarized (`modes_summary`).
RECORD_MODES = 100
#: States above which the primary level's A, participation table and sensitivities go to the
#: binary side file (`SIDE_FILE`) instead of the JSON record, unless the full record is asked for.
JSON_MATRIX_STATES = 200
#: Inverters above which the Markdown report leaves out the sensitivity table (3 columns each).
MARKDOWN_SENSITIVITY_INVERTERS = 30
#: The side file next to ``analysis.json``.
SIDE_FILE = "analysis.npz"
#: Unstable modes (pairs once) the stability line names; the others it counts.
STATUS_MODES = 4


def _num(x: float) -> float | None:
    """x as a JSON number (None when not finite), so the C encoder never needs a cleanup."""
    x = float(x)
    return x if math.isfinite(x) else None


def _c(z: complex) -> dict[str, float | None]:
    return {"re": _num(z.real), "im": _num(z.imag)}


def recorded_modes(m: Modes, limit: int | None = RECORD_MODES) -> np.ndarray:
    """Indices (ascending, so in `m`'s order) of the modes a record lists: all of them when
    there are at most `limit` (None: no limit); else the structural mode, every unstable
    one, the counted droop/voltage modes rightmost first, then the others, up to `limit`
    (the unstable ones are all kept even beyond it)."""
    k = np.asarray(m.eigenvalues).size
    if limit is None or k <= limit:
        return np.arange(k)
    structural = np.asarray(m.structural)
    unstable = (np.asarray(m.eigenvalues).real > 0) & ~structural
    counted = m.selected() & ~unstable
    rest = ~(structural | unstable | counted)
    first = np.flatnonzero(structural | unstable)
    order = np.concatenate([first, np.flatnonzero(counted), np.flatnonzero(rest)])
    return np.sort(order[: max(limit, first.size)])


def modes_summary(m: Modes, kept: np.ndarray) -> dict[str, Any]:
    """What a record says of the modes: how many A has, were computed and are listed, the
    few-modes certificate, and a summary of the computed modes not listed."""
    lam = np.asarray(m.eigenvalues)
    left = np.setdiff1d(np.arange(lam.size), kept)
    damping = np.asarray(m.damping)[left]
    damping = damping[np.isfinite(damping)]
    labels = [m.labels[j] for j in left] if m.labels else []
    return {
        "states": int(m.state_count or lam.size),
        "computed": int(lam.size),
        "listed": int(kept.size),
        "complete": m.complete,
        "certified_re_1_s": None if m.complete else _num(m.certified_re),  # type: ignore[arg-type]
        "not_listed": {
            "count": int(left.size),
            "by_label": {g: labels.count(g) for g in sorted(set(labels))},
            "re_range_1_s": [_num(lam[left].real.min()), _num(lam[left].real.max())]
            if left.size
            else None,
            "min_damping": _num(damping.min()) if damping.size else None,
        },
    }


def _op(an: Analysis):
    """The operating point of the configured level (each level has its exact equilibrium)."""
    return an.primary.model.op


def _eigen_list(m: Modes, kept: np.ndarray | None = None) -> list[dict[str, Any]]:
    kept = np.arange(np.asarray(m.eigenvalues).size) if kept is None else kept
    return [
        {
            "re": _num(m.eigenvalues[k].real),
            "im": _num(m.eigenvalues[k].imag),
            "damping": _num(m.damping[k]),
            "freq_hz": _num(m.freq_hz[k]),
            "natural_freq_hz": _num(m.natural_freq_hz[k]),
            "structural": bool(m.structural[k]),
            "label": m.labels[k] if m.labels else None,
            "dominant_states": [
                {"state": s, "participation": p} for s, p in m.dominant_states(int(k), 3)
            ],
        }
        for k in kept
    ]


def _margins(m: Modes) -> dict[str, float | None]:
    z_dv, d_dv = m.margins()
    return {
        "min_damping": _num(m.min_damping),
        "decay_rate_1_s": _num(m.decay_rate),
        "droop_voltage_min_damping": _num(z_dv),
        "droop_voltage_decay_rate_1_s": _num(d_dv),
    }


def _level(m: Modes, limit: int | None) -> dict[str, Any]:
    kept = recorded_modes(m, limit)
    return {
        "eigenvalues": _eigen_list(m, kept),
        "margins": _margins(m),
        "modes_summary": modes_summary(m, kept),
    }


def _operating_point_record(an: Analysis) -> dict[str, Any]:
    op, sysm = _op(an), an.system
    inverters = [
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
        for i, name in enumerate(sysm.network.inverter_names)
    ]
    buses = [
        {"name": b, "v_ll_rms_v": float(abs(v)), "angle_deg": float(np.degrees(np.angle(v)))}
        for b, v in zip(sysm.network.bus_names, op.bus_voltages, strict=True)
    ]
    return {
        "mode": op.mode,
        "frequency_hz": op.omega_rad_s / (2 * np.pi),
        "omega_rad_s": op.omega_rad_s,
        "max_residual_w_var": float(
            max(np.max(np.abs(op.residual_p_w)), np.max(np.abs(op.residual_q_var)))
        ),
        "inverters": inverters,
        "buses": buses,
    }


def _sensitivities_record(an: Analysis, kept: np.ndarray) -> list[dict[str, Any]] | None:
    s_arr = an.primary.sensitivities
    if s_arr is None:
        return None
    inv_names = an.system.network.inverter_names
    return [
        {
            inv: {g: _c(s_arr[k, i, j]) for j, g in enumerate(GAIN_NAMES)}
            for i, inv in enumerate(inv_names)
        }
        for k in kept
    ]


def _trust_record(an: Analysis) -> dict[str, Any] | None:
    tr = an.trust
    if tr is None:
        return None
    paper = names.PAPER_LEVEL
    return {
        "trusted": tr.trusted,
        "reason": tr.reason,
        "level": tr.level,
        "decay_rate_1_s": {paper: _num(tr.decay_quasi_static), tr.level: _num(tr.decay_dynamic)},
        "min_damping": {paper: _num(tr.damping_quasi_static), tr.level: _num(tr.damping_dynamic)},
        "least_damped": {
            paper: _c(tr.least_damped_quasi_static),
            tr.level: _c(tr.least_damped_dynamic),
        },
        "relative_difference": _num(tr.relative_difference),
        "threshold": _num(tr.threshold),
    }


def _check_record(c: Any) -> dict[str, Any]:
    return {
        "level": c.level,
        "least_damped": _c(c.least_damped),
        "decay_rate_1_s": c.decay_rate,
        "min_damping": c.min_damping,
        "relative_difference": c.relative_difference,
        "trusted": c.trusted,
    }


def across_lines(an: Analysis) -> list[str]:
    """The least-damped counted mode on every computed level, against the most faithful one
    (when more than the two levels of the fidelity check are computed)."""
    if len(an.across) < 3:
        return []
    ref = next(c.level for c in an.across if c.trusted is None)
    out = [f"levels against {ref} (least-damped droop/voltage mode, decay rate):"]
    for c in an.across:
        verdict = {None: "reference", True: "may be trusted", False: "NOT to be trusted"}
        out.append(
            f"  {c.level:<22} {c.least_damped.real:10.3f} ± {abs(c.least_damped.imag):.3f}j  "
            f"{c.decay_rate:8.3f} 1/s  ({c.relative_difference * 100:5.1f} %)  "
            f"{verdict[c.trusted]}"
        )
    return out


def matrices_in_record(an: Analysis, full: bool = False) -> bool:
    """Whether the JSON record holds A, the participation table and the sensitivities (else
    they are in the side file `SIDE_FILE`): when asked for (`full`), or when the primary
    level has at most `JSON_MATRIX_STATES` states."""
    return full or an.primary.a.shape[0] <= JSON_MATRIX_STATES


def across_table(an: Analysis) -> str:
    """`across_lines` as a Markdown table (level, least-damped counted mode, damping, decay
    rate, its difference from the reference, verdict)."""
    verdict = {None: "reference", True: "may be trusted", False: "**NOT to be trusted**"}
    ref = next(c.level for c in an.across if c.trusted is None)
    header = ["level", "least-damped mode (1/s)", "ζ", "decay rate (1/s)", "vs " + ref, "verdict"]
    rows = [
        [
            f"`{c.level}`",
            f"{c.least_damped.real:.3f} ± {abs(c.least_damped.imag):.3f}j",
            f"{c.min_damping:.4f}",
            f"{c.decay_rate:.3f}",
            f"{c.relative_difference * 100:.1f} %",
            verdict[c.trusted],
        ]
        for c in an.across
    ]
    return (
        f"The least-damped droop/voltage mode on every level the config builds, against "
        f"`{ref}`:\n\n" + _table(header, rows, True)
    )


def analysis_dict(an: Analysis, full: bool = False) -> dict[str, Any]:
    """The JSON object of ``analyze --json``.

    Keys: ``eigenvalues`` (objects with ``re``, ``im`` in 1/s, ``damping``, ``freq_hz`` (damped,
    |Im λ|/2π), ``natural_freq_hz``, ``structural``, ``dominant_states``), ``modes_summary``
    (how many modes A has, were computed and are listed, the few-modes certificate, a
    summary of the rest), ``states``, ``operating_point``, ``margins``, ``participation``,
    ``sensitivities``, ``a_matrix``; ``config`` (``path``, ``sha256`` of the file's bytes,
    ``text``) and ``version``.

    Unless `full`, each level lists at most `RECORD_MODES` modes (`recorded_modes`), and a
    primary level of more than `JSON_MATRIX_STATES` states leaves ``participation``,
    ``sensitivities`` and ``a_matrix`` to the side file (``side_file``: `SIDE_FILE`,
    `analysis_arrays`); the participation rows and sensitivities are those of the listed
    modes, in their order.
    """
    limit = None if full else RECORD_MODES
    m = an.primary.modes
    kept = recorded_modes(m, limit)
    levels: dict[str, Any] = {name: _level(lv.modes, limit) for name, lv in an.levels.items()}
    levels.setdefault(compared_level(an.fidelity), None)  # asked for, not computed
    out = {
        "droopdesign_version": __version__,
        "version": __version__,
        "config": config_record(an.config.source, an.config.source_text),
        "system": an.config.system.name,
        "model": {"fidelity": an.fidelity, "voltage_basis": an.config.voltage_basis},
        "states": list(an.primary.state_names),
        "operating_point": _operating_point_record(an),
        "eigenvalues": _eigen_list(m, kept),
        "modes_summary": modes_summary(m, kept),
        "margins": _margins(m),
        "levels": levels,
        "trust": _trust_record(an),
        "across_levels": [_check_record(c) for c in an.across],
        "participation_states": list(m.participation_states),
        "sensitivity_units": {
            "kp": "(1/s) per (rad/s/W)",
            "kv": "(1/s) per (V/var)",
            "wf": "(1/s) per (rad/s)",
        },
    }
    if not matrices_in_record(an, full):
        return out | {"side_file": SIDE_FILE}
    return out | {
        "participation": np.asarray(m.participation)[:, kept].T.tolist(),
        "sensitivities": _sensitivities_record(an, kept),
        "a_matrix": _dense(an.primary.a).tolist(),
    }


def analysis_arrays(an: Analysis) -> dict[str, np.ndarray]:
    """The side file's arrays (`SIDE_FILE`, numpy ``.npz``) of the primary level, every
    computed mode: A (m, m) as CSR arrays ``a_data``, ``a_indices``, ``a_indptr``, ``a_shape``,
    or as its descriptor pencil's blocks (`_matrix_arrays`; `side_file_matrix` rebuilds it),
    ``eigenvalues`` (k,), ``structural`` (k,), ``participation`` (k, len(participation_states)), ``participation_states``,
    ``sensitivities`` (k, n, 3) complex ((1/s) per gain unit, gains ``kp, kv, wf``; absent
    where not computed), ``states`` (m,), ``certified_re`` (nan: every mode computed)."""
    lv = an.primary
    m = lv.modes
    out = _matrix_arrays(lv.a) | {
        "eigenvalues": np.asarray(m.eigenvalues),
        "structural": np.asarray(m.structural),
        "participation": np.asarray(m.participation).T,
        "participation_states": np.array(m.participation_states),
        "states": np.array(lv.state_names),
        "certified_re": np.array(np.nan if m.complete else m.certified_re),
    }
    if lv.sensitivities is not None:
        out["sensitivities"] = np.asarray(lv.sensitivities)
    return out


def _matrix_arrays(a: Any) -> dict[str, np.ndarray]:
    """The side file's arrays of A: CSR ``a_data``, ``a_indices``, ``a_indptr``, ``a_shape``;
    for an A held as its descriptor pencil (`droopdesign.model.descriptor.Descriptor`, never
    formed) ``a_shape`` and the CSR arrays of its two blocks, ``a_top_*`` (m × (m + q)) and
    ``a_constraint_*`` (q × (m + q)) (`side_file_matrix` rebuilds A from either)."""
    if isinstance(a, Descriptor):
        out = {"a_shape": np.array(a.shape)}
        for name, block in (("a_top", a.top), ("a_constraint", a.constraint)):
            out |= {
                f"{name}_data": block.data,
                f"{name}_indices": block.indices,
                f"{name}_indptr": block.indptr,
                f"{name}_shape": np.array(block.shape),
            }
        return out
    csr = scipy.sparse.csr_matrix(_dense(a) if not scipy.sparse.issparse(a) else a)
    return {
        "a_data": csr.data,
        "a_indices": csr.indices,
        "a_indptr": csr.indptr,
        "a_shape": np.array(csr.shape),
    }


def _dense(a: Any) -> np.ndarray:
    """A level's A as an ndarray (a sparse build's CSR matrix, or its descriptor pencil's
    reduction, densified)."""
    return a.toarray() if hasattr(a, "toarray") else np.asarray(a)


def side_file_matrix(arrays: Mapping[str, np.ndarray]) -> np.ndarray:
    """A (dense) from the arrays of a side file (`analysis_arrays`, ``np.load`` of it)."""

    def csr(name: str) -> scipy.sparse.csr_matrix:
        shape = tuple(int(v) for v in arrays[f"{name}_shape"])
        parts = (arrays[f"{name}_data"], arrays[f"{name}_indices"], arrays[f"{name}_indptr"])
        return scipy.sparse.csr_matrix(parts, shape=shape)

    if "a_top_data" in arrays:
        return Descriptor(csr("a_top"), csr("a_constraint")).toarray()
    return csr("a").toarray()


def write_analysis(an: Analysis, out: Path, full: bool = False) -> tuple[list[Path], str]:
    """Write ``analysis.json`` (and the side file `SIDE_FILE` when the record leaves the
    arrays to it) into `out`; returns the paths written and the JSON text."""
    data = dumps(analysis_dict(an, full))
    paths = [write_atomic(out / "analysis.json", data)]
    if not matrices_in_record(an, full):
        buf = io.BytesIO()
        np.savez(buf, **analysis_arrays(an))
        paths.append(write_atomic(out / SIDE_FILE, buf.getvalue()))
    return paths, data


def _eig_rows(m: Modes) -> list[list[str]]:
    rows = []
    for k in recorded_modes(m):
        lam = m.eigenvalues[k]
        sign = "+" if lam.imag >= 0 else "-"
        lam_s = f"{lam.real:10.4f} {sign} {abs(lam.imag):9.4f}i"
        if m.structural[k]:
            rows.append([f"λ{k + 1}", lam_s, "—", "—", "structural", "common angle"])
            continue
        dom = ", ".join(f"{s} {p:.2f}" for s, p in m.dominant_states(k, 2))
        label = m.labels[k] if m.labels else ""
        rows.append([f"λ{k + 1}", lam_s, f"{m.damping[k]:.4f}", f"{m.freq_hz[k]:.3f}", label, dom])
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
    op = _op(an)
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


_EIG_HEADER = ["mode", "eigenvalue (1/s)", "damping", "freq (Hz)", "label", "dominant states"]
_OP_HEADER = ["inverter", "|V| (V LL rms)", "angle (deg)", "P (W)", "Q (var)", "residual P/Q"]


def _trust_lines(an: Analysis) -> list[str]:
    tr = an.trust
    if tr is None:
        return []
    if tr.trusted is None:
        return [f"fidelity check: {tr.reason}"]
    head = (
        "the quasi-static (paper's) model can be trusted here"
        if tr.trusted
        else (
            "WARNING: the quasi-static (paper's) model is NOT safe for this network and these gains"
        )
    )
    return [
        f"fidelity check: {head}: {tr.reason}.",
        f"  least-damped droop/voltage mode: quasi_static {tr.least_damped_quasi_static.real:.3f} "
        f"± {abs(tr.least_damped_quasi_static.imag):.3f}j (ζ {tr.damping_quasi_static:.4f}), "
        f"{tr.level} {tr.least_damped_dynamic.real:.3f} ± {abs(tr.least_damped_dynamic.imag):.3f}j "
        f"(ζ {tr.damping_dynamic:.4f})",
    ]


def _few_line(m: Modes) -> str:
    """The few-modes path's line: what was computed and what is certified."""
    if m.complete:
        return ""
    return (
        f"few-modes path: the {m.eigenvalues.size} rightmost of {m.state_count} modes computed "
        f"(every mode with Re λ > {m.certified_re:.4g} 1/s among them; the margins are over "
        "those)\n"
    )


def unstable_modes(m: Modes) -> np.ndarray:
    """Indices of the non-structural modes with Re λ > 0, a complex pair by its +Im member,
    largest real part first."""
    lam = np.asarray(m.eigenvalues)
    k = np.flatnonzero((lam.real > 0) & ~np.asarray(m.structural) & (lam.imag >= 0))
    return k[np.argsort(-lam.real[k], kind="stable")]


def stability_line(an: Analysis) -> str:
    """The verdict on the configured level's modes, the first line of `analysis_text` and of
    the Markdown report's body: ``UNSTABLE at LEVEL: n unstable modes (λ…)`` or ``stable at
    LEVEL: decay rate … 1/s, min damping ratio …`` (structural mode excluded)."""
    m = an.primary.modes
    bad = unstable_modes(m)
    if bad.size == 0:
        return (
            f"stable at {an.fidelity}: decay rate {m.decay_rate:.4g} 1/s, min damping ratio "
            f"{m.min_damping:.4f}"
        )
    lam = np.asarray(m.eigenvalues)
    count = int(sum(1 if lam[k].imag == 0 else 2 for k in bad))
    named = []
    for k in bad[:STATUS_MODES]:
        z = lam[k]
        pair = f" ± {z.imag:.3f}j" if z.imag > 0 else ""
        label = f", {m.labels[k]}" if m.labels else ""
        named.append(f"λ{k + 1} = {z.real:+.3f}{pair} 1/s (ζ {m.damping[k]:.4f}{label})")
    more = f" and {bad.size - STATUS_MODES} more" if bad.size > STATUS_MODES else ""
    uncertain = "" if m.complete or m.certified_re <= 0 else " (at least: few-modes path)"
    return (
        f"UNSTABLE at {an.fidelity}: {count} unstable mode{'s' if count != 1 else ''}"
        f"{uncertain}: " + "; ".join(named) + more
    )


def analysis_text(an: Analysis) -> str:
    """A readable report: operating point, eigenvalue table (like the paper's Table II, at the
    configured fidelity level), margins, and the fidelity check."""
    op = _op(an)
    m = an.primary.modes
    z_dv, d_dv = m.margins()
    head = (
        f"{stability_line(an)}\n{an.config.system.name} ({an.config.source})\n"
        f"operating point: {op.mode} mode, f = {op.omega_rad_s / (2 * np.pi):.6f} Hz, "
        f"model {an.fidelity}, voltage basis {an.config.voltage_basis}\n"
    )
    return (
        head
        + "\n"
        + _table(_OP_HEADER, _op_rows(an), False)
        + "\n\n"
        + _table(_EIG_HEADER, _eig_rows(m), False)
        + f"\n\nmin damping ratio {m.min_damping:.4f}, decay rate {m.decay_rate:.4f} 1/s "
        + f"(structural mode excluded); droop/voltage modes: {z_dv:.4f}, {d_dv:.4f} 1/s\n"
        + _few_line(m)
        + "".join(line + "\n" for line in _trust_lines(an) + across_lines(an))
    )


def _markdown_status(line: str) -> str:
    word, rest = line.split(" ", 1)
    return f"**{word}** {rest}.\n\n"


def analysis_markdown(an: Analysis) -> str:
    """The same report as Markdown, with the eigenvalue sensitivities of every mode."""
    m = an.primary.modes
    inv_names = an.system.network.inverter_names
    sens = an.primary.sensitivities
    op = _op(an)
    out = (
        f"# Analysis: {an.config.system.name}\n\n"
        f"Config `{an.config.source}`; droopdesign {__version__}; model `{an.fidelity}`; "
        f"voltage basis `{an.config.voltage_basis}`.\n\n"
        + _markdown_status(stability_line(an))
        + f"## Operating point ({op.mode} mode, f = {op.omega_rad_s / (2 * np.pi):.6f} Hz)\n\n"
        + _table(_OP_HEADER, _op_rows(an), True)
        + f"\n\n## Eigenvalues ({an.fidelity})\n\n"
        + _table(_EIG_HEADER, _eig_rows(m), True)
        + f"\n\nMinimum damping ratio **{m.min_damping:.4f}**, decay rate "
        + f"**{m.decay_rate:.4f} 1/s** (structural mode excluded).\n\n"
    )
    lines = _trust_lines(an)
    if lines:
        out += "## Fidelity check\n\n" + "\n".join(lines) + "\n\n"
    if len(an.across) >= 3:
        out += "## Levels across\n\n" + across_table(an) + "\n\n"
    if an.primary is not an.paper:
        out += (
            f"## Eigenvalues ({names.PAPER_LEVEL}, the paper's model)\n\n"
            + _table(_EIG_HEADER, _eig_rows(an.paper.modes), True)
            + "\n\n"
        )
    summary = modes_summary(m, recorded_modes(m))
    if summary["listed"] < summary["states"]:
        cert = summary["certified_re_1_s"]
        out += (
            f"{summary['listed']} of the {summary['states']} modes listed"
            + (
                f" (computed: the {summary['computed']} rightmost, every mode with Re λ > "
                f"{cert:.4g} 1/s among them)"
                if cert is not None
                else ""
            )
            + "; every mode's arrays are in analysis.json or analysis.npz.\n\n"
        )
    if sens is None:
        return out + "Eigenvalue sensitivities: not available at this level in droop mode yet.\n"
    if len(inv_names) > MARKDOWN_SENSITIVITY_INVERTERS:
        return out + (
            f"Eigenvalue sensitivities: {len(inv_names)} inverters, too many columns for a "
            "table; see the record's sensitivities (analysis.json or analysis.npz).\n"
        )
    sens_header = ["mode"] + [f"∂Re λ/∂{g} {inv}" for inv in inv_names for g in GAIN_NAMES]
    sens_rows = [
        [f"λ{k + 1}"]
        + [f"{sens[k, i, j].real:.4g}" for i in range(len(inv_names)) for j in range(3)]
        for k in recorded_modes(m)
        if not m.structural[k]
    ]
    return (
        out
        + "## Eigenvalue sensitivities (real part)\n\n"
        + "Units: (1/s) per (rad/s/W) for kp, per (V/var) for kv, per (rad/s) for wf.\n\n"
        + _table(sens_header, sens_rows, True)
        + "\n"
    )
