"""optuna: TPE or CMA-ES for one objective, NSGA-II for Pareto fronts, in a resumable storage.

The study lives in an optuna storage: a journal file (default: ``optuna.journal`` in the run's
folder, or a path given as ``design.storage``) or any RDB URL (``sqlite:///study.db``,
``postgresql://...``), so an interrupted run resumes where it stopped and many workers can
share one study. The study's name is derived from the problem (objective, level, variables and
bounds, seed): the same design problem finds its study again, a changed one starts a new study.
``design.trials`` is the total number of finished trials the study should hold; a resumed run
adds only the missing ones. Trials are asked and told in batches, each evaluated in one
vectorized call.

What an optuna user sees (optuna-dashboard, ``optuna.load_study``): the study is named by the
system and the objective with a short hash (``paper_case_i-max_damping-1a2b3c4d``); the
parameters are the design variables in their own units under their physical names (``wf@DG1``,
or ``kp`` for a gain shared by all inverters, ``rv_ohm@DG1``), each a log-uniform
`FloatDistribution` over its band; the objective values are named (`metric_names`, e.g. ``−min
damping ζ (counted modes)``); every trial carries the gains of every inverter in its user
attributes (``kp@DG1`` rad/s/W, ``kv@DG1`` V/var, ``wf@DG1`` rad/s). A journal written by an
older droopdesign (parameters ``z_<variable>`` in the unit box, the study named
``droopdesign-<objective>-<hash>``) is migrated: its finished trials are copied into the new
study at the same designs (the old study is left as it was).
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import socket
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import optuna

from droopdesign import names
from droopdesign.design.base import MethodResult, scalar_loss
from droopdesign.design.objectives import in_forms
from droopdesign.design.problem import DesignProblem
from droopdesign.errors import ConfigError

_progress = logging.getLogger("droopdesign.progress")


def study_name(problem: DesignProblem) -> str:
    """A name that identifies the design problem (not the number of trials): the system's
    name, the objective and a hash (`problem_digest`)."""
    name = problem.config.system.name
    return f"{_slug(name)}-{problem.spec.objective}-{problem_digest(problem)[:8]}"


def legacy_study_name(problem: DesignProblem) -> str:
    """The name an older droopdesign gave the same problem's study."""
    return f"droopdesign-{problem.spec.objective}-{problem_digest(problem)}"


def problem_digest(problem: DesignProblem) -> str:
    """16 hex digits of a hash of the design problem: the system (every network,
    operating-point and inverter value of the config, the ``[design]`` table aside) and the
    problem's variables, objective and counted modes."""
    spec = problem.spec
    v = problem.variables
    cfg = problem.config
    system = repr(
        (
            cfg.system,
            cfg.voltage_basis,
            cfg.operating_point,
            cfg.buses,
            cfg.lines,
            cfg.inverters,
            cfg.model,
        )
    )
    key = {
        "system": hashlib.sha256(system.encode()).hexdigest(),
        "min_share": spec.min_share,
        "objective": spec.objective,
        "fidelity": spec.fidelity,
        "variables": list(v.names),
        "lo": [round(float(x), 12) for x in v.log_lo],
        "hi": [round(float(x), 12) for x in v.log_hi],
        "seed": spec.seed,
        "sampler": spec.sampler,
        "pareto": list(spec.pareto),
        "region": [spec.sigma_min, spec.zeta_min],
        "targets": [[t.real, t.imag] for t in spec.targets],
    }
    return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]


def _slug(name: str) -> str:
    """`name` lower-cased with runs of other characters than letters and digits as ``_``."""
    out = "".join(c.lower() if c.isalnum() else "_" for c in name)
    return "_".join(p for p in out.split("_") if p)[:40] or "system"


def param_name(variable: str) -> str:
    """The optuna parameter of a design variable: ``wf[DG1]`` → ``wf@DG1``, ``kp`` → ``kp``."""
    head, sep, rest = variable.partition("[")
    return f"{head}@{rest[:-1]}" if sep and rest.endswith("]") else variable


def metric_names(problem: DesignProblem) -> list[str]:
    """The names of the study's objective values (`Objective.metric`; a Pareto study's figures
    as minimized, e.g. ``−min_damping``); an infeasible design's value is 1000·(1 + its
    constraint violation)."""
    from droopdesign.config.design import PARETO_SENSE

    spec = problem.spec
    if _pareto(problem):
        return [("−" if PARETO_SENSE[k] > 0 else "") + k for k in spec.pareto]
    return [problem.objective.metric]


