"""Design that scales, part two: the cheaper evaluation (A from the inverter row blocks, the
slots' gradients for their candidate modes only, eigenvalues without vectors where no share
needs them), the stopping rules and the stated reason a max-min design stops, and the
optimality of a converged design.

References: the affine basis' own product, the full gradient path, central differences of the
slot values, scipy's eigenvalues, random perturbations of a converged design, and the analytic
stationarity of small max-min problems."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from netgen import random_network_doc, to_toml, without_capacitance

from droopdesign.config import load_config
from droopdesign.config.loader import parse_config
from droopdesign.design.base import get_method
from droopdesign.design.ipopt import IpoptMethod
from droopdesign.design.optimality import stop_diagnosis
from droopdesign.design.polish import maxmin_stationarity, slp_maximize
from droopdesign.design.problem import design_problem, with_objective

ROOT = Path(__file__).resolve().parents[1]
DESIGN = (
    '\n[design]\nkp = [0.0002, 0.001]\nwf = [20.0, 300.0]\nper_inverter = ["kp", "wf"]\n'
    'fidelity = "{level}"\nstarts = 2\n'
)


def _random(seed: int, n_inv: int, level: str = "quasi_static"):
    doc = random_network_doc(np.random.default_rng(seed), "dispatch", n_inv)
    if level != "quasi_static":
        doc = without_capacitance(doc)
    return design_problem(parse_config(to_toml(doc) + DESIGN.format(level=level), "random"))


@pytest.mark.parametrize("level", ["quasi_static", "dynamic_network"])
def test_row_block_state_matrix_equals_the_basis_product(level):
    problem = _random(3, 7, level)
    assert problem.row_blocks is not None
    z = np.random.default_rng(0).uniform(0, 1, (5, problem.d))
    reference = replace(problem, row_blocks=None).state_matrices(z)  # Σ c_k·B_k, all terms
    assert np.allclose(problem.state_matrices(z), reference, rtol=0, atol=1e-12)


def test_modes_without_vectors_equal_the_full_decomposition():
    """At quasi_static (every share 1) a batch's eigenvalues come without vectors and the
    structural mode is the eigenvalue nearest 0: the same modes, count and guard as the
    decomposition that finds it by its eigenvector."""
    problem = _random(4, 8)
    assert problem.all_droop
    a = problem.state_matrices(np.random.default_rng(1).uniform(0, 1, (20, problem.d)))
    lam, counted, structural, guard = problem._modes(a)
    lam_f, _, _, counted_f, structural_f, guard_f = problem._decompose(a)
    assert np.array_equal(structural, structural_f)
    assert np.array_equal(counted, counted_f)
    assert np.array_equal(guard, guard_f)
    assert np.allclose(np.sort_complex(lam), np.sort_complex(lam_f), atol=1e-9)


def _central_slots(problem, z: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """Central differences of the slot values (K, d)."""
    out = []
    for j in range(z.size):
        e = np.zeros(z.size)
        e[j] = h
        out.append((problem.slots(z + e)[0] - problem.slots(z - e)[0]) / (2 * h))
    return np.array(out).T


def _separated_rows(values: np.ndarray) -> np.ndarray:
    """The slots whose value is apart from every other slot's (no reordering within a step
    of 1e-6; equal values are the padding's repeats of one mode), not a real mode's ζ = 1."""
    gap = np.abs(values[:, None] - values[None, :])
    apart = np.all((gap > 1e-4) | (gap == 0.0), axis=1)
    return np.flatnonzero(apart & (np.abs(values - 1.0) > 1e-3))


@pytest.mark.parametrize(
    ("level", "objective", "slot_count"),
    [
        ("quasi_static", "max_damping", 6),
        ("quasi_static", "max_region", 12),
        ("dynamic_network", "max_damping", 6),
        ("quasi_static", "max_decay", 24),
    ],
)
def test_slot_jacobian_of_the_candidate_modes_matches_central_differences(
    level, objective, slot_count
):
    """The slots' Jacobian from the candidate modes' left vectors (one LU of V at
    quasi_static) equals the full gradient path's rows and central differences."""
    base = with_objective(_random(6, 5, level), objective)
    problem = replace(base, slot_count=slot_count)
    rng = np.random.default_rng(2)
    checked = 0
    for z in rng.uniform(0.2, 0.8, (12, problem.d)):
        values, jac = problem.slots(z)
        full_values, full_jac = problem.slot_rows(*problem.eigen_gradients(z))
        assert values.size == full_values.size and values.size % slot_count == 0
        assert np.array_equal(values, full_values)
        assert np.allclose(jac, full_jac, rtol=1e-9, atol=1e-12)
        rows = _separated_rows(values)
        if rows.size == 0:
            continue
        fd = _central_slots(problem, z)[rows]
        assert np.allclose(jac[rows], fd, rtol=1e-4, atol=1e-6 * max(1.0, np.abs(fd).max()))
        checked += rows.size
    assert checked >= 10


