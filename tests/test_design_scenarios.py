"""Designs in droop operating-point mode and over scenarios (issue 13, items 5 and 6).

References: the gradients against central differences of the objective (each design's
equilibrium re-solved); the margins the batched evaluator gives every scenario, and those a
scenario design's record claims, against a fresh config written for each scenario and analysed
through the ordinary analyze path; the islanding rules."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from clirun import run_cli

from droopdesign.config import parse_config
from droopdesign.design.problem import design_problem
from droopdesign.errors import ConfigError
from droopdesign.pipeline import run_analysis

ROOT = Path(__file__).resolve().parents[1]
SCEN = ROOT / "configs" / "paper_case1_scenarios.toml"
TEXT = SCEN.read_text(encoding="utf-8")
#: The shipped config without its design: the system every fresh scenario config starts from.
BASE = TEXT.split("# The design:")[0]
# the shipped [design] posed for max_damping (the gradient and refusal tests' objective)
DESIGN = "[design]" + TEXT.split("[design]", 1)[1].split("[design.scenario_set]")[0]
DESIGN = DESIGN.replace('objective = "max_region"', 'objective = "max_damping"')
LMI = re.sub(r'method = "\w+"', 'method = "lmi"', DESIGN)


def _scaled(text: str, s: float) -> str:
    def one(m: re.Match) -> str:
        return f"load = {{ p_w = {float(m[1]) * s!r}, q_var = {float(m[2]) * s!r} }}"

    return re.sub(r"load = \{ p_w = ([\d.e+-]+), q_var = ([\d.e+-]+) \}", one, text)


def _without_line(text: str, a: str, b: str) -> str:
    pat = rf'\[\[lines\]\]\nfrom = "{a}"\nto = "{b}"\n(?:[a-z_]+ = .*\n)*'
    out, k = re.subn(pat, "", text)
    assert k == 1
    return out


def _without_inverter(text: str, name: str) -> str:
    out, k = re.subn(rf'\[\[inverters\]\]\nname = "{name}"\n(?:[a-z_]+ = .*\n)*', "", text)
    assert k == 1
    return out


def _with_p(text: str, name: str, p_w: float) -> str:
    pat = rf'(\[\[inverters\]\]\nname = "{name}"\n(?:[a-z_]+ = .*\n)*?)p_w = [\d.]+'
    out, k = re.subn(pat, rf"\g<1>p_w = {p_w!r}", text)
    assert k == 1
    return out


LINES = ("1-2", "1-3", "2-3")


def _fresh_margins(text: str, gains: dict | None) -> tuple[float, float]:
    """Counted margins of a fresh config (`text`, no [design]) at the designed gains, by
    `run_analysis` (the analyze path), on the design's level."""
    cfg = parse_config(text, "fresh")
    if gains is not None:  # None: the config's own gains
        names = [i.name for i in cfg.inverters]
        idx = [gains["inverters"].index(n) for n in names]
        cfg = cfg.with_gains(*[[gains[k][i] for i in idx] for k in ("kp", "kv", "wf")])
    an = run_analysis(cfg)
    return an.level("dynamic_network").modes.margins(min_share=0.1)


@pytest.mark.parametrize(
    "level, objective",
    [("quasi_static", "max_damping"), ("dynamic_network", "max_damping"),
     ("dynamic_network", "max_region")],
)  # fmt: skip
def test_droop_mode_gradients_match_central_differences(level, objective):
    """slots' Jacobian (sensitivities with the equilibrium's motion by the implicit-function
    theorem) against central differences of the loss, every equilibrium re-solved."""
    design = DESIGN.replace(
        'objective = "max_damping"', f'fidelity = "{level}"\nobjective = "{objective}"'
    )
    problem = design_problem(parse_config(BASE + design, "droop"))
    assert problem.d == 5 and len(problem.cases) == 1
    rng = np.random.default_rng(3)
    h = 1e-5
    for z in rng.uniform(0.1, 0.9, (2, problem.d)):
        vals, jac = problem.slots(z)
        k = int(np.argmin(vals))
        assert np.sort(vals)[1] - vals[k] > 1e-3  # the min is one smooth piece here
        loss = problem.evaluate(z).loss[0]
        assert loss == pytest.approx(-vals[k], rel=1e-9)
        fd = [
            (problem.evaluate(z + h * e).loss[0] - problem.evaluate(z - h * e).loss[0]) / (2 * h)
            for e in np.eye(problem.d)
        ]
        np.testing.assert_allclose(-jac[k], fd, rtol=1e-5, atol=1e-7)
        # the droop slopes move the equilibrium and the objective with it
        assert abs(fd[0]) > 1e-4 and abs(fd[1]) > 1e-4


