"""Few modes that are right or refuse: every claim of the few-modes path against the dense
eigenvalues of the same A (numpy's LAPACK, an independent second solver), on networks that
hit each path: a certified search (a pandapower Kerber net, a long chain held as its
descriptor pencil), a certificate that holds no mode but the structural one (rejected), a
search out of work (the dense fallback), a fallback above the memory bound (refused by name
and size), and one answer whatever the BLAS thread count."""

from __future__ import annotations

import logging
from dataclasses import replace

import numpy as np
import pytest
import scipy.sparse
import scipy.sparse.linalg
from scalegen import radial_feeder
from threadpoolctl import threadpool_limits

from droopdesign import names
from droopdesign.analysis import fewmodes
from droopdesign.analysis.fewmodes import FewModesError, rightmost_modes
from droopdesign.analysis.levels import FewModesSpec, dense_memory_gib, model_modes
from droopdesign.config import build_config
from droopdesign.config.loader import parse_config
from droopdesign.errors import ConfigError
from droopdesign.io import toml
from droopdesign.model import system_from_config
from droopdesign.model.descriptor import Descriptor
from droopdesign.model.levels import build_level

EPS = np.finfo(float).eps


def _tolerances(fm, norm: float, m: int) -> np.ndarray:
    """Per found eigenvalue, the distance to A's own it may have: (its backward error bound
    and the dense solver's, m·ε) × ‖A‖₁ × its condition number ‖w‖‖v‖/|wᴴv| (first-order
    perturbation of a simple eigenvalue), ten times over."""
    v, w = np.asarray(fm.right), np.asarray(fm.left)
    kappa = np.linalg.norm(v, axis=0) * np.linalg.norm(w, axis=0)
    kappa /= np.abs(np.einsum("ik,ik->k", w.conj(), v))
    return 10.0 * (fm.residual_bound + m * EPS) * norm * kappa


def _check_against_dense(fm, dense: np.ndarray, lam: np.ndarray | None = None) -> np.ndarray:
    """Every dense eigenvalue right of the certified line is found, and every mode found is
    one of A's, within `_tolerances`; returns the dense eigenvalues (`lam`: A's known
    spectrum instead)."""
    lam = np.linalg.eigvals(dense) if lam is None else lam
    found = np.asarray(fm.eigenvalues)
    tol = _tolerances(fm, float(np.abs(dense).sum(axis=0).max()), dense.shape[0])
    back = np.array([np.min(np.abs(lam - z)) for z in found])
    assert np.all(back <= tol)
    inside = lam[lam.real > fm.certified_re]
    for z in inside:  # the nearest found mode within its own tolerance
        j = int(np.argmin(np.abs(found - z)))
        assert abs(found[j] - z) <= tol[j]
    return lam


def _kerber_config(tmp_path):
    """pandapower's Kerber Vorstadtnetz Kabel 1 through droopdesign's importer, its external
    grid as the one grid-forming inverter (issue 24: 1061 states then; the few-modes path
    reported a decay rate of 479 665 1/s against the dense 31.3)."""
    pp = pytest.importorskip("pandapower")
    pn = pytest.importorskip("pandapower.networks")
    from droopdesign.io.netimport import ImportOptions, import_network, render

    path = tmp_path / "kerber_v1.json"
    pp.to_json(pn.create_kerber_vorstadtnetz_kabel_1(), str(path))
    result = import_network(str(path), ImportOptions(ext_grid="inverter"))
    return build_config(toml.loads(render(result, "test")), "kerber_v1")


@pytest.mark.slow
def test_a_stiff_cable_net_keeps_its_droop_modes_right_of_the_certificate(tmp_path):
    with threadpool_limits(1, user_api="blas"):  # ARPACK's many small steps: one thread
        _stiff_cable_net(tmp_path)


