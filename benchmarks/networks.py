"""The network corpus: every pandapower, MATPOWER and SimBench case the tests generate
(tests/test_networks.py, one test per row), imported with the options the import itself
suggests, and the table of docs/networks.md.

    python3 benchmarks/networks.py [--out docs/networks.md] [--only NAME ...] [--no-analyze]
        [--no-design] [--rows ROWS.jsonl]

Each row: the import (ok, or the one-line reason it gives), the largest |ΔV|, angle and
branch-flow differences of the imported config's operating point against pandapower's own
``runpp`` of the net (solved separately here, not the import's), ``analyze`` at the default
level (its decay rate and ζ, or why not, within `ANALYZE_S`) against LAPACK's eigenvalues of
the same level's A built densely, and ``design`` (`design_table`, within `DESIGN_S`): its
status, ζ before and after, the phasor and EMT verdicts and its CPU time. A column is one
entry of `COLUMNS` (a function of the row's imported config); each row is printed as a JSON
line, and ``--rows`` makes the table from such lines.
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import os
import resource
import subprocess
import sys
import tempfile
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
#: Wall-time limit of one ``analyze`` of the table (s).
ANALYZE_S = 60


@dataclass(frozen=True)
class NetCase:
    """One net of the corpus: how it is made (`build`, a pandapower net; `fmt`: the file the
    import reads, ``json``, ``mat`` or ``m``), the import options it needs (`options`, the
    ``ImportOptions`` fields; the flags the import suggests) and whether its test is ``slow``.
    `design`: the status its design ends in (`design_table`; None: not designed in the tests,
    it takes longer than `DESIGN_S`), `why`: the one-line reason where that is no success."""

    name: str
    source: str
    build: Callable[[], Any]
    options: dict[str, Any] = field(default_factory=dict)
    fmt: str = "json"
    slow: bool = False
    design: str | None = "success"
    why: str = ""

    def import_options(self) -> dict[str, Any]:
        """The `ImportOptions` fields of its import: `options`, every sgen a grid-forming droop
        inverter (the corpus's table was measured so; the grid-following default makes a
        composed, dense-only level of these nets, not measured here)."""
        return {"sgen_as": "grid_forming", **self.options}


#: Why CIGRE LV's EMT validation fails (one inverter: nothing to design, ζ 1 → 1).
_CLUSTER = (
    "the EMT's matrix pencil fits the response, a cluster of network modes at −490 to −650 "
    "± 314j 1/s, as one mode 6.8 % from the nearest eigenvalue (its rule: 5 %)"
)
#: Why SimBench LV's validation fails (not investigated further).
_STEPS = (
    "the phasor run stops at CVODES's step bound (over 5,500 steps to one output time just "
    "after the step at 0.2 s); the EMT run fails too (not investigated)"
)
#: Why the larger nets are not designed in the tests.
_SLOW = (
    "its design ran over 200 s wall here (2 cores shared, load ≈ 12; 22–31 s of its CPU): the "
    "screen of 768 starts at 0.35 s a design (540 states) is most of it (issue 24 item 6)"
)
#: Why the transmission cases' designs fail (checked by giving the loop's branches r = 5 % of
#: x: every one is then stable at the import's own gains, 7.6–10.9 1/s).
_LOSSLESS_LOOP = (
    "a loop of branches with r = 0 ({}) carries a circulating current near ±jω0 that nothing "
    "but the droop touches: unstable or undamped at every gain"
)


def _pn() -> Any:
    import pandapower.networks as pn

    return pn


def _with_pv(net: Any, every: int, sn_mva: float, share: float) -> Any:
    """`net` with a PV-and-battery site (an sgen of `sn_mva`, dispatched `share` of it at unity
    power factor) at every `every`-th bus that has a load (a Kerber net has no generation)."""
    import pandapower as pp

    buses = sorted({int(b) for b in net.load.bus})[::every]
    for b in buses:
        pp.create_sgen(net, b, p_mw=share * sn_mva, q_mvar=0.0, sn_mva=sn_mva, name=f"PV {b}")
    return net


def _kerber_dorf() -> Any:
    return _with_pv(_pn().create_kerber_dorfnetz(), 4, 0.03, 0.5)


def _kerber_vorstadt() -> Any:
    return _with_pv(_pn().create_kerber_vorstadtnetz_kabel_1(), 8, 0.03, 0.5)


def _simbench(code: str) -> Callable[[], Any]:
    def build() -> Any:
        import simbench

        return simbench.get_simbench_net(code)

    return build


_EXT = {"ext_grid": "inverter"}
#: What the import suggests where its inverters sit on stiff buses with no coupling impedance
#: (`droopdesign.io.stiff_sites`): their filter or site transformer, 0.1 pu with 0.01 pu losses.
_COUPLED = {**_EXT, "coupling_x_pu": 0.1, "coupling_r_pu": 0.01}
#: The corpus, in the table's order.
CORPUS = (
    NetCase("case9", "pandapower.networks.case9", lambda: _pn().case9(), _EXT),
    NetCase(
        "case9 (.m)",
        "case9 written as a MATPOWER .m file",
        lambda: _pn().case9(),
        {**_EXT, "frequency_hz": 60.0},
        fmt="m",
    ),
    NetCase(
        "case14",
        "pandapower.networks.case14",
        lambda: _pn().case14(),
        _EXT,
        design="unstable_dynamic",
        why=_LOSSLESS_LOOP.format("transformers 3–6, 3–8, 6–8, pandapower's bus indices"),
    ),
    NetCase(
        "case14 (.mat)",
        "case14 written by pandapower's to_mpc",
        lambda: _pn().case14(),
        {**_EXT, "frequency_hz": 60.0},
        fmt="mat",
        design="unstable_dynamic",
        why=_LOSSLESS_LOOP.format("transformers 3–6, 3–8, 6–8, pandapower's bus indices"),
    ),
    NetCase(
        "case30",
        "pandapower.networks.case30",
        lambda: _pn().case30(),
        _COUPLED,
        design="unstable_dynamic",
        why=_LOSSLESS_LOOP.format("lines 5–8, 5–9, 8–9, pandapower's bus indices"),
    ),
    NetCase(
        "case_ieee30",
        "pandapower.networks.case_ieee30",
        lambda: _pn().case_ieee30(),
        _EXT,
        design="unstable_dynamic",
        why=_LOSSLESS_LOOP.format("transformers 5–8, 5–9, 9–8, pandapower's bus indices"),
    ),
    NetCase("case33bw", "pandapower.networks.case33bw", lambda: _pn().case33bw(), _EXT),
    NetCase(
        "case118",
        "pandapower.networks.case118",
        lambda: _pn().case118(),
        _EXT,
        slow=True,
        design=None,
        why=_SLOW,
    ),
    NetCase(
        "CIGRE LV",
        "create_cigre_network_lv (its MV grid as an inverter)",
        lambda: _pn().create_cigre_network_lv(),
        _EXT,
        design="validation_failed",
        why=_CLUSTER,
    ),
    NetCase(
        "CIGRE LV microgrid",
        "the builtin cigre_lv (configs/cigre_lv.toml)",
        None,  # type: ignore[arg-type]
        {"coupling_x_pu": 0.1},
        fmt="builtin",
    ),
    NetCase(
        "CIGRE MV, all DER",
        "create_cigre_network_mv(with_der='all')",
        lambda: _pn().create_cigre_network_mv(with_der="all"),
        _COUPLED,
        design=None,
        why=_SLOW,
    ),
    NetCase(
        "CIGRE MV, PV and wind",
        "create_cigre_network_mv(with_der='pv_wind')",
        lambda: _pn().create_cigre_network_mv(with_der="pv_wind"),
        _COUPLED,
        design=None,
        why=_SLOW,
    ),
    NetCase(
        "Kerber Dorfnetz + PV",
        "create_kerber_dorfnetz, 30 kVA PV at every 4th load",
        _kerber_dorf,
        _COUPLED,
        design=None,
        why=_SLOW,
    ),
    NetCase(
        "Kerber Vorstadtnetz Kabel 1 + PV",
        "create_kerber_vorstadtnetz_kabel_1, 30 kVA PV at every 8th load",
        _kerber_vorstadt,
        _COUPLED,
        slow=True,
        design=None,
        why=_SLOW,
    ),
    NetCase(
        "mv_oberrhein, island 1",
        "mv_oberrhein",
        lambda: _pn().mv_oberrhein(),
        {**_COUPLED, "island": 1},
        slow=True,
        design=None,
        why=_SLOW,
    ),
    NetCase(
        "mv_oberrhein, island 2",
        "mv_oberrhein",
        lambda: _pn().mv_oberrhein(),
        {**_COUPLED, "island": 2},
        slow=True,
        design=None,
        why=_SLOW,
    ),
    NetCase(
        "SimBench 1-LV-rural1--0-sw",
        "simbench.get_simbench_net",
        _simbench("1-LV-rural1--0-sw"),
        _COUPLED,
        design="validation_failed",
        why=_STEPS,
    ),
    NetCase(
        "SimBench 1-MV-rural--0-sw",
        "simbench.get_simbench_net",
        _simbench("1-MV-rural--0-sw"),
        _COUPLED,
        slow=True,
        design=None,
        why=_SLOW,
    ),
)


def write_source(case: NetCase, folder: Path) -> str:
    """The file (or builtin name) the import of `case` reads, written under `folder`."""
    if case.fmt == "builtin":
        return "cigre_lv"
    import pandapower as pp

    net = case.build()
    stem = "".join(ch if ch.isalnum() else "_" for ch in case.name)
    if case.fmt == "json":
        path = folder / f"{stem}.json"
        pp.to_json(net, str(path))
        return str(path)
    from pandapower.converter.matpower import to_mpc

    path = folder / f"{stem}.{case.fmt}"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pp.runpp(net, numba=False)  # to_mpc writes from a solved net
    if case.fmt == "mat":
        to_mpc(net, str(path))
    else:
        sys.path.insert(0, str(ROOT / "tests"))
        from importnets import write_matpower_m

        write_matpower_m(to_mpc(net)["mpc"], path)
    return str(path)


def reference_net(case: NetCase, source: str) -> Any:
    """pandapower's own power flow of the net the import reads (``runpp`` with its defaults,
    1e-10 MVA), solved here independently of the import."""
    import pandapower as pp

    from droopdesign.io.netimport import import_format_for

    net = copy.deepcopy(import_format_for(source).load(source))
    if case.options.get("frequency_hz"):
        from droopdesign.io.pandapower_net import set_frequency

        set_frequency(net, case.options["frequency_hz"])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pp.runpp(net, tolerance_mva=1e-10, max_iteration=50, numba=False)
    return net


def compare(result: Any, ref: Any) -> dict[str, float]:
    """The largest |ΔV| (pu), angle spread (deg) and branch-flow difference (of the largest
    flow) of the imported config's operating point against the solved net `ref`."""
    import numpy as np

    from droopdesign.config import build_config
    from droopdesign.io import toml
    from droopdesign.io.netimport import render
    from droopdesign.model import operating_point, system_from_config

    config = build_config(toml.loads(render(result, "corpus")), "corpus")
    system = system_from_config(config)
    v = dict(zip(system.network.bus_names, operating_point(system).bus_voltages, strict=True))
    dv, da = [], []
    for name, idx in result.bus_index.items():
        dv.append(abs(v[name]) / config.system.voltage_v - float(ref.res_bus.vm_pu[idx]))
        ang = math.degrees(np.angle(v[name])) + result.angle_offset_deg[name]
        da.append(math.remainder(ang - float(ref.res_bus.va_degree[idx]), 360.0))
    from droopdesign.pipeline.import_check import match_power_flow

    flows = match_power_flow(config, result.reference)
    return {
        "dv_pu": max(abs(x) for x in dv),
        "dangle_deg": max(da) - min(da),
        "dflow_rel": flows.dflow_rel if flows else math.nan,
    }


