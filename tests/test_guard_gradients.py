"""The guard band's analytic gradient against central differences of an independent share.

The reference share of a mode is computed here from scipy's eigen-decomposition with its own
left vectors (normalized by wᴴv, not by inverting V) and the polar transform, on random
dispatch networks (tests/netgen.py); modes are matched by nearest eigenvalue across the steps.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import scipy.linalg
from netgen import random_network_doc, to_toml, without_capacitance

from droopdesign.analysis.sensitivity import (
    affine_row_blocks,
    eigenvector_derivatives,
    modal_gain_products,
)
from droopdesign.config.loader import parse_config
from droopdesign.design.guard import coefficient_jacobian, share_gradient
from droopdesign.design.problem import design_problem

DESIGN = (
    "\n[design]\nkp = [0.0002, 0.001]\nkv = [0.0002, 0.001]\nwf = [20.0, 300.0]\n"
    'per_inverter = ["kp", "kv", "wf"]\nfidelity = "{level}"\n'
)


def _problem(seed: int, n_inv: int, level: str = "quasi_static"):
    rng = np.random.default_rng(seed)
    doc = random_network_doc(rng, "dispatch", n_inv)
    if level != "quasi_static":
        doc = without_capacitance(doc)
    problem = design_problem(parse_config(to_toml(doc) + DESIGN.format(level=level), "rand"))
    return problem, rng.uniform(0.15, 0.85, problem.d)


def _reference_shares(problem, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(λ, share) at z by scipy's left/right eigenvectors (a second formulation)."""
    a = problem.state_matrices(z[None])[0]
    lam, wl, vr = scipy.linalg.eig(a, left=True, right=True)
    wl = wl / np.einsum("ik,ik->k", wl.conj(), vr).conj()[None, :]  # wᴴv = 1
    t = np.asarray(problem.transform)
    vp = t @ vr
    wp = np.linalg.solve(t.T, wl.conj())  # columns: (wᴴ T⁻¹)ᵀ
    part = np.abs(wp * vp)
    share = part[np.asarray(problem.droop_states)].sum(axis=0) / part.sum(axis=0)
    return lam, share


def _central(problem, z: np.ndarray, lam: np.ndarray, modes, h: float = 1e-6) -> np.ndarray:
    """Central differences of the reference shares of `modes` (len, d)."""
    out = np.zeros((len(modes), z.size))
    for j in range(z.size):
        vals = []
        for sign in (1.0, -1.0):
            zh = z.copy()
            zh[j] += sign * h
            lam_h, share_h = _reference_shares(problem, zh)
            vals.append([share_h[np.argmin(np.abs(lam_h - lam[k]))] for k in modes])
        out[:, j] = (np.array(vals[0]) - np.array(vals[1])) / (2 * h)
    return out


def _separated(lam: np.ndarray, structural: np.ndarray) -> np.ndarray:
    """Modes whose eigenvalue is well apart from every other (derivatives exist, and the
    matching across a step of 1e-6 is unambiguous)."""
    gap = np.abs(lam[:, None] - lam[None, :]) + np.diag(np.full(lam.size, np.inf))
    return np.flatnonzero((gap.min(axis=1) > 1e-3 * np.maximum(1.0, np.abs(lam))) & ~structural)


def _analytic(problem, z: np.ndarray):
    lam, v, w, _, structural, _ = (
        x[0] for x in problem._decompose(problem.state_matrices(z[None]))
    )
    g = problem.variables.gains(z[None])[:, 0]
    dcoef = coefficient_jacobian(*g, problem.system.basis_scale, problem.variables.gain_jacobian(z))
    blocks = affine_row_blocks(problem.evaluator.affine.basis, problem.system.n)

    def grad(k: int) -> np.ndarray:
        return share_gradient(
            lam,
            v,
            w,
            k,
            transform=np.asarray(problem.transform),
            droop_states=np.asarray(problem.droop_states),
            blocks=blocks,
            dcoef=dcoef,
        )

    return lam, structural, grad


@pytest.mark.parametrize(("seed", "n_inv"), [(11, 3), (12, 5), (13, 4), (14, 6)])
def test_share_gradient_matches_central_differences(seed, n_inv):
    """At ``dynamic_network`` (network states carry part of each mode; at ``quasi_static``
    every state is a droop state and every share is 1)."""
    problem, z = _problem(seed, n_inv, "dynamic_network")
    lam, structural, grad = _analytic(problem, z)
    modes = _separated(lam, structural)
    assert modes.size >= 3
    refs = _central(problem, z, lam, modes)
    got = np.array([grad(int(k)) for k in modes])
    scale = float(np.max(np.abs(refs)))
    assert scale > 1e-2  # the shares do move with the gains
    assert np.max(np.abs(got - refs)) <= 1e-5 * scale


