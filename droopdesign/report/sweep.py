"""Export a sweep: a summary (JSON and text) and figures (PNG, matplotlib Agg).

Figures, by kind of sweep:

- grid with ≥ 2 swept axes: ``stability_map.png``, the decay rate and the minimum damping ratio over
  the first two swept axes (the worst case over any further axes) with the stability boundary
  (decay rate = 0) drawn;
- grid with 1 swept axis: ``margin_curve.png``, the two margins along the axis;
- grid: ``root_locus.png``, the eigenvalues along each of the first two swept axes (the others
  at the grid value nearest the config's own), zoomed on the least-damped modes;
- random / lhs: ``eigenvalue_cloud.png`` (the eigenvalues of up to `CLOUD_POINTS` points) and
  ``margin_histogram.png`` (the distributions of the two margins: a robustness sweep).

With ``margins = "counted"`` the margin figures (stability map, margin curve, histogram) draw the
counted droop/voltage-mode margins (``min_damping_counted``, ``decay_rate_counted``), and say so
in their titles; the stability boundary stays the one of every mode (decay rate = 0).

With ``simulate = true`` the simulation verdicts are drawn over the grid figures: pass / fail /
error markers on the stability map (two or more swept axes; the worst verdict over any further
axes) or, with one swept axis, on the margin curve's decay rate and on the root locus (at each
point's least-damped eigenvalue).
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import numpy as np

from droopdesign import __version__
from droopdesign.config.sweep import AxisSpec
from droopdesign.pipeline.sweep import (
    COUNTED_COLUMNS,
    SIM_STATUSES,
    STATUSES,
    SweepPlan,
    load_results,
)
from droopdesign.pipeline.sweep.store import iter_chunks
from droopdesign.report.figures import new_figure, png_bytes
from droopdesign.report.files import dumps, write_atomic

#: Largest number of cells per axis drawn in a map (finer grids are strided for display; the
#: boundary contour uses every point).
MAP_CELLS = 400
#: Points whose eigenvalues the cloud shows.
CLOUD_POINTS = 2000
#: Least-damped modes the root-locus and cloud views are zoomed on.
ZOOM_MODES = 6
#: Marker style of each simulation verdict: (marker, face colour, edge colour, label).
SIM_MARKERS = {
    "pass": ("o", "none", "tab:green", "simulation pass"),
    "fail": ("X", "tab:red", "black", "simulation fail"),
    "error": ("s", "lightgrey", "dimgrey", "simulation error"),
}


def _numpy(table: Any, name: str) -> np.ndarray:
    return table.column(name).to_numpy(zero_copy_only=False)


def counted_label(plan: SweepPlan) -> str:
    """Title note of the counted margins (empty where the sweep has none)."""
    if plan.spec.margins != "counted":
        return ""
    return f"counted droop/voltage modes (share ≥ {plan.spec.count_min_share:g})"


def base_value(plan: SweepPlan, axis: AxisSpec) -> float | None:
    """The config's own value of `axis` (None where the inverters' values differ)."""
    cfg = plan.config
    if axis.param in ("load_scale", "impedance_scale"):
        return 1.0
    vals = {getattr(i, axis.param) for i in cfg.inverters if axis.target in (None, i.name)}
    return float(vals.pop()) if len(vals) == 1 else None


def sweep_summary(plan: SweepPlan, out: str | Path) -> dict[str, Any]:
    """Counts and extremes of a finished sweep, as a JSON-ready dict."""
    names = [a.name for a in plan.file_axes]
    t = load_results(plan, out, ["point", *names, "status", "stable", "decay_rate", "min_damping"])
    status = _numpy(t, "status").astype(str)
    decay = _numpy(t, "decay_rate")
    zeta = _numpy(t, "min_damping")
    ok = status == "ok"
    counts = {s: int(np.sum(status == s)) for s in STATUSES}
    summary: dict[str, Any] = {
        "droopdesign_version": __version__,
        "system": plan.config.system.name,
        "config": plan.config.source,
        "fidelity": plan.spec.fidelity,
        "method": plan.spec.method,
        "axes": [
            {
                "name": a.name,
                "unit": a.unit,
                "min": a.low,
                "max": a.high,
                "points": a.size if plan.spec.method == "grid" else None,
                "spacing": a.spacing,
            }
            for a in plan.file_axes
        ],
        "total_points": plan.total,
        "stored_points": int(t.num_rows),
        "chunk_size": plan.chunk_size,
        "n_modes": plan.n_modes,
        "margins": plan.spec.margins,
        "count_min_share": plan.spec.count_min_share,
        "status_counts": counts,
        "stable_points": int(np.sum(_numpy(t, "stable"))),
        "stable_fraction": float(np.mean(_numpy(t, "stable")[ok])) if ok.any() else None,
    }
    if ok.any():
        idx = np.flatnonzero(ok)

        def point(k: int) -> dict[str, Any]:
            return {
                "point": int(_numpy(t, "point")[k]),
                **{n: float(_numpy(t, n)[k]) for n in names},
                "decay_rate": float(decay[k]),
                "min_damping": float(zeta[k]),
            }

        summary["best_decay_rate"] = point(int(idx[np.argmax(decay[idx])]))
        summary["best_min_damping"] = point(int(idx[np.nanargmax(zeta[idx])]))
        summary["worst_decay_rate"] = point(int(idx[np.argmin(decay[idx])]))
        q = np.quantile(decay[idx], [0.01, 0.05, 0.5])
        summary["decay_rate_quantiles"] = {"q01": q[0], "q05": q[1], "median": q[2]}
        if plan.spec.margins == "counted":
            tc = load_results(plan, out, list(COUNTED_COLUMNS[:2]))
            zc, dc = _numpy(tc, "min_damping_counted"), _numpy(tc, "decay_rate_counted")
            sel = idx[np.isfinite(zc[idx])]
            if sel.size:
                for key, data in (
                    ("best_min_damping_counted", zc),
                    ("best_decay_rate_counted", dc),
                ):
                    k = int(sel[np.argmax(data[sel])])
                    summary[key] = {
                        **point(k),
                        "min_damping_counted": float(zc[k]),
                        "decay_rate_counted": float(dc[k]),
                    }
    if plan.scenario is not None:
        summary["simulation"] = _simulation_summary(plan, out, ok & _numpy(t, "stable"), ok)
    failed = ~ok
    if failed.any():
        mm = _numpy(load_results(plan, out, ["message"]), "message").astype(str)[failed]
        uniq, cnt = np.unique(mm, return_counts=True)
        order = np.argsort(-cnt)[:5]
        summary["failure_messages"] = [
            {"message": str(uniq[k]), "points": int(cnt[k])} for k in order
        ]
    return summary


def _simulation_summary(
    plan: SweepPlan, out: str | Path, stable: np.ndarray, ok: np.ndarray
) -> dict[str, Any]:
    """Counts of the simulation verdicts, and how they compare with the eigenvalues."""
    t = load_results(plan, out, ["sim_status", "sim_growing", "sim_wall_s"])
    sim = _numpy(t, "sim_status").astype(str)
    wall = _numpy(t, "sim_wall_s")
    sc = plan.scenario
    return {
        "backend": sc.backend,
        "fidelity": sc.fidelity,
        "t_end_s": sc.t_end_s,
        "events": len(sc.events),
        "status_counts": {s: int(np.sum(sim == s)) for s in SIM_STATUSES},
        "growing_points": int(np.sum(_numpy(t, "sim_growing"))),
        "eigen_stable_sim_fail": int(np.sum(stable & (sim == "fail"))),
        "eigen_unstable_sim_pass": int(np.sum(ok & ~stable & (sim == "pass"))),
        "wall_s_mean": float(np.mean(wall)) if wall.size else None,
        "wall_s_max": float(np.max(wall)) if wall.size else None,
    }


def _at(summary: dict[str, Any], point: dict[str, Any]) -> str:
    """Where a summary's best point lies: ``kp = 0.0005, wf = 75.4``."""
    return ", ".join(f"{a['name']} = {point[a['name']]:.4g}" for a in summary["axes"])