def test_maxmin_stationarity_of_known_points():
    """max_z min_k −|z − c_k|² over an acute triangle: 0 at the circumcentre (all three
    active); where one piece is active, the ∞-norm of its gradient, minus the parts the box
    blocks."""
    c = np.array([[0.2, 0.3], [0.8, 0.25], [0.45, 0.85]])
    a, b, d = c
    centre = np.linalg.solve(2 * np.array([b - a, d - a]), [b @ b - a @ a, d @ d - a @ a])

    def slots(z):
        return -np.sum((z - c) ** 2, axis=1), -2 * (z - c)

    assert maxmin_stationarity(*slots(centre), centre) == pytest.approx(0.0, abs=1e-9)
    z = np.array([0.3, 0.5])  # nearest to c_0 ... the piece of the farthest centre is active
    values, jac = slots(z)
    k = int(np.argmin(values))
    assert maxmin_stationarity(values, jac, z) == pytest.approx(np.abs(jac[k]).max())
    # one linear piece z_0 + z_1/2: the box blocks what points out of it
    values, jac = np.array([0.0]), np.array([[1.0, 0.5]])
    assert maxmin_stationarity(values, jac, np.array([0.5, 0.5])) == pytest.approx(1.0)
    assert maxmin_stationarity(values, jac, np.array([1.0, 0.3])) == pytest.approx(0.5)
    assert maxmin_stationarity(values, jac, np.array([1.0, 1.0])) == pytest.approx(0.0)
    assert maxmin_stationarity(-values, -jac, np.array([0.0, 0.0])) == pytest.approx(0.0)


def test_slp_states_why_it_stops():
    """Stationary at a vertex of the max-min; stalled where the gain per step is tiny; the
    trust region shrinks away where the pieces' gradients do not describe the minimum."""

    def triangle(z):
        c = np.array([[0.2, 0.3], [0.8, 0.25], [0.45, 0.85]])
        return -np.sum((z - c) ** 2, axis=1), -2 * (z - c)

    assert slp_maximize(triangle, np.array([0.9, 0.9])).reason == "stationary"

    def creeping(z):  # the gradient promises 1 per unit of z_0, the value gains 1e-7
        return np.array([1e-7 * z[0]]), np.array([[1.0, 0.0]])

    res = slp_maximize(creeping, np.array([0.0, 0.5]), radius=0.01)  # 20 steps: z_0 = 0.2
    assert res.reason.startswith("stalled") and res.evaluations == 21

    def kink(z):  # −|z_0 − 0.3| given with the left side's gradient only
        return np.array([-abs(z[0] - 0.3)]), np.array([[1.0, 0.0]])

    res = slp_maximize(kink, np.array([0.3, 0.5]))
    assert res.reason.startswith("trust region below")
    assert res.value == 0.0


@pytest.fixture(scope="module")
def converged():
    """configs/paper_case1.toml's problem posed for max_damping: IPOPT converges from five of
    its six starts (the best result may be the first's, polished by SLP to a stationary point
    within 1e-9 of theirs)."""
    config = load_config(ROOT / "configs" / "paper_case1.toml")
    problem = with_objective(design_problem(config), "max_damping")
    return problem, get_method("ipopt", "max_damping").solve(problem)


