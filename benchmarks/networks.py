"""The network corpus: every pandapower, MATPOWER and SimBench case the tests generate
(tests/test_networks.py, one test per row), imported with the options the import itself
suggests, and the table of docs/networks.md.

    python3 benchmarks/networks.py [--out docs/networks.md] [--only NAME ...] [--no-analyze]

Each row: the import (ok, or the one-line reason it gives), the largest |ΔV|, angle and
branch-flow differences of the imported config's operating point against pandapower's own
``runpp`` of the net (solved separately here, not the import's), and ``analyze`` at the
default level (its decay rate and ζ of the least-damped mode; "—" where it did not finish
within `ANALYZE_S` or says why not). The design and validation columns are to come: a column
is one entry of `COLUMNS` (a function of the row's imported config).
"""

from __future__ import annotations

import argparse
import copy
import json
import math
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
    ``ImportOptions`` fields; the flags the import suggests) and whether its test is ``slow``."""

    name: str
    source: str
    build: Callable[[], Any]
    options: dict[str, Any] = field(default_factory=dict)
    fmt: str = "json"
    slow: bool = False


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
    NetCase("case14", "pandapower.networks.case14", lambda: _pn().case14(), _EXT),
    NetCase(
        "case14 (.mat)",
        "case14 written by pandapower's to_mpc",
        lambda: _pn().case14(),
        {**_EXT, "frequency_hz": 60.0},
        fmt="mat",
    ),
    NetCase("case30", "pandapower.networks.case30", lambda: _pn().case30(), _EXT),
    NetCase("case_ieee30", "pandapower.networks.case_ieee30", lambda: _pn().case_ieee30(), _EXT),
    NetCase("case33bw", "pandapower.networks.case33bw", lambda: _pn().case33bw(), _EXT),
    NetCase("case118", "pandapower.networks.case118", lambda: _pn().case118(), _EXT, slow=True),
    NetCase(
        "CIGRE LV",
        "create_cigre_network_lv (its MV grid as an inverter)",
        lambda: _pn().create_cigre_network_lv(),
        _EXT,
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
        _EXT,
    ),
    NetCase(
        "CIGRE MV, PV and wind",
        "create_cigre_network_mv(with_der='pv_wind')",
        lambda: _pn().create_cigre_network_mv(with_der="pv_wind"),
        _EXT,
    ),
    NetCase(
        "Kerber Dorfnetz + PV",
        "create_kerber_dorfnetz, 30 kVA PV at every 4th load",
        _kerber_dorf,
        _EXT,
    ),
    NetCase(
        "Kerber Vorstadtnetz Kabel 1 + PV",
        "create_kerber_vorstadtnetz_kabel_1, 30 kVA PV at every 8th load",
        _kerber_vorstadt,
        _EXT,
        slow=True,
    ),
    NetCase(
        "mv_oberrhein, island 1",
        "mv_oberrhein",
        lambda: _pn().mv_oberrhein(),
        {**_EXT, "island": 1},
        slow=True,
    ),
    NetCase(
        "mv_oberrhein, island 2",
        "mv_oberrhein",
        lambda: _pn().mv_oberrhein(),
        {**_EXT, "island": 2},
        slow=True,
    ),
    NetCase(
        "SimBench 1-LV-rural1--0-sw",
        "simbench.get_simbench_net",
        _simbench("1-LV-rural1--0-sw"),
        _EXT,
    ),
    NetCase(
        "SimBench 1-MV-rural--0-sw",
        "simbench.get_simbench_net",
        _simbench("1-MV-rural--0-sw"),
        _EXT,
        slow=True,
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


def analyze(config_path: Path, out: Path) -> dict[str, Any]:
    """``droopdesign analyze`` of the config at the default level as a process (at most
    `ANALYZE_S`): its decay rate and ζ, or why not."""
    cmd = [
        sys.executable,
        "-m",
        "droopdesign",
        "analyze",
        str(config_path),
        "--json",
        "--out",
        str(out),
    ]
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=ANALYZE_S, cwd=ROOT)
    except subprocess.TimeoutExpired:
        return {"analyze": f"over {ANALYZE_S} s"}
    if r.returncode != 0:
        msg = (r.stderr.strip().splitlines() or ["?"])[-1].removeprefix("droopdesign: error: ")
        return {"analyze": msg.split(": ", 1)[-1][:160]}
    m = json.loads(r.stdout)["margins"]
    return {"decay_1_s": m["decay_rate_1_s"], "zeta": m["min_damping"]}


#: The table's extra columns: a name and a function of (case, config path, scratch folder).
COLUMNS: dict[str, Callable[[NetCase, Path, Path], dict[str, Any]]] = {
    "analyze": lambda case, cfg, out: analyze(cfg, out),
}


def run_case(case: NetCase, folder: Path, columns: bool = True) -> dict[str, Any]:
    """One row: the import and its comparison with runpp, then the `COLUMNS`."""
    from droopdesign.errors import ConfigError
    from droopdesign.io.netimport import ImportOptions, import_network, render

    row: dict[str, Any] = {
        "name": case.name,
        "source": case.source,
        "options": _flags(case.options),
    }
    source = write_source(case, folder)
    try:
        result = import_network(source, ImportOptions(**case.options))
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
    row.update(compare(result, reference_net(case, source)))
    if columns:
        cfg = folder / f"{abs(hash(case.name))}.toml"
        cfg.write_text(render(result, "corpus"), encoding="utf-8")
        for fn in COLUMNS.values():
            row.update(fn(case, cfg, folder / "out"))
    return row


def _flags(options: dict[str, Any]) -> str:
    flag = {
        "ext_grid": "--ext-grid",
        "island": "--island",
        "frequency_hz": "--frequency-hz",
        "coupling_x_pu": "--coupling-x-pu",
    }
    return " ".join(
        f"{flag[k]} {v:g}" if isinstance(v, float) else f"{flag[k]} {v}" for k, v in options.items()
    )


def table(rows: list[dict[str, Any]]) -> str:
    """The Markdown table of docs/networks.md."""
    head = "| net | import options | import | buses / branches / inverters | \\|ΔV\\| (pu) | angle (°) | flows | analyze: decay (1/s), ζ |"
    lines = [head, "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if r["import"] != "ok":
            lines.append(f"| {r['name']} | `{r['options']}` | {r['import']} | | | | | |")
            continue
        an = f"{r['decay_1_s']:.4g}, {r['zeta']:.4g}" if "decay_1_s" in r else r.get("analyze", "")
        lines.append(
            f"| {r['name']} | `{r['options']}` | ok | {r['buses']} / {r['lines']} / {r['inverters']} | "
            f"{r['dv_pu']:.1e} | {r['dangle_deg']:.1e} | {r['dflow_rel']:.1e} | {an} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=str(ROOT / "docs" / "networks.md"))
    ap.add_argument("--only", nargs="*", help="only these nets (by name)")
    ap.add_argument("--no-analyze", action="store_true", help="the import columns only")
    args = ap.parse_args(argv)
    cases = [c for c in CORPUS if not args.only or c.name in args.only]
    rows = []
    with tempfile.TemporaryDirectory(prefix="droopdesign-corpus-") as tmp:
        for case in cases:
            rows.append(run_case(case, Path(tmp), columns=not args.no_analyze))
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
