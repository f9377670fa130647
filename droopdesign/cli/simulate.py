"""``droopdesign simulate CONFIG``: the config's [simulation] scenario, run and judged."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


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


def run(args: argparse.Namespace) -> int:
    """Run ``simulate``; returns the exit code."""
    from droopdesign.config import load_config
    from droopdesign.pipeline import run_simulation
    from droopdesign.report import dumps, simulation_dict, simulation_text, write_simulation

    sim = run_simulation(load_config(args.config), backend=args.backend, solver=args.solver)
    out = (
        Path(args.out)
        if args.out
        else Path("results") / Path(args.config).stem / f"simulate_{sim.scenario.backend}"
    )
    paths = write_simulation(sim, out)
    if args.json:
        sys.stdout.write(dumps(simulation_dict(sim)))
    else:
        sys.stdout.write(simulation_text(sim))
        sys.stdout.write(f"wrote {len(paths)} files to {out}/\n")
    return 0
