"""``droopdesign analyze CONFIG``: operating point, A, eigenvalues, participation, sensitivities."""

from __future__ import annotations

import argparse
import logging
import sys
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


def run(args: argparse.Namespace) -> int:
    """Run ``analyze``; returns the exit code."""
    from droopdesign.config import config_stem
    from droopdesign.pipeline import analyze_file
    from droopdesign.report import analysis_dict, analysis_markdown, analysis_text, dumps
    from droopdesign.report.files import write_atomic
    from droopdesign.report.run_folder import finish_run, run_in

    logging.getLogger("droopdesign.progress").info("analyze: %s", args.config)
    an = analyze_file(args.config)
    out = Path(args.out) if args.out else Path("results") / config_stem(args.config)
    data = dumps(analysis_dict(an))
    with run_in(out, "analyze") as run:
        paths = [write_atomic(out / "analysis.md", analysis_markdown(an))]
        paths.insert(0, write_atomic(out / "analysis.json", data))
        finish_run(run, paths)
    final = f"wrote {out / 'analysis.json'} and {out / 'analysis.md'}\n"
    if args.json:
        sys.stdout.write(data)
    elif getattr(args, "quiet", False):
        sys.stdout.write(final)
    else:
        sys.stdout.write(analysis_text(an))
        sys.stdout.write("\n" + final)
    return 0