def _stiff_cable_net(tmp_path) -> None:
    config = _kerber_config(tmp_path)
    config = replace(config, model=replace(config.model, dense_max_states=10))
    system = system_from_config(config)
    model = build_level(names.DYNAMIC_NETWORK, config, system, sparse=True)
    a = model.state_matrix()
    assert a.shape[0] > 1000  # fast cable modes at |λ| ≈ 1.2e7 1/s beside droop modes at −31
    # the search given the time to finish (its crowd at |c| ≈ 1 takes about 16 times the
    # dense decomposition's: the level itself falls back to that, below): its certificate
    # holds the droop modes
    fm = rightmost_modes(a, 60, structural=model.structural_vector(), work=40.0)
    dense = a.toarray()
    lam = _check_against_dense(fm, dense)
    # the margin the record reports is the dense one: the least-damped non-structural mode
    # is right of the certified line and found
    order = np.argsort(-lam.real)
    rightmost = lam[order[1]]  # order[0]: the structural λ = 0
    assert abs(lam[order[0]]) < 1e-6 and rightmost.real > fm.certified_re
    # the level's modes: the search within the dense decomposition's time, or that
    # decomposition (this crowded search takes longer): either way the dense margin, within
    # the search's own bound on that mode (`_tolerances`; the dense path's is far below it)
    tol = _tolerances(fm, float(np.abs(dense).sum(axis=0).max()), dense.shape[0])
    bound = tol[int(np.argmin(np.abs(np.asarray(fm.eigenvalues) - rightmost)))]
    modes = model_modes(model, a, FewModesSpec(10, 60), names.DYNAMIC_NETWORK)
    assert modes.decay_rate == pytest.approx(-rightmost.real, abs=bound)
    _, decay = modes.margins()
    assert decay == pytest.approx(-rightmost.real, abs=bound)


def _similar(blocks: list[np.ndarray], seed: int) -> scipy.sparse.csr_matrix:
    """block_diag(blocks) under a diagonal scaling and a permutation (its spectrum kept)."""
    rng = np.random.default_rng(seed)
    m = scipy.sparse.block_diag(blocks, format="csr")
    d = scipy.sparse.diags(10 ** rng.uniform(-1.0, 1.0, m.shape[0]))
    p = scipy.sparse.identity(m.shape[0], format="csr")[rng.permutation(m.shape[0])]
    return (p @ d @ m @ scipy.sparse.linalg.inv(d.tocsc()) @ p.T).tocsr()


def test_a_certificate_holding_only_the_structural_mode_is_not_a_result():
    """A stiff spectrum as the Kerber net's: slow modes at −31 1/s and 400 fast, lightly
    damped pairs at |λ| ≈ 1.2e7 1/s, whose |c| ≈ 1 − 1e-5 fill a search at the default line
    −1 1/s (certified there, truly: no mode right of it but λ = 0). That certificate holds
    no mode whose margin it could report: the result must hold the slow modes, or raise."""
    rng = np.random.default_rng(4)
    blocks = [np.array([[0.0]]), np.array([[-31.32]]), np.array([[-31.50]])]
    blocks += [np.array([[-16199.0]])]
    for re, im in zip(-rng.uniform(4e5, 9e5, 400), rng.uniform(1.1e7, 1.3e7, 400), strict=True):
        blocks.append(np.array([[re, im], [-im, re]]))
    a = _similar(blocks, 9)
    lam = np.concatenate([np.linalg.eigvals(b) for b in blocks])  # the known spectrum
    try:
        with threadpool_limits(1, user_api="blas"):
            fm = rightmost_modes(a, count=20)
    except FewModesError:
        return  # refused: the caller's dense fallback decides
    found = np.asarray(fm.eigenvalues)
    slow = found[(np.abs(found) > 1e-6) & (found.real > fm.certified_re)]
    assert slow.size and np.max(slow.real) == pytest.approx(-31.32, rel=1e-9)
    _check_against_dense(fm, a.toarray(), lam)


def test_a_search_out_of_work_falls_back_to_the_dense_modes(monkeypatch, caplog):
    """ARPACK stopped by the work budget (its own ArpackNoConvergence) is never an error:
    the level's modes are then every mode, densely, and equal numpy's eigenvalues."""
    config = parse_config(radial_feeder(30, seed=2))
    system = system_from_config(config)
    model = build_level(names.DYNAMIC_NETWORK, config, system)
    a = model.state_matrix()
    monkeypatch.setattr(fewmodes, "MIN_SEARCH_NS", 0.0)  # a budget of one restart or so
    with pytest.raises(FewModesError, match="not converged"):
        rightmost_modes(a, 8, structural=model.structural_vector(), work=1e-9)
    monkeypatch.setattr(fewmodes, "DENSE_NS", 1e-9)  # the level's search: the same budget
    with caplog.at_level(logging.WARNING, logger="droopdesign.progress"):
        modes = model_modes(model, a, FewModesSpec(10, 8), names.DYNAMIC_NETWORK)
    assert modes.complete and "dense path" in caplog.text
    lam = np.sort_complex(np.linalg.eigvals(a))
    got = np.sort_complex(np.asarray(modes.eigenvalues))
    assert np.max(np.abs(got - lam)) <= 1e3 * a.shape[0] * EPS * np.abs(a).sum(axis=0).max()