def _cli(args: list[str], timeout: float) -> tuple[subprocess.CompletedProcess | None, float]:
    """``droopdesign ARGS`` as a niced-along process (at most `timeout` s wall): (the finished
    process or None where it ran out of time, its CPU seconds)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    try:
        r = subprocess.run(
            [sys.executable, "-m", "droopdesign", *args],
            capture_output=True,
            text=True,
            timeout=timeout,
            cwd=ROOT,
        )
    except subprocess.TimeoutExpired:
        r = None
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r, (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)


def _error_line(r: subprocess.CompletedProcess) -> str:
    msg = (r.stderr.strip().splitlines() or ["?"])[-1].removeprefix("droopdesign: error: ")
    return msg[:200]


def analyze(config_path: Path, out: Path) -> dict[str, Any]:
    """``droopdesign analyze`` of the config at the default level as a process (at most
    `ANALYZE_S`): its decay rate and ζ, the path it took (dense or few modes), and its
    eigenvalues against the dense decomposition of the same level's A (`dense_reference`)."""
    r, cpu = _cli(["analyze", str(config_path), "--json", "--out", str(out)], ANALYZE_S)
    if r is None:
        return {"analyze": f"over {ANALYZE_S} s"}
    if r.returncode != 0:
        return {"analyze": _error_line(r)}
    doc = json.loads(r.stdout)
    m = doc["margins"]
    lam = [complex(e["re"], e["im"]) for e in doc["eigenvalues"]]
    structural = [bool(e["structural"]) for e in doc["eigenvalues"]]
    row = {
        "decay_1_s": m["decay_rate_1_s"],
        "zeta": m["min_damping"],
        "analyze_cpu_s": cpu,
        "states": len(doc["states"]),
        "modes": len(lam),
    }
    row |= dense_reference(config_path, lam, structural)
    # the margin analyze states against the dense one (the listed modes may leave it out)
    row["ddecay"] = abs(row["dense_decay_1_s"] - row["decay_1_s"])
    return row


