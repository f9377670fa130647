"""The few-modes search where its first line is not enough: many unstable modes (sliced in
|c|: the modes found locked, the next ones sought outside them) and slow modes crowding at
the axis (the probe moves the first line right and shrinks h), against matrices of known
spectrum: every eigenvalue right of the certified line is found, and only A's."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse
import scipy.sparse.linalg

from droopdesign.analysis.fewmodes import (
    DEFAULT_SCALE,
    DEFAULT_WINDOW,
    _first_line,
    rightmost_modes,
)


def _similar(blocks: list[np.ndarray], seed: int) -> scipy.sparse.csr_matrix:
    """block_diag(blocks) under a diagonal scaling and a permutation (its spectrum kept)."""
    rng = np.random.default_rng(seed)
    m = scipy.sparse.block_diag(blocks, format="csr")
    d = scipy.sparse.diags(10 ** rng.uniform(-1.5, 1.5, m.shape[0]))
    p = scipy.sparse.identity(m.shape[0], format="csr")[rng.permutation(m.shape[0])]
    return (p @ d @ m @ scipy.sparse.linalg.inv(d.tocsc()) @ p.T).tocsr()


def _spectrum(re: np.ndarray, im: np.ndarray, seed: int):
    """A sparse real matrix with eigenvalues re ± j·im (im > 0) and re (im = 0)."""
    blocks, lam = [], []
    for a, b in zip(re, im, strict=True):
        if b > 0:
            blocks.append(np.array([[a, b], [-b, a]]))
            lam += [complex(a, b), complex(a, -b)]
        else:
            blocks.append(np.array([[a]]))
            lam.append(complex(a, 0.0))
    return _similar(blocks, seed), np.array(lam)


def _check(fm, a, lam) -> None:
    found = np.asarray(fm.eigenvalues)
    inside = lam[lam.real > fm.certified_re]
    near = np.array([np.min(np.abs(found - z)) / max(1.0, abs(z)) for z in inside])
    assert near.max() < 1e-9  # none right of the line is missed
    back = np.array([np.min(np.abs(lam - z)) / max(1.0, abs(z)) for z in found])
    assert back.max() < 1e-9  # every mode found is one of A's
    dense = a.toarray()
    right, left = np.asarray(fm.right), np.asarray(fm.left)
    scale = np.abs(found).max()
    assert np.abs(dense @ right - right * found).max() / scale < 1e-9 * np.abs(right).max()
    assert (
        np.abs(left.conj().T @ dense - found[:, None] * left.conj().T).max() / scale
        < 1e-9 * np.abs(left).max()
    )


def test_many_unstable_modes_are_sliced_and_all_found():
    rng = np.random.default_rng(11)
    # 40 unstable pairs near ±200j (as a large network at the paper's gains), slow real
    # droop-like modes, and a well-damped bulk
    re = np.concatenate(
        [rng.uniform(0.5, 50.0, 40), -rng.uniform(0.0, 3.0, 30), -rng.uniform(5, 300, 150)]
    )
    im = np.concatenate([rng.uniform(150, 260, 40), np.zeros(30), rng.uniform(0, 400, 150)])
    im[70:130] = 0.0
    a, lam = _spectrum(re, im, seed=3)
    fm = rightmost_modes(a, count=20)
    unstable = lam[lam.real > 0]
    assert unstable.size == 80 > 20  # more than one search's worth
    assert fm.certified_re < 0.0  # every unstable mode is among them
    # sliced: batches of 20 (the first search and at least three more), not one of 80
    assert fm.searches >= 4 and fm.eigenvalues.size >= 4 * 20
    assert fm.eigenvalues.size >= unstable.size
    _check(fm, a, lam)


@pytest.mark.parametrize("count", [5, 6, 7, 20])
def test_a_pair_split_at_a_batch_boundary_is_not_lost(count):
    # 30 unstable pairs and one unstable real mode (block diagonal: the spectrum exact): ARPACK
    # returns exactly `count` eigenvalues and may keep one half of a pair at the boundary;
    # locking its vector locks the partner too, which must then be reported with it
    blocks, lam = [np.array([[3.0]])], [3.0 + 0j]
    for j in range(30):
        re, im = 0.5 + 0.1 * j, 5.0 + 3.0 * j
        blocks.append(np.array([[re, im], [-im, re]]))
        lam += [re + 1j * im, re - 1j * im]
    for j in range(70):
        re, im = -2.0 - 0.3 * j, 4.0 + 2.0 * j
        blocks.append(np.array([[re, im], [-im, re]]))
        lam += [re + 1j * im, re - 1j * im]
    a, lam = scipy.sparse.block_diag(blocks, format="csc"), np.array(lam)
    fm = rightmost_modes(a, count=count)
    found = np.asarray(fm.eigenvalues)
    want = lam[lam.real > fm.certified_re]
    assert fm.certified_re < 0.0 and want.size >= 61
    assert all(np.min(np.abs(found - z)) < 1e-8 * abs(z) for z in want)


def test_modes_crowding_at_the_axis_move_the_first_line_right():
    rng = np.random.default_rng(5)
    # 300 slow real modes within 2 1/s of the axis (the droop modes of a large network at
    # small gains), a structural zero, and lightly damped pairs near ±377j
    re = np.concatenate([[0.0], -np.sort(rng.uniform(0.0, 2.0, 300)), -rng.uniform(4, 40, 60)])
    im = np.concatenate([np.zeros(301), rng.uniform(360, 390, 60)])
    a, lam = _spectrum(re, im, seed=8)
    csc = scipy.sparse.csc_matrix(a)
    alpha, h, probe = _first_line(csc, 40, DEFAULT_WINDOW, DEFAULT_SCALE)
    assert 0.0 < alpha < DEFAULT_WINDOW and 2 * alpha <= h < DEFAULT_SCALE
    assert probe[2] > 0.0  # the probe's disk
    # about PROBE_SHARE of the 40 wanted right of the first line
    assert 20 <= int(np.sum(lam.real > -alpha)) <= 40
    fm = rightmost_modes(a, count=40)
    assert fm.searches == 1  # the first line is certified at once
    _check(fm, a, lam)
