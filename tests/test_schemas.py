"""The JSON Schemas of droopdesign/schemas: valid draft 2020-12 schemas, held to the reader
(the config's tables and levels) and strict enough to catch a renamed field; the suite's own
records are validated after every test (conftest.py)."""

from __future__ import annotations

import copy
import json
import tomllib

import pytest
from conftest import CONFIGS
from jsonschema import Draft202012Validator

import droopdesign as dd
from droopdesign import names
from droopdesign.config.loader import TOP_LEVEL
from droopdesign.schemas import RECORDS, SCHEMAS, check_folder, check_record, schema


@pytest.mark.parametrize("name", SCHEMAS)
def test_every_schema_is_a_draft_2020_12_schema(name):
    Draft202012Validator.check_schema(schema(name))
    if name != "config":
        assert "droopdesign_version" in schema(name)["required"]


def test_the_config_schema_holds_the_reader_s_tables_and_levels():
    s = schema("config")
    assert set(s["properties"]) == set(TOP_LEVEL)
    assert s["properties"]["model"]["properties"]["fidelity"]["enum"] == list(names.LEVEL_NAMES)
    for path in sorted(CONFIGS.glob("*.toml")):
        doc = tomllib.loads(path.read_text())
        assert check_record(doc, "config") == [], path.name
    doc = tomllib.loads((CONFIGS / "paper_case1.toml").read_text())
    doc["systems"] = doc.pop("system")
    assert check_record(doc, "config")


@pytest.fixture(scope="module")
def records(tmp_path_factory):
    """analysis.json, verdict.json, run.json written now, through the API's writers."""
    out = tmp_path_factory.mktemp("records")
    case = dd.load(CONFIGS / "paper_case1.toml")
    dd.analyze(case).save(out / "an")
    dd.simulate(case, backend="phasor", t_end_s=0.6).save(out / "sim")
    return out


def test_records_written_validate_and_a_renamed_field_does_not(records):
    assert check_folder(records) == {}
    found = {p.name for p in records.rglob("*.json") if p.name in RECORDS}
    assert found == {"analysis.json", "verdict.json", "run.json"}
    data = json.loads((records / "an" / "analysis.json").read_text())
    for path, new in ((("margins",), "margin"), (("operating_point", "mode"), "modes")):
        bad = copy.deepcopy(data)
        where = bad
        for key in path[:-1]:
            where = where[key]
        where[new] = where.pop(path[-1])
        assert check_record(bad, "analysis"), path
    del data["droopdesign_version"]
    assert check_record(data, "analysis")
    verdict = json.loads((records / "sim" / "verdict.json").read_text())
    verdict["verdicts"] = verdict.pop("verdict")
    (records / "sim" / "verdict.json").write_text(json.dumps(verdict))
    assert list(check_folder(records)) == [str(records / "sim" / "verdict.json")]
