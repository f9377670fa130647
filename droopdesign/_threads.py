"""The BLAS thread count of a command, set at its start and restored at its end.

On a small shared machine a multithreaded BLAS contends with itself and with other jobs (a QR
of the matrix pencil took 2.5–5.7 s on two threads under load against 0.06–0.13 s on one), so
the command line runs BLAS on one thread unless the user asks for more (``--threads N``) or
has set a thread count in the environment (``OPENBLAS_NUM_THREADS``, ``OMP_NUM_THREADS``,
``MKL_NUM_THREADS``), which is then left as it is.

`limit_blas_threads` applies the count at once and returns a `BlasThreads` that restores the
previous counts and environment when it is closed: the CLI holds it for one command (``with``),
so a command run in-process (a test, a notebook) leaves the caller's BLAS as it found it; a
process-pool worker, which owns its process, keeps it for its life.
"""

from __future__ import annotations

import os

#: The environment variables whose presence means the user chose the thread count.
THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


class BlasThreads:
    """A BLAS thread limit in force from its creation until `restore` (or the end of a
    ``with`` block); `count` is the limit (None: nothing was limited)."""

    def __init__(self, count: int | None) -> None:
        self.count = count
        self._env: dict[str, str | None] = {}
        self._limits = None
        if count is None:
            return
        # load every BLAS first (scipy.linalg brings its own OpenBLAS, loaded on its first
        # import), so that the limit, and its restoration, reach all of them
        import numpy  # noqa: F401
        import scipy.linalg  # noqa: F401
        from threadpoolctl import threadpool_limits

        self._limits = threadpool_limits(limits=count, user_api="blas")
        # a child process (a sweep's pool or cluster worker) reads it from the environment
        self._env = {name: os.environ.get(name) for name in THREAD_VARIABLES}
        for name in THREAD_VARIABLES:
            os.environ[name] = str(count)

    def restore(self) -> None:
        """Put back the thread counts and environment variables found at creation."""
        if self._limits is not None:
            self._limits.restore_original_limits()
            self._limits = None
        for name, value in self._env.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value
        self._env = {}

    def __enter__(self) -> BlasThreads:
        return self

    def __exit__(self, *exc: object) -> None:
        self.restore()


def limit_blas_threads(threads: int | None) -> BlasThreads:
    """Limit every BLAS to `threads` threads (None: 1, unless the environment sets a count,
    which is then left alone) from now until the returned `BlasThreads` is restored (use it
    as a context manager to scope the limit).

    Parameters
    ----------
    threads : int or None
        Threads per BLAS library, ≥ 1.
    """
    if threads is None and any(v in os.environ for v in THREAD_VARIABLES):
        return BlasThreads(None)
    return BlasThreads(1 if threads is None else int(threads))


def available_cpus() -> int:
    """The CPUs this process may run on (its affinity mask; the machine's count where the
    platform has none)."""
    try:
        return len(os.sched_getaffinity(0)) or 1
    except AttributeError:
        return os.cpu_count() or 1
