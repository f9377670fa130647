"""The design record (``design.json``) and figures of a design run."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from droopdesign import __version__, names
from droopdesign.analysis import Modes
from droopdesign.config.design import FORCED_VALIDATION
from droopdesign.design.objectives import objective
from droopdesign.names import OUTER_LAWS
from droopdesign.pipeline.design import EPLL_LEVEL, DesignRun, margins
from droopdesign.report.figures import (
    LEGEND_IN,
    fixed_layout,
    new_figure,
    outside_legend,
    png_bytes,
)
from droopdesign.report.files import dumps, write_atomic
from droopdesign.report.provenance import config_record
from droopdesign.report.response import (
    before_after_figures,
    before_after_lines,
    performance_record,
)
from droopdesign.report.run_figures import trajectory_png
from droopdesign.report.simulation import simulation_dict, write_simulation


def _labels(run: DesignRun) -> tuple[str, ...]:
    return run.validation_labels or tuple(v.scenario.backend for v in run.validations)


def _not_counted(level: str) -> str:
    """The modes a design at `level` does not count."""
    measured = names.level_info(level).epll
    return "network and E-PLL measurement modes" if measured else "network modes"


def _modes(an: Any, level: str) -> Modes:
    return an.level(level).modes


def _eigen(m: Modes, min_share: float) -> list[dict[str, Any]]:
    counted = m.selected(min_share=min_share)
    out = []
    for k, lam in enumerate(np.asarray(m.eigenvalues)):
        out.append(
            {
                "re": float(lam.real),
                "im": float(lam.imag),
                "damping": None if m.structural[k] else float(m.damping[k]),
                "freq_hz": float(m.freq_hz[k]),
                "label": m.labels[k] if m.labels else None,
                "structural": bool(m.structural[k]),
                "counted": bool(counted[k]),
                "dominant_states": [s for s, _ in m.dominant_states(k)],
            }
        )
    return out


def _levels(run: DesignRun, an: Any) -> dict[str, Any]:
    out = {}
    for level in an.levels:
        zeta, decay = margins(an, level, run.spec.min_share)
        all_modes = _modes(an, level)
        out[level] = {
            "min_damping_counted": zeta,
            "decay_rate_counted_1_s": decay,
            "decay_rate_all_1_s": all_modes.decay_rate,
        }
    return out


def design_dict(run: DesignRun) -> dict[str, Any]:
    """The design record: gains, eigenvalues with labels, margins, sharing, checks, verdicts."""
    spec = run.spec
    inv_names = [i.name for i in run.config.inverters]
    g = run.gains
    before = [
        [i.kp for i in run.config.inverters],
        [i.kv for i in run.config.inverters],
        [i.wf for i in run.config.inverters],
    ]
    res = run.result
    rec: dict[str, Any] = {
        "kind": "design",
        "droopdesign_version": __version__,
        "version": __version__,
        "system": run.config.system.name,
        "config": config_record(run.config.source, run.config.source_text),
        "status": run.status,
        "passed": run.passed,
        "reasons": list(run.reasons),
        "notes": list(run.notes),
        "method": spec.method,
        "seed": spec.seed,
        "objective": {
            "name": spec.objective,
            "fidelity": spec.fidelity,
            "counted_modes": f"droop + voltage participation ≥ {spec.min_share:g}",
            "not_counted": _not_counted(spec.fidelity),
            "loss": res.loss,
            "violation": res.violation,
            "targets": [[t.real, t.imag] for t in spec.targets] or None,
        }
        | objective(spec.objective).record(spec, run.problem),
        "inverters": inv_names,
        "gains": {"kp": g[0].tolist(), "kv": g[1].tolist(), "wf": g[2].tolist()}
        | ({"rv_ohm": g[3].tolist(), "lv_h": g[4].tolist()} if g.shape[0] > 3 else {})
        | {
            k: g[5 + j].tolist()
            for j, k in enumerate(OUTER_LAWS[run.config.droop_law])
            if g.shape[0] > 5 + j
        },
        "gains_before": {"kp": before[0], "kv": before[1], "wf": before[2]},
        "variables": {
            "names": list(run.problem.variables.names),
            "units": list(run.problem.variables.units),
            "values": run.problem.variables.values(res.z).tolist(),
            "z": np.asarray(res.z).tolist(),
        },
        "specifications": [c.to_dict() for c in run.checks],
        "eigenvalues": _eigen(_modes(run.after, spec.fidelity), spec.min_share),
        "eigenvalues_before": _eigen(_modes(run.before, spec.fidelity), spec.min_share),
        "margins": {
            "after": _levels(run, run.after) | {EPLL_LEVEL: run.epll_after},
            "before": _levels(run, run.before),
        },
        "required_validation": ["phasor", *filter(None, [FORCED_VALIDATION.get(spec.fidelity)])],
        "sharing": {"before": run.sharing_before, "after": run.sharing_after},
        "solver": {
            "message": res.message,
            "evaluations": res.evaluations,
            "history": np.asarray(res.history).tolist(),
            "info": res.info,
        },
        "validation": {
            label: simulation_dict(v) | {"verdict": v.verdict.to_dict()["verdict"]}
            for label, v in zip(_labels(run), run.validations, strict=True)
        },
        "performance": performance_record(run),
        "before_after": run.before_after,
        "certificate": None if run.certificate is None else _certificate(run.certificate),
        "timings": run.timings_s,
    }
    if run.scenarios:
        rec["scenarios"] = {
            "objective": "worst case over the nominal system and every scenario",
            "worst": run.worst_scenario,
            "cases": list(run.scenarios),
            "skipped": list(spec.scenarios_skipped),
        }
    if res.pareto_z is not None:
        vals = run.problem.variables.values(np.asarray(res.pareto_z))
        rec["pareto"] = {
            "figures": list(spec.pareto),
            "losses": np.asarray(res.pareto_values).tolist(),
            "variables": vals.tolist(),
        }
    return rec


def _certificate(cert: Any) -> dict[str, Any]:
    if hasattr(cert, "to_dict"):
        return cert.to_dict()
    keys = (
        "status",
        "sigma",
        "zeta",
        "upper_sigma",
        "upper_zeta",
        "n_vertices",
        "rule",
        "solver",
        "time_s",
    )
    return {k: getattr(cert, k, None) for k in keys}


def _fig_eigen(run: DesignRun, path: Path) -> Path:
    spec = run.spec
    measured = names.level_info(spec.fidelity).epll
    other_kind = "network/measurement" if measured else "network"
    fig, ax = new_figure((8.5, 5))
    for an, label, style in ((run.before, "before", "o"), (run.after, "after", "x")):
        m = _modes(an, spec.fidelity)
        lam = np.asarray(m.eigenvalues)
        sel = m.selected(min_share=spec.min_share)
        other = ~sel & ~np.asarray(m.structural)
        kw = {"mfc": "none"} if style == "o" else {}
        ax.plot(lam[sel].real, lam[sel].imag, style, ms=8, label=f"{label}: counted", **kw)
        ax.plot(
            lam[other].real,
            lam[other].imag,
            style,
            ms=5,
            color="0.6",
            alpha=0.7,
            label=f"{label}: {other_kind} (not counted)",
            **kw,
        )
    lam_all = np.concatenate(
        [np.asarray(_modes(a, spec.fidelity).eigenvalues) for a in (run.before, run.after)]
    )
    sel_all = np.concatenate(
        [
            _modes(a, spec.fidelity).selected(min_share=spec.min_share)
            for a in (run.before, run.after)
        ]
    )
    focus = lam_all[sel_all] if sel_all.any() else lam_all
    xmin = 1.3 * min(focus.real.min(), -1.0)
    ymax = 1.3 * max(np.abs(focus.imag).max(), 1.0)
    lines = objective(spec.objective).figure_lines(spec, run.evaluation.min_damping[0])
    zeta_line = lines["zeta"]
    if np.isfinite(zeta_line) and zeta_line > 0:
        x = np.array([0.0, xmin])
        slope = np.sqrt(1 - zeta_line**2) / zeta_line
        ax.plot(x, -slope * x, "k--", lw=0.8, label=f"ζ = {zeta_line:.3f}")
        ax.plot(x, slope * x, "k--", lw=0.8)
    if lines["sigma"] is not None:
        ax.axvline(-lines["sigma"], color="k", ls=":", lw=0.8, label=f"σ = {lines['sigma']:g}")
    if lines["targets"] is not None:
        t = lines["targets"]
        ax.plot(t.real, t.imag, "*", ms=12, color="C3", label="targets")
    ax.axvline(0.0, color="k", lw=0.5)
    ax.set_xlim(xmin, max(0.05 * -xmin, 1.0))
    ax.set_ylim(-ymax, ymax)
    ax.set_xlabel("Re λ (1/s)")
    ax.set_ylabel("Im λ (rad/s)")
    ax.set_title(f"{run.config.system.name}: eigenvalues before / after ({spec.fidelity})")
    ax.grid(alpha=0.3)
    outside_legend(ax, fontsize=7)
    fixed_layout(fig, title_lines=1, right=LEGEND_IN + 0.4)
    caption = (
        f"eigenvalues of the {spec.fidelity} model with the config's gains (o) and the "
        f"designed gains (x): the modes the design counts large, the {other_kind} modes it "
        "does not count grey; dashed: the damping ratio " + lines["zeta_is"]
    )
    return write_atomic(path, png_bytes(fig, dpi=110, caption=caption))


def _fig_pareto(run: DesignRun, path: Path) -> Path:
    from droopdesign.config.design import PARETO_SENSE

    spec = run.spec
    v = np.asarray(run.result.pareto_values)
    figs = [-PARETO_SENSE[k] * v[:, i] for i, k in enumerate(spec.pareto)]
    if spec.pareto[0] == "decay_rate":
        figs[0] = figs[0] * 100.0
    if spec.pareto[1] == "decay_rate":
        figs[1] = figs[1] * 100.0
    labels = {
        "min_damping": "minimum damping ratio (counted modes)",
        "decay_rate": "decay rate (1/s)",
        "kp": "mean kp (rad/s per W)",
        "kv": "mean kv (V per var)",
        "wf": "mean wf (rad/s)",
    }
    fig, ax = new_figure((6, 4))
    order = np.argsort(figs[1])
    x, y = figs[1][order], figs[0][order]
    ax.plot(x, y, "-", color="0.6", lw=0.8)
    stable = y > 0 if spec.pareto[0] in ("min_damping", "decay_rate") else np.ones(y.size, bool)
    ax.plot(x[stable], y[stable], "o", color="C0", label="stable")
    if (~stable).any():
        ax.plot(x[~stable], y[~stable], "o", color="C3", label="unstable")
    ax.axhline(0.0, color="k", lw=0.5)
    ax.set_xlabel(labels[spec.pareto[1]])
    ax.set_ylabel(labels[spec.pareto[0]])
    ax.legend(fontsize=8)
    ax.set_title(f"{run.config.system.name}: Pareto front ({spec.sampler}, {spec.fidelity})")
    ax.grid(alpha=0.3)
    fixed_layout(fig, title_lines=1)
    return write_atomic(path, png_bytes(fig, dpi=110))


def write_design(
    run: DesignRun, out: str | Path, figures: str = "main", units: str = "pu"
) -> list[Path]:
    """Write ``design.json``, the figures and each validation run (``validate_<backend>/``).

    Parameters
    ----------
    run : DesignRun
    out : str or Path
    figures : {"main", "all", "none"}
        ``main``: the eigenvalues before / after, the before / after response and the Pareto
        front (when one was computed); ``all``: also the optimizer's trajectory and each
        validation run's figures; ``none``: records only.
    units : {"pu", "si"}
        The time-domain figures' units.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []
    if figures != "none":
        paths.append(_fig_eigen(run, out / "eigenvalues_before_after.png"))
        if run.result.pareto_z is not None:
            paths.append(_fig_pareto(run, out / "pareto_front.png"))
        paths += before_after_figures(run, out, units)
    if figures == "all":
        png = trajectory_png(run.result.history, run.spec.method, run.spec.objective)
        if png is not None:
            paths.append(write_atomic(out / "optimizer_trajectory.png", png))
    sim_figures = "all" if figures == "all" else "none"
    for label, v in zip(_labels(run), run.validations, strict=True):
        paths += write_simulation(v, out / f"validate_{label}", sim_figures, units)
    # the record last: a run stopped before it leaves no design.json
    paths.insert(0, write_atomic(out / "design.json", dumps(design_dict(run))))
    return paths


