"""LMI certificates (droopdesign.analysis.robust), the iterative LMI design
(droopdesign.design.lmi) and operating-point uncertainty (model.uncertainty).

Real cvxpy solvers (Clarabel, SCS), no mocks. Every certified number is checked against
eigenvalues computed from scratch.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import scipy.optimize

from droopdesign.analysis.robust import (
    certify,
    decay_of,
    phasor_state,
    polytope_matrices,
    reduce_structural,
    reduction_map,
    structural_state,
    zeta_of,
)
from droopdesign.config import load_config
from droopdesign.design.lmi import improve_decay
from droopdesign.errors import ConfigError
from droopdesign.model import (
    droop_equivalent,
    operating_point,
    perturbed,
    state_matrix,
    system_from_config,
)
from droopdesign.model.dynamic import build_dynamic_model

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
CASES = ("paper_case1.toml", "paper_case2.toml")


@pytest.fixture(scope="module")
def case1():
    return load_config(CONFIGS / "paper_case1.toml")


def _gains(config):
    invs = config.inverters
    return (
        np.array([i.kp for i in invs]),
        np.array([i.kv for i in invs]),
        np.array([i.wf for i in invs]),
    )


def _full_matrix(config, level):
    """(A, x0) from scratch at the config's own operating point and gains."""
    system = system_from_config(config)
    if level == "quasi_static":
        op = operating_point(system)
        g = system.gains
        a = state_matrix(op.e, system.network.y_reduced, g.kp, g.kv / system.basis_scale, g.wf)
        return a, phasor_state(op.e)
    model = build_dynamic_model(config, system, node_capacitance_f=config.model.node_capacitance_f)
    return model.state_matrix(), np.asarray(model.x0)


def _true_decay(a):
    """−max Re λ of a full A, the structural zero (smallest |λ|) left out."""
    lam = np.linalg.eigvals(a)
    lam = np.delete(lam, np.argmin(np.abs(lam)))
    return float(-lam.real.max())


def _min_damping(lam):
    return float(np.min(-lam.real / np.abs(lam)))


# --------------------------------------------------------------------------------------------
# reduction
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("level", ["quasi_static", "dynamic_network"])
@pytest.mark.parametrize("case", CASES)
def test_reduce_structural_removes_only_the_structural_zero(case, level):
    config = load_config(CONFIGS / case)
    a, x0 = _full_matrix(config, level)
    n = len(config.inverters)
    a_r, t = reduce_structural(a, x0, n)
    assert a_r.shape == (a.shape[0] - 1,) * 2 and t.shape == (a.shape[0] - 1, a.shape[0])
    lam = np.linalg.eigvals(a)
    k0 = int(np.argmin(np.abs(lam)))
    assert abs(lam[k0]) < 1e-8 * np.abs(lam).max()
    expected = np.delete(lam, k0)
    got = np.linalg.eigvals(a_r)
    cost = np.abs(expected[:, None] - got[None, :])
    rows, cols = scipy.optimize.linear_sum_assignment(cost)
    assert cost[rows, cols].max() < 1e-8 * np.abs(lam).max()
    # the structural vector spans ker T, and A_r does not depend on the right inverse chosen
    v0 = structural_state(x0, n)
    assert np.linalg.norm(t @ v0) < 1e-10 * np.linalg.norm(v0)
    assert np.linalg.matrix_rank(t) == t.shape[0]
    r_other = np.linalg.pinv(t) + np.outer(v0, np.arange(t.shape[0]) + 1.0)
    np.testing.assert_allclose(t @ a @ r_other, a_r, atol=1e-9 * np.abs(a_r).max())


def test_reduction_is_the_frame_of_inverter_1():
    """T maps a rotation of inverter 1 alone to the opposite rotation of every other phasor."""
    e = np.array([480.0 * np.exp(0.1j), 470.0 - 5j, 490.0 + 3j])
    x0 = phasor_state(e)
    t = reduction_map(x0, 3)
    dx = np.zeros(9)
    dx[1], dx[2] = -e[0].imag * 1e-3, e[0].real * 1e-3  # Δδ1 = 1e-3 rad
    out = t @ dx
    rot = np.exp(-1j * np.angle(e[0]))
    for i in (1, 2):  # inverter i's states sit at [ω, e_d', e_q'] with e_q,1' dropped: 3i - 1
        dz = complex(out[3 * i], out[3 * i + 1])
        np.testing.assert_allclose(dz, -1j * e[i] * rot * 1e-3, rtol=1e-12)
    assert abs(out[1]) < 1e-12  # |e_1| unchanged


