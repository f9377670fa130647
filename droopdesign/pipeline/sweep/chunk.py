"""One chunk of a sweep: its points evaluated in one vectorized call of the batched evaluator
per distinct operating point (`evaluate_chunk`), optionally each point's simulation verdict,
as one table (the chunk file's columns, `SweepPlan.columns`).

The evaluators prepared for a chunk's operating points are held by a `PreparedCache`, owned by
whoever evaluates the chunks: the in-process executor keeps one for the whole run (consecutive
chunks of a grid share operating points); a pool or Dask task makes its own. A sweep without
operating-point axes has one operating point: the run prepares it once and every `ChunkJob`
carries it (`ChunkJob.prepared`; pickled in ≈ 0.1 ms where preparing takes ≈ 1–5 ms).
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

import numpy as np

from droopdesign.analysis import BatchEvaluator
from droopdesign.analysis.modes import damping_ratio
from droopdesign.config import Config, SimulationSpec
from droopdesign.config.sweep import AxisSpec
from droopdesign.errors import InputError, OperatingPointError
from droopdesign.pipeline.sweep import store
from droopdesign.pipeline.sweep.columns import COUNTED_COLUMNS
from droopdesign.pipeline.sweep.points import (
    config_at,
    gains_at,
    operating_point_groups,
    prepare_evaluator,
)
from droopdesign.pipeline.sweep.verdicts import simulation_columns

#: Prepared evaluators a `PreparedCache` keeps by default (the most recently used).
PREPARED_MAX = 32


@dataclass(frozen=True)
class ChunkJob:
    """One chunk to evaluate (picklable; sent to a worker process or a Dask worker).

    Attributes
    ----------
    config : Config
    axes : tuple of AxisSpec
        Enumeration order, the column order of `values`.
    file_axes : tuple of AxisSpec
        File (column) order.
    fidelity : str
    eigenvalues : bool
    n_modes : int
    digest : str
    index, start : int
        Chunk index and its first point index.
    values : ndarray, shape (count, len(axes))
        The chunk's points.
    write_to : str or None
        Output folder: the worker writes the chunk file itself (a shared file system); None:
        the table is returned to the caller, which writes it.
    scenario : SimulationSpec or None
        Simulate this scenario at every point (the ``sim_*`` columns); None: eigenvalues only.
    count_min_share : float or None
        Also the counted-mode margins with this share (the `COUNTED_COLUMNS`); None: not.
    prepared : BatchEvaluator, InputError or None
        A sweep without operating-point axes: the evaluator of its one operating point (or
        the error preparing it), prepared once by the run; None: the task prepares its own.
    """

    config: Config
    axes: tuple[AxisSpec, ...]
    file_axes: tuple[AxisSpec, ...]
    fidelity: str
    eigenvalues: bool
    n_modes: int
    digest: str
    index: int
    start: int
    values: np.ndarray
    write_to: str | None = None
    scenario: SimulationSpec | None = None
    count_min_share: float | None = None
    prepared: BatchEvaluator | InputError | None = None


class PreparedCache:
    """Prepared batched evaluators (or the error preparing one) by sweep, level and operating
    point, the `size` most recently used kept.

    Parameters
    ----------
    size : int
        Entries kept.
    """

    def __init__(self, size: int = PREPARED_MAX) -> None:
        self.size = size
        self._items: OrderedDict[tuple, BatchEvaluator | InputError] = OrderedDict()

    def __len__(self) -> int:
        return len(self._items)

    def get(
        self, job: ChunkJob, op_axes: tuple[AxisSpec, ...], key: tuple[float, ...]
    ) -> BatchEvaluator | InputError:
        """The evaluator of `job`'s config with the operating-point axes `op_axes` at `key`
        (their values), or the `InputError` preparing it raised."""
        ck = (job.digest, job.fidelity, key)
        if ck in self._items:
            self._items.move_to_end(ck)
            return self._items[ck]
        try:
            prepared: Any = prepare_evaluator(config_at(job.config, op_axes, key), job.fidelity)
        except InputError as exc:
            prepared = exc
        self.put(job, key, prepared)
        return prepared

    def put(
        self, job: ChunkJob, key: tuple[float, ...], prepared: BatchEvaluator | InputError
    ) -> None:
        """Keep `prepared` as the evaluator of `job`'s operating point `key`."""
        ck = (job.digest, job.fidelity, key)
        self._items[ck] = prepared
        self._items.move_to_end(ck)
        while len(self._items) > self.size:
            self._items.popitem(last=False)