def dense_reference(
    config_path: Path, lam: list[complex], structural: list[bool]
) -> dict[str, float]:
    """The analysed eigenvalues `lam` against LAPACK's dense eigenvalues of the level's A,
    built densely (``sparse=False``) here: the largest |Δλ| of each to its nearest dense
    eigenvalue (1/s), that relative to the largest |λ| of A, and the decay rate's difference
    (the rightmost dense eigenvalue not nearest a structural one)."""
    import numpy as np

    from droopdesign.config import load_config

    dense = dense_eigenvalues(load_config(config_path))
    got = np.asarray(lam)
    near = np.array([int(np.argmin(np.abs(dense - z))) for z in got])
    dl = np.abs(dense[near] - got)
    keep = np.ones(dense.size, bool)
    keep[near[np.asarray(structural)]] = False
    decay = -float(np.max(dense.real[keep]))
    got_decay = -float(np.max(got.real[~np.asarray(structural)]))
    return {
        "dlam": float(dl.max()),
        "dlam_rel": float(dl.max() / np.abs(dense).max()),
        "ddecay": abs(decay - got_decay),
        "dense_decay_1_s": decay,
    }


def dense_eigenvalues(config: Any) -> Any:
    """Every eigenvalue of the default level's A of `config` (1/s), built densely
    (``sparse=False``) and decomposed by LAPACK (``numpy.linalg.eigvals``)."""
    import numpy as np

    from droopdesign.model import system_from_config
    from droopdesign.model.levels import build_level

    system = system_from_config(config)
    a = build_level(config.model.fidelity, config, system, sparse=False).state_matrix()
    return np.linalg.eigvals(np.asarray(a))


