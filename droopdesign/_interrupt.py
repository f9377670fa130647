"""Interrupts (SIGINT, SIGTERM) that reach the command even through native solvers.

casadi's CVODES and IPOPT catch a SIGINT themselves: CVODES then fails its step
(``CV_LSETUP_FAIL``) and IPOPT stops with ``User_Requested_Stop``, and both return normally.
The CLI installs an `InterruptHandler` for SIGINT and SIGTERM; it raises `KeyboardInterrupt`,
remembers that it fired, and raises it again every `REPEAT_S` until the command has ended, so
an interrupt swallowed by native code still stops the run. Native code also prints its own warnings on catching it (casadi's
``KeyboardInterruptException``): from the first signal until `disarm`, file descriptor 2 is
pointed at /dev/null, so the command's one line is all that reaches stderr. A layer that turns a solver
failure into a result calls `raise_if_interrupted` first, so an interrupt is never recorded
as a failed run. The state lives in the handler object the CLI installs, not in this module.

Native solvers also print their own lines on a failure (CVODES' "At t = ..., mxstep steps
taken before reaching tout."). `native_stderr` captures file descriptor 2 while a solver runs
(droopdesign's log messages still reach the terminal) and logs what it caught at DEBUG
(``-vv``, ``--log-file``): the run's own message (a failed run's reason) says what happened,
once.
"""

from __future__ import annotations

import io
import logging
import os
import signal
import sys
import tempfile
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from types import FrameType

#: Interval (s) at which a fired handler raises the interrupt again until it is disarmed.
REPEAT_S = 0.5
#: The signals handled.
SIGNALS = (signal.SIGINT, signal.SIGTERM)


class InterruptHandler:
    """A signal handler that raises `KeyboardInterrupt` and records that it did.

    Attributes
    ----------
    hit : bool
        True once a signal arrived.
    plain : bool
        Raise once per signal only (`plain_interrupts`).
    """

    def __init__(self) -> None:
        self.hit = False
        self._armed = True
        self._timer: threading.Timer | None = None
        self._previous: dict[int, object] = {}
        self._saved_fd: int | None = None
        self.plain = False

    def __call__(self, signum: int, frame: FrameType | None) -> None:
        """Raise `KeyboardInterrupt` (and schedule it again while armed)."""
        self.hit = True
        if not self._armed:
            return
        if self.plain:
            raise KeyboardInterrupt
        self._silence_stderr()
        self._timer = threading.Timer(REPEAT_S, self._repeat)
        self._timer.daemon = True
        self._timer.start()
        raise KeyboardInterrupt

    def _silence_stderr(self) -> None:
        if self._saved_fd is None:
            self._saved_fd = silence_stderr()

    def _repeat(self) -> None:
        if self._armed:
            os.kill(os.getpid(), signal.SIGINT)

    def install(self) -> InterruptHandler:
        """Handle `SIGNALS` by this object (main thread only); returns self."""
        if threading.current_thread() is threading.main_thread():
            for sig in SIGNALS:
                self._previous[sig] = signal.signal(sig, self)
        return self

    def disarm(self) -> None:
        """Stop raising: further signals are only recorded (the command is ending)."""
        self._armed = False
        if self._timer is not None:
            self._timer.cancel()
        restore_stderr(self._saved_fd)
        self._saved_fd = None

    @property
    def silenced(self) -> bool:
        """Whether the handler holds stderr pointed at /dev/null (after a signal)."""
        return self._saved_fd is not None

    def restore_to(self, fd: int) -> None:
        """Make the stderr that `disarm` puts back the file `fd` refers to (a capture of
        native stderr ended while this handler held it silenced)."""
        if self._saved_fd is not None:
            os.dup2(fd, self._saved_fd)

    def restore(self) -> None:
        """Disarm and put back the handlers that were installed before."""
        self.disarm()
        for sig, old in self._previous.items():
            signal.signal(sig, old)  # type: ignore[arg-type]
        self._previous.clear()


