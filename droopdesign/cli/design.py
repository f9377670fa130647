"""``droopdesign design CONFIG``: gains from the [design] table, re-checked and validated."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from droopdesign.cli.figures import add_figure_arguments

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
    d.add_argument(
        "--write-config",
        metavar="PATH",
        help="write the config with the designed gains (its comments kept) to PATH, a new "
        "file, when the design is validated",
    )
    add_figure_arguments(d)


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
    target = _config_target(args.write_config)
    with run_in(out, "design") as run:
        result = run_design(config, workdir=out)
        paths = write_design(result, out, args.figures, args.figure_units)
        finish_run(run, paths)
    written = _write_config(result, target) if target is not None else ""
    if args.json:
        sys.stdout.write(dumps(design_dict(result)))
        sys.stderr.write(written)
    elif getattr(args, "quiet", False):
        verdict = "validated design" if result.passed else "no validated design"
        sys.stdout.write(f"design: {verdict}; wrote {len(paths)} files to {out}/\n{written}")
    else:
        sys.stdout.write(design_text(result))
        sys.stdout.write(f"wrote {len(paths)} files to {out}/\n{written}")
    return 0 if result.passed else EXIT_NOT_DESIGNED


def _config_target(path: str | None) -> Path | None:
    """The ``--write-config`` file, refused before the design runs if it exists already."""
    from droopdesign.errors import InputError

    if path is None:
        return None
    target = Path(path)
    if target.exists() or target.is_symlink():
        raise InputError("--write-config", "exists already; name a new file", str(target))
    return target


def _write_config(result, target: Path) -> str:  # noqa: ANN001 - a DesignRun
    """Write the designed config of a validated design; the line that says so, or why none
    was written."""
    from droopdesign.report.designed_config import write_designed_config

    if not result.passed:
        return f"no designed config written to {target}: the design is not validated\n"
    write_designed_config(result, target)
    return f"wrote the designed config {target}\n"