#: A journal lock file held longer than this (s) is stale: a journal write holds the lock for
#: milliseconds, so it was left by a killed process. At opening the journal such a lock is
#: removed (waiting until it is this old); optuna's own lock releases one after this grace
#: period while the study runs.
STALE_LOCK_S = 3
#: User attribute of a trial: ``host:pid`` of the process that asked for it.
OWNER_ATTR = "droopdesign_owner"


def remove_stale_lock(journal: Path) -> bool:
    """Remove the journal's lock file (``<journal>.lock``, optuna's symlink or open lock) once
    it has existed, unchanged, for `STALE_LOCK_S`; returns whether one was removed (a lock
    released meanwhile is left alone)."""
    lock = Path(str(journal) + optuna.storages.journal._file.LOCK_FILE_SUFFIX)
    while True:
        try:
            age = time.time() - lock.lstat().st_mtime
        except OSError:
            return False
        if age > STALE_LOCK_S:
            break
        time.sleep(0.05)
    lock.unlink(missing_ok=True)
    logging.getLogger(__name__).warning("removed the stale journal lock %s", lock)
    return True


def _owner() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def _dead(owner: object) -> bool:
    """Whether a trial's owner (``host:pid``) is a process of this host that has ended; an
    unrecorded owner counts as ended, one of another host as alive."""
    host, _, pid = str(owner).rpartition(":") if owner else ("", "", "")
    if not owner:
        return True
    if host != socket.gethostname() or not pid.isdigit():
        return False
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return True
    except OSError:  # exists, owned by someone else
        return False
    return False


def fail_orphans(study: optuna.Study) -> int:
    """Mark the study's RUNNING trials whose process has ended (`_dead`) as FAIL; returns
    how many (a resumed study then asks for their replacements)."""
    n = 0
    for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
        if _dead(t.user_attrs.get(OWNER_ATTR)):
            study.tell(t.number, state=optuna.trial.TrialState.FAIL)
            n += 1
    return n


def open_storage(storage: str | None, workdir: Path | None) -> optuna.storages.BaseStorage:
    """The study storage: an RDB URL, a journal file path, or ``workdir/optuna.journal``."""
    if storage is not None and "://" in storage:
        try:
            return optuna.storages.RDBStorage(storage)
        except Exception as exc:  # noqa: BLE001 - any driver error is bad input here
            raise ConfigError("design.storage", f"cannot open {storage!r}: {exc}") from None
    if storage is None:
        if workdir is None:
            return optuna.storages.InMemoryStorage()
        path = Path(workdir) / "optuna.journal"
    else:
        path = Path(storage)
    if path.is_dir():
        raise ConfigError(
            "design.storage", f"{str(path)!r} is a folder; name a journal file or an RDB URL"
        )
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        remove_stale_lock(path)
        lock = optuna.storages.journal.JournalFileSymlinkLock(str(path), grace_period=STALE_LOCK_S)
        backend = optuna.storages.journal.JournalFileBackend(str(path), lock_obj=lock)
    except OSError as exc:
        raise ConfigError(
            "design.storage", f"cannot open journal file {str(path)!r}: {exc.strerror or exc}"
        ) from None
    return optuna.storages.journal.JournalStorage(backend)


def _sampler(name: str, seed: int) -> optuna.samplers.BaseSampler:
    if name == "tpe":
        return optuna.samplers.TPESampler(seed=seed, multivariate=True)
    if name == "cmaes":
        return optuna.samplers.CmaEsSampler(seed=seed)
    if name == "nsga2":
        return optuna.samplers.NSGAIISampler(seed=seed, population_size=24)
    return optuna.samplers.RandomSampler(seed=seed)


