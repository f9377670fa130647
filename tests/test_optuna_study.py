"""An optuna design study as optuna users read it: opened with optuna's own API
(`optuna.load_study`), its parameters are the physical variables (``wf@DG1``, log-uniform over
their bands), its objective named, every trial's gains in its user attributes; each trial's
value is checked against the margin recomputed from scratch at its gains (`run_analysis`). A
journal of the older format (unit-box parameters ``z_…``) is migrated at the same designs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import optuna
import pytest

from droopdesign.analysis.modes import DROOP_SHARE
from droopdesign.config.loader import parse_config
from droopdesign.design.base import get_method
from droopdesign.design.optuna_method import legacy_study_name
from droopdesign.design.problem import design_problem
from droopdesign.pipeline import run_analysis

CONFIGS = Path(__file__).resolve().parents[1] / "configs"

DESIGN = (
    'method = "optuna"\nobjective = "max_damping"\nkp = 0.0005\nkv = 0.0005\n'
    'wf = [20.0, 300.0]\nper_inverter = ["wf"]\nfidelity = "quasi_static"\n'
)


def _config(storage, trials: int):
    base = (CONFIGS / "paper_case1.toml").read_text().split("[design]")[0]
    text = base + "[design]\n" + DESIGN + f'trials = {trials}\nstorage = "{storage.as_posix()}"\n'
    return parse_config(text, "paper_case1+optuna")


def _storage(path) -> optuna.storages.JournalStorage:
    return optuna.storages.JournalStorage(optuna.storages.journal.JournalFileBackend(str(path)))


def _margin(config, gains: dict[str, float]) -> float:
    """The counted modes' minimum damping at `gains` (``kp@DG1`` …), from scratch."""
    names = [i.name for i in config.inverters]
    g = [[gains[f"{k}@{n}"] for n in names] for k in ("kp", "kv", "wf")]
    an = run_analysis(config.with_gains(*g))
    return an.level("quasi_static").modes.margins(min_share=DROOP_SHARE)[0]


def test_study_reads_as_optuna_users_expect(tmp_path):
    journal = tmp_path / "study.journal"
    config = _config(journal, 16)
    get_method("optuna", "max_damping").solve(design_problem(config))
    (summary,) = optuna.get_all_study_summaries(_storage(journal))
    assert summary.study_name.startswith("paper_case_i-max_damping-")
    study = optuna.load_study(study_name=summary.study_name, storage=_storage(journal))
    assert study.metric_names == ["−min damping ζ (counted modes)"]
    assert study.user_attrs["units"] == {f"wf@{n}": "rad/s" for n in ("DG1", "DG2", "DG3")}
    trials = study.get_trials(states=(optuna.trial.TrialState.COMPLETE,))
    assert len(trials) == 16
    first = trials[0]  # the config's own design, enqueued first
    assert first.params == pytest.approx({f"wf@DG{k}": 75.4 for k in (1, 2, 3)}, rel=1e-12)
    for t in trials:
        for name, dist in t.distributions.items():
            assert isinstance(dist, optuna.distributions.FloatDistribution)
            assert dist.log and (dist.low, dist.high) == (20.0, 300.0), name
            assert 20.0 <= t.params[name] <= 300.0
            # wf@DGi: the gain evaluated is the parameter (to the rounding of z and back)
            assert t.user_attrs[name] == pytest.approx(t.params[name], rel=1e-12)
        assert t.user_attrs["kp@DG2"] == 0.0005 and t.user_attrs["kv@DG3"] == 0.0005
    for t in (first, trials[7], trials[-1]):  # the value is −ζ at the recorded gains
        zeta = _margin(config, t.user_attrs)
        assert abs(-t.value - zeta) <= 1e-9 * max(1.0, abs(zeta)), t.number


def test_an_older_journal_is_migrated_at_the_same_designs(tmp_path):
    journal = tmp_path / "old.journal"
    config = _config(journal, 10)
    problem = design_problem(config)
    # the older format: the same problem's study, unit-box parameters z_<variable>
    old = optuna.create_study(study_name=legacy_study_name(problem), storage=_storage(journal))
    rng = np.random.default_rng(1)
    for z in rng.random((6, problem.d)):
        dists = {
            f"z_{n}": optuna.distributions.FloatDistribution(0.0, 1.0)
            for n in problem.variables.names
        }
        value = float(problem.evaluate(z[None]).loss[0])
        old.add_trial(
            optuna.trial.create_trial(
                params={
                    f"z_{n}": float(x) for n, x in zip(problem.variables.names, z, strict=True)
                },
                distributions=dists,
                value=value,
            )
        )
    res = get_method("optuna", "max_damping").solve(problem)
    assert res.info["resumed_from"] == 6 and res.info["trials"] == 10 and res.evaluations == 4
    study = optuna.load_study(study_name=res.info["study_name"], storage=_storage(journal))
    migrated = [t for t in study.trials if "migrated_from" in t.user_attrs]
    assert len(migrated) == 6
    for t in migrated[:2]:  # the copied value is the margin at the physical parameters
        assert abs(-t.value - _margin(config, t.user_attrs)) <= 1e-9
    # the older study is left as it was
    assert (
        len(
            optuna.load_study(
                study_name=legacy_study_name(problem), storage=_storage(journal)
            ).trials
        )
        == 6
    )