def design_text(run: DesignRun) -> str:
    """A short human-readable summary."""
    spec = run.spec
    lines = [
        f"design of {run.config.system.name}: {spec.objective} by {spec.method} on {spec.fidelity}",
        f"status: {run.status.upper()}",
    ]
    lines += [f"  - {r}" for r in run.reasons]
    lines += [f"  note: {r}" for r in run.notes]
    lines.append(run.result.message)
    inv_names = [i.name for i in run.config.inverters]
    impedance = run.gains.shape[0] > 3  # the virtual impedance Rv, Lv designed too
    outer = [
        (5 + j, f"{k} ({u})") for j, (k, u) in enumerate(OUTER_LAWS[run.config.droop_law].items())
    ]
    outer = [(r, label) for r, label in outer if run.gains.shape[0] > r]  # the law's, designed
    head = f"{'inverter':10} {'kp (rad/s/W)':>14} {'kv (V/var)':>12} {'wf (rad/s)':>11}"
    head += f" {'Rv (ohm)':>10} {'Lv (mH)':>9}" if impedance else ""
    lines.append(head + "".join(f" {label:>16}" for _, label in outer))
    for i, nm in enumerate(inv_names):
        row = f"{nm:10} {run.gains[0, i]:14.6g} {run.gains[1, i]:12.6g} {run.gains[2, i]:11.5g}"
        if impedance:
            row += f" {run.gains[3, i]:10.4g} {run.gains[4, i] * 1e3:9.4g}"
        lines.append(row + "".join(f" {run.gains[r, i]:16.4g}" for r, _ in outer))
    shown = []
    for level in run.after.levels:
        if level not in run.before.levels:
            continue
        shown.append(level)
        zb, db = margins(run.before, level, spec.min_share)
        za, da = margins(run.after, level, spec.min_share)
        lines.append(
            f"{level:20} min damping {zb:.4f} -> {za:.4f}   decay {db:.2f} -> {da:.2f} 1/s"
        )
    sa = run.sharing_after
    if "error" not in sa:
        lines.append(
            f"load step {100 * sa['load_step_rel']:+.0f} %: Δf {sa['frequency_deviation_hz']:.4f}"
            f" Hz, ΔV {sa['voltage_deviation_v']:.3f} V, Q sharing error "
            f"{100 * sa['q_sharing_error']:.1f} %"
        )
    lines += _scenario_lines(run)
    for label, v in zip(_labels(run), run.validations, strict=True):
        lines.append(
            f"validation {label}: {'PASS' if v.verdict.passed else 'FAIL'} ({v.wall_s:.2f} s, "
            f"judged against the {v.verdict.model_level} A)"
        )
    lines += before_after_lines(run)
    ep = run.epll_after or {}
    if "epll" in ep and EPLL_LEVEL in shown:  # the design's own measurement chain
        lines.append(f"measurement: E-PLLs {ep['epll']}")
    if "decay_rate_all_1_s" in ep and EPLL_LEVEL not in shown:
        lines.append(
            f"{EPLL_LEVEL} (E-PLLs {ep['epll']}): min damping "
            f"{ep['min_damping_counted']:.4f}, decay {ep['decay_rate_all_1_s']:.2f} 1/s"
        )
    if run.certificate is not None:
        c = _certificate(run.certificate)
        lines.append(
            f"LMI certificate ({c.get('status')}): decay rate σ ≥ {c.get('sigma'):.4g} 1/s over "
            f"{c.get('n_vertices')} points of the operating-point polytope"
        )
    return "\n".join(lines) + "\n"


def _scenario_lines(run: DesignRun) -> list[str]:
    """The scenario table of `design_text`: the margins of every case, the worst marked."""
    if not run.scenarios:
        return []
    width = max(len(r["name"]) for r in run.scenarios)
    out = [f"{'scenario':{width}}  min damping  decay (1/s)   (recomputed from each config)"]
    for r in run.scenarios:
        mark = "  <- worst, validated" if r["name"] == run.worst_scenario else ""
        err = f"  error: {r['error']}" if "error" in r else ""
        out.append(
            f"{r['name']:{width}}  {r['min_damping_counted']:11.4f}  "
            f"{r['decay_rate_counted_1_s']:11.2f}{mark}{err}"
        )
    out += [f"  skipped: {s}" for s in run.spec.scenarios_skipped]
    return out