def sweep_text(summary: dict[str, Any], run: Any = None) -> str:
    """A short readable summary (with the run's timing when `run`, a `SweepRun`, is given)."""
    c = summary["status_counts"]
    axes = ", ".join(
        f"{a['name']} {a['min']:g}…{a['max']:g} {a['unit']}"
        + (f" ({a['points']} {a['spacing']})" if a["points"] else f" ({a['spacing']})")
        for a in summary["axes"]
    )
    lines = [
        f"{summary['system']} ({summary['config']}): {summary['method']} sweep of "
        f"{summary['total_points']} points at {summary['fidelity']}, over {axes}",
    ]
    if run is not None:
        rate = run.computed_points / run.compute_s if run.compute_s > 0 else float("nan")
        lines.append(
            f"computed {run.computed_points} points ({run.computed_chunks} chunks) on "
            f"{run.executor} in {run.wall_s:.1f} s ({rate:.3g} points/s); resumed "
            f"{run.resumed_points} points ({run.resumed_chunks} chunks) from disk"
        )
    frac = summary["stable_fraction"]
    lines.append(
        f"ok {c['ok']}, no operating point {c['no_operating_point']}, error {c['error']}; "
        f"stable {summary['stable_points']}"
        + (f" ({frac * 100:.1f} % of the ok points)" if frac is not None else "")
    )
    if "best_decay_rate" in summary:
        b = summary["best_decay_rate"]
        lines.append(
            f"largest decay rate: {b['decay_rate']:.4g} 1/s (min damping ratio "
            f"{b['min_damping']:.3f}) at {_at(summary, b)}"
        )
    if "best_min_damping" in summary:
        b = summary["best_min_damping"]
        lines.append(
            f"largest min damping ratio: {b['min_damping']:.3f} (decay rate "
            f"{b['decay_rate']:.4g} 1/s) at {_at(summary, b)}"
        )
    if "best_min_damping_counted" in summary:
        b = summary["best_min_damping_counted"]
        lines.append(
            f"largest min damping ratio of the counted droop/voltage modes (share ≥ "
            f"{summary['count_min_share']:g}): {b['min_damping_counted']:.3f} (decay rate "
            f"{b['decay_rate_counted']:.4g} 1/s) at {_at(summary, b)}"
        )
    for f in summary.get("failure_messages", [])[:3]:
        lines.append(f"  {f['points']} points: {f['message']}")
    sim = summary.get("simulation")
    if sim is not None:
        sc = sim["status_counts"]
        lines.append(
            f"simulation ({sim['backend']} at {sim['fidelity']}): pass {sc['pass']}, fail "
            f"{sc['fail']}, error {sc['error']}; growing {sim['growing_points']}; eigen-stable but "
            f"failed {sim['eigen_stable_sim_fail']}, eigen-unstable but passed "
            f"{sim['eigen_unstable_sim_pass']}; "
            + (
                f"{sim['wall_s_mean']:.3g} s a point (at most {sim['wall_s_max']:.3g} s)"
                if sim["wall_s_mean"] is not None
                else "no point"
            )
        )
    return "\n".join(lines) + "\n"