@dataclass(frozen=True)
class Params:
    """The study's parameters: the design variables under their physical names, in their
    units, log-uniform over their bands; and the map to and from the unit box z."""

    problem: DesignProblem

    @property
    def names(self) -> list[str]:
        return [param_name(v) for v in self.problem.variables.names]

    def distributions(self) -> dict[str, optuna.distributions.FloatDistribution]:
        v = self.problem.variables
        # the band as configured (exp∘log rounds 20.0 to 19.999999999999996)
        lo, hi = (np.array([float(f"{x:.12g}") for x in np.exp(b)]) for b in (v.log_lo, v.log_hi))
        return {
            n: optuna.distributions.FloatDistribution(float(a), float(b), log=True)
            for n, a, b in zip(self.names, lo, hi, strict=True)
        }

    def values(self, z: np.ndarray) -> dict[str, float]:
        """The parameters at z (d,), each within its band."""
        dists = self.distributions()
        u = self.problem.variables.values(np.asarray(z, float))
        return {
            n: float(np.clip(x, dists[n].low, dists[n].high))
            for n, x in zip(self.names, u, strict=True)
        }

    def z(self, params: dict[str, float]) -> np.ndarray:
        """The unit-box point (d,) of a trial's parameters."""
        v = self.problem.variables
        u = np.log([params[n] for n in self.names])
        return np.clip((u - v.log_lo) / (v.log_hi - v.log_lo), 0.0, 1.0)

    def gains(self, z: np.ndarray) -> dict[str, float]:
        """Every inverter's gains at z (``kp@DG1`` rad/s/W, ``kv@DG1`` V/var, ``wf@DG1``
        rad/s; ``rv_ohm@DG1``, ``lv_h@DG1`` where designed)."""
        g = self.problem.variables.gains(np.asarray(z, float)[None])[:, 0]
        keys = ("kp", "kv", "wf", "rv_ohm", "lv_h")
        invs = [i.name for i in self.problem.config.inverters]
        return {
            f"{keys[k]}@{nm}": float(g[k, i])
            for k in range(g.shape[0])
            for i, nm in enumerate(invs)
        }


def _migrate(storage: optuna.storages.BaseStorage, study: optuna.Study, params: Params) -> int:
    """Copy the finished trials of the problem's study written by an older droopdesign (unit-box
    parameters ``z_<variable>``) into `study`, at the same designs; returns how many."""
    legacy = legacy_study_name(params.problem)
    if study.trials or legacy not in {
        s.study_name for s in optuna.get_all_study_summaries(storage)
    }:
        return 0
    old = optuna.load_study(study_name=legacy, storage=storage)
    dists = params.distributions()
    old_names = [f"z_{n}" for n in params.problem.variables.names]
    done = old.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,))
    for t in done:
        z = np.array([t.params[n] for n in old_names])
        study.add_trial(
            optuna.trial.create_trial(
                params=params.values(z),
                distributions=dists,
                values=t.values,
                user_attrs=params.gains(z) | {"migrated_from": legacy},
            )
        )
    logging.getLogger(__name__).warning(
        "copied %d trials of the older study %s into %s", len(done), legacy, study.study_name
    )
    return len(done)


def _open_study(problem: DesignProblem, workdir: Path | None) -> tuple[optuna.Study, int]:
    """The problem's study (created, or resumed with the sampler's seed moved on), with its
    metric names and units set; and how many finished trials it held."""
    spec = problem.spec
    storage = open_storage(spec.storage, workdir)
    name = study_name(problem)
    directions = ["minimize", "minimize"] if _pareto(problem) else ["minimize"]
    study = optuna.create_study(
        study_name=name, storage=storage, directions=directions, load_if_exists=True
    )
    _migrate(storage, study, Params(problem))
    if study.metric_names is None:
        with warnings.catch_warnings():  # experimental since optuna 3.2, stable in use
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            study.set_metric_names(metric_names(problem))
        v = problem.variables
        study.set_user_attr(
            "units", {param_name(n): u for n, u in zip(v.names, v.units, strict=True)}
        )
    done = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    # the sampler's seed moves on with the study, so a resumed run does not redraw the
    # points its random phase drew before (same storage state and seed: same result)
    study = optuna.load_study(
        study_name=name, storage=storage, sampler=_sampler(spec.sampler, spec.seed + len(done))
    )
    orphans = fail_orphans(study)
    if orphans:
        logging.getLogger(__name__).warning("marked %d trials of a killed run as failed", orphans)
    return study, len(done)