def test_reduce_structural_rejects_bad_input(case1):
    a, x0 = _full_matrix(case1, "quasi_static")
    with pytest.raises(ConfigError):
        reduce_structural(a[:-1, :-1], x0, 3)
    with pytest.raises(ConfigError):
        reduce_structural(a + np.eye(9), x0, 3)  # no structural zero any more


# --------------------------------------------------------------------------------------------
# droop equivalent and perturbed configs
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("case", CASES)
def test_droop_equivalent_reproduces_the_dispatch_point(case):
    config = load_config(CONFIGS / case)
    op = operating_point(system_from_config(config))
    eq = droop_equivalent(config)
    assert eq.operating_point.mode == "droop" and config.operating_point.mode == "dispatch"
    sys_d = system_from_config(eq)
    op_d = operating_point(sys_d)
    np.testing.assert_allclose(op_d.e, op.e, rtol=1e-6, atol=0)
    assert op_d.omega_rad_s == pytest.approx(config.system.omega_rad_s, rel=1e-12)
    # it is the droop equilibrium for any gains, and stays so at other gains
    g = dataclasses.replace(sys_d.gains, kp=2 * sys_d.gains.kp, kv=0.5 * sys_d.gains.kv)
    np.testing.assert_allclose(operating_point(sys_d.with_gains(g)).e, op.e, rtol=1e-6)
    assert droop_equivalent(eq) is eq


def test_perturbed_scales_loads_and_impedances(case1):
    eq = droop_equivalent(case1)
    p = perturbed(eq, {"2": 1.1}, {"1-3": 0.9})
    assert p.buses[1].load.p_w == pytest.approx(1.1 * eq.buses[1].load.p_w)
    assert p.buses[1].load.q_var == pytest.approx(1.1 * eq.buses[1].load.q_var)
    assert p.buses[0].load == eq.buses[0].load
    assert p.lines[1].r_ohm == pytest.approx(0.9 * eq.lines[1].r_ohm)
    assert p.lines[1].x_ohm == pytest.approx(0.9 * eq.lines[1].x_ohm)
    assert p.lines[0] == eq.lines[0]
    # more load: the droop lowers the frequency
    op = operating_point(system_from_config(p))
    assert op.omega_rad_s < case1.system.omega_rad_s
    for bad in ({"nope": 1.1}, {"1": 0.0}, {"1": float("nan")}, {"1": "x"}):
        with pytest.raises(ConfigError):
            perturbed(eq, bad, {})
    with pytest.raises(ConfigError):
        perturbed(eq, {}, {"9-9": 1.0})


# --------------------------------------------------------------------------------------------
# certificates at the nominal point
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("level", ["quasi_static", "dynamic_network"])
def test_nominal_certificate_matches_the_eigenvalues(case1, level):
    kp, kv, wf = _gains(case1)
    pol = polytope_matrices(case1, kp, kv, wf, load_pct=0, impedance_pct=0, level=level)
    assert len(pol.vertices) == 1 and pol.complete
    true = _true_decay(_full_matrix(case1, level)[0])
    cert = certify(pol)
    assert cert.status == "certified" and cert.n_vertices == 1
    assert cert.sigma <= true
    assert cert.sigma >= 0.97 * true
    # the certificate verified independently: P ≻ 0 and AᵀP + PA + 2σP ≼ 0
    p, a = np.asarray(cert.P), np.asarray(pol.matrices[0])
    assert np.linalg.eigvalsh(p).min() > 0
    lmi = a.T @ p + p @ a + 2 * cert.sigma * p
    assert np.linalg.eigvalsh(0.5 * (lmi + lmi.T)).max() <= 1e-9 * np.abs(lmi).max()
    assert not cert.P.flags.writeable
    scs = certify(pol, solver="SCS")
    assert scs.status == "certified" and scs.sigma <= true
    assert scs.sigma == pytest.approx(cert.sigma, rel=0.02)


