"""``droopdesign import SOURCE -o CONFIG``: a pandapower net, a MATPOWER case or a shipped
benchmark as a droopdesign config (the rules: docs/import.md)."""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from droopdesign.pipeline.import_check import ImportStability


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the ``import`` command."""
    from droopdesign.io.netimport import DROPPABLE, EXT_GRID_MODES, IMPORT_FORMATS, INSTALL_HINT

    i = sub.add_parser(
        "import",
        help="turn a pandapower net, a MATPOWER case or a shipped benchmark into a config",
        description="Write the droopdesign config of a network: a pandapower JSON file, a "
        "MATPOWER case (.m, .mat) or a builtin benchmark (cigre_lv). Needs pandapower "
        f"({INSTALL_HINT}). Every gen, sgen and storage becomes a droop "
        "inverter dispatched by pandapower's power flow; what cannot be represented is refused "
        "by name (exit 2) unless an option leaves it out (docs/import.md).",
    )
    i.add_argument("source", metavar="SOURCE", help="the network file, or a builtin name")
    i.add_argument(
        "-o",
        "--out",
        required=True,
        metavar="CONFIG",
        help="config file to write (- : standard output)",
    )
    i.add_argument("--force", action="store_true", help="overwrite CONFIG if it exists")
    i.add_argument(
        "--format",
        choices=tuple(IMPORT_FORMATS),
        help="the source's format (default: by its suffix)",
    )
    _add_inverter_options(i)
    i.add_argument(
        "--voltage-kv",
        type=float,
        metavar="KV",
        help="voltage level every impedance is referred to (default: the level with the most inverters)",
    )
    i.add_argument(
        "--ext-grid",
        choices=EXT_GRID_MODES,
        default="error",
        help="an in-service external grid: refuse it (default), make it a grid-forming inverter, or leave it out",
    )
    i.add_argument(
        "--nominal-taps",
        action="store_true",
        help="import off-nominal transformer ratios at their nominal ratio (warned) instead of refusing them",
    )
    i.add_argument(
        "--drop",
        action="append",
        default=[],
        choices=DROPPABLE,
        metavar="WHAT",
        help=f"leave out (warned) elements of this kind instead of refusing them: {', '.join(DROPPABLE)}; repeatable",
    )
    i.add_argument(
        "--coupling-x-pu",
        type=float,
        default=0.0,
        metavar="PU",
        help="coupling reactance of every inverter (output filter, virtual reactance), pu of its rating (default 0: none)",
    )
    i.add_argument(
        "--coupling-r-pu",
        type=float,
        default=0.0,
        metavar="PU",
        help="coupling resistance of every inverter (its transformer's or filter's losses), pu of its rating (default 0: none)",
    )
    i.add_argument(
        "--sgen-as",
        choices=("grid_following", "grid_forming"),
        default="grid_following",
        help="what a bus of sgens becomes: a grid-following unit (default) or a grid-forming droop inverter as gen and storage",
    )
    i.add_argument("--name", help="the config's system name (default: the net's name)")
    i.add_argument(
        "--frequency-hz",
        type=float,
        metavar="HZ",
        help="nominal frequency of a MATPOWER case (MATPOWER files carry none; default 50 Hz)",
    )
    i.add_argument(
        "--island",
        type=int,
        metavar="K",
        help="import island K (1 to N, by lowest bus index) of a net with several",
    )


def _add_inverter_options(i: argparse.ArgumentParser) -> None:
    """The options that set every inverter's gains and coupling (docs/import.md)."""
    i.add_argument(
        "--frequency-droop-hz",
        type=float,
        metavar="HZ",
        help="Δf at rated power: kp = 2π·Δf/rating (default 1 %% of f0)",
    )
    i.add_argument(
        "--voltage-droop-v",
        type=float,
        metavar="V",
        help="ΔV at rated reactive power: kv = ΔV/rating (default 2 %% of the nominal voltage)",
    )
    i.add_argument(
        "--wf",
        type=float,
        default=31.4,
        metavar="RAD_S",
        help="power-measurement corner of every inverter (default 31.4 rad/s)",
    )