@dataclass(frozen=True)
class OptunaMethod:
    """optuna study (``design.sampler``, ``design.trials``, ``design.storage``)."""

    name: str = "optuna"
    objectives: frozenset[str] = in_forms(
        names.MAXMIN_FORM, names.CONSTRAINED_FORM, names.SCALAR_FORM, names.PARETO_FORM
    )
    needs: frozenset[str] = frozenset({"batch", "storage"})
    batch: int = 8

    def solve(self, problem: DesignProblem, *, workdir: Path | None = None) -> MethodResult:
        """Run (or resume) the study until it holds ``design.trials`` finished trials."""
        spec = problem.spec
        logging.getLogger("optuna").setLevel(logging.WARNING)
        study, resumed_from = _open_study(problem, workdir)
        params = Params(problem)
        if resumed_from == 0:  # the config's own design is the first trial
            study.enqueue_trial(params.values(problem.z_nominal))
        while True:
            complete = sum(t.state == optuna.trial.TrialState.COMPLETE for t in study.trials)
            left = spec.trials - complete
            if left <= 0:
                break
            _progress.info(
                "optuna: trials %d-%d of %d",
                complete + 1,
                complete + min(self.batch, left),
                spec.trials,
            )
            self._batch(study, problem, params, min(self.batch, left))
        complete = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
        zs = np.array([params.z(t.params) for t in complete]).reshape(-1, problem.d)
        vals = np.array([t.values for t in complete], float)
        hist = np.column_stack([np.arange(1, len(vals) + 1), np.minimum.accumulate(vals[:, 0])])
        info = {
            "study_name": study.study_name,
            "resumed_from": resumed_from,
            "trials": len(complete),
            "sampler": spec.sampler,
        }
        if _pareto(problem):
            return _pareto_result(problem, study, params, hist, info, resumed_from)
        ev = problem.evaluate(zs)
        viol = np.where(ev.violation <= 1e-6, 0.0, ev.violation)
        best = min(range(len(zs)), key=lambda b: (viol[b], ev.loss[b]))
        return MethodResult(
            z=zs[best],
            loss=float(ev.loss[best]),
            violation=float(viol[best]),
            history=hist,
            evaluations=len(complete) - resumed_from,
            message=f"optuna {spec.sampler}: best of {len(complete)} trials "
            f"(resumed from {resumed_from})",
            info=info,
        )

    @staticmethod
    def _batch(study: optuna.Study, problem: DesignProblem, params: Params, count: int) -> None:
        """Ask `count` trials, evaluate them in one vectorized call, tell their values."""
        pareto = _pareto(problem)
        trials = [study.ask() for _ in range(count)]
        for t in trials:
            t.set_user_attr(OWNER_ATTR, _owner())
        dists = params.distributions()
        z = np.array(
            [
                params.z({n: t.suggest_float(n, d.low, d.high, log=True) for n, d in dists.items()})
                for t in trials
            ]
        ).reshape(count, problem.d)
        ev = problem.evaluate(z)
        losses = ev.pareto if pareto else scalar_loss(ev)[:, None]
        for b, t in enumerate(trials):
            for key, value in params.gains(z[b]).items():
                t.set_user_attr(key, value)
            vals = [float(x) if np.isfinite(x) else 1e6 for x in losses[b]]
            study.tell(t, vals if pareto else vals[0])


def _pareto_result(
    problem: DesignProblem,
    study: optuna.Study,
    params: Params,
    hist: np.ndarray,
    info: dict,
    resumed_from: int,
) -> MethodResult:
    """The Pareto front of the study, its figures recomputed, its best damping the design."""
    front = study.best_trials
    pz = np.array([params.z(t.params) for t in front]).reshape(-1, problem.d)
    stored = np.array([t.values for t in front], float)
    pv = np.asarray(problem.evaluate(pz).pareto)  # recomputed, not as stored
    order = np.argsort(pv[:, 0])
    pz, pv = pz[order], pv[order]
    info["pareto_stored"] = stored[order].tolist()
    best = int(np.argmin(pv[:, 0]))
    ev = problem.evaluate(pz[best])
    complete = info["trials"]
    return MethodResult(
        z=pz[best],
        loss=float(ev.loss[0]),
        violation=0.0,
        history=hist,
        evaluations=complete - resumed_from,
        message=f"optuna {problem.spec.sampler}: {len(front)} Pareto-optimal of "
        f"{complete} trials (resumed from {resumed_from})",
        pareto_z=pz,
        pareto_values=pv,
        info=info,
    )


def _pareto(problem: DesignProblem) -> bool:
    """The objective is a Pareto front of two figures."""
    return problem.objective.info.form == names.PARETO_FORM