def test_damping_sector_at_the_nominal_point(case1):
    kp, kv, wf = _gains(case1)
    pol = polytope_matrices(case1, kp, kv, wf, load_pct=0, impedance_pct=0)
    lam = np.linalg.eigvals(_full_matrix(case1, "quasi_static")[0])
    lam = np.delete(lam, np.argmin(np.abs(lam)))
    zeta_true = _min_damping(lam)
    cert = certify(pol, sector=True)
    assert cert.zeta <= zeta_true
    assert cert.zeta >= 0.97 * zeta_true
    assert zeta_of(cert.p_sector, pol.matrices) == pytest.approx(cert.zeta, rel=1e-9)
    # jointly with the decay rate, one P
    zmin = 0.9 * zeta_true
    joint = certify(pol, zeta_min=zmin)
    assert joint.status == "certified" and joint.zeta >= zmin
    assert joint.sigma <= cert.sigma * (1 + 1e-6)
    assert zeta_of(joint.P, pol.matrices) >= zmin
    assert decay_of(joint.P, pol.matrices) == pytest.approx(joint.sigma, rel=1e-9)
    # a sector no eigenvalue set meets
    assert certify(pol, zeta_min=min(0.99, 1.1 * zeta_true)).status == "infeasible"


# --------------------------------------------------------------------------------------------
# certificates over a polytope
# --------------------------------------------------------------------------------------------


def test_polytope_certificate_holds_inside_the_box(case1):
    kp, kv, wf = _gains(case1)
    pol = polytope_matrices(case1, kp, kv, wf, load_pct=10, impedance_pct=10)
    assert len(pol.vertices) == 65 and pol.complete and pol.vertices[0].label == "nominal"
    cert = certify(pol)
    nominal = certify(polytope_matrices(case1, kp, kv, wf, load_pct=0, impedance_pct=0))
    assert cert.status == "certified" and 0 < cert.sigma <= nominal.sigma
    assert cert.sigma <= pol.decay
    eq = droop_equivalent(case1)
    rng = np.random.default_rng(7)
    scale = np.asarray(pol.scaling)
    for _ in range(20):
        ls = {b.name: 1 + rng.uniform(-0.1, 0.1) for b in case1.buses}
        zs = {ln.name: 1 + rng.uniform(-0.1, 0.1) for ln in case1.lines}
        a, x0 = _full_matrix(perturbed(eq, ls, zs), "quasi_static")
        assert _true_decay(a) >= cert.sigma * (1 - 1e-3)
        # the common Lyapunov function itself still proves (almost) σ there
        a_r = reduce_structural(a, x0, 3)[0] / scale[:, None] * scale[None, :]
        assert decay_of(cert.P, [a_r]) >= 0.9 * cert.sigma


def test_reduced_vertex_set_is_reported(case1):
    kp, kv, wf = _gains(case1)
    pol = polytope_matrices(case1, kp, kv, wf, load_pct=10, impedance_pct=10, max_vertices=6)
    assert not pol.complete and len(pol.vertices) == 7 and "random" in pol.rule
    labels = pol.labels
    assert len(set(labels)) == len(labels)
    assert "load 1 +10%, load 2 +10%, load 3 +10%, line 1-2 +10%, line 1-3 +10%, line 2-3 +10%" in (
        labels
    )
    again = polytope_matrices(case1, kp, kv, wf, load_pct=10, impedance_pct=10, max_vertices=6)
    assert again.labels == labels


def test_dynamic_level_polytope(case1):
    """Droop-mode vertices work at the dynamic level; a small vertex set keeps this quick."""
    kp, kv, wf = _gains(case1)
    pol = polytope_matrices(
        case1, kp, kv, wf, load_pct=0, impedance_pct=10, level="dynamic_network", max_vertices=2
    )
    assert len(pol.vertices) == 3 and pol.matrices.shape[1:] == (20, 20)
    cert = certify(pol)
    assert cert.status == "certified" and cert.sigma <= pol.decay
    eq = droop_equivalent(case1)
    for s in (0.9, 1.1):
        a, _ = _full_matrix(
            perturbed(eq, {}, {ln.name: s for ln in case1.lines}), "dynamic_network"
        )
        assert _true_decay(a) >= cert.sigma


