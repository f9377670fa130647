"""docs/records.md is what docs/gen_records.py makes of droopdesign/schemas/, and the strict
parts of the schemas (verdict.json's ``response_metrics``, design.json's ``before_after``) are
exactly what the writers write: records built by the real writers validate, and a renamed,
missing or extra field is refused."""

from __future__ import annotations

import copy
import importlib.util
import json
from pathlib import Path

import pytest
from conftest import CONFIGS
from jsonschema import Draft202012Validator

import droopdesign as dd
from droopdesign.pipeline.design import sharing_figures
from droopdesign.pipeline.response import before_after
from droopdesign.schemas import check_record, schema

ROOT = Path(__file__).resolve().parents[1]


def _generator():  # noqa: ANN202 - the script as a module
    spec = importlib.util.spec_from_file_location("gen_records", ROOT / "docs" / "gen_records.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_records_doc_is_generated_from_the_schemas():
    text = (ROOT / "docs" / "records.md").read_text(encoding="utf-8")
    assert text == _generator().render(), "run python3 docs/gen_records.py"
    for name in ("verdict.json", "design.json", "summary.json", "report.json"):
        assert f"\n## {name}\n" in text
    for field in schema("verdict")["properties"]:  # every top-level field has its row
        assert f"| `{field}` |" in text


def test_shared_definitions_are_one_definition():
    v, d = schema("verdict")["$defs"], schema("design")["$defs"]
    assert v["outputs"] == d["outputs"]
    summary = {
        k: s
        for k, s in schema("verdict")["properties"]["response_metrics"]["properties"].items()
        if k not in ("outputs", "definitions")
    }
    assert summary == d["summary"]["properties"]


@pytest.fixture(scope="module")
def runs():
    """Two phasor runs of case I's scenario: the paper's gains and other corners."""
    case = dd.load(CONFIGS / "paper_case1.toml")
    before = dd.simulate(case, backend="phasor", t_end_s=0.7)
    text = (CONFIGS / "paper_case1.toml").read_text().replace("\nwf = 75.4 ", "\nwf = 120.0", 1)
    after = dd.simulate(dd.load(text), backend="phasor", t_end_s=0.7)
    return before, after


def _mutations(record: dict) -> list[tuple[str, dict]]:
    out = []
    bad = copy.deepcopy(record)
    bad["p_settle_s"] = bad.pop("p_settling_s")
    out.append(("renamed", bad))
    bad = copy.deepcopy(record)
    del bad["definitions"]["f_band_hz"]
    out.append(("missing", bad))
    bad = copy.deepcopy(record)
    next(iter(bad["outputs"].values()))["settling_s"] = 0.1
    out.append(("extra", bad))
    return out


def test_response_metrics_are_exactly_what_the_writer_writes(runs, tmp_path):
    before, _ = runs
    before.save(tmp_path / "sim")
    verdict = json.loads((tmp_path / "sim" / "verdict.json").read_text())
    metrics = verdict["response_metrics"]
    assert check_record(verdict, "verdict") == []
    assert metrics["p_settling_output"].endswith(".p_w") and metrics["outputs"]
    for what, bad in _mutations(metrics):
        assert check_record({**verdict, "response_metrics": bad}, "verdict"), what


def test_before_after_is_exactly_what_the_writer_writes(runs):
    before, after = runs
    share_b = sharing_figures(before.raw.config, 0.1)
    share_a = sharing_figures(after.raw.config, 0.1)
    record = before_after(
        ("phasor",), (before.raw.verdict,), (after.raw.verdict,), share_b, share_a
    )
    record = json.loads(json.dumps(record, allow_nan=False))
    d = schema("design")
    validator = Draft202012Validator({"$defs": d["$defs"], **d["properties"]["before_after"]})
    assert list(validator.iter_errors(record)) == []
    assert set(record["steady_state"]) == {
        "frequency_deviation_hz",
        "voltage_deviation_v",
        "p_sharing_error",
        "q_sharing_error",
    }
    trade = record["runs"]["phasor"]["trade"]
    assert trade["p_settling_s"]["before"] == record["runs"]["phasor"]["before"]["p_settling_s"]
    bad = copy.deepcopy(record)
    bad["runs"]["phasor"]["trade"]["p_settling_s"]["improved"] = True
    assert list(validator.iter_errors(bad))
    bad = copy.deepcopy(record)
    bad["runs"]["phasor"]["after"]["f_nadir"] = bad["runs"]["phasor"]["after"].pop("f_nadir_hz")
    assert list(validator.iter_errors(bad))
    bad = copy.deepcopy(record)
    bad["steady_state"]["p_share_error"] = bad["steady_state"].pop("p_sharing_error")
    assert list(validator.iter_errors(bad))
