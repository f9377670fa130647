"""Command-line interface (SPEC §7). Holds no numerics: it parses arguments, calls the pipeline
and the report layer, and maps errors to exit codes (0 ok, 2 bad input, 1 internal error)."""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

from droopdesign import __version__
from droopdesign.errors import DroopDesignError, InputError


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="droopdesign",
        description="Design and stability analysis of droop-controlled grid-forming inverters.",
    )
    p.add_argument("--version", action="version", version=f"droopdesign {__version__}")
    p.add_argument("--debug", action="store_true", help="show tracebacks of internal errors")
    sub = p.add_subparsers(dest="command", required=True)
    a = sub.add_parser(
        "analyze",
        help="operating point, state matrix, eigenvalues, damping, participation, sensitivities",
    )
    a.add_argument("config", help="TOML config file")
    a.add_argument("--json", action="store_true", help="print the result as one JSON object")
    a.add_argument(
        "--out",
        metavar="DIR",
        help="folder for analysis.json and analysis.md (default results/<config name>/)",
    )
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
    return p


def _simulate(args: argparse.Namespace) -> int:
    from droopdesign.config import load_config
    from droopdesign.pipeline import run_simulation
    from droopdesign.report import dumps, simulation_dict, simulation_text, write_simulation

    run = run_simulation(load_config(args.config), backend=args.backend, solver=args.solver)
    out = (
        Path(args.out)
        if args.out
        else Path("results") / Path(args.config).stem / f"simulate_{run.scenario.backend}"
    )
    paths = write_simulation(run, out)
    if args.json:
        sys.stdout.write(dumps(simulation_dict(run)))
    else:
        sys.stdout.write(simulation_text(run))
        sys.stdout.write(f"wrote {len(paths)} files to {out}/\n")
    return 0


def _analyze(args: argparse.Namespace) -> int:
    from droopdesign.pipeline import analyze_file
    from droopdesign.report import analysis_dict, analysis_markdown, analysis_text, dumps
    from droopdesign.report.files import write_atomic

    an = analyze_file(args.config)
    out = Path(args.out) if args.out else Path("results") / Path(args.config).stem
    data = dumps(analysis_dict(an))
    write_atomic(out / "analysis.json", data)
    write_atomic(out / "analysis.md", analysis_markdown(an))
    if args.json:
        sys.stdout.write(data)
    else:
        sys.stdout.write(analysis_text(an))
        sys.stdout.write(f"\nwrote {out / 'analysis.json'} and {out / 'analysis.md'}\n")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``droopdesign`` command; returns the exit code."""
    args = _parser().parse_args(argv)
    if not args.debug:  # numerical warnings would break "one line on stderr"; results say enough
        warnings.simplefilter("ignore", RuntimeWarning)
    try:
        if args.command == "analyze":
            return _analyze(args)
        if args.command == "simulate":
            return _simulate(args)
        raise AssertionError(args.command)  # argparse allows only known commands
    except InputError as exc:
        print(f"droopdesign: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except OSError as exc:  # an output folder that cannot be written is bad input too
        where = exc.filename or getattr(args, "out", None) or "output"
        print(
            f"droopdesign: error: --out {where}: cannot write results: {exc.strerror or exc}",
            file=sys.stderr,
        )
        return 2
    except (DroopDesignError, Exception) as exc:  # noqa: BLE001 - one line, never a traceback
        if args.debug:
            raise
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(
            f"droopdesign: internal error: {type(exc).__name__}: {msg} (rerun with --debug)",
            file=sys.stderr,
        )
        return 1


if __name__ == "__main__":
    sys.exit(main())
