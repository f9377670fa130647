"""Eigenvalues do not depend on names or on the order of buses, lines and inverters."""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path

import numpy as np
import pytest
from netgen import random_network_doc, to_toml
from refmodel import match

from droopdesign.config import parse_config
from droopdesign.pipeline import run_analysis

ROOT = Path(__file__).resolve().parents[1]


def _relabel(doc: dict, rng: np.random.Generator) -> dict:
    doc = copy.deepcopy(doc)
    doc.pop("simulation", None)  # the scenario names inverters; this test is about the network
    bus_map = {b["name"]: f"node-{rng.integers(1e9)}-{k}" for k, b in enumerate(doc["buses"])}
    inv_map = {i["name"]: f"unit{k}x" for k, i in enumerate(doc["inverters"])}
    for b in doc["buses"]:
        b["name"] = bus_map[b["name"]]
    for ln in doc["lines"]:
        ln["from"], ln["to"] = bus_map[ln["to"]], bus_map[ln["from"]]  # also reverse each line
    for inv in doc["inverters"]:
        inv["name"], inv["bus"] = inv_map[inv["name"]], bus_map[inv["bus"]]
    for key in ("buses", "lines", "inverters"):
        doc[key] = [doc[key][k] for k in rng.permutation(len(doc[key]))]
    return doc


def _docs():
    docs = [tomllib.loads((ROOT / "configs" / "paper_case1.toml").read_text())]
    rng = np.random.default_rng(7)
    docs += [random_network_doc(rng, mode, n_inv=4) for mode in ("dispatch", "droop", "droop")]
    return docs


@pytest.mark.parametrize("doc", _docs())
def test_relabel_and_reorder(doc):
    rng = np.random.default_rng(3)
    base = run_analysis(parse_config(to_toml(doc)))
    for _ in range(3):
        other = run_analysis(parse_config(to_toml(_relabel(doc, rng))))
        a, b = match(np.asarray(base.modes.eigenvalues), np.asarray(other.modes.eigenvalues))
        scale = np.max(np.abs(a))
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9 * scale)
        assert other.modes.min_damping == pytest.approx(base.modes.min_damping, rel=1e-9)
