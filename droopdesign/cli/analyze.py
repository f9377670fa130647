"""``droopdesign analyze CONFIG``: operating point, A, eigenvalues, participation, sensitivities."""

from __future__ import annotations

import argparse
import logging
import sys
from dataclasses import replace
from pathlib import Path


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the ``analyze`` command."""
    a = sub.add_parser(
        "analyze",
        help="operating point, state matrix, eigenvalues, damping, participation, sensitivities",
    )
    a.add_argument("config", help="TOML config file (- reads it from standard input)")
    a.add_argument("--json", action="store_true", help="print the result as one JSON object")
    a.add_argument(
        "--out",
        metavar="DIR",
        help="folder for analysis.json and analysis.md (default results/<config name>/)",
    )
    a.add_argument(
        "--full",
        action="store_true",
        help="record every mode, A, the participation table and the sensitivities in "
        "analysis.json (default: large networks list the modes that matter and leave the "
        "arrays to analysis.npz)",
    )
    a.add_argument(
        "--dense-max-states",
        type=int,
        metavar="N",
        help="override [model] dense_max_states: levels with more states compute only their "
        "rightmost modes (few-modes path)",
    )


def run(args: argparse.Namespace) -> int:
    """Run ``analyze``; returns the exit code."""
    from droopdesign.cli.paths import out_folder
    from droopdesign.config import config_stem, load_config
    from droopdesign.errors import InputError
    from droopdesign.pipeline import run_analysis
    from droopdesign.report import analysis_markdown, analysis_text
    from droopdesign.report.analysis import stability_line, unstable_modes, write_analysis
    from droopdesign.report.files import write_atomic
    from droopdesign.report.run_folder import finish_run, run_in

    logging.getLogger("droopdesign.progress").info("analyze: %s", args.config)
    config = load_config(args.config)
    if args.dense_max_states is not None:
        if args.dense_max_states < 10:
            rule = f"must be a whole number ≥ 10, got {args.dense_max_states}"
            raise InputError("--dense-max-states", rule)
        model = replace(config.model, dense_max_states=args.dense_max_states)
        config = replace(config, model=model)
    out = out_folder(args.out, Path("results") / config_stem(args.config, config.source_text))
    args.out_dir = out  # the folder a write error names
    an = run_analysis(config)
    with run_in(out, "analyze") as run:
        paths, data = write_analysis(an, out, full=args.full)
        paths.append(write_atomic(out / "analysis.md", analysis_markdown(an)))
        finish_run(run, paths)
    final = f"wrote {out / 'analysis.json'} and {out / 'analysis.md'}\n"
    if args.json:
        sys.stdout.write(data)
    elif getattr(args, "quiet", False):  # one line, the verdict first when it is UNSTABLE
        unstable = unstable_modes(an.primary.modes).size > 0
        sys.stdout.write(f"{stability_line(an)}; {final}" if unstable else final)
    else:
        sys.stdout.write(analysis_text(an))
        sys.stdout.write("\n" + final)
    return 0
