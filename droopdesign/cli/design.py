"""``droopdesign design CONFIG``: gains from the [design] table, re-checked and validated."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

#: Exit code of a design run that finished but did not produce a validated design
#: (infeasible specification, a failed check, unstable on the dynamic level, failed validation).
EXIT_NOT_DESIGNED = 3


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the ``design`` command."""
    d = sub.add_parser(
        "design",
        help="design the gains of the [design] table, re-check them and validate by simulation",
    )
    d.add_argument("config", help="TOML config file with a [design] table")
    d.add_argument("--json", action="store_true", help="print the design record as JSON")
    d.add_argument(
        "--out",
        metavar="DIR",
        help="folder for design.json, figures and validation runs "
        "(default results/<config name>/design/)",
    )


def run(args: argparse.Namespace) -> int:
    """Run ``design``; exit 0 for a validated design, 3 when none was found (see the record)."""
    from droopdesign.cli.paths import out_folder
    from droopdesign.config import config_stem, load_config
    from droopdesign.pipeline.design import run_design
    from droopdesign.report.design import design_dict, design_text, write_design
    from droopdesign.report.files import dumps
    from droopdesign.report.run_folder import finish_run, run_in

    config = load_config(args.config)
    default = Path("results") / config_stem(args.config, config.source_text) / "design"
    out = out_folder(args.out, default)
    args.out_dir = out  # the folder a write error names
    with run_in(out, "design") as run:
        result = run_design(config, workdir=out)
        paths = write_design(result, out)
        finish_run(run, paths)
    if args.json:
        sys.stdout.write(dumps(design_dict(result)))
    elif getattr(args, "quiet", False):
        verdict = "validated design" if result.passed else "no validated design"
        sys.stdout.write(f"design: {verdict}; wrote {len(paths)} files to {out}/\n")
    else:
        sys.stdout.write(design_text(result))
        sys.stdout.write(f"wrote {len(paths)} files to {out}/\n")
    return 0 if result.passed else EXIT_NOT_DESIGNED