#: Wall-time limit of one ``design`` of the table (s; the environment's
#: ``DROOPDESIGN_CORPUS_DESIGN_S`` overrides it).
DESIGN_S = 600


def design_table(config_path: Path) -> str:
    """The ``[simulation]`` and ``[design]`` tables the corpus designs with: the droop at
    rating Δf in [0.1 %, 2 %] of f0 (the import's 1 % inside) and one wf in [5, 100] rad/s for
    the best damping of the droop and voltage modes at the default level, validated by the
    phasor and EMT runs of a +10 % real-power step of the largest inverter at 0.2 s (0.8 s
    after it: 5.5 time constants of the slowest design's droop modes, 6.9 1/s)."""
    from droopdesign.config import load_config

    config = load_config(config_path)
    f0 = config.system.frequency_hz
    big = max(config.inverters, key=lambda i: i.rating_va or 0.0)
    return (
        '\n[simulation]\nbackend = "phasor"\nt_end_s = 1.0\ndt_s = 0.0005\n\n'
        f"[[simulation.events]]\nt_s = 0.2\ninverter = {json.dumps(big.name)}\n"
        "p_step_rel = 0.1\n\n"
        f'[design]\nobjective = "max_damping"\nfrequency_droop_hz = [{0.001 * f0:g}, '
        f'{0.02 * f0:g}]\nwf = [5.0, 100.0]\nvalidate = ["phasor", "emt"]\n'
    )