def silence_stderr() -> int | None:
    """Point file descriptor 2 at /dev/null (native code prints there behind Python's back);
    returns the saved descriptor for `restore_stderr` (None where it could not be done)."""
    try:
        sys.stderr.flush()
        saved = os.dup(2)
        null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(null, 2)
        os.close(null)
    except OSError:
        return None
    return saved


def restore_stderr(saved: int | None) -> None:
    """Undo `silence_stderr` (nothing for None)."""
    if saved is not None:
        os.dup2(saved, 2)
        os.close(saved)


def plain_interrupts() -> None:
    """Make the installed `InterruptHandler`, if any, raise once per signal, with neither
    repeats nor a silenced stderr: for a command that runs no native solver in this process
    and handles the interrupt itself (a sweep waiting on its workers, whose pool shutdown a
    repeated interrupt would break)."""
    handler = signal.getsignal(signal.SIGINT)
    if isinstance(handler, InterruptHandler):
        handler.plain = True


def interrupted() -> bool:
    """Whether the installed SIGINT handler is an `InterruptHandler` that has fired."""
    return bool(getattr(signal.getsignal(signal.SIGINT), "hit", False))


def raise_if_interrupted() -> None:
    """Raise `KeyboardInterrupt` when an installed `InterruptHandler` has fired.

    Raises
    ------
    KeyboardInterrupt
        After a SIGINT or SIGTERM that native code swallowed.
    """
    if interrupted():
        raise KeyboardInterrupt


#: Most bytes of a native solver's output kept by `native_stderr`.
NATIVE_MAX_BYTES = 64 * 1024


@contextmanager
def native_stderr(logger: str = "droopdesign.native") -> Iterator[list[str]]:
    """Capture what native code writes to file descriptor 2 while the block runs; yield the
    list its lines are put in (at the end, each also logged at DEBUG to `logger`).

    The logging handlers that write to `sys.stderr` are pointed at the real stderr meanwhile,
    so droopdesign's own messages still reach it at once (casadi writes its solvers' lines
    through `sys.stderr`, which stays on descriptor 2). When an interrupt silenced stderr
    during the block (`InterruptHandler`), it stays silenced and the handler will restore the
    real one. Nothing is captured when stderr is silenced already.
    """
    handler = signal.getsignal(signal.SIGINT)
    handler = handler if isinstance(handler, InterruptHandler) else None
    lines: list[str] = []
    if handler is not None and handler.silenced:
        yield lines
        return
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):
        yield lines
        return
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 2)
        real = io.TextIOWrapper(
            io.FileIO(saved, "w", closefd=False),
            encoding="utf-8",
            errors="backslashreplace",
            line_buffering=True,
        )
        swapped = _point_stderr_at(real)
        try:
            yield lines
        finally:
            _point_stderr_back(swapped)
            real.flush()
            try:
                sys.stderr.flush()  # what casadi wrote through it, into the capture
            except (OSError, ValueError):
                pass
            if handler is not None and handler.silenced:
                handler.restore_to(saved)
                null = os.open(os.devnull, os.O_WRONLY)
                os.dup2(null, 2)
                os.close(null)
            else:
                os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            text = tmp.read(NATIVE_MAX_BYTES).decode("utf-8", "backslashreplace")
            lines += [ln.strip() for ln in text.splitlines() if ln.strip()]
            for ln in lines:
                logging.getLogger(logger).debug("native solver: %s", ln)


def _point_stderr_at(stream: io.TextIOBase) -> list[tuple[logging.StreamHandler, object]]:
    """Point every logging handler that writes to `sys.stderr` at `stream`; returns what to
    put back. `sys.stderr` itself stays: casadi writes its solvers' lines through it."""
    loggers = [logging.getLogger()] + [
        lg for lg in logging.Logger.manager.loggerDict.values() if isinstance(lg, logging.Logger)
    ]
    swapped = []
    for lg in loggers:
        for h in lg.handlers:
            if isinstance(h, logging.StreamHandler) and h.stream is sys.stderr:
                swapped.append((h, h.setStream(stream)))
    return swapped


def _point_stderr_back(swapped: list[tuple[logging.StreamHandler, object]]) -> None:
    for h, old in swapped:
        h.setStream(old)  # type: ignore[arg-type]
