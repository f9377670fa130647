"""``droopdesign simulate CONFIG``: the config's [simulation] scenario, run and judged."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from droopdesign.cli.figures import add_figure_arguments

#: Exit code of a run whose verdict is ``fail`` (as ``design`` without a validated design).
EXIT_FAIL = 3


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the ``simulate`` command."""
    s = sub.add_parser(
        "simulate",
        help="nonlinear time-domain run of the config's [simulation] scenario, with a verdict",
    )
    s.add_argument("config", help="TOML config file with a [simulation] table")
    s.add_argument("--backend", choices=("phasor", "emt"), help="override simulation.backend")
    s.add_argument("--solver", choices=("cvodes", "scipy"), help="override simulation.solver")
    s.add_argument("--json", action="store_true", help="print the verdict as one JSON object")
    s.add_argument(
        "--out",
        metavar="DIR",
        help="folder for timeseries.csv, verdict.json and figures "
        "(default results/<config name>/simulate_<backend>/)",
    )
    add_figure_arguments(s)


def run(args: argparse.Namespace) -> int:
    """Run ``simulate``; exit 0 on a ``pass`` verdict, 3 on a ``fail``."""
    from droopdesign.cli.paths import out_folder
    from droopdesign.config import config_stem, load_config
    from droopdesign.pipeline import run_simulation
    from droopdesign.report import dumps, simulation_dict, simulation_text, write_simulation
    from droopdesign.report.run_folder import finish_run, run_in

    config = load_config(args.config)
    given = out_folder(args.out, None)  # an empty --out is refused before the run
    sim = run_simulation(config, backend=args.backend, solver=args.solver)
    stem = config_stem(args.config, config.source_text)
    out = given or Path("results") / stem / f"simulate_{sim.scenario.backend}"
    args.out_dir = out  # the folder a write error names
    with run_in(out, "simulate") as run:
        paths = write_simulation(sim, out, args.figures, args.figure_units)
        finish_run(run, paths)
    verdict = "PASS" if sim.verdict.passed else "FAIL"
    if args.json:
        sys.stdout.write(dumps(simulation_dict(sim)))
    elif getattr(args, "quiet", False):
        sys.stdout.write(f"simulate: {verdict}; wrote {len(paths)} files to {out}/\n")
    else:
        sys.stdout.write(simulation_text(sim))
        sys.stdout.write(f"wrote {len(paths)} files to {out}/\n")
    return 0 if sim.verdict.passed else EXIT_FAIL
