"""``droopdesign report RUN_DIR``: HTML, Markdown, PDF, JSON and CSV report of a results folder."""

from __future__ import annotations

import argparse
import sys

from droopdesign.names import FIGURE_UNITS


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the ``report`` command."""
    r = sub.add_parser(
        "report",
        help="report of the analyze, simulate, design and sweep runs in a results folder",
        description="Report of every run found in RUN_DIR and its sub-folders one level down "
        "(analysis.json, verdict.json, design.json, manifest.json; every PNG is a figure).",
    )
    r.add_argument("run_dir", metavar="RUN_DIR", help="results folder, e.g. results/paper_case1")
    r.add_argument(
        "--format",
        metavar="LIST",
        help="comma-separated formats among html,md,pdf,json,csv (default: all)",
    )
    r.add_argument("--out", metavar="DIR", help="output folder (default RUN_DIR/report/)")
    r.add_argument(
        "--json",
        action="store_true",
        help="print what was reported (runs, notes, files written) as one JSON object",
    )
    r.add_argument(
        "--pdf-engine",
        choices=("auto", "chromium", "matplotlib"),
        default="auto",
        help="PDF by headless Chromium printing the HTML, or by matplotlib "
        "(default auto: Chromium when found)",
    )
    r.add_argument(
        "--figure-units",
        choices=FIGURE_UNITS,
        default="pu",
        help="units of the figures the report draws from the records (those a run did not "
        "draw): pu (default) or si",
    )


def report_dict(res: object) -> dict:
    """The JSON object of ``report --json``: the output folder, the runs reported (kind and
    folder relative to RUN_DIR, and the run id of its ``run.json``, None for a folder no run
    recorded), the notes, the PDF engine and the files written."""
    from droopdesign.report.run_folder import owning_run

    return {
        "out_dir": str(res.out_dir),
        "runs": [
            {
                "kind": r.kind,
                "folder": r.rel,
                "run_id": (owning_run(r.folder)[0] or {}).get("run_id"),
            }
            for r in res.runs
        ],
        "notes": list(res.notes),
        "pdf_engine": res.pdf_engine,
        "files": [str(p) for p in res.paths],
    }


def run(args: argparse.Namespace) -> int:
    """Run ``report``; returns the exit code."""
    from droopdesign.cli.paths import out_folder
    from droopdesign.report.export import parse_formats, write_report

    formats = parse_formats(args.format)
    out = out_folder(args.out, None)
    res = write_report(
        args.run_dir, formats, out=out, pdf_engine=args.pdf_engine, figure_units=args.figure_units
    )
    if args.json:
        from droopdesign.report.files import dumps

        sys.stdout.write(dumps(report_dict(res)))
        return 0
    kinds = ", ".join(f"{r.kind} ({r.rel})" for r in res.runs)
    if not getattr(args, "quiet", False):
        sys.stdout.write(f"runs: {kinds}\n")
        for note in res.notes:
            sys.stdout.write(f"note: {note}\n")
        if res.pdf_engine:
            sys.stdout.write(f"pdf: made by {res.pdf_engine}\n")
    main = [p for p in res.paths if p.parent == res.out_dir]
    names = ", ".join(p.name for p in main)
    extra = len(res.paths) - len(main)
    more = f" and {extra} figure{'s' * (extra != 1)} in figures/" if extra else ""
    sys.stdout.write(f"wrote {names}{more} to {res.out_dir}/\n")
    return 0