# -- figures -----------------------------------------------------------------------------------


def _save(fig: Any, path: Path) -> Path:
    return write_atomic(path, png_bytes(fig, dpi=110))


def _label(a: AxisSpec) -> str:
    return f"{a.name} ({a.unit})"


def _grid_cube(plan: SweepPlan, values: np.ndarray) -> np.ndarray:
    """Point-ordered values → array indexed [file axis 0, file axis 1, …]."""
    shape = tuple(g.size for g in plan.grids)
    cube = values.reshape(shape)
    perm = [plan.axes.index(a) for a in plan.file_axes]
    return cube.transpose(perm)


def _file_grid(plan: SweepPlan, j: int) -> np.ndarray:
    a = plan.file_axes[j]
    return plan.grids[plan.axes.index(a)]


def swept_axes(plan: SweepPlan) -> list[int]:
    """File-order indices of the grid axes with more than one value."""
    return [j for j in range(len(plan.file_axes)) if _file_grid(plan, j).size > 1]


def _worst(plan: SweepPlan, values: np.ndarray, keep: list[int]) -> np.ndarray:
    """Grid values indexed by the file axes `keep`, the minimum over every other axis."""
    cube = _grid_cube(plan, values)
    rest = [j for j in range(cube.ndim) if j not in keep]
    cube = cube.transpose(keep + rest).reshape(*(cube.shape[j] for j in keep), -1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN slices (failed points)
        return np.nanmin(cube, axis=-1)


def _mark_base(ax: Any, plan: SweepPlan, ja: int, jb: int) -> None:
    xa, xb = base_value(plan, plan.file_axes[ja]), base_value(plan, plan.file_axes[jb])
    ga, gb = _file_grid(plan, ja), _file_grid(plan, jb)
    if xa is not None and xb is not None and ga[0] <= xa <= ga[-1] and gb[0] <= xb <= gb[-1]:
        ax.plot([xa], [xb], marker="*", ms=13, color="white", mec="black", label="config")
        ax.legend(loc="upper right", fontsize=8)


def _sim_markers(ax: Any, x: np.ndarray, y: np.ndarray, sim: np.ndarray, size: float) -> None:
    """Scatter the simulation verdicts `sim` (status strings) at (x, y), one style each."""
    for status, (marker, face, edge, label) in SIM_MARKERS.items():
        sel = sim == status
        if sel.any():
            ax.scatter(
                x[sel],
                y[sel],
                s=size,
                marker=marker,
                facecolors=face,
                edgecolors=edge,
                linewidths=0.8,
                label=f"{label} ({int(sel.sum())})",
                zorder=4,
            )


def _worst_verdict(plan: SweepPlan, sim: np.ndarray, keep: list[int]) -> np.ndarray:
    """Simulation verdicts over the file axes `keep`: the worst over every other axis."""
    rank = np.select([sim == "fail", sim == "error"], [2.0, 1.0], 0.0)
    worst = -_worst(plan, -rank, keep)
    return np.select([worst == 2.0, worst == 1.0], ["fail", "error"], "pass")


def stability_map(
    plan: SweepPlan,
    out: Path,
    decay: np.ndarray,
    zeta: np.ndarray,
    sim: np.ndarray | None = None,
    *,
    boundary: np.ndarray | None = None,
    counted: str = "",
) -> Path:
    """Decay rate and damping-margin heat maps over the first two swept axes, boundary drawn;
    with `sim` (point-ordered simulation verdicts) their markers on top.

    `boundary` (point-ordered decay rates, 1/s; default `decay`) draws the stability boundary
    where it crosses 0: the all-mode decay rate when `decay` and `zeta` are the counted margins,
    which `counted` (`counted_label`) then names in the titles.
    """
    from matplotlib.colors import TwoSlopeNorm

    ja, jb = swept_axes(plan)[:2]
    d2, z2 = _worst(plan, decay, [ja, jb]), _worst(plan, zeta, [ja, jb])
    b2 = d2 if boundary is None else _worst(plan, boundary, [ja, jb])
    a0, a1 = plan.file_axes[ja], plan.file_axes[jb]
    x, y = _file_grid(plan, ja), _file_grid(plan, jb)
    sx, sy = max(1, -(-x.size // MAP_CELLS)), max(1, -(-y.size // MAP_CELLS))
    fig, axes = new_figure((12, 4.8), 1, 2)
    finite = d2[np.isfinite(d2)]
    lo = float(np.min(finite)) if finite.size else -1.0
    hi = float(np.max(finite)) if finite.size else 1.0
    lo, hi = min(lo, -1e-9), max(hi, 1e-9)
    which = ", counted" if counted else ""
    panels = (
        (d2, f"decay rate −max Re λ{which} (1/s)", "RdBu", TwoSlopeNorm(0.0, lo, hi)),
        (z2, f"minimum damping ratio ζ{which}", "viridis", None),
    )
    for ax, (data, title, cmap, norm) in zip(axes, panels, strict=True):
        mesh = ax.pcolormesh(
            x[::sx], y[::sy], data[::sx, ::sy].T, shading="nearest", cmap=cmap, norm=norm
        )
        fig.colorbar(mesh, ax=ax, label=title)
        if np.isfinite(b2).any() and np.nanmin(b2) < 0 < np.nanmax(b2):
            ax.contour(x, y, b2.T, levels=[0.0], colors="black", linewidths=1.6)
            ax.plot([], [], color="black", label="stability boundary (every mode)")
        for a, setter in ((a0, ax.set_xscale), (a1, ax.set_yscale)):
            if a.spacing == "log":
                setter("log")
        ax.set_xlabel(_label(a0))
        ax.set_ylabel(_label(a1))
        ax.set_title(title)
        if sim is not None:
            v2 = _worst_verdict(plan, sim, [ja, jb])[::sx, ::sy]
            xx, yy = np.meshgrid(x[::sx], y[::sy], indexing="ij")
            size = float(np.clip((240.0 / max(v2.shape)) ** 2, 1.0, 60.0))
            _sim_markers(ax, xx.ravel(), yy.ravel(), v2.ravel(), size)
        _mark_base(ax, plan, ja, jb)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="upper right", fontsize=8)
    others = [a.name for j, a in enumerate(plan.file_axes) if j not in (ja, jb)]
    worst = f" (worst case over {', '.join(others)})" if others else ""
    over = f", margins over the {counted}" if counted else ""
    fig.suptitle(f"{plan.config.system.name}: stability map at {plan.spec.fidelity}{worst}{over}")
    fig.tight_layout()
    return _save(fig, out / "stability_map.png")


def margin_curve(
    plan: SweepPlan,
    out: Path,
    decay: np.ndarray,
    zeta: np.ndarray,
    sim: np.ndarray | None = None,
    *,
    counted: str = "",
) -> Path:
    """The two margins along the one swept axis of a grid (worst case over any others); with
    `sim` (point-ordered simulation verdicts) their markers on the decay rate. `counted`
    (`counted_label`) names the counted margins in the title."""
    j = swept_axes(plan)[0]
    a = plan.file_axes[j]
    x = _file_grid(plan, j)
    decay, zeta = _worst(plan, decay, [j]), _worst(plan, zeta, [j])
    fig, ax = new_figure((8, 5.5), 2, 1, sharex=True)
    ax[0].plot(x, decay)
    if sim is not None:
        _sim_markers(ax[0], x, decay, _worst_verdict(plan, sim, [j]), 30.0)
        ax[0].legend(loc="best", fontsize=8)
    ax[0].axhline(0.0, color="black", lw=0.8)
    ax[0].set_ylabel("decay rate (1/s)")
    ax[1].plot(x, zeta)
    ax[1].axhline(0.0, color="black", lw=0.8)
    ax[1].set_ylabel("min damping ratio")
    ax[1].set_xlabel(_label(a))
    if a.spacing == "log":
        ax[1].set_xscale("log")
    over = f", {counted}" if counted else ""
    fig.suptitle(f"{plan.config.system.name}: margins along {a.name} ({plan.spec.fidelity}{over})")
    fig.tight_layout()
    return _save(fig, out / "margin_curve.png")


def _eigen_columns(plan: SweepPlan) -> list[str]:
    m = plan.n_modes
    return [f"re_{k}" for k in range(m)] + [f"im_{k}" for k in range(m)]


def _read_points(plan: SweepPlan, out: Path, points: np.ndarray) -> np.ndarray:
    """Eigenvalues (len(points), m) of the given point indices, read chunk by chunk."""
    import pyarrow.parquet as pq

    from droopdesign.pipeline.sweep.store import chunk_path

    m = plan.n_modes
    lam = np.full((points.size, m), np.nan, complex)
    where = {int(p): i for i, p in enumerate(points)}
    cols = ["point", *_eigen_columns(plan)]
    for k in np.unique(points // plan.chunk_size):
        t = pq.read_table(chunk_path(out, int(k)), columns=cols)
        pts = _numpy(t, "point")
        sel = np.flatnonzero(np.isin(pts, points))
        if not sel.size:
            continue
        re = np.column_stack([_numpy(t, f"re_{j}")[sel] for j in range(m)])
        im = np.column_stack([_numpy(t, f"im_{j}")[sel] for j in range(m)])
        rows = [where[int(p)] for p in pts[sel]]
        lam[rows] = re + 1j * im
    return lam


def _zoom(ax: Any, lam: np.ndarray) -> None:
    """Limit the view to the least-damped modes (columns 1 … ZOOM_MODES of sorted rows)."""
    sel = lam[:, 1 : 1 + ZOOM_MODES]
    sel = sel[np.isfinite(sel)]
    if not sel.size:
        return
    re_lo, re_hi = (
        np.quantile(sel.real, [0.01, 1.0]) if sel.size > 50 else (sel.real.min(), sel.real.max())
    )
    im = np.quantile(np.abs(sel.imag), 0.99) if sel.size > 50 else np.abs(sel.imag).max()
    span = max(re_hi - re_lo, 1.0)
    ax.set_xlim(re_lo - 0.15 * span, max(re_hi, 0.0) + 0.15 * span)
    ax.set_ylim(-1.15 * max(im, 1.0), 1.15 * max(im, 1.0))


def root_locus(plan: SweepPlan, out: Path, sim: np.ndarray | None = None) -> Path:
    """Eigenvalues along each of the first two grid axes (others at the config's value); with
    `sim` (point-ordered simulation verdicts) a verdict marker at each point's least-damped
    eigenvalue (+Im of a pair)."""
    from matplotlib.colors import LogNorm, Normalize

    d = len(plan.file_axes)
    shown = swept_axes(plan)[:2]
    fig, axes = new_figure((6.2 * len(shown), 4.8), 1, len(shown), squeeze=False)
    grids = [_file_grid(plan, j) for j in range(d)]
    fixed = []
    for j, a in enumerate(plan.file_axes):
        b = base_value(plan, a)
        g = grids[j]
        fixed.append(int(np.argmin(np.abs(g - b))) if b is not None else g.size // 2)
    enum_pos = [plan.axes.index(a) for a in plan.file_axes]
    shape = tuple(g.size for g in plan.grids)
    for ax, j in zip(axes[0], shown, strict=True):
        g = grids[j]
        idx = [np.full(g.size, fixed[i]) for i in range(d)]
        idx[j] = np.arange(g.size)
        enum_idx = [None] * d
        for i in range(d):
            enum_idx[enum_pos[i]] = idx[i]
        points = np.ravel_multi_index(tuple(enum_idx), shape)
        lam = _read_points(plan, out, points)
        a = plan.file_axes[j]
        norm = LogNorm(g[0], g[-1]) if a.spacing == "log" else Normalize(g[0], g[-1])
        val = np.repeat(g, plan.n_modes - 1)
        rest = lam[:, 1:].reshape(-1)
        sc = ax.scatter(rest.real, rest.imag, c=val, s=4, cmap="plasma", norm=norm)
        ax.axvline(0.0, color="black", lw=0.8)
        fig.colorbar(sc, ax=ax, label=_label(a))
        if sim is not None:
            least = lam[:, 1]  # the least-damped eigenvalue, +Im of a pair
            _sim_markers(ax, least.real, least.imag, sim[points], 36.0)
            ax.legend(loc="upper left", fontsize=8)
        _zoom(ax, lam)
        others = ", ".join(
            f"{plan.file_axes[i].name} = {grids[i][fixed[i]]:.4g}" for i in range(d) if i != j
        )
        ax.set_title(f"along {a.name}" + (f" ({others})" if others else ""), fontsize=9)
        ax.set_xlabel("Re λ (1/s)")
        ax.set_ylabel("Im λ (rad/s)")
    fig.suptitle(f"{plan.config.system.name}: root loci ({plan.spec.fidelity})")
    fig.tight_layout()
    return _save(fig, out / "root_locus.png")


def eigenvalue_cloud(plan: SweepPlan, out: Path) -> Path:
    """The eigenvalues of up to `CLOUD_POINTS` sampled points, by stability of the point."""
    m = plan.n_modes
    got: list[np.ndarray] = []
    stable: list[np.ndarray] = []
    n = 0
    for t in iter_chunks(out, plan.n_chunks, ["ok", "stable", *_eigen_columns(plan)]):
        ok = _numpy(t, "ok")
        re = np.column_stack([_numpy(t, f"re_{j}") for j in range(m)])[ok]
        im = np.column_stack([_numpy(t, f"im_{j}") for j in range(m)])[ok]
        got.append(re + 1j * im)
        stable.append(_numpy(t, "stable")[ok])
        n += int(ok.sum())
        if n >= CLOUD_POINTS:
            break
    fig, ax = new_figure((7.5, 5.5))
    if got:
        lam = np.concatenate(got)[:CLOUD_POINTS]
        st = np.concatenate(stable)[:CLOUD_POINTS]
        for mask, color, label in (
            (st, "tab:blue", "stable point"),
            (~st, "tab:red", "unstable point"),
        ):
            if mask.any():
                rest = lam[mask, 1:].reshape(-1)
                ax.scatter(rest.real, rest.imag, s=2, alpha=0.3, color=color, label=label)
        _zoom(ax, lam)
        ax.legend(loc="upper left", fontsize=8, markerscale=4)
        ax.set_title(f"eigenvalues of {lam.shape[0]} sampled points", fontsize=9)
    ax.axvline(0.0, color="black", lw=0.8)
    ax.set_xlabel("Re λ (1/s)")
    ax.set_ylabel("Im λ (rad/s)")
    fig.suptitle(
        f"{plan.config.system.name}: eigenvalue cloud ({plan.spec.method}, {plan.spec.fidelity})"
    )
    fig.tight_layout()
    return _save(fig, out / "eigenvalue_cloud.png")


def margin_histogram(
    plan: SweepPlan,
    out: Path,
    decay: np.ndarray,
    zeta: np.ndarray,
    *,
    stable: np.ndarray | None = None,
    counted: str = "",
) -> Path:
    """Distributions of the decay rate and of the minimum damping ratio over the samples.

    `stable` (point-ordered all-mode decay rates, 1/s; default `decay`) gives the stable share
    in the title; `counted` (`counted_label`) names the counted margins there.
    """
    fig, ax = new_figure((11, 4.2), 1, 2)
    for a, data, label in ((ax[0], decay, "decay rate (1/s)"), (ax[1], zeta, "min damping ratio")):
        data = data[np.isfinite(data)]
        if data.size:
            a.hist(data, bins=min(80, max(10, int(np.sqrt(data.size)))), color="tab:blue")
            q05 = float(np.quantile(data, 0.05))
            a.axvline(q05, color="tab:orange", ls="--", label=f"5 % quantile {q05:.3g}")
        a.axvline(0.0, color="black", lw=1.0)
        a.set_xlabel(label)
        a.set_ylabel("points")
        a.legend(loc="upper left", fontsize=8)
    every = decay if stable is None else stable
    ok = np.isfinite(every)
    frac = float(np.mean(every[ok] > 0)) * 100 if ok.any() else float("nan")
    over = f", {counted}" if counted else ""
    fig.suptitle(
        f"{plan.config.system.name}: margins over {int(ok.sum())} samples "
        f"({frac:.1f} % stable, {plan.spec.fidelity}{over})"
    )
    fig.tight_layout()
    return _save(fig, out / "margin_histogram.png")


def write_sweep_report(
    plan: SweepPlan,
    out: str | Path,
    figures: bool = True,
    summary: dict[str, Any] | None = None,
) -> list[Path]:
    """Write ``summary.json`` and the figures for a finished sweep; returns the paths.

    `summary` (from `sweep_summary`) is computed when not given.
    """
    out = Path(out)
    summary = summary if summary is not None else sweep_summary(plan, out)
    paths = [write_atomic(out / "summary.json", dumps(summary))]
    if not figures:
        return paths
    t = load_results(plan, out, ["decay_rate", "min_damping"])
    decay, zeta = _numpy(t, "decay_rate"), _numpy(t, "min_damping")
    decay_all, counted = decay, counted_label(plan)
    if counted:  # the margins of the modes the design judges; the boundary of every mode
        tc = load_results(plan, out, list(COUNTED_COLUMNS[:2]))
        decay, zeta = _numpy(tc, "decay_rate_counted"), _numpy(tc, "min_damping_counted")
    sim = None
    if plan.scenario is not None:
        sim = _numpy(load_results(plan, out, ["sim_status"]), "sim_status").astype(str)
    if plan.spec.method == "grid":
        swept = len(swept_axes(plan))
        if swept >= 2:
            paths.append(
                stability_map(plan, out, decay, zeta, sim, boundary=decay_all, counted=counted)
            )
        elif swept == 1:
            paths.append(margin_curve(plan, out, decay, zeta, sim, counted=counted))
        if plan.spec.eigenvalues and swept:
            paths.append(root_locus(plan, out, sim if swept == 1 else None))
    else:
        if plan.spec.eigenvalues:
            paths.append(eigenvalue_cloud(plan, out))
        paths.append(margin_histogram(plan, out, decay, zeta, stable=decay_all, counted=counted))
    return paths
