"""``droopdesign sweep CONFIG``: the config's [sweep], chunked, in parallel, resumable."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, TextIO

from droopdesign._interrupt import plain_interrupts
from droopdesign.errors import InputError

if TYPE_CHECKING:
    from droopdesign.config import Config


def _positive(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {value}")
    return value


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the ``sweep`` command."""
    s = sub.add_parser(
        "sweep",
        help="eigen-analysis (and optionally a simulation verdict) at every point of a grid or "
        "samples of gains, loads, impedances and dispatch",
        description="Run the config's [sweep] table: results go to Parquet chunk files and a "
        "manifest in DIR; rerunning the same command resumes a killed sweep.",
    )
    s.add_argument("config", help="TOML config file with a [sweep] table")
    s.add_argument(
        "--out",
        metavar="DIR",
        help="output folder (default sweep.out, else results/<config name>/sweep/)",
    )
    where = s.add_mutually_exclusive_group()
    where.add_argument(
        "--scheduler", metavar="ADDRESS", help="run on the Dask cluster of this scheduler"
    )
    where.add_argument(
        "--dask-local",
        metavar="N",
        type=_positive,
        help="run on a Dask LocalCluster of N worker processes",
    )
    s.add_argument(
        "--workers",
        metavar="N",
        type=_positive,
        help="local process pool size (default: the CPUs available; 1 runs in this process)",
    )
    s.add_argument(
        "--chunk-size",
        metavar="N",
        type=_positive,
        help="points per result file (default sweep.chunk_size, else about 1 %% of the sweep "
        "within 1000…10000, at most 50 with simulate = true; a resumed sweep keeps its own)",
    )
    s.add_argument(
        "--restart",
        action="store_true",
        help="discard the results of a different sweep in DIR instead of refusing",
    )
    s.add_argument("--no-figures", action="store_true", help="write summary.json only")
    s.add_argument(
        "--json", action="store_true", help="print the sweep's summary (summary.json) as JSON"
    )


class Progress:
    """A one-line progress bar with rate and ETA on a terminal; silent otherwise."""

    def __init__(self, stream: TextIO, width: int = 28) -> None:
        self.stream = stream
        self.active = bool(getattr(stream, "isatty", lambda: False)())
        self.width = width
        self.t0 = time.monotonic()
        self.first: int | None = None
        self.last_draw = 0.0
        self.drawn = False

    def __call__(self, done: int, total: int) -> None:
        if self.first is None:
            self.first, self.t0 = done, time.monotonic()
        if not self.active:
            return
        now = time.monotonic()
        if done < total and now - self.last_draw < 0.1:
            return
        self.last_draw = now
        frac = done / total if total else 1.0
        fill = int(round(frac * self.width))
        new = done - self.first
        elapsed = now - self.t0
        rate = new / elapsed if elapsed > 0 and new > 0 else 0.0
        eta = f"ETA {_clock((total - done) / rate)}" if rate > 0 and done < total else ""
        if done >= total:
            eta = f"in {_clock(elapsed)}"
        self.stream.write(
            f"\rsweep {frac * 100:5.1f}% |{'#' * fill}{'.' * (self.width - fill)}| "
            f"{done}/{total} points  {_rate(rate)}  {eta}\033[K"
        )
        self.stream.flush()
        self.drawn = True

    def close(self) -> None:
        """End the bar's line."""
        if self.active and self.drawn:
            self.stream.write("\n")
            self.stream.flush()


class _Null:
    """A stream that is not a terminal (no progress bar)."""

    def isatty(self) -> bool:
        return False


def _clock(seconds: float) -> str:
    s = int(round(seconds))
    return (
        f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60}:{s % 60:02d}"
    )


def _rate(rate: float) -> str:
    if rate >= 1e6:
        return f"{rate / 1e6:.2f}M points/s"
    if rate >= 1e3:
        return f"{rate / 1e3:.1f}k points/s"
    return f"{rate:.0f} points/s"


def run(args: argparse.Namespace) -> int:
    """Run ``sweep``; returns the exit code."""
    plain_interrupts()  # the sweep handles an interrupt itself: its chunks are kept
    from droopdesign.cli.paths import cap_at_cpus, out_folder
    from droopdesign.config import config_stem, load_config
    from droopdesign.report.run_folder import folder_lock

    config = load_config(args.config)
    if config.sweep is None:
        raise InputError("sweep", "the config has no [sweep] table", args.config)
    if args.workers is not None and (args.scheduler or args.dask_local):
        raise InputError("--workers", "is the local process pool size; a Dask cluster has its own")
    default = (
        Path(config.sweep.out)
        if config.sweep.out
        else Path("results") / config_stem(args.config, config.source_text) / "sweep"
    )
    out = out_folder(args.out, default)
    args.out_dir = out  # the folder a write error names
    workers = cap_at_cpus(args.workers, "--workers")
    dask_local = cap_at_cpus(args.dask_local, "--dask-local")
    with folder_lock(out, "sweep"):
        return _run_locked(args, config, out, workers, dask_local)


def _run_locked(
    args: argparse.Namespace,
    config: Config,
    out: Path,
    workers: int | None,
    dask_local: int | None,
) -> int:
    """The sweep into `out` (whose lock the caller holds), with the capped pool sizes."""
    from droopdesign.pipeline import run_sweep
    from droopdesign.report.sweep import sweep_summary, sweep_text, write_sweep_report

    bar = Progress(_Null() if getattr(args, "quiet", False) else sys.stderr)
    try:
        result = run_sweep(
            config,
            out,
            workers=workers,
            scheduler=args.scheduler,
            dask_local=dask_local,
            chunk_size=args.chunk_size,
            restart=args.restart,
            progress=bar,
        )
    except KeyboardInterrupt:
        bar.close()
        print(
            f"droopdesign: interrupted; finished chunks are kept in {out}/ "
            "(rerun the same command to resume)",
            file=sys.stderr,
        )
        return 130
    bar.close()
    summary = sweep_summary(result.plan, out)
    paths = write_sweep_report(result.plan, out, figures=not args.no_figures, summary=summary)
    final = f"wrote {result.plan.n_chunks} chunk files and {len(paths)} files to {out}/\n"
    if args.json:
        from droopdesign.report.files import dumps

        sys.stdout.write(dumps(summary))
    elif getattr(args, "quiet", False):
        sys.stdout.write(final)
    else:
        sys.stdout.write(sweep_text(summary, result))
        sys.stdout.write(final)
    return 0