def _counted(res: Any) -> np.ndarray | None:
    """The `COUNTED_COLUMNS` of a `BatchResult` as one array (batch, 4), None without them."""
    if res.count_min_share is None:
        return None
    least = np.asarray(res.least_counted)
    return np.column_stack(
        [res.min_damping_counted, res.decay_rate_counted, least.real, least.imag]
    )


def _evaluate_one_by_one(
    ev: BatchEvaluator, kp: np.ndarray, kv: np.ndarray, wf: np.ndarray, opts: dict[str, Any]
) -> Any:
    """`_evaluate_group`, one design at a time: those whose A breaks LAPACK marked bad."""
    batch = kp.shape[0]
    rows, ok, bad = [], [], np.zeros(batch, bool)
    counted = None if opts["count_min_share"] is None else np.full((batch, 4), np.nan)
    for b in range(batch):
        try:
            r = ev.evaluate(kp[b : b + 1], kv[b : b + 1], wf[b : b + 1], **opts)
            rows.append(np.asarray(r.eigenvalues)[0])
            ok.append(bool(r.ok[0]))
            if counted is not None:
                counted[b] = _counted(r)[0]
        except np.linalg.LinAlgError:
            rows.append(None)
            ok.append(False)
            bad[b] = True
    m = max((r.size for r in rows if r is not None), default=0)
    lam = np.full((batch, m), np.nan, complex)
    for b, r in enumerate(rows):
        if r is not None:
            lam[b] = r
    return lam, np.array(ok), bad, counted


def _evaluate_group(
    ev: BatchEvaluator,
    kp: np.ndarray,
    kv: np.ndarray,
    wf: np.ndarray,
    count_min_share: float | None = None,
) -> Any:
    """Evaluate, isolating points whose A breaks LAPACK (non-finite) instead of failing all.

    Returns (eigenvalues, ok, bad or None, counted margins (batch, 4) or None).
    """
    opts = {"return_a": False, "count_min_share": count_min_share}
    try:
        res = ev.evaluate(kp, kv, wf, **opts)
        return res.eigenvalues, res.ok, None, _counted(res)
    except np.linalg.LinAlgError:
        return _evaluate_one_by_one(ev, kp, kv, wf, opts)


@dataclass(frozen=True)
class _Results:
    """A chunk's per-point results, filled group by group (rows of the chunk)."""

    lam: np.ndarray
    counted: np.ndarray
    ok: np.ndarray
    status: np.ndarray
    message: np.ndarray

    @classmethod
    def empty(cls, count: int, m: int) -> _Results:
        return cls(
            lam=np.full((count, m), np.nan, complex),
            counted=np.full((count, len(COUNTED_COLUMNS)), np.nan),
            ok=np.zeros(count, bool),
            status=np.full(count, "ok", dtype=object),
            message=np.full(count, "", dtype=object),
        )

    def fail(self, rows: np.ndarray, status: str, message: str) -> None:
        self.status[rows] = status
        self.message[rows] = message


def _fill_group(
    job: ChunkJob,
    ev: Any,
    rows: np.ndarray,
    vals: np.ndarray,
    gain_cols: list[int],
    out: _Results,
) -> None:
    """Evaluate the points `rows` of one operating point (`ev`, or the error preparing it)."""
    if isinstance(ev, InputError):
        status = "no_operating_point" if isinstance(ev, OperatingPointError) else "error"
        out.fail(rows, status, f"{ev.key}: {ev.rule}" if ev.key else ev.rule)
        return
    kp, kv, wf = gains_at(job.config, job.axes, vals[rows], gain_cols)
    eig, ok_g, bad, counted_g = _evaluate_group(ev, kp, kv, wf, job.count_min_share)
    m = job.n_modes
    if eig.shape[1] != m:
        out.fail(rows, "error", f"{eig.shape[1]} eigenvalues where the sweep expects {m}")
        return
    ok_g = np.asarray(ok_g, bool)
    out.lam[rows] = eig
    if counted_g is not None:
        out.counted[rows] = counted_g
    out.ok[rows] = ok_g
    failed = rows[~ok_g]
    out.fail(failed, "no_operating_point", "the droop power flow did not converge for these gains")
    if bad is not None and bad.any():
        out.fail(
            rows[bad],
            "error",
            "the state matrix is not finite (a gain or network value out of range)",
        )