def test_a_dense_fallback_above_the_memory_bound_is_refused(monkeypatch):
    config = parse_config(radial_feeder(30, seed=2))
    system = system_from_config(config)
    model = build_level(names.DYNAMIC_NETWORK, config, system)
    a = model.state_matrix()
    monkeypatch.setattr(fewmodes, "MIN_SEARCH_NS", 0.0)
    monkeypatch.setattr(fewmodes, "DENSE_NS", 1e-9)
    limit = 0.5 * dense_memory_gib(a.shape[0])
    with pytest.raises(ConfigError) as err:
        model_modes(model, a, FewModesSpec(10, 8, limit), names.DYNAMIC_NETWORK)
    text = str(err.value)
    assert err.value.key == "model.dense_memory_gib" and "\n" not in text
    assert f"{a.shape[0]} states" in text and names.DYNAMIC_NETWORK in text
    assert f"{dense_memory_gib(a.shape[0]):.3g} GiB" in text


def _crowded_unstable() -> tuple[scipy.sparse.csr_matrix, np.ndarray]:
    """The matrix of tests/test_scale_sparse.py's crowded test (issue 21: residual 1.9e-8 at
    one BLAS thread, not at two): 60 unstable eigenvalues near the axis among 1200."""
    rng = np.random.default_rng(7)
    re = np.concatenate([rng.uniform(0.1, 50.0, 30), -rng.uniform(0.5, 300.0, 570)])
    im = rng.uniform(100.0, 300.0, re.size)
    blocks = [np.array([[x, y], [-y, x]]) for x, y in zip(re, im, strict=True)]
    lam = np.concatenate([re + 1j * im, re - 1j * im])
    return _similar(blocks, 7), lam


def test_the_search_gives_one_answer_at_one_and_two_blas_threads():
    a, lam = _crowded_unstable()
    runs = []
    for threads in (1, 1, 2):
        with threadpool_limits(threads, user_api="blas"):
            runs.append(rightmost_modes(a, count=20, window=50.0))
    one, again, two = runs
    for fm in runs:
        assert fm.residual <= fm.residual_bound
        assert fm.certified_re < 0.0 and np.sum(lam.real > fm.certified_re) >= 60
        _check_against_dense(fm, a.toarray(), lam)  # against the known spectrum
    # one thread twice: the same bits (fixed start vectors)
    np.testing.assert_array_equal(np.asarray(one.eigenvalues), np.asarray(again.eigenvalues))
    assert one.certified_re == again.certified_re
    # two threads: the same modes, to the eigenvalues' tolerances
    tol = _tolerances(one, float(scipy.sparse.linalg.norm(a, 1)), a.shape[0])
    for z, t in zip(np.asarray(one.eigenvalues), tol, strict=True):
        assert np.min(np.abs(np.asarray(two.eigenvalues) - z)) <= t