def run(args: argparse.Namespace) -> int:
    """Run ``import``; returns the exit code."""
    from droopdesign._files import write_atomic
    from droopdesign.cli.paths import check_target
    from droopdesign.config import build_config
    from droopdesign.errors import ConfigError
    from droopdesign.io import toml
    from droopdesign.io.netimport import ImportOptions, import_network, render
    from droopdesign.pipeline.import_check import MATCH_TOL, match_power_flow, stability_at_gains

    out = Path(args.out)
    if args.out != "-":
        sources = (args.source,) if Path(args.source).exists() else ()
        check_target(out, force=args.force, option="-o", sources=sources)
    opts = ImportOptions(
        frequency_droop_hz=args.frequency_droop_hz,
        voltage_droop_v=args.voltage_droop_v,
        wf_rad_s=args.wf,
        voltage_kv=args.voltage_kv,
        ext_grid=args.ext_grid,
        nominal_taps=args.nominal_taps,
        drop=tuple(args.drop),
        name=args.name,
        coupling_x_pu=args.coupling_x_pu,
        coupling_r_pu=args.coupling_r_pu,
        frequency_hz=args.frequency_hz,
        island=args.island,
        sgen_as=args.sgen_as,
    )
    try:
        result = import_network(args.source, opts, args.format)
    except ConfigError as exc:
        raise exc.with_file(args.source) from None
    text = render(result, _command(args))
    # the tool's own reader must accept it; a failure is named by the source (CONFIG is unwritten)
    config = build_config(toml.loads(text), f"{args.source} (as imported)")
    match = match_power_flow(config, result.reference)
    warnings = list(result.warnings)
    if match is not None and not match.ok:
        warnings.append(
            f"the config's operating point differs from pandapower's power flow by more than "
            f"{MATCH_TOL:g} (below)"
        )
    unstable = _stability_warning(stability_at_gains(config), args)
    warnings += [unstable] if unstable else []
    if args.out == "-":
        _warn(warnings)
        if match is not None:
            print(f"droopdesign: {match.summary()}", file=sys.stderr)
        sys.stdout.write(text)
        return 0
    write_atomic(out, text)
    _warn(warnings)  # after the write: a failed one is its one line alone
    doc = result.document
    sys.stdout.write(
        f"wrote {out}: {len(doc['buses'])} buses, {len(doc['lines'])} branches, "
        f"{len(doc['inverters'])} inverters; try droopdesign analyze {out}\n"
    )
    if match is not None:
        sys.stdout.write(match.summary() + "\n")
    return 0


def _warn(warnings: list[str]) -> None:
    from droopdesign._text import one_line

    for w in warnings:
        print(f"droopdesign: warning: {one_line(w)}", file=sys.stderr)


def _stability_warning(stab: ImportStability | None, args: argparse.Namespace) -> str | None:
    """The warning of an import whose configured level is unstable at the imported gains
    (`droopdesign.pipeline.import_check.ImportStability`), naming the option that helps
    (docs/import.md, "Why the coupling reactance"); None when stable or not computed."""
    if stab is None or stab.unstable == 0:
        return None
    z = stab.rightmost
    if not args.coupling_x_pu:
        hint = "droop on resistive feeders needs a coupling reactance: try --coupling-x-pu 0.1"
    elif not args.coupling_r_pu:
        hint = "a lossless coupling leaves the network modes undamped: add --coupling-r-pu 0.015"
    else:
        hint = (
            "try a smaller --frequency-droop-hz or --wf, or design the gains (droopdesign design)"
        )
    return (
        f"the imported network is UNSTABLE at its gains ({stab.level}: {stab.unstable} unstable "
        f"modes, rightmost {z.real:+.3f} ± {z.imag:.3f}j 1/s); {hint} (docs/import.md)"
    )


def _command(args: argparse.Namespace) -> str:
    """The command line that regenerates this config (the options that differ from their
    defaults, in a fixed order)."""
    parts = ["droopdesign", "import", args.source, "-o", args.out]
    for flag, v in (
        ("--format", args.format),
        ("--frequency-droop-hz", args.frequency_droop_hz),
        ("--voltage-droop-v", args.voltage_droop_v),
        ("--wf", None if args.wf == 31.4 else args.wf),
        ("--voltage-kv", args.voltage_kv),
        ("--ext-grid", None if args.ext_grid == "error" else args.ext_grid),
        ("--coupling-x-pu", args.coupling_x_pu or None),
        ("--coupling-r-pu", args.coupling_r_pu or None),
        ("--name", args.name),
        ("--frequency-hz", args.frequency_hz),
        ("--island", args.island),
        ("--sgen-as", None if args.sgen_as == "grid_following" else args.sgen_as),
    ):
        if v is not None:
            parts += [flag, f"{v:g}" if isinstance(v, float) else str(v)]
    parts += ["--nominal-taps"] if args.nominal_taps else []
    for d in args.drop:
        parts += ["--drop", d]
    return shlex.join(parts)
