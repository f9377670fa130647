"""The names the config layer validates against (`droopdesign.names`) are exactly what the
registries implement: a name the config accepts always has a backend, and every backend can
be named."""

from __future__ import annotations

from droopdesign import names
from droopdesign.design.base import METHODS
from droopdesign.io import FORMATS
from droopdesign.model.levels import LEVELS
from droopdesign.simulate.base import REGISTRY
from droopdesign.simulate.phasor import PHASOR_MODELS


def test_levels_registry_is_names_levels():
    assert tuple(LEVELS) == names.LEVEL_NAMES
    assert all(LEVELS[n].info is names.LEVELS[n] for n in names.LEVEL_NAMES)


def test_every_level_has_a_phasor_model():
    assert set(PHASOR_MODELS) == set(names.LEVEL_NAMES)


def test_simulators_and_methods_match_their_names():
    assert tuple(REGISTRY) == names.SIMULATION_BACKENDS
    assert set(METHODS) == set(names.DESIGN_METHODS)
    for backend, make in REGISTRY.items():
        sim = make(names.CVODES)
        assert sim.name == backend and set(sim.levels) <= set(names.LEVEL_NAMES)


def test_toml_is_a_registered_format():
    assert ".toml" in FORMATS["toml"].suffixes