def _chain(buses: int) -> str:
    """Issue 23's chain: `buses` buses in a line, a load at every other one, three inverters
    (both ends and the middle), at the dynamic_network level in droop mode."""
    out = [
        '[system]\nname = "chain"\nfrequency_hz = 60.0\nvoltage_v = 480.0',
        "[droop]\nkp = 0.0005\nkv = 0.0005\nwf = 75.4",
        '[operating_point]\nmode = "droop"',
        '[model]\nfidelity = "dynamic_network"\ndense_max_states = 10',
    ]
    for k in range(buses):
        load = "\nload = { p_w = 200.0, q_var = 50.0 }" if k % 2 else ""
        out.append(f'[[buses]]\nname = "b{k}"{load}')
    for k in range(1, buses):
        out.append(f'[[lines]]\nfrom = "b{k - 1}"\nto = "b{k}"\nr_ohm = 0.002\nx_ohm = 0.004')
    for j, b in enumerate((0, buses // 2, buses - 1)):
        out.append(f'[[inverters]]\nname = "G{j}"\nbus = "b{b}"\np_w = 0.0\nq_var = 0.0')
    return "\n\n".join(out) + "\n"


def test_a_long_chain_is_searched_on_its_sparse_descriptor_pencil():
    """1000 buses, 3 inverters: the exact elimination of the 997 load-only buses makes A a
    quarter full (every bus voltage depends on every current of the chain); held as its
    descriptor pencil, the shifted solves keep the chain's sparsity, and the modes equal
    the dense build's eigenvalues (the elimination done densely, the other route)."""
    config = parse_config(_chain(1000))
    system = system_from_config(config)
    model = build_level(names.DYNAMIC_NETWORK, config, system, sparse=True)
    a = model.state_matrix()
    assert isinstance(a, Descriptor)
    lu = scipy.sparse.linalg.splu(a.pencil(0.5))
    assert lu.L.nnz + lu.U.nnz <= 20 * (a.shape[0] + a.algebraic)  # no fill-in
    dense_model = build_level(names.DYNAMIC_NETWORK, config, system)
    dense = np.asarray(dense_model.state_matrix())
    assert np.count_nonzero(dense) > 0.2 * dense.size  # the reduced A itself fills in
    assert np.max(np.abs(a.toarray() - dense)) <= 1e-12 * np.max(np.abs(dense))
    fm = rightmost_modes(a, 20, structural=model.structural_vector())
    _check_against_dense(fm, dense)
    modes = model_modes(model, a, FewModesSpec(10, 20), names.DYNAMIC_NETWORK)
    assert not modes.complete
    lam = np.linalg.eigvals(dense)
    lam = lam[np.abs(lam) > 1e-6]  # the structural λ = 0 left out
    assert modes.decay_rate == pytest.approx(-np.max(lam.real), rel=1e-8)


def test_dense_memory_gib_is_read_and_bounded():
    base = radial_feeder(3, seed=1)
    assert parse_config(base).model.dense_memory_gib == 4.0
    assert parse_config(base + "\n[model]\ndense_memory_gib = 0.5\n").model.dense_memory_gib == 0.5
    for bad in ("0", "-1", "2000", '"big"'):
        with pytest.raises(ConfigError, match="dense_memory_gib"):
            parse_config(base + f"\n[model]\ndense_memory_gib = {bad}\n")


def test_droop_mode_sensitivities_above_the_memory_bound_are_left_out(caplog):
    """Their dense network operators (about 800 bytes per entry of A) are not allocated
    above ``[model] dense_memory_gib``: the analysis keeps its modes, warns and records no
    sensitivities; within the bound they are computed."""
    from droopdesign.analysis.levels import SENSITIVITY_BYTES_PER_ENTRY, level_analysis

    text = radial_feeder(8, seed=3).replace('mode = "dispatch"', 'mode = "droop"')
    config = parse_config(text)
    system = system_from_config(config)
    m = build_level(names.DYNAMIC_NETWORK, config, system).x0.size
    need = SENSITIVITY_BYTES_PER_ENTRY * m**2 / 2**30
    within = level_analysis(config, system, names.DYNAMIC_NETWORK)
    assert within.sensitivities is not None
    low = replace(config, model=replace(config.model, dense_memory_gib=0.5 * need))
    with caplog.at_level(logging.WARNING, logger="droopdesign.progress"):
        out = level_analysis(low, system, names.DYNAMIC_NETWORK)
    assert out.sensitivities is None and "not computed" in caplog.text
    np.testing.assert_array_equal(out.modes.eigenvalues, within.modes.eigenvalues)


def test_the_determinant_sign_counts_the_real_modes_right_of_the_line():
    """The independent count of the certificate: sign det(A − xI) from one sparse LU (of A,
    or of the descriptor pencil over G_y) against numpy's slogdet of the dense A, and the
    check that fails a set of modes missing one real mode right of the line."""
    config = parse_config(radial_feeder(12, seed=5))  # m odd and even: both parities
    _determinant_sign_count(config)
    _determinant_sign_count(parse_config(radial_feeder(11, seed=5)))


def _determinant_sign_count(config) -> None:
    from droopdesign.analysis.fewmodes import _operator, _parity_check

    system = system_from_config(config)
    low = replace(config, model=replace(config.model, dense_max_states=10))
    a = build_level(names.DYNAMIC_NETWORK, low, system, sparse=True).state_matrix()
    assert isinstance(a, Descriptor)
    dense = a.toarray()
    lam = np.linalg.eigvals(dense)
    for x in (-0.37, -3.3, -41.0, 0.2):
        ref = np.linalg.slogdet(dense - x * np.eye(dense.shape[0]))[0]
        assert a.det_sign(x) == ref
        _parity_check(_operator(a), lam, x)  # every mode: the parities agree
        _parity_check(_operator(scipy.sparse.csr_matrix(dense)), lam, x)  # A's own LU
    reals = np.sort(lam.real[np.abs(lam.imag) < 1e-9])[::-1]
    x = 0.5 * (reals[2] + reals[3])  # three real modes right of it
    real = np.flatnonzero((np.abs(lam.imag) < 1e-9) & (lam.real > x))
    assert real.size == 3
    with pytest.raises(FewModesError, match="real mode was missed"):
        _parity_check(_operator(a), np.delete(lam, real[-1]), x)
    # a complex pair missed cannot be seen by the parity (stated)
    pair = np.flatnonzero((lam.imag > 1e-6) & (lam.real > x))
    if pair.size:
        k = int(pair[0])
        mate = int(np.argmin(np.abs(lam - np.conj(lam[k]))))
        _parity_check(_operator(a), np.delete(lam, [k, mate]), x)
