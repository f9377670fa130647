"""Where a sweep's chunks run: this process, a local process pool or a Dask cluster
(`make_executor`).

Every executor has a `name`, `shared_fs` (its workers write the chunk files themselves) and
`run(jobs, finish)`: it evaluates every `ChunkJob` of `jobs` (`evaluate_chunk`) and calls
``finish(index, result)`` for each, in the order they complete, with at most `slots` chunks in
flight. The in-process executor owns one `PreparedCache` for all its chunks; a pool or Dask
task prepares its own (≈ 1–5 ms an operating point against ≈ 20–300 ms for a chunk of 1000
points), but for the one operating point of a sweep without operating-point axes, which every
job carries (`ChunkJob.prepared`).
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable, Iterable
from typing import Any

from droopdesign._threads import limit_blas_threads as limit_threads
from droopdesign.errors import InputError
from droopdesign.pipeline.sweep.chunk import ChunkJob, PreparedCache, evaluate_chunk

#: ``finish(chunk index, its table or the path of the file its worker wrote)``.
Finish = Callable[[int, Any], None]


class SingleProcess:
    """Chunks evaluated in this process, one at a time, sharing one `PreparedCache`."""

    name = "single"
    slots = 1
    shared_fs = True

    def __init__(self) -> None:
        self.cache = PreparedCache()

    def run(self, jobs: Iterable[ChunkJob], finish: Finish) -> None:
        """Evaluate every chunk of `jobs` in order, calling `finish` after each."""
        for job in jobs:
            finish(job.index, evaluate_chunk(job, self.cache))

    def close(self) -> None:
        """Nothing to release."""


def _run_bounded(ex: Any, jobs: Iterable[ChunkJob], finish: Finish) -> None:
    """Submit `jobs` to `ex` keeping at most `ex.slots` in flight; `finish` each as it ends."""
    pending: set = set()
    owner: dict[Any, int] = {}

    def drain(until: int) -> None:
        nonlocal pending
        while len(pending) > until:
            ready, pending = ex.wait(pending)
            for f in ready:
                finish(owner.pop(f), f.result())

    for job in jobs:
        fut = ex.submit(job)
        owner[fut] = job.index
        pending.add(fut)
        drain(ex.slots - 1)
    drain(0)


def limit_blas_threads(n: int = 1) -> None:
    """Limit every BLAS loaded in this process to `n` threads (a pool worker's initializer:
    the worker owns its process, so the limit is kept for its life).

    Each pool worker is one of several processes sharing the cores: BLAS's own threads (which
    spin while waiting) then only compete with the other workers. Dask's workers get the same
    through ``OPENBLAS_NUM_THREADS=1`` in their environment.
    """
    limit_threads(n)


class ProcessPool:
    """A local `concurrent.futures.ProcessPoolExecutor` (single-threaded BLAS in its workers).

    Parameters
    ----------
    workers : int
        Worker processes.
    """

    shared_fs = True

    def __init__(self, workers: int) -> None:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        import pyarrow.parquet  # noqa: F401 - loaded once here: forked workers inherit it

        if "fork" in mp.get_all_start_methods() and threading.active_count() == 1:
            ctx = mp.get_context("fork")  # fast, and safe while this process has one thread
        else:
            ctx = mp.get_context("forkserver" if os.name == "posix" else "spawn")
        self.ex = ProcessPoolExecutor(
            max_workers=workers, mp_context=ctx, initializer=limit_blas_threads
        )
        self.slots = 2 * workers
        self.name = f"process ({workers} workers)"

    def submit(self, job: ChunkJob) -> Any:
        """Start `job` on a worker; its future."""
        return self.ex.submit(evaluate_chunk, job)

    @staticmethod
    def wait(pending: set) -> tuple[set, set]:
        """(finished, still pending) futures of `pending`, at least one finished."""
        from concurrent.futures import FIRST_COMPLETED, wait

        done, rest = wait(pending, return_when=FIRST_COMPLETED)
        return done, rest

    def run(self, jobs: Iterable[ChunkJob], finish: Finish) -> None:
        """Evaluate every chunk of `jobs` on the pool, calling `finish` as each ends."""
        _run_bounded(self, jobs, finish)

    def close(self) -> None:
        """Shut the pool down (pending chunks cancelled)."""
        self.ex.shutdown(wait=True, cancel_futures=True)


class DaskCluster:
    """A Dask cluster: a scheduler at `address`, or a `LocalCluster` of `local` workers.

    Raises
    ------
    InputError
        Naming ``--scheduler``: the scheduler cannot be reached (within 20 s).
    """

    def __init__(self, address: str | None, local: int | None) -> None:
        import logging

        from distributed import Client, LocalCluster

        self.cluster = None
        if address is None:
            self.cluster = LocalCluster(
                n_workers=int(local or 1),
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
                silence_logs=logging.ERROR,
            )
            self.client = Client(self.cluster)
            self.name = f"dask-local ({int(local or 1)} workers)"
            self.shared_fs = True
        else:
            try:
                self.client = Client(address, timeout="20s")
            except (OSError, TimeoutError) as exc:
                raise InputError(
                    "--scheduler", f"cannot connect to the Dask scheduler {address!r}: {exc}"
                ) from None
            self.name = f"dask ({address})"
            self.shared_fs = False  # the workers may not see this folder: results come back
        threads = sum(self.client.nthreads().values()) or 1
        self.slots = 2 * threads

    def submit(self, job: ChunkJob) -> Any:
        """Start `job` on a worker; its future."""
        return self.client.submit(evaluate_chunk, job, pure=False)

    @staticmethod
    def wait(pending: set) -> tuple[set, set]:
        """(finished, still pending) futures of `pending`, at least one finished."""
        from distributed import wait

        res = wait(list(pending), return_when="FIRST_COMPLETED")
        return set(res.done), set(res.not_done)

    def run(self, jobs: Iterable[ChunkJob], finish: Finish) -> None:
        """Evaluate every chunk of `jobs` on the cluster, calling `finish` as each ends."""
        _run_bounded(self, jobs, finish)

    def close(self) -> None:
        """Close the client (and the local cluster)."""
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()


def cpu_count() -> int:
    """CPUs this process may run on (its affinity mask where the OS has one)."""
    try:
        return len(os.sched_getaffinity(0)) or 1
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def make_executor(
    workers: int | None, scheduler: str | None, dask_local: int | None
) -> SingleProcess | ProcessPool | DaskCluster:
    """The executor `run_sweep`'s options ask for: Dask with a scheduler address or a local
    cluster size, else a pool of `workers` processes (default: the CPUs available), this
    process for one."""
    if scheduler is not None or dask_local is not None:
        return DaskCluster(scheduler, dask_local)
    workers = workers or cpu_count()
    return SingleProcess() if workers == 1 else ProcessPool(workers)