def _evaluate_points(job: ChunkJob, vals: np.ndarray, cache: PreparedCache) -> _Results:
    """Every point's eigenvalues (unsorted), counted margins, status and message."""
    op_cols = [j for j, a in enumerate(job.axes) if a.moves_operating_point]
    gain_cols = [j for j, a in enumerate(job.axes) if not a.moves_operating_point]
    op_axes = tuple(job.axes[j] for j in op_cols)
    out = _Results.empty(vals.shape[0], job.n_modes)
    for key, rows in operating_point_groups(vals, op_cols):
        _fill_group(job, cache.get(job, op_axes, key), rows, vals, gain_cols, out)
    out.lam[~out.ok] = np.nan
    out.counted[~out.ok] = np.nan
    return out


def _sorted_modes(lam: np.ndarray) -> np.ndarray:
    """Column 0 kept (the structural mode), the rest by real part descending, +Im first.

    numpy orders complex numbers by real part, then imaginary part: the ascending stable sort
    of −λ is λ by real part descending, then imaginary part descending (ties kept in order, as
    a lexsort of the two keys keeps them, at half its time)."""
    out = lam.copy()
    out[:, 1:] = -np.sort(-lam[:, 1:], axis=1, kind="stable")
    return out


def _margin_columns(job: ChunkJob, vals: np.ndarray, res: _Results, lam: np.ndarray) -> dict:
    """The columns up to ``least_im`` (and the counted margins): `lam` sorted."""
    ok, rest = res.ok, lam[:, 1:]
    with np.errstate(invalid="ignore"):
        min_damping = np.where(ok, np.min(damping_ratio(rest), axis=1), np.nan)
    decay = -rest[:, 0].real
    count = vals.shape[0]
    cols: dict[str, Any] = {"point": np.arange(job.start, job.start + count, dtype=np.int64)}
    for a in job.file_axes:
        cols[a.name] = vals[:, job.axes.index(a)]
    cols["ok"] = ok
    cols["status"] = res.status
    cols["message"] = res.message
    cols["stable"] = ok & (decay > 0)
    cols["min_damping"] = min_damping
    cols["decay_rate"] = decay
    cols["least_re"] = rest[:, 0].real
    cols["least_im"] = rest[:, 0].imag
    if job.count_min_share is not None:
        for k, name in enumerate(COUNTED_COLUMNS):
            cols[name] = np.ascontiguousarray(res.counted[:, k])
    return cols


def evaluate_chunk(job: ChunkJob, cache: PreparedCache | None = None) -> Any:
    """Evaluate one chunk; returns its `pyarrow.Table` (or, with `job.write_to`, writes the
    chunk file and returns its path as a string).

    Points that fail (no operating point, a non-finite state matrix) get their status and
    message and NaN results; they never raise.

    Parameters
    ----------
    job : ChunkJob
    cache : PreparedCache, optional
        The evaluators prepared so far (and kept for the next chunk); default: a new one, for
        this chunk only. `job.prepared` is put in it.
    """
    vals = np.asarray(job.values, float)
    cache = PreparedCache() if cache is None else cache
    if job.prepared is not None:
        cache.put(job, (), job.prepared)
    res = _evaluate_points(job, vals, cache)
    lam = _sorted_modes(res.lam)
    cols = _margin_columns(job, vals, res, lam)
    if job.scenario is not None:
        cols.update(simulation_columns(job.config, job.axes, vals, job.scenario))
    if job.eigenvalues:
        for k in range(job.n_modes):
            cols[f"re_{k}"] = np.ascontiguousarray(lam[:, k].real)
        for k in range(job.n_modes):
            cols[f"im_{k}"] = np.ascontiguousarray(lam[:, k].imag)
    table = store.arrow_table(cols)
    if job.write_to is not None:
        return str(store.write_chunk(job.write_to, job.index, table))
    return table