def test_eigenvector_derivatives_match_central_differences():
    """dv_k, dw_k against differences of V and W = V⁻¹, normalized as the formula is
    (w_k·dv_k = 0): a random real matrix and a random direction."""
    rng = np.random.default_rng(3)
    a, da = rng.normal(size=(7, 7)), rng.normal(size=(7, 7))
    lam, v = np.linalg.eig(a)
    w = np.linalg.inv(v)
    h = 1e-6
    for k in range(7):
        dv, dw = eigenvector_derivatives(
            lam, v, w, k, (w @ da @ v[:, k])[:, None], (w[k] @ da @ v)[:, None]
        )
        fd_v, fd_w = [], []
        for sign in (1.0, -1.0):
            lam_h, v_h = np.linalg.eig(a + sign * h * da)
            j = int(np.argmin(np.abs(lam_h - lam[k])))
            x = v_h[:, j] / (w[k] @ v_h[:, j])  # the normalization w_k(0)·v_k(h) = 1
            fd_v.append(x)
            fd_w.append(np.linalg.inv(v_h)[j] * (w[k] @ v_h[:, j]))
        assert np.allclose((fd_v[0] - fd_v[1]) / (2 * h), dv[:, 0], atol=1e-6)
        assert np.allclose((fd_w[0] - fd_w[1]) / (2 * h), dw[:, 0], atol=1e-6)


@pytest.mark.parametrize(("seed", "n_inv"), [(21, 4), (22, 7)])
def test_guard_gradient_of_the_problem_matches_central_differences(seed, n_inv):
    """The threshold is set so that modes lie inside the band; the problem's ∂ρ/∂z (analytic)
    against central differences of its own ρ and against the old forward differences."""
    problem, z = _problem(seed, n_inv, "dynamic_network")
    lam_ref, share = _reference_shares(problem, z)
    lam, structural, _ = _analytic(problem, z)
    modes = _separated(lam, structural)
    k0 = modes[np.argsort(share[[np.argmin(np.abs(lam_ref - lam[k])) for k in modes]])[0]]
    sigma = share[np.argmin(np.abs(lam_ref - lam[k0]))]
    problem = replace(problem, spec=replace(problem.spec, min_share=float(3.0 * sigma)))
    lam, _, _, guard, dguard = problem.eigen_gradients(z)
    band = [k for k in modes if 0.0 < guard[k] < 1.0]
    assert k0 in band
    fd = replace(problem, finite_difference_guard=True).eigen_gradients(z)[4]
    h = 1e-6
    for k in band:
        ref = np.zeros(z.size)
        for j in range(z.size):
            g = []
            for sign in (1.0, -1.0):
                zh = z.copy()
                zh[j] += sign * h
                lam_h, _, _, rho_h, _ = problem.eigen_gradients(zh)
                g.append(rho_h[np.argmin(np.abs(lam_h - lam[k]))])
            ref[j] = (g[0] - g[1]) / (2 * h)
        scale = float(np.max(np.abs(ref)))
        assert scale > 1e-2
        assert np.max(np.abs(dguard[k] - ref)) <= 1e-5 * scale
        assert np.max(np.abs(fd[k] - ref)) <= 1e-2 * scale  # forward differences: O(h) off
    outside = [k for k in range(lam.size) if not 0.0 < guard[k] < 1.0]
    assert np.all(dguard[outside] == 0.0)


@pytest.mark.parametrize(
    ("seed", "n_inv", "level"), [(31, 5, "quasi_static"), (32, 3, "dynamic_network")]
)
def test_modal_gain_products_equal_the_dense_products(seed, n_inv, level):
    """w_k·B_c·v_k from the inverter row blocks against the full products W·B_c·V."""
    problem, z = _problem(seed, n_inv, level)
    _, v, w, _, _, _ = (x[0] for x in problem._decompose(problem.state_matrices(z[None])))
    basis = np.asarray(problem.evaluator.affine.basis)
    dense = np.stack([np.diag(w @ b @ v) for b in basis[1:]], axis=1)
    got = modal_gain_products(affine_row_blocks(basis, problem.system.n), w, v)
    assert np.allclose(got, dense, rtol=1e-10, atol=1e-10 * np.max(np.abs(dense)))
