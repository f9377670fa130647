"""The Python API (docs/api.md) against independent references: its StateSpace against a
small-step nonlinear phasor simulation and its poles against the level's eigenvalues; its
design of the main job against the command line's design.json; the designed config against
the design's own eigenvalues; scenarios built in Python against the rules of a file."""

from __future__ import annotations

import json
import tomllib
import warnings

import numpy as np
import pytest
from clirun import run_cli
from conftest import CONFIGS

import droopdesign as dd

CASE1 = CONFIGS / "paper_case1.toml"


def _quick(tmp_path):
    """Case I with a quick design (max damping of wf per inverter, phasor validation)."""
    text = CASE1.read_text().split("[design]")[0]
    text += (
        '[design]\nobjective = "max_damping"\nmethod = "ipopt"\nkp = 0.0005\nkv = 0.0005\n'
        'wf = [20.0, 300.0]\nper_inverter = ["wf"]\nvalidate = ["phasor"]\n'
    )
    path = tmp_path / "quick.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("setpoint", ["step", "filtered"])
@pytest.mark.parametrize("level", ["quasi_static", "dynamic_network"])
def test_statespace_matches_a_small_step_simulation(level, setpoint):
    """y(t) of the StateSpace for a step of P0 and of Q0 against the nonlinear phasor model of
    the same level: the difference is the model's second-order remainder, of the order of the
    step's share of the inverter's power (10 W of 14 kW: 7e-4), not of the response. Under the
    paper's law (``setpoint = "step"``, the default) the outputs jump with the set-point (D),
    under ``filtered`` they do not (D = 0): both forms are checked."""
    import control

    droop = {**tomllib.loads(CASE1.read_text())["droop"], "setpoint": setpoint}
    case = dd.load(CASE1).with_tables(model={"fidelity": level}, droop=droop)
    an = dd.analyze(case)
    ss = an.to_statespace()
    assert (np.max(np.abs(ss.D)) > 0) == (setpoint == "step")
    lam = np.sort_complex(np.asarray(an.raw.level(level).modes.eigenvalues))
    assert np.allclose(np.sort_complex(ss.poles()), lam, rtol=1e-9, atol=1e-9 * np.abs(lam).max())
    for kind, signal, step in (("p_step_w", "p0_w@DG2", 10.0), ("q_step_var", "q0_var@DG2", 5.0)):
        event = {"t_s": 0.0, "inverter": "DG2", kind: step}
        run = dd.simulate(case, backend="phasor", t_end_s=0.2, dt_s=2e-4, rtol=1e-10,
                          atol=1e-9, events=[event])  # fmt: skip
        t, out = run.raw.result.t_s, run.raw.result.outputs
        u = np.zeros((ss.ninputs, t.size))
        u[ss.input_labels.index(signal)] = step
        y = control.forced_response(ss, T=t, U=u).outputs
        for quantity, key, scale in (("p_w", "p_w", 1.0), ("q_var", "q_var", 1.0),
                                     ("omega_rad_s", "f_hz", 2 * np.pi), ("e_v", "v_ll_v", 1.0)):  # fmt: skip
            for name in ("DG1", "DG2", "DG3"):
                # the run's t = 0 row is the state before the event at t = 0 (the paper's law
                # then jumps: D·u), so the rows after it are compared
                sim = (out[f"{name}.{key}"][1:] - out[f"{name}.{key}"][0]) * scale
                lin = y[ss.output_labels.index(f"{quantity}@{name}")][1:]
                err = np.max(np.abs(sim - lin)) / np.max(np.abs(lin))
                assert err < 3e-3, (level, signal, quantity, name, err)


def test_scenarios_built_in_python_pass_the_rules_of_a_file():
    from dataclasses import replace

    from droopdesign.config import EventSpec, SimulationSpec
    from droopdesign.pipeline import run_simulation

    case = dd.load(CASE1)
    with pytest.raises(
        dd.ConfigError,
        match=r"events\[0\]\.p_stp_rel: unknown event kind; did you mean 'p_step_rel'",
    ):
        dd.simulate(case, events=[{"t_s": 0.1, "inverter": "DG1", "p_stp_rel": 0.1}])
    with pytest.raises(dd.ConfigError, match=r"events\[0\]\.inverter: unknown inverter 'DGx'"):
        dd.simulate(case, SimulationSpec(events=(EventSpec(0.1, "p_step_rel", "DGx", 0.1),)))
    # the pipeline's own entry refuses it too (it used to run and PASS)
    bad = replace(
        case.config, simulation=SimulationSpec(events=(EventSpec(0.1, "p_stp_rel", "DG1", 0.1),))
    )
    with pytest.raises(dd.ConfigError, match="scenario set in Python"):
        run_simulation(bad)
    # a SimulationSpec's fidelity left at its default is the case's, as in a file
    spec = SimulationSpec(
        t_end_s=0.3, dt_s=1e-3, events=(EventSpec(0.1, "p_step_rel", "DG1", 0.1),)
    )
    run = dd.simulate(case, spec)
    assert run.raw.scenario.fidelity == case.config.model.fidelity == "dynamic_network"
    assert run.raw.verdict.model_level == "dynamic_network"


