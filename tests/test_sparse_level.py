"""The sparse build of the quasi-static and dynamic_network levels (above ``[model]
dense_max_states``) against the dense build of the same config: A's gain parts, A, the linear
network operators and the right-hand side agree to rounding; at or below the threshold the
analysis builds the dense model itself."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse
from scalegen import radial_feeder

from droopdesign import names
from droopdesign.analysis.levels import level_analysis, level_sensitivities
from droopdesign.config.loader import load_config, parse_config
from droopdesign.errors import InputError
from droopdesign.model import operating_point, system_from_config
from droopdesign.model.descriptor import Descriptor
from droopdesign.model.levels import build_level

CONFIGS = sorted((Path(__file__).resolve().parents[1] / "configs").glob("*.toml"))
LEVELS = (names.PAPER_LEVEL, names.DEFAULT_DYNAMIC_LEVEL)


def _low_threshold(config, states: int = 1):
    """`config` with ``[model] dense_max_states`` lowered (below the reader's bound of 10:
    every level of the 3-inverter cases is then built sparse too)."""
    return replace(config, model=replace(config.model, dense_max_states=states))


def _both(config, level):
    """(sparse build, dense build) of `level` for `config` with the threshold lowered."""
    config = _low_threshold(config)
    system = system_from_config(config)
    op = operating_point(system)
    return (
        build_level(level, config, system, op, sparse=True),
        build_level(level, config, system, op),
    )


def _rel(x, y) -> float:
    dense = x.toarray() if hasattr(x, "toarray") else np.asarray(x)
    y = np.asarray(y)
    return float(np.max(np.abs(dense - y), initial=0.0)) / max(float(np.max(np.abs(y))), 1e-300)


def _reduced(mat, constraint):
    """mat over (z, y) (or the states and the algebraic unknowns) with y solved out of the
    constraint G·(z, y) = 0: the operator of the exact elimination, dense."""
    if constraint is None:
        return mat
    q = constraint.shape[0]
    g = constraint.toarray()
    y = -np.linalg.solve(g[:, -q:], g[:, :-q])
    mat = mat.toarray() if scipy.sparse.issparse(mat) else np.asarray(mat)
    return mat[:, :-q] + mat[:, -q:] @ y


def _check_equal(sparse_model, dense_model) -> None:
    """The sparse build's parts (its descriptor's with the algebraic unknowns solved out by a
    dense solve, an independent second route) and A equal the dense build's."""
    assert all(scipy.sparse.issparse(p) for p in sparse_model.parts)
    for p in sparse_model.parts:  # read-only like the dense parts
        assert not any(x.flags.writeable for x in (p.data, p.indices, p.indptr))
    assert not any(p.flags.writeable for p in dense_model.parts)
    cons = getattr(sparse_model, "constraint", None)
    for p_s, p_d in zip(sparse_model.parts, dense_model.parts, strict=True):
        assert _reduced(p_s, cons).shape == p_d.shape
        assert _rel(_reduced(p_s, cons), p_d) <= 1e-12
    a_s, a_d = sparse_model.state_matrix(), dense_model.state_matrix()
    assert scipy.sparse.issparse(a_s) or isinstance(a_s, Descriptor)
    assert _rel(a_s, a_d) <= 1e-12
    np.testing.assert_array_equal(sparse_model.x0, dense_model.x0)
    assert sparse_model.state_names == dense_model.state_names


@pytest.mark.parametrize("n_inv", [5, 30])
@pytest.mark.parametrize("level", LEVELS)
def test_sparse_build_equals_the_dense_build_on_feeders(n_inv, level):
    sparse_model, dense_model = _both(parse_config(radial_feeder(n_inv, seed=n_inv)), level)
    _check_equal(sparse_model, dense_model)
    # A at other gains: the parts combine alike
    g = dense_model.system.gains
    other = replace(g, kp=g.kp * 1.7, wf=g.wf * 0.6)
    assert _rel(sparse_model.state_matrix(other), dense_model.state_matrix(other)) <= 1e-12


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.stem)
def test_sparse_build_equals_the_dense_build_on_the_shipped_configs(path):
    """Coupling impedances (the PCC measured), pi-section capacitance nodes, resistive loads
    and the exact elimination of the algebraic buses, as the shipped configs have them (their
    grid-following units as droop inverters, their outer law the droop: the sparse build is
    the hand levels')."""
    config = load_config(path)
    config = replace(
        config,
        droop_law=names.DROOP_LAW,
        inverters=tuple(replace(i, outer=None) for i in config.inverters),
    )
    for level in LEVELS:
        try:
            sparse_model, dense_model = _both(config, level)
        except InputError:  # a network the level does not model (both builds refuse it)
            continue
        _check_equal(sparse_model, dense_model)
        if level == names.DEFAULT_DYNAMIC_LEVEL:
            _check_linear(sparse_model.linear, dense_model.linear)
            x = np.asarray(dense_model.x0) * (1 + 1e-3 * np.cos(np.arange(dense_model.x0.size)))
            f_s, f_d = sparse_model.rhs(x), dense_model.rhs(x)
            np.testing.assert_allclose(f_s, f_d, rtol=0, atol=1e-9 * np.max(np.abs(f_d)))


