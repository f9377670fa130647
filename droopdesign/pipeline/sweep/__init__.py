"""The ``sweep`` job: eigen-analysis of many designs, chunked, in parallel, resumable.

A sweep (the config's ``[sweep]`` table, `droopdesign.config.sweep`) is a list of points, each a
value for every axis. The points are cut into chunks of consecutive point indices; a chunk is
evaluated by `evaluate_chunk` in one vectorized call of the batched evaluator
(`droopdesign.analysis.BatchEvaluator`) per distinct operating point in it, and its results go
to one Parquet file (`droopdesign.pipeline.sweep.store`). Chunks run in this process, on a local
process pool (default) or on a Dask cluster.

Modules: `plan` (the sweep resolved against its config, its definition hash), `sampling` (the
points by index range), `points` (a point's config, gains and batched evaluator), `chunk` (one
chunk's evaluation), `verdicts` (the optional simulation at every point), `executors` (this
process, a process pool, Dask), `store` (chunk files, manifest, resume), `run` (the job).

Point order. Grid points enumerate the Cartesian product with the axes that move the operating
point (``load_scale``, ``impedance_scale``, ``p_w``, ``q_var``) outermost and the gain axes
innermost, each group in file order, the last varying fastest: so a chunk holds few distinct
operating points, and each is prepared once (operating point, affine bases) and shared by all
the chunk's gain values. Random and Latin-hypercube points follow the sampler; each point with
its own operating point is prepared on its own (slower: a power flow per point).

Reproducibility. The points depend only on the sweep definition (random samples are drawn in
fixed blocks of `RANDOM_BLOCK` points from ``seed``, independent of the chunk size); chunk
results depend only on the chunk's points, so a resumed sweep, a process pool and a Dask
cluster give identical files.

Columns of every chunk file: ``point`` (index), one column per axis (named by
`AxisSpec.name`), ``ok``, ``status`` (``ok``, ``no_operating_point``, ``error``), ``message``,
``stable`` (decay rate > 0), ``min_damping``, ``decay_rate`` (1/s; both over every
non-structural mode), ``least_re``, ``least_im`` (the least-damped eigenvalue, +Im of a pair,
1/s), and with ``eigenvalues = true`` ``re_k``, ``im_k`` for k = 0 … m − 1: column 0 is the
structural zero mode (exactly 0), the others sorted by real part, largest first (so ``re_1``
is ``least_re``). NaN where the point has no result.

Counted margins (``margins = "counted"``). After ``least_im``: ``min_damping_counted``,
``decay_rate_counted`` (1/s) and ``least_counted_re``, ``least_counted_im`` (the counted mode of
largest real part, +Im of a pair, 1/s), over the modes whose participation the droop and
voltage states carry at least ``count_min_share`` of (`BatchEvaluator.evaluate`'s
``count_min_share``, the definition of `droopdesign.analysis.modes.Modes.selected`): the
margins ``design`` and ``analyze`` judge. NaN where the point has no result or no mode counts.
``stable`` stays the decay rate over every mode (a network mode can destabilize a point too).

Simulation verdicts (``simulate = true``). Every point's config (the one its eigenvalues are of)
also runs the config's ``[simulation]`` scenario (`sweep_scenario`: the backend
``simulate_backend``, at the sweep's fidelity) through `run_simulation`, inside the same chunk
task: the runs parallelize as the chunks do, and a chunk file is written only once all its runs
are done. Columns, after ``least_im``: ``sim_status`` (``pass``, ``fail``, ``error``: an input
error such as no operating point, with its message in ``sim_reasons``), ``sim_reasons`` (the
verdict's reasons joined by ``"; "``, at most `SIM_REASONS_MAX` characters), ``sim_settling_s``
and ``sim_overshoot_pct`` (the worst over the inverters' P and Q outputs, against the event's
commanded step; NaN without them), the response metrics ``sim_ise_s`` (the summed P and Q
ISE), ``sim_f_nadir_hz``, ``sim_f_zenith_hz``, ``sim_rocof_hz_s`` (over 100 ms;
`droopdesign.validate.metrics`, docs/metrics.md), ``sim_growing`` (a well-excited identified mode with Re λ > 0, or a diverged run) and
``sim_wall_s`` (wall time of the point's run and verdict, s). Every column but ``sim_wall_s``
depends only on the point.
"""

from __future__ import annotations

from droopdesign.pipeline.sweep import store
from droopdesign.pipeline.sweep.chunk import PREPARED_MAX, ChunkJob, PreparedCache, evaluate_chunk
from droopdesign.pipeline.sweep.columns import (
    COUNTED_COLUMNS,
    REPORT_FILES,
    SIM_COLUMNS,
    SIM_REASONS_MAX,
    SIM_STATUSES,
    STATUSES,
)
from droopdesign.pipeline.sweep.executors import cpu_count, limit_blas_threads, make_executor
from droopdesign.pipeline.sweep.plan import (
    DEFAULT_CHUNK_MAX,
    DEFAULT_CHUNK_MIN,
    DEFAULT_SIM_CHUNK_MAX,
    SweepPlan,
    axis_grid,
    default_chunk_size,
    n_modes,
    plan_sweep,
    sweep_scenario,
)
from droopdesign.pipeline.sweep.points import config_at, gains_at, prepare_evaluator
from droopdesign.pipeline.sweep.run import SweepRun, chunk_jobs, run_sweep, shared_evaluator
from droopdesign.pipeline.sweep.sampling import RANDOM_BLOCK, PointSampler, point_values
from droopdesign.pipeline.sweep.store import load_results, open_store, read_plan
from droopdesign.pipeline.sweep.verdicts import simulate_point

__all__ = [
    "COUNTED_COLUMNS",
    "DEFAULT_CHUNK_MAX",
    "DEFAULT_CHUNK_MIN",
    "DEFAULT_SIM_CHUNK_MAX",
    "PREPARED_MAX",
    "RANDOM_BLOCK",
    "REPORT_FILES",
    "SIM_COLUMNS",
    "SIM_REASONS_MAX",
    "SIM_STATUSES",
    "STATUSES",
    "ChunkJob",
    "PointSampler",
    "PreparedCache",
    "SweepPlan",
    "SweepRun",
    "axis_grid",
    "chunk_jobs",
    "config_at",
    "cpu_count",
    "default_chunk_size",
    "evaluate_chunk",
    "gains_at",
    "limit_blas_threads",
    "load_results",
    "make_executor",
    "n_modes",
    "open_store",
    "plan_sweep",
    "point_values",
    "prepare_evaluator",
    "read_plan",
    "run_sweep",
    "shared_evaluator",
    "simulate_point",
    "store",
    "sweep_scenario",
]
