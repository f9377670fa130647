"""The jobs of the command line, for Python: analyze, design, simulate, sweep.

Each takes a case (`droopdesign.api.case.load`'s arguments: a path, TOML text, a dict, a
`Case`), runs the pipeline's job with BLAS limited as the command line limits it
(`droopdesign._threads`: one thread unless `threads` or the environment says otherwise) and
returns the API's result. Tables changed by keyword (a scenario, a design problem, a sweep)
are written into the case's TOML text and read again by the config reader, by the same rules
as a file.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from droopdesign._threads import limit_blas_threads
from droopdesign.api.case import Case, as_case
from droopdesign.api.results import Analysis, Design, Run, Sweep


@contextmanager
def blas_threads(threads: int | None) -> Iterator[None]:
    """BLAS limited to `threads` (None: 1, unless the environment sets a count) inside the
    block, the previous limits restored after it."""
    with limit_blas_threads(threads):
        yield


def _merged(case: Case, table: str, keys: Mapping[str, Any]) -> Case:
    """`case` with the keys `keys` set in its table `table` (created when absent)."""
    if not keys:
        return case
    old = case.document.get(table, {})
    return case.with_tables(**{table: {**old, **keys}})


def analyze(case: Any, *, threads: int | None = None) -> Analysis:
    """Analyze a case as ``droopdesign analyze`` does: the operating point, A, modes,
    margins, participation and sensitivities at every level it computes.

    Parameters
    ----------
    case : path, TOML text, dict or Case
    threads : int, optional
        BLAS threads (default 1, or the count the environment sets).

    Raises
    ------
    ConfigError, InputError
        Bad input, naming the file, the key and the rule broken; no operating point.
    """
    from droopdesign.pipeline import run_analysis

    c = as_case(case)
    with blas_threads(threads):
        return Analysis(c, run_analysis(c.config))


def design(
    case: Any,
    *,
    workdir: str | Path | None = None,
    simulate: bool = True,
    threads: int | None = None,
    **keys: Any,
) -> Design:
    """Design the gains of the case's ``[design]`` table as ``droopdesign design`` does:
    solve, recompute from scratch, re-check on the dynamic levels and validate by simulation.

    Parameters
    ----------
    case : path, TOML text, dict or Case
    workdir : path, optional
        Folder for what a method keeps (the optuna journal); None: nothing kept.
    simulate : bool
        Run the validation simulations (False: the status is at best ``validation_failed``).
    threads : int, optional
        BLAS threads.
    **keys
        Keys of the ``[design]`` table set over the case's (``objective="max_damping"``,
        ``wf=[5.0, 100.0]``, ``validate=["phasor"]`` …; docs/config.md).
    """
    from droopdesign.pipeline.design import run_design

    c = _merged(as_case(case), "design", keys)
    with blas_threads(threads):
        run = run_design(c.config, None if workdir is None else Path(workdir), simulate=simulate)
    return Design(c, run)


def simulate(
    case: Any,
    scenario: Any = None,
    *,
    backend: str | None = None,
    solver: str | None = None,
    threads: int | None = None,
    **keys: Any,
) -> Run:
    """Simulate a scenario and judge it as ``droopdesign simulate`` does.

    Parameters
    ----------
    case : path, TOML text, dict or Case
    scenario : dict or SimulationSpec, optional
        The ``[simulation]`` table to run instead of the case's (a dict as in a file, events
        as a list of dicts or `EventSpec`; a `SimulationSpec` with every field as given).
    backend, solver : str, optional
        As ``--backend`` and ``--solver``.
    threads : int, optional
        BLAS threads.
    **keys
        Keys of the ``[simulation]`` table set over the case's (or `scenario`'s):
        ``t_end_s=1.0``, ``events=[{"t_s": 0.2, "inverter": "DG1", "p_step_rel": 0.1}]`` …

    Raises
    ------
    ConfigError
        A scenario breaking the rules of a file's ``[simulation]`` table (an unknown event
        kind, a target that does not exist, …), named as in a file.
    """
    from droopdesign.pipeline import run_simulation

    c = as_case(case)
    if scenario is not None:
        c = c.with_tables(simulation=scenario)
    c = _merged(c, "simulation", keys)
    with blas_threads(threads):
        return Run(c, run_simulation(c.config, backend=backend, solver=solver))


def sweep(
    case: Any,
    out: str | Path | None = None,
    *,
    workers: int | None = 1,
    chunk_size: int | None = None,
    restart: bool = False,
    figures: bool = True,
    threads: int | None = None,
    **keys: Any,
) -> Sweep:
    """Run (or resume) the case's ``[sweep]`` as ``droopdesign sweep`` does, and write its
    summary (and figures).

    Parameters
    ----------
    case : path, TOML text, dict or Case
    out : path, optional
        The folder (default ``sweep.out``, else ``results/<case>/sweep``).
    workers : int, optional
        Local process pool size (default 1: in this process; None: the CPUs available).
    chunk_size : int, optional
        Points per result file.
    restart : bool
        Discard the results of another sweep in `out` instead of refusing.
    figures : bool
        Write the sweep's figures beside summary.json.
    threads : int, optional
        BLAS threads.
    **keys
        Keys of the ``[sweep]`` table set over the case's.
    """
    from droopdesign.errors import InputError
    from droopdesign.pipeline import run_sweep
    from droopdesign.report.sweep import sweep_summary, write_sweep_report

    c = _merged(as_case(case), "sweep", keys)
    spec = c.config.sweep
    if spec is None:
        raise InputError("sweep", "the config has no [sweep] table", c.source)
    folder = Path(out or spec.out or Path("results") / c.stem / "sweep")
    with blas_threads(threads):
        result = run_sweep(
            c.config, folder, workers=workers, chunk_size=chunk_size, restart=restart
        )
        summary = sweep_summary(result.plan, folder)
        write_sweep_report(result.plan, folder, figures=figures, summary=summary)
    return Sweep(c, result, summary)