def test_the_designed_config_loads_to_the_design_s_eigenvalues(tmp_path):
    cfg = _quick(tmp_path)
    written = tmp_path / "designed.toml"
    res = run_cli(
        "design", str(cfg), "--out", str(tmp_path / "d"), "-q", "--write-config", str(written)
    )
    assert res.returncode == 0, res.stderr
    text = written.read_text()
    # comments kept, the gains in every inverter's table
    assert "# The reference paper's case I" in text and text.startswith("# Designed by droopdesign")
    record = json.loads((tmp_path / "d" / "design.json").read_text())
    an = dd.analyze(written)
    lam = np.asarray(an.raw.level(record["objective"]["fidelity"]).modes.eigenvalues)
    want = np.array([e["re"] + 1j * e["im"] for e in record["eigenvalues"]])
    assert np.allclose(lam, want, rtol=1e-9, atol=1e-9 * np.abs(want).max())
    assert [i.wf for i in an.case.config.inverters] == record["gains"]["wf"]
    # an existing file is never overwritten
    again = run_cli(
        "design", str(cfg), "--out", str(tmp_path / "d2"), "--write-config", str(written)
    )
    assert again.returncode == 2 and "--write-config: exists already" in again.stderr


def test_the_main_job_through_the_api_equals_the_command_line(tmp_path):
    """configs/paper_case1.toml's design and its validations, by the API alone, against the
    CLI's design.json: the same gains, eigenvalues, margins and verdicts."""
    res = run_cli("design", str(CASE1), "--out", str(tmp_path / "cli"), "-q", timeout=900)
    assert res.returncode == 0, res.stderr
    cli = json.loads((tmp_path / "cli" / "design.json").read_text())
    des = dd.design(dd.load(CASE1))
    api = des.record
    assert des.passed and api["status"] == cli["status"] == "success"
    for g in ("kp", "kv", "wf"):
        assert np.allclose(api["gains"][g], cli["gains"][g], rtol=1e-9), g
    lam = lambda rec: np.array([e["re"] + 1j * e["im"] for e in rec["eigenvalues"]])  # noqa: E731
    assert np.allclose(lam(api), lam(cli), rtol=1e-8, atol=1e-8 * np.abs(lam(cli)).max())
    for when in ("before", "after"):
        for level, m in cli["margins"][when].items():
            for key, value in m.items():
                if isinstance(value, float):
                    assert api["margins"][when][level][key] == pytest.approx(value, rel=1e-7), (
                        when,
                        level,
                        key,
                    )
    assert {k: v["verdict"] for k, v in api["validation"].items()} == {
        k: v["verdict"] for k, v in cli["validation"].items()
    }
    # the API's save writes what the command writes
    paths = des.save(tmp_path / "api")
    names = {p.relative_to(tmp_path / "api").as_posix() for p in paths}
    cli_names = set(json.loads((tmp_path / "cli" / "run.json").read_text())["files"]) | {"run.json"}
    assert names == cli_names


def test_results_are_frames_figures_and_short_reprs(tmp_path):
    an = dd.analyze(CASE1)
    assert len(repr(an)) < 300 and "dynamic_network stable" in repr(an)
    ev = an.eigenvalues
    assert {"re", "im", "damping", "freq_hz", "label", "level"} <= set(ev.columns)
    assert set(ev.level) == {"quasi_static", "dynamic_network"}
    assert (ev[ev.structural].label == "structural").all()
    assert an.margins.loc["dynamic_network", "decay_rate_1_s"] == pytest.approx(
        an.raw.primary.modes.margins()[1]
    )
    part = an.participation
    assert part.shape == (21, 21) and np.allclose(part.sum(axis=0), 1.0)
    from matplotlib.figure import Figure

    assert all(isinstance(f, Figure) for f in an.plot())
    paths = an.save(tmp_path / "an")
    assert {p.name for p in paths} == {"analysis.json", "analysis.md", "run.json"}


def test_deprecated_analysis_properties_warn_and_name_the_levels():
    an = dd.analyze(CASE1).raw
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        modes = an.modes
    assert modes is an.paper.modes and an.paper is not an.primary
    assert caught and "use .paper.modes" in str(caught[0].message)
    assert caught[0].category is DeprecationWarning