def design(config_path: Path, out: Path) -> dict[str, Any]:
    """``droopdesign design`` of the config with `design_table` added, as a process (at most
    `DESIGN_S`): its status, ζ and decay rate of the counted modes before and after, the
    validation verdicts, its CPU time, and the first reason where it failed."""
    cfg = config_path.with_suffix(".design.toml")
    cfg.write_text(config_path.read_text(encoding="utf-8") + design_table(config_path))
    limit = float(os.environ.get("DROOPDESIGN_CORPUS_DESIGN_S", DESIGN_S))
    r, cpu = _cli(["design", str(cfg), "--json", "--figures", "none", "--out", str(out)], limit)
    if r is None:
        return {"design": f"over {limit:g} s wall", "design_cpu_s": cpu}
    if not r.stdout.strip():
        return {"design": _error_line(r), "design_cpu_s": cpu}
    doc = json.loads(r.stdout)
    level = doc["objective"]["fidelity"]
    before, after = doc["margins"]["before"][level], doc["margins"]["after"][level]
    return {
        "design": doc["status"],
        "design_reason": (doc["reasons"] or [""])[0][:200],
        "zeta_before": before["min_damping_counted"],
        "zeta_after": after["min_damping_counted"],
        "decay_after_1_s": after["decay_rate_all_1_s"],
        "validation": {k: v.get("verdict") for k, v in (doc.get("validation") or {}).items()},
        "design_cpu_s": cpu,
        "design_solve_s": doc["timings"]["solve_s"],
    }


#: The table's extra columns: a name and a function of (case, config path, scratch folder).
COLUMNS: dict[str, Callable[[NetCase, Path, Path], dict[str, Any]]] = {
    "analyze": lambda case, cfg, out: analyze(cfg, out / "analyze"),
    "design": lambda case, cfg, out: design(cfg, out / "design"),
}


def run_case(case: NetCase, folder: Path, columns: tuple[str, ...] = ()) -> dict[str, Any]:
    """One row: the import and its comparison with runpp, then the `COLUMNS` named."""
    from droopdesign.errors import ConfigError, DroopDesignError
    from droopdesign.io.netimport import ImportOptions, import_network, render

    row: dict[str, Any] = {
        "name": case.name,
        "source": case.source,
        "options": _flags(case.options),
    }
    source = write_source(case, folder)
    try:
        result = import_network(source, ImportOptions(**case.import_options()))
    except ConfigError as exc:
        row["import"] = str(exc)
        return row
    doc = result.document
    row.update(
        {
            "import": "ok",
            "buses": len(doc["buses"]),
            "lines": len(doc["lines"]),
            "inverters": len(doc["inverters"]),
        }
    )
    try:
        row.update(compare(result, reference_net(case, source)))
    except DroopDesignError as exc:  # the written config's own operating point fails
        row["import"] = f"the config is refused: {exc}"
        return row
    if columns:
        stem = "".join(ch if ch.isalnum() else "_" for ch in case.name)
        cfg = folder / f"{stem}.toml"
        cfg.write_text(render(result, "corpus"), encoding="utf-8")
        for name in columns:
            row.update(COLUMNS[name](case, cfg, folder / f"{stem}-out"))
    return row


def _flags(options: dict[str, Any]) -> str:
    flag = {
        "ext_grid": "--ext-grid",
        "island": "--island",
        "frequency_hz": "--frequency-hz",
        "coupling_x_pu": "--coupling-x-pu",
        "coupling_r_pu": "--coupling-r-pu",
        "sgen_as": "--sgen-as",
    }
    return " ".join(
        f"{flag[k]} {v:g}" if isinstance(v, float) else f"{flag[k]} {v}" for k, v in options.items()
    )


