"""The BLAS thread count of a command, set once at its start.

On a small shared machine a multithreaded BLAS contends with itself and with other jobs (a QR
of the matrix pencil took 2.5–5.7 s on two threads under load against 0.06–0.13 s on one), so
the command line runs BLAS on one thread unless the user asks for more (``--threads N``) or
has set a thread count in the environment (``OPENBLAS_NUM_THREADS``, ``OMP_NUM_THREADS``,
``MKL_NUM_THREADS``), which is then left as it is.
"""

from __future__ import annotations

import os
from typing import Any

#: The environment variables whose presence means the user chose the thread count.
THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def limit_blas_threads(threads: int | None) -> Any:
    """Limit every loaded BLAS to `threads` (None: 1, unless the environment sets a count).

    Returns the `threadpoolctl.threadpool_limits` object (None when nothing was limited); the
    limit holds for the rest of the process, for the BLAS libraries loaded later too (it is
    also set in the environment, which they, and child processes, read when they load).
    """
    if threads is None and any(v in os.environ for v in THREAD_VARIABLES):
        return None
    count = 1 if threads is None else int(threads)
    # a BLAS loaded later (scipy.linalg brings its own OpenBLAS, loaded on its first import)
    # reads its thread count from the environment when it loads
    for name in THREAD_VARIABLES:
        os.environ[name] = str(count)
    import numpy  # noqa: F401 - load the BLAS first, so that the limit reaches it
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=count, user_api="blas")


def available_cpus() -> int:
    """The CPUs this process may run on (its affinity mask; the machine's count where the
    platform has none)."""
    try:
        return len(os.sched_getaffinity(0)) or 1
    except AttributeError:
        return os.cpu_count() or 1