def test_droop_mode_evaluation_equals_the_analysis_of_the_designed_config():
    problem = design_problem(parse_config(BASE + DESIGN, "droop"))
    z = np.array([0.2, 0.7, 0.4, 0.6, 0.9])
    ev = problem.evaluate(z)
    g = np.asarray(ev.gains)[:, 0]
    gains = {"inverters": ["DG1", "DG2", "DG3"], "kp": g[0], "kv": g[1], "wf": g[2]}
    zeta, decay = _fresh_margins(BASE, gains)
    assert ev.min_damping[0] == pytest.approx(zeta, rel=1e-8)
    assert ev.decay_rate[0] == pytest.approx(decay, rel=1e-8)


def test_inverter_out_and_set_point_scenarios_equal_fresh_configs():
    scen = (
        '\n[[design.scenarios]]\nname = "DG1 out"\ninverter_out = "DG1"\nload_scale = 0.8\n'
        '\n[[design.scenarios]]\nname = "DG2 high"\n'
        '[[design.scenarios.set_points]]\ninverter = "DG2"\np_w = 16000.0\n'
    )
    problem = design_problem(parse_config(BASE + DESIGN + scen, "scen"))
    assert [c.name for c in problem.cases] == ["nominal", "DG1 out", "DG2 high"]
    z = np.array([0.5, 0.3, 0.8, 0.2, 0.6])
    ev = problem.evaluate(z)
    g = np.asarray(ev.gains)[:, 0]
    gains = {"inverters": ["DG1", "DG2", "DG3"], "kp": g[0], "kv": g[1], "wf": g[2]}
    fresh = [
        BASE,
        _scaled(_without_inverter(BASE, "DG1"), 0.8),
        _with_p(BASE, "DG2", 16000.0),
    ]
    cm = np.asarray(ev.case_margins)[0]
    for k, text in enumerate(fresh):
        np.testing.assert_allclose(cm[k], _fresh_margins(text, gains), rtol=1e-8)
    assert ev.min_damping[0] == pytest.approx(cm[:, 0].min())
    assert len(set(np.round(cm[:, 0], 6))) == 3  # the three systems differ


@pytest.mark.slow
def test_scenario_design_worst_case_recomputed_from_scratch(tmp_path):
    """The shipped scenario config designs, passes, validates its worst scenario; the margin of
    every case, recomputed from a fresh config per scenario, is what the record claims."""
    r = run_cli("design", str(SCEN), "--out", str(tmp_path), "--json")
    assert r.returncode == 0, r.stderr[-2000:]
    rec = json.loads((tmp_path / "design.json").read_text())
    assert rec["status"] == "success"
    sc = rec["scenarios"]
    names = [c["name"] for c in sc["cases"]]
    assert names == [
        "nominal", "load ×0.5", "load ×0.75", "load ×1.25", "load ×1.5",
        "line 1-2 out", "line 1-3 out", "line 2-3 out",
    ]  # fmt: skip
    assert sc["skipped"] == ["load ×1: the nominal system"]
    gains = rec["gains"] | {"inverters": rec["inverters"]}
    figures = {}
    for case in sc["cases"]:
        text = _scaled(BASE, case["load_scale"])
        if case["line_out"]:
            text = _without_line(text, *case["line_out"].split("-"))
        zeta, decay = _fresh_margins(text, gains)
        assert case["min_damping_counted"] == pytest.approx(zeta, rel=1e-9)
        assert case["decay_rate_counted_1_s"] == pytest.approx(decay, rel=1e-9)
        assert case["claimed_min_damping"] == pytest.approx(zeta, rel=1e-7)
        assert case["claimed_decay_rate_1_s"] == pytest.approx(decay, rel=1e-7)
        figures[case["name"]] = (zeta, decay)
    # the objective is the D-region (max_region): its shape is the paper's gains' worst case
    assert rec["objective"]["name"] == "max_region"
    shape = rec["objective"]["region_shape"]
    paper = [_fresh_margins(_scaled(BASE, s), None) for s in (0.5, 0.75, 1.0, 1.25, 1.5)]
    paper += [_fresh_margins(_without_line(BASE, *ln.split("-")), None) for ln in LINES]
    assert shape["zeta"] == pytest.approx(min(p[0] for p in paper), rel=1e-7)
    assert shape["sigma_1_s"] == pytest.approx(min(p[1] for p in paper), rel=1e-7)
    scale = {k: min(d / shape["sigma_1_s"], z / shape["zeta"]) for k, (z, d) in figures.items()}
    worst = min(scale.values())
    assert scale[sc["worst"]] == pytest.approx(worst, rel=1e-12)
    # the method's worst-case claim (a guarded lower bound) holds, and is tight
    claim = -rec["objective"]["loss"]
    assert worst - 1e-3 <= claim <= worst + 1e-6
    worst_check = [c for c in rec["specifications"] if "worst of 8 cases" in c["name"]]
    assert worst_check and worst_check[0]["passed"]
    assert {"phasor", "phasor_worst"} <= set(rec["validation"])
    assert all(v["verdict"] == "pass" for v in rec["validation"].values())
    assert (tmp_path / "validate_phasor_worst").is_dir()