def _check_linear(sparse_lin, dense_lin) -> None:
    """The network operators of the two builds agree (the descriptor's reduced)."""
    for key in ("f", "h", "m", "bus", "branch"):
        got = _reduced(getattr(sparse_lin, key), sparse_lin.constraint)
        assert _rel(got, getattr(dense_lin, key)) <= 1e-12


def test_sparse_a_annihilates_the_structural_vector():
    sparse_model, _ = _both(parse_config(radial_feeder(20, seed=4)), names.DEFAULT_DYNAMIC_LEVEL)
    a = sparse_model.state_matrix()
    v = sparse_model.structural_vector()
    assert np.max(np.abs(a @ v)) <= 1e-9 * np.abs(a.toarray()).sum(axis=0).max() * np.max(np.abs(v))


def test_the_analysis_builds_dense_at_or_below_the_threshold_and_sparse_above():
    config = parse_config(radial_feeder(12, seed=2))
    system = system_from_config(config)
    op = operating_point(system)
    dyn = level_analysis(config, system, names.DEFAULT_DYNAMIC_LEVEL, op)
    assert isinstance(dyn.a, np.ndarray) and isinstance(dyn.model.parts[0], np.ndarray)
    low = _low_threshold(config, 10)
    few = level_analysis(low, system, names.DEFAULT_DYNAMIC_LEVEL, op)
    assert isinstance(few.a, Descriptor) and not few.modes.complete
    assert not few.a.top.data.flags.writeable and not few.a.constraint.data.flags.writeable
    assert _rel(few.a, dyn.a) <= 1e-12
    # the affine sensitivities from the sparse parts are the dense parts' (same modes)
    lam_d = np.asarray(dyn.modes.eigenvalues)
    for j, z in enumerate(np.asarray(few.modes.eigenvalues)):
        if few.modes.structural[j]:
            continue
        k = int(np.argmin(np.abs(lam_d - z)))
        np.testing.assert_allclose(few.sensitivities[j], dyn.sensitivities[k], rtol=1e-6, atol=1e-9)


def _resistive_feeder(n_inv: int, seed: int, model: str = "") -> str:
    """A radial feeder whose load-only buses draw no reactive power (resistive loads) and
    whose last lines are resistive (x = 0): algebraic buses with resistive branches, the
    elimination's conductance Laplacian and clusters with an exit."""
    text = radial_feeder(n_inv, seed=seed, model=model)
    head, *blocks = text.split("\n\n")
    nb = n_inv + n_inv // 3
    out = []
    for block in blocks:
        if block.startswith("[[buses]]") and int(block.split('"b')[1].split('"')[0]) >= n_inv:
            block = block.split("q_var = ")[0] + "q_var = 0.0 }"
        if block.startswith("[[lines]]") and f'to = "b{nb - 1}"' in block:
            block = block.split("x_ohm = ")[0] + "x_ohm = 0.0"
        out.append(block)
    return "\n\n".join([head, *out])


@pytest.mark.parametrize("model", ["", "node_capacitance_f = 1e-6"])
def test_sparse_build_with_resistive_branches_and_capacitor_nodes(model):
    config = parse_config(_resistive_feeder(12, seed=5, model=model))
    sparse_model, dense_model = _both(config, names.DEFAULT_DYNAMIC_LEVEL)
    net = dense_model.network
    assert any(br.l_h <= 0 for br in net.branches)
    assert (net.node_bus.size > 0) == bool(model)
    _check_equal(sparse_model, dense_model)
    _check_linear(sparse_model.linear, dense_model.linear)


def test_quasi_static_sensitivities_from_the_sparse_parts_equal_the_dense_ones():
    """The quasi-static level's ∂λ/∂gains from its sparse parts (`affine_sensitivities`, the
    products w_kᴴ·∂A/∂g·v_k on CSR parts) against the dense level's own formulation
    (`eigen_sensitivities`), at the same modes."""
    config = parse_config(radial_feeder(12, seed=3))
    system = system_from_config(config)
    op = operating_point(system)
    dense = level_analysis(config, system, names.PAPER_LEVEL, op)
    assert isinstance(dense.model.parts[1], np.ndarray) and dense.modes.complete
    low = _low_threshold(config, 10)
    sparse_model = build_level(names.PAPER_LEVEL, low, system, op, sparse=True)
    assert scipy.sparse.issparse(sparse_model.parts[1])
    sens = level_sensitivities(sparse_model, system, dense.modes)
    ref = np.asarray(dense.sensitivities)
    assert sens.shape == ref.shape
    assert np.max(np.abs(sens - ref)) <= 1e-12 * np.max(np.abs(ref))
