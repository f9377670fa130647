"""The ``sweep`` job: plan, open (or resume) the store, evaluate the missing chunks on an
executor, write the manifest (`run_sweep`)."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from droopdesign.analysis import BatchEvaluator
from droopdesign.config import Config
from droopdesign.errors import InputError
from droopdesign.pipeline.sweep import store
from droopdesign.pipeline.sweep.chunk import ChunkJob
from droopdesign.pipeline.sweep.executors import make_executor
from droopdesign.pipeline.sweep.plan import SweepPlan, plan_sweep
from droopdesign.pipeline.sweep.points import prepare_evaluator
from droopdesign.pipeline.sweep.sampling import PointSampler


@dataclass(frozen=True)
class SweepRun:
    """What `run_sweep` did.

    Attributes
    ----------
    plan : SweepPlan
    out : Path
        The output folder.
    resumed_chunks : int
        Chunks found finished on disk (not recomputed).
    computed_chunks : int
        Chunks computed by this run.
    executor : str
        ``single``, ``process`` (N workers), ``dask-local`` or ``dask`` (with its address).
    wall_s : float
        Wall time of the run (s), setup included.
    compute_s : float
        Wall time from the first submitted chunk to the last written one (s): without the
        start of the process pool or cluster.
    resumed_points, computed_points : int
        Points found finished on disk, and computed by this run.
    """

    plan: SweepPlan
    out: Path
    resumed_chunks: int
    computed_chunks: int
    executor: str
    wall_s: float
    compute_s: float
    resumed_points: int = 0
    computed_points: int = 0


def shared_evaluator(plan: SweepPlan) -> BatchEvaluator | InputError | None:
    """The evaluator of the one operating point of a sweep without operating-point axes (or
    the error preparing it); None for a sweep with them."""
    if any(a.moves_operating_point for a in plan.axes):
        return None
    try:
        return prepare_evaluator(plan.config, plan.spec.fidelity)
    except InputError as exc:
        return exc


def chunk_jobs(
    plan: SweepPlan,
    todo: Sequence[int],
    write_to: str | None,
    prepared: BatchEvaluator | InputError | None = None,
) -> Iterator[ChunkJob]:
    """The `ChunkJob` of every chunk index in `todo`, in order, each made when asked for (its
    points drawn then; one `PointSampler` for all), each with `prepared` (`shared_evaluator`;
    None: every chunk prepares its own)."""
    sampler = PointSampler(plan)
    for k in todo:
        start, stop = plan.chunk_range(k)
        yield ChunkJob(
            config=plan.config,
            axes=plan.axes,
            file_axes=plan.file_axes,
            fidelity=plan.spec.fidelity,
            eigenvalues=plan.spec.eigenvalues,
            n_modes=plan.n_modes,
            digest=plan.digest,
            index=k,
            start=start,
            values=sampler.values(start, stop),
            write_to=write_to,
            scenario=plan.scenario,
            count_min_share=plan.spec.count_min_share,
            prepared=prepared,
        )


class _Tally:
    """Points and chunks finished so far, reported to `progress` after every chunk."""

    def __init__(self, out: Path, sizes: list[int], done: set[int], progress: Any) -> None:
        self.out, self.sizes, self.progress = out, sizes, progress
        self.total = sum(sizes)
        self.resumed_points = sum(sizes[k] for k in done)
        self.finished = self.resumed_points
        self.computed = 0
        if progress is not None:
            progress(self.finished, self.total)

    def finish(self, k: int, result: Any) -> None:
        """Chunk `k` is done: write its table (unless its worker wrote the file)."""
        if not isinstance(result, str):
            store.write_chunk(self.out, k, result)
        self.finished += self.sizes[k]
        self.computed += 1
        if self.progress is not None:
            self.progress(self.finished, self.total)


def _compute(
    plan: SweepPlan, out: Path, todo: list[int], tally: _Tally, **executor: Any
) -> tuple[str, float]:
    """Evaluate the chunks `todo` on the executor `make_executor(**executor)`; its name and
    the wall time from its first chunk to its close (s)."""
    if not todo:
        return "none (complete)", 0.0
    ex = make_executor(**executor)
    t1 = time.perf_counter()
    try:
        write_to = str(out) if ex.shared_fs else None
        ex.run(chunk_jobs(plan, todo, write_to, shared_evaluator(plan)), tally.finish)
    finally:
        ex.close()
    return ex.name, time.perf_counter() - t1


def run_sweep(
    config: Config,
    out: str | Path,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    dask_local: int | None = None,
    chunk_size: int | None = None,
    restart: bool = False,
    progress: Callable[[int, int], None] | None = None,
) -> SweepRun:
    """Run (or resume) the config's sweep into the folder `out`.

    Parameters
    ----------
    config : Config
        With a ``[sweep]`` table.
    out : str or Path
        Output folder: ``manifest.json`` and ``chunks/chunk-NNNNNN.parquet``.
    workers : int, optional
        Local process pool size (default: the CPUs available); 1 runs in this process.
    scheduler : str, optional
        Address of a Dask scheduler (``tcp://host:8786``); its workers need droopdesign.
    dask_local : int, optional
        Start a Dask `LocalCluster` with this many worker processes.
    chunk_size : int, optional
        Points per chunk (default ``sweep.chunk_size`` or `default_chunk_size`; a resumed sweep
        keeps its own).
    restart : bool
        Discard the results of another sweep in `out` instead of refusing.
    progress : callable, optional
        Called as ``progress(done_points, total_points)`` after every finished chunk (and once
        at the start).

    Raises
    ------
    InputError
        A bad config, or `out` holding another sweep without `restart` (exit code 2).

    Notes
    -----
    The pool's workers are forked while the calling process has a single thread, else started
    by a fork server; Dask's are spawned. Scripts that call this from their top level should
    therefore guard it with ``if __name__ == "__main__":``, as multiprocessing requires.
    """
    t0 = time.perf_counter()
    out = Path(out)
    plan = plan_sweep(config, chunk_size=chunk_size)
    plan, done = store.open_store(
        plan, out, restart=restart, chunk_size_given=chunk_size is not None
    )
    sizes = [b - a for a, b in (plan.chunk_range(k) for k in range(plan.n_chunks))]
    tally = _Tally(out, sizes, done, progress)
    todo = [k for k in range(plan.n_chunks) if k not in done]
    executor, compute_s = _compute(
        plan, out, todo, tally, workers=workers, scheduler=scheduler, dask_local=dask_local
    )
    store.write_manifest(out, store.plan_manifest(plan, complete=True))
    return SweepRun(
        plan=plan,
        out=out,
        resumed_chunks=len(done),
        computed_chunks=tally.computed,
        executor=executor,
        wall_s=time.perf_counter() - t0,
        compute_s=compute_s,
        resumed_points=tally.resumed_points,
        computed_points=tally.finished - tally.resumed_points,
    )