RADIAL = (
    BASE.replace("[[inverters]]", '[[buses]]\nname = "4"\nload = { p_w = 1000.0, q_var = 0.0 }\n'
                 '\n[[lines]]\nfrom = "3"\nto = "4"\nr_ohm = 0.5\nx_ohm = 1.0\n\n[[inverters]]', 1)
)  # fmt: skip


def test_a_line_outage_that_islands_a_bus_is_refused_or_skipped():
    with pytest.raises(ConfigError) as exc:
        parse_config(RADIAL + DESIGN + '[[design.scenarios]]\nline_out = "3-4"\n', "isl.toml")
    assert exc.value.key == "design.scenarios[0].line_out"
    assert "islands bus(es) 4" in str(exc.value) and "isl.toml" in str(exc.value)
    cfg = parse_config(RADIAL + DESIGN + "[design.scenario_set]\nline_outages = true\n", "gen")
    assert [s.name for s in cfg.design.scenarios] == [
        "line 1-2 out", "line 1-3 out", "line 2-3 out",
    ]  # fmt: skip
    assert cfg.design.scenarios_skipped == (
        "line 3-4 out: it islands bus(es) 4 (the network splits)",
    )


@pytest.mark.parametrize(
    ("extra", "key", "rule"),
    [
        ('[[design.scenarios]]\nline_out = "9-9"\n', "design.scenarios[0].line_out", "one of"),
        ("[[design.scenarios]]\nload_scale = 0.0\n", "design.scenarios[0].load_scale", "> 0"),
        (
            '[[design.scenarios]]\nname = "a"\n[[design.scenarios]]\nname = "a"\n',
            "design.scenarios",
            "unique",
        ),
        (
            "[design.scenario_set]\nload_scale = [1.5, 0.5]\nload_points = 3\n",
            "design.scenario_set.load_scale",
            "lo < hi",
        ),
        ("[design.scenario_set]\nload_pts = 3\n", "design.scenario_set.load_pts", "unknown"),
        (
            '[[design.scenarios]]\ninverter_out = "DG1"\n[[design.scenarios.set_points]]\n'
            'inverter = "DG1"\np_w = 1.0\n',
            "design.scenarios[0].set_points",
            "is out",
        ),
    ],
)
def test_bad_scenario_keys_name_the_key_and_the_rule(extra, key, rule):
    with pytest.raises(ConfigError) as exc:
        parse_config(BASE + DESIGN + extra, "bad.toml")
    assert exc.value.key == key and rule in exc.value.rule


def test_scenarios_refuse_objectives_without_a_worst_case_and_the_lmi_method(tmp_path):
    gen = "[design.scenario_set]\nline_outages = true\n"
    place = DESIGN.replace('"max_damping"', '"place"\ntargets = [[-40.0, 100.0]]')
    with pytest.raises(ConfigError, match="scenarios need objective"):
        parse_config(BASE + place + gen, "p")
    with pytest.raises(ConfigError, match="not available with method 'lmi'"):
        parse_config(BASE + LMI + gen, "l")
    path = tmp_path / "lmi.toml"
    path.write_text(BASE + LMI, encoding="utf-8")
    r = run_cli("design", str(path), "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "'lmi' needs dispatch mode" in r.stderr