def test_bad_arguments(case1):
    kp, kv, wf = _gains(case1)
    with pytest.raises(ConfigError):
        polytope_matrices(case1, kp, kv, wf, load_pct=10, impedance_pct=0, level="emt")
    with pytest.raises(ConfigError):
        polytope_matrices(case1, kp, kv, wf, load_pct=120, impedance_pct=0)
    with pytest.raises(ConfigError):
        polytope_matrices(case1, -kp, kv, wf, load_pct=0, impedance_pct=0)
    with pytest.raises(ConfigError):
        certify(np.eye(3), solver="NOPE")
    with pytest.raises(ConfigError):
        certify(np.zeros((2, 3)))
    with pytest.raises(ConfigError):
        certify(-np.eye(2), zeta_min=1.5)
    with pytest.raises(ConfigError):  # shared free kp with per-inverter free wf is bilinear
        improve_decay(case1, kp, kv, wf, shared=("kp",))
    with pytest.raises(ConfigError):  # start outside its bounds
        improve_decay(case1, kp, kv, wf, bounds={"kp": (1e-3, 2e-3)})


def test_unstable_set_is_not_certified():
    a = np.array([[0.5, 1.0], [-1.0, 0.5]])
    cert = certify(a)
    assert cert.status == "not_certified" and cert.sigma <= -0.5 + 1e-9
    assert cert.sigma == pytest.approx(-0.5, rel=2e-3)


# --------------------------------------------------------------------------------------------
# iterative LMI design
# --------------------------------------------------------------------------------------------


def test_improve_decay_is_monotone_and_respects_the_constraints(case1):
    kp, kv, wf = _gains(case1)
    bounds = {"kp": (2.5e-4, 1e-3), "kv": (2.5e-4, 1e-3), "wf": (40.0, 150.0)}
    res = improve_decay(
        case1,
        kp,
        kv,
        wf,
        bounds=bounds,
        shared=("kp", "kv", "wf"),
        impedance_pct=10,
        iterations=3,
    )
    hist = np.asarray(res.sigma_history)
    assert hist.size == 4 and np.all(np.diff(hist) >= 0) and hist[-1] > 1.1 * hist[0]
    for name, val in zip(("kp", "kv", "wf"), (res.kp, res.kv, res.wf), strict=True):
        lo, hi = bounds[name]
        assert np.all(val >= lo) and np.all(val <= hi) and np.ptp(val) == 0
        assert not val.flags.writeable
    # re-verified from scratch: a new polytope at the final gains certifies the final σ
    pol = polytope_matrices(case1, res.kp, res.kv, res.wf, load_pct=0, impedance_pct=10)
    again = certify(pol)
    assert again.sigma == pytest.approx(hist[-1], rel=2e-3)
    final = dataclasses.replace(
        case1,
        inverters=tuple(
            dataclasses.replace(inv, kp=res.kp[i], kv=res.kv[i], wf=res.wf[i])
            for i, inv in enumerate(case1.inverters)
        ),
    )
    assert _true_decay(_full_matrix(final, "quasi_static")[0]) >= hist[-1]


def test_improve_decay_keeps_fixed_gains(case1):
    kp, kv, wf = _gains(case1)
    res = improve_decay(
        case1, kp, kv, wf, free=("kv", "wf"), bounds={"wf": (40.0, 120.0)}, iterations=2
    )
    np.testing.assert_array_equal(res.kp, kp)
    assert np.all(res.wf <= 120.0) and np.all(res.wf >= 40.0)
    hist = np.asarray(res.sigma_history)
    assert np.all(np.diff(hist) >= 0) and hist[-1] > hist[0]
    pol = polytope_matrices(case1, res.kp, res.kv, res.wf, load_pct=0, impedance_pct=0)
    assert certify(pol).sigma == pytest.approx(hist[-1], rel=2e-3)


def test_improve_decay_with_a_damping_sector(case1):
    kp, kv, wf = _gains(case1)
    res = improve_decay(
        case1,
        kp,
        kv,
        wf,
        bounds={"kp": (2.5e-4, 1e-3), "kv": (2.5e-4, 1e-3), "wf": (40.0, 150.0)},
        shared=("kp", "kv", "wf"),
        zeta_min=0.25,
        iterations=2,
    )
    hist = np.asarray(res.sigma_history)
    assert np.all(np.diff(hist) >= 0) and hist[-1] > hist[0]
    pol = polytope_matrices(case1, res.kp, res.kv, res.wf, load_pct=0, impedance_pct=0)
    joint = certify(pol, zeta_min=0.25)
    assert joint.status == "certified" and joint.sigma == pytest.approx(hist[-1], rel=2e-3)
    assert pol.vertices[0].damping >= 0.25