#: The table's header (the columns after the import's).
HEAD = (
    "| net | import options | import | buses / branches / inverters / states "
    "| \\|ΔV\\| (pu) | angle (°) | flows | analyze: decay (1/s), ζ (path) "
    "| vs dense: max \\|Δλ\\| (1/s), Δdecay | design: ζ before → after (decay after, 1/s) "
    "| validation (phasor, EMT) | design CPU (s) |"
)


def _analyze_cells(r: dict[str, Any]) -> tuple[str, str]:
    if "decay_1_s" not in r:
        return r.get("analyze", ""), ""
    from droopdesign.config.types import ModelSpec

    path = "dense" if r["states"] <= ModelSpec().dense_max_states else "few modes"
    return (
        f"{r['decay_1_s']:.4g}, {r['zeta']:.4g} ({path})",
        f"{r['dlam']:.1e}, {r['ddecay']:.1e}",
    )


def _design_cells(r: dict[str, Any]) -> tuple[str, str, str]:
    if "zeta_before" not in r:
        return r.get("design", ""), "", _num(r.get("design_cpu_s"), ".0f")
    cell = (
        f"{r['design']}: {_num(r['zeta_before'])} → {_num(r['zeta_after'])} "
        f"({_num(r['decay_after_1_s'])})"
    )
    why = next((c.why for c in CORPUS if c.name == r["name"]), "")
    if why or r.get("design_reason"):
        cell += f"; {why or r['design_reason']}"
    verdicts = ", ".join(str(r["validation"].get(b, "—")) for b in ("phasor", "emt"))
    return cell, verdicts, _num(r.get("design_cpu_s"), ".0f")


def _num(x: Any, fmt: str = ".4g") -> str:
    return "—" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, fmt)


def table(rows: list[dict[str, Any]]) -> str:
    """The Markdown table of docs/networks.md."""
    lines = [HEAD, "|---" * 12 + "|"]
    for r in rows:
        if r["import"] != "ok":
            lines.append(f"| {r['name']} | `{r['options']}` | {r['import']} |" + " |" * 9)
            continue
        an, dense = _analyze_cells(r)
        des, val, cpu = _design_cells(r)
        size = f"{r['buses']} / {r['lines']} / {r['inverters']} / {r.get('states', '')}"
        lines.append(
            f"| {r['name']} | `{r['options']}` | ok | {size} | {r['dv_pu']:.1e} "
            f"| {r['dangle_deg']:.1e} | {r['dflow_rel']:.1e} | {an} | {dense} | {des} | {val} "
            f"| {cpu} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=str(ROOT / "docs" / "networks.md"))
    ap.add_argument("--only", nargs="*", help="only these nets (by name)")
    ap.add_argument("--no-analyze", action="store_true", help="the import columns only")
    ap.add_argument("--no-design", action="store_true", help="no design columns")
    ap.add_argument("--rows", help="a JSON-lines file of rows (this script's output): the table")
    args = ap.parse_args(argv)
    cases = [c for c in CORPUS if not args.only or c.name in args.only]
    columns = () if args.no_analyze else ("analyze",) if args.no_design else tuple(COLUMNS)
    rows = []
    if args.rows:
        done = [json.loads(x) for x in Path(args.rows).read_text(encoding="utf-8").splitlines()]
        by_name = {r["name"]: r for r in done if "name" in r}
        rows = [by_name[c.name] for c in cases if c.name in by_name]
    else:
        with tempfile.TemporaryDirectory(prefix="droopdesign-corpus-") as tmp:
            for case in cases:
                rows.append(run_case(case, Path(tmp), columns=columns))
                print(json.dumps(rows[-1], default=str), flush=True)
    text = Path(args.out).read_text(encoding="utf-8") if Path(args.out).exists() else ""
    marker = "<!-- table: benchmarks/networks.py -->"
    body = table(rows)
    if marker in text:
        pre, rest = text.split(marker, 1)
        post = rest.split("<!-- end table -->", 1)[-1]
        text = f"{pre}{marker}\n{body}<!-- end table -->{post}"
    else:
        text = f"{marker}\n{body}<!-- end table -->\n"
    Path(args.out).write_text(text, encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