def test_a_converged_design_is_a_local_maximum(converged):
    """KKT: the stationarity of the max-min vanishes at the result; and no design among 600
    random perturbations (radii 1e-5 to 1e-2 in the unit box) is better (beyond 1e-7)."""
    problem, res = converged
    assert any(s.startswith("Solve_Succeeded") for s in res.info["statuses"])
    values, jac = problem.slots(res.z)
    assert maxmin_stationarity(values, jac, res.z) < 1e-4
    rng = np.random.default_rng(5)
    radii = np.repeat([1e-5, 1e-4, 1e-3, 1e-2], 150)[:, None]
    step = rng.standard_normal((radii.size, problem.d))
    step *= radii / np.linalg.norm(step, axis=1, keepdims=True)
    perturbed = np.clip(res.z + step, 0.0, 1.0)
    assert problem.evaluate(perturbed).loss.min() >= res.loss - 1e-7


def test_a_stalled_design_states_its_near_double_eigenvalue():
    """A 10-inverter design stalls (every start) where two of its least-damped modes nearly
    coincide; the message says so, and scipy's eigenvalues of A at the result hold such a
    pair at the minimum damping."""
    problem = _random(17, 10)
    res = IpoptMethod().solve(problem)
    assert all(s.startswith("Stalled") for s in res.info["statuses"])
    diagnosis = stop_diagnosis(problem, res.z)
    assert diagnosis.separation == pytest.approx(res.info["separation"])
    lam = np.linalg.eigvals(problem.state_matrices(res.z[None])[0])
    zeta = -lam.real / np.abs(lam)
    low = np.flatnonzero((zeta <= -res.loss + 1e-4) & (lam.imag > 0))
    gap = min(np.min(np.abs(np.delete(lam, k) - lam[k])) / abs(lam[k]) for k in low)
    assert gap == pytest.approx(diagnosis.separation, rel=1e-6)
    assert diagnosis.near_double and "near-double eigenvalue" in res.message
    assert diagnosis.max_gradient > 10.0  # ∂ζ/∂z grows as 1/√|Δλ| there
    assert f"stationarity {diagnosis.stationarity:.2g}" in res.message


def test_guard_rows_of_the_slots_match_the_full_path_and_central_differences():
    """dynamic_network with `min_share` set so that a mode lies inside the guard band (ρ = 2/3)
    and among the slots: the slots' Jacobian (∂ρ/∂z only for the candidate modes) equals the
    full path (every band mode) and central differences."""
    base = _random(8, 4, "dynamic_network")
    z = np.full(base.d, 0.5)
    lam, v, w, _, structural, _ = (x[0] for x in base._decompose(base.state_matrices(z[None])))
    vp, wp = base._polar(v, w)
    part = np.abs(wp.T * vp)
    share = part[np.asarray(base.droop_states)].sum(axis=0) / part.sum(axis=0)
    upper = np.flatnonzero(~structural & (lam.imag > 1e-6) & (share < 0.3))
    k = upper[np.argmin(share[upper])]
    spec = replace(base.spec, min_share=3.0 * float(share[k]))
    problem = replace(base, spec=spec, slot_count=24)
    values, jac = problem.slots(z)
    guard = problem.eigen_gradients(z)[3]
    assert 0.0 < guard[k] < 1.0
    full_values, full_jac = problem.slot_rows(*problem.eigen_gradients(z))
    assert np.array_equal(values, full_values)
    assert np.allclose(jac, full_jac, rtol=1e-9, atol=1e-12)
    zeta_k = -lam[k].real / abs(lam[k]) + guard[k]
    row = int(np.argmin(np.abs(values - zeta_k)))
    assert values[row] == pytest.approx(zeta_k, abs=1e-12)  # mode k's slot
    rows = _separated_rows(values)
    assert row in rows
    fd = _central_slots(problem, z, h=1e-5)[rows]  # shares carry ~1e-12 of rounding
    assert np.allclose(jac[rows], fd, rtol=1e-4, atol=1e-6 * max(1.0, np.abs(fd).max()))
    assert np.abs(jac[row]).max() > 0
