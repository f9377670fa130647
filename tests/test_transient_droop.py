"""The transient droop (``[droop] law = "transient_droop"``,
`droopdesign.model.components.outer.transient_droop`) against independent references:

- with kpd = kvd = 0 it is the paper's droop: its Δω, e and network rows are the droop level's
  A (the hand linearization, a second formulation) and P_m, Q_m only follow P, Q, so its
  eigenvalues are the level's and −wf twice per inverter;
- with kpd, kvd > 0 its A has the eigenvalues of the Jacobian of an independent polar model
  written here (full bus admittance, no Kron reduction, states θ, P_m, Q_m and the derivative
  filter's P̃, Q̃: ω = ω0 − kp·(P_m − P0) − kpd·wf·(P_m − P̃)), and equals the central-difference
  Jacobian of its own nonlinear right-hand side at both network treatments;
- its steady state is the droop's;
- the phasor run (CVODES) and the three-phase EMT run (CVODES) of the paper's step agree.
"""

from __future__ import annotations

import tomllib
from dataclasses import replace

import numpy as np
import pytest
from conftest import CONFIGS
from netgen import to_toml
from refmodel import ReferenceModel, central_jacobian, match

from droopdesign import names
from droopdesign.config import parse_config
from droopdesign.errors import ConfigError
from droopdesign.model import operating_point, system_from_config
from droopdesign.model.levels import build_level
from droopdesign.simulate import get_simulator

LEVELS = (names.QUASI_STATIC, names.DYNAMIC_NETWORK)
#: Derivative gains of the order the response design uses on case I (kpd·wf ≈ 0.75·kp).
KPD, KVD = (5e-6, 4e-6, 6e-6), (5e-6, 3e-6, 2e-6)


def _doc(kpd=KPD, kvd=KVD) -> dict:
    doc = tomllib.loads((CONFIGS / "paper_case1.toml").read_text())
    doc.pop("design", None)
    doc["droop"]["law"] = "transient_droop"
    for inv, a, b in zip(doc["inverters"], kpd, kvd, strict=True):
        inv["kpd"], inv["kvd"] = a, b
    return doc


def _config(doc: dict):
    return parse_config(to_toml(doc), "transient")


def _plain(doc: dict):
    """The same config with the paper's droop law (no kpd, kvd)."""
    invs = [{k: v for k, v in i.items() if k not in ("kpd", "kvd")} for i in doc["inverters"]]
    droop = {**doc["droop"], "law": "droop"}
    return parse_config(to_toml({**doc, "droop": droop, "inverters": invs}), "plain")


def _droop_rows(n: int, m: int) -> np.ndarray:
    """The state indices without the transient droop's P_m, Q_m (states 3n … 5n − 1)."""
    return np.r_[0 : 3 * n, 5 * n : m]


@pytest.mark.parametrize("level", LEVELS)
def test_zero_derivative_gains_are_the_papers_droop(level):
    doc = _doc((0.0,) * 3, (0.0,) * 3)
    cfg = _config(doc)
    plain = _plain(doc)
    system = system_from_config(cfg)
    td, droop = build_level(level, cfg, system), build_level(level, plain, system)
    a, a0 = td.state_matrix(), droop.state_matrix()
    n, m = system.n, a.shape[0]
    keep = _droop_rows(n, m)
    pq = np.arange(3 * n, 5 * n)
    scale = np.max(np.abs(a0))
    # P_m, Q_m reach no other state, and decay at −wf
    assert np.max(np.abs(a[np.ix_(keep, pq)])) == 0.0
    np.testing.assert_array_equal(a[np.ix_(pq, pq)], -np.diag(np.tile(system.gains.wf, 2)))
    # the rest is the droop level's A: to its equilibrium residual (the hand A drops f(x0) terms)
    residual = np.max(np.abs(droop.rhs(np.asarray(droop.x0)))) / np.max(np.abs(droop.x0))
    np.testing.assert_allclose(a[np.ix_(keep, keep)], a0, rtol=0, atol=max(1e-9, residual) * scale)
    lam, lam0 = match(np.linalg.eigvals(a[np.ix_(keep, keep)]), np.linalg.eigvals(a0))
    assert np.max(np.abs(lam - lam0)) < 1e-9 * np.max(np.abs(lam0))
    np.testing.assert_allclose(np.asarray(td.x0)[keep], droop.x0, rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("level", LEVELS)
def test_a_is_the_jacobian_of_its_rhs(level):
    cfg = _config(_doc())
    model = build_level(level, cfg, system_from_config(cfg))
    x0 = np.asarray(model.x0)
    a = model.state_matrix()
    assert np.max(np.abs(model.rhs(x0))) < 1e-9 * np.max(np.abs(a @ np.maximum(np.abs(x0), 1)))
    jac = central_jacobian(model.rhs, x0, 1e-4 * np.maximum(np.abs(x0), 1.0))
    np.testing.assert_allclose(a, jac, rtol=0, atol=1e-6 * np.max(np.abs(a)))


class TransientReference(ReferenceModel):
    """The transient droop in polar states [θ, P_m, Q_m, P̃, Q̃] per inverter (module
    docstring), on `ReferenceModel`'s full-admittance network."""

    def __init__(self, doc: dict, *args, **kwargs) -> None:
        super().__init__(doc, *args, **kwargs)
        self.kpd = np.array([i["kpd"] for i in doc["inverters"]])
        self.kvd = np.array([i["kvd"] for i in doc["inverters"]])

    def rhs(self, x: np.ndarray) -> np.ndarray:
        th, pm, qm, pt, qt = (x[j::5] for j in range(5))
        w = self.w0 - self.kp * (pm - self.p0) - self.kpd * self.wf * (pm - pt)
        mag = (self.e0 - self.kv * (qm - self.q0) - self.kvd * self.wf * (qm - qt)) / self.c
        s = self.powers(mag * np.exp(1j * th))
        out = np.empty_like(x)
        out[0::5] = w - self.w_star
        out[1::5] = self.wf * (s.real - pm)
        out[2::5] = self.wf * (s.imag - qm)
        out[3::5] = self.wf * (pm - pt)
        out[4::5] = self.wf * (qm - qt)
        return out

    def state_at(self, v_inv: np.ndarray) -> np.ndarray:
        s = self.powers(v_inv)
        x = np.empty(5 * v_inv.size)
        x[0::5], x[1::5], x[2::5] = np.angle(v_inv), s.real, s.imag
        x[3::5], x[4::5] = s.real, s.imag
        return x


def test_eigenvalues_equal_those_of_an_independent_polar_model():
    doc = _doc()
    cfg = _config(doc)
    system = system_from_config(cfg)
    model = build_level(names.QUASI_STATIC, cfg, system)
    op = model.op
    ref = TransientReference(
        doc,
        p0=op.p0_w,
        q0=op.q0_var,
        e0_basis=op.e0_ll_v * system.basis_scale,
        w0=op.omega0,
        w_star=op.omega_rad_s,
    )
    x0 = ref.state_at(op.e)
    scale_s = max(np.max(np.abs(x0[1::5])), np.max(np.abs(x0[2::5])), 1.0)
    assert np.max(np.abs(ref.rhs(x0)[0::5])) < 1e-9 * op.omega_rad_s  # the same equilibrium
    steps = np.tile([1e-4, *(1e-4 * scale_s,) * 4], op.e.size)
    lam_ref = np.linalg.eigvals(central_jacobian(ref.rhs, x0, steps))
    lam, lam_m = match(np.linalg.eigvals(model.state_matrix()), lam_ref)
    radius = np.max(np.abs(lam_ref))
    err = np.abs(lam - lam_m) / np.maximum(np.abs(lam_m), 1e-3 * radius)
    assert np.max(err) < 1e-6, (lam, lam_m)
    # the derivative terms move the modes (not a vacuous comparison with the droop's)
    plain = build_level(names.QUASI_STATIC, _plain(doc), system)

    def least_damped(x):
        osc = x[np.abs(x.imag) > 1.0]
        return osc[np.argmax(osc.real)]

    assert abs(least_damped(lam) - least_damped(np.linalg.eigvals(plain.state_matrix()))) > 10.0


def _run(cfg, backend: str):
    sc = replace(
        cfg.simulation,
        backend=backend,
        measurement=names.LOWPASS,
        fidelity=names.DYNAMIC_NETWORK,
        t_end_s=0.7,
    )
    system = system_from_config(cfg)
    return get_simulator(backend, names.CVODES).run(cfg, system, operating_point(system), sc)


def test_phasor_and_emt_agree():
    """The dynamic phasor network is exact for the balanced three-phase R-L circuit, so the
    runs differ by their solvers' global errors only (CVODES at rtol 1e-8, atol 1e-6 on
    different state vectors, dq phasors and abc instantaneous values): within 1e-4 of each
    output's excursion through the paper's set-point steps (measured: 1.6e-5), far below
    what the derivative terms change (the plain droop's run differs by > 5 % of it)."""
    doc = _doc()
    cfg = _config(doc)
    ph, emt = _run(cfg, names.PHASOR), _run(cfg, names.EMT)
    plain = _run(_plain(doc), names.EMT)
    p2, p2_plain = emt.outputs["DG2.p_w"], plain.outputs["DG2.p_w"]
    assert np.max(np.abs(p2 - p2_plain)) > 0.05 * np.max(np.abs(p2 - p2[0]))
    assert ph.status == emt.status == "ok"
    np.testing.assert_allclose(ph.t_s, emt.t_s)
    for inv in system_from_config(cfg).network.inverter_names:
        for q in ("p_w", "q_var", "f_hz", "v_ll_v"):
            key = f"{inv}.{q}"
            a, b = ph.outputs[key], emt.outputs[key]
            excursion = np.max(np.abs(b - b[0]))
            assert excursion > 0, key
            assert np.max(np.abs(a - b)) < 1e-4 * excursion, key


def test_keys_of_the_law_are_refused_elsewhere():
    doc = _doc()
    doc["droop"]["law"] = "droop"
    with pytest.raises(ConfigError, match=r"inverters\[0\]\.kpd.*law = 'transient_droop'"):
        _config(doc)
    doc = _doc((-1e-6, 0.0, 0.0))
    with pytest.raises(ConfigError, match=r"inverters\[0\]\.kpd"):
        _config(doc)


def test_the_derivative_gains_as_design_variables():
    """``[design] kpd, kvd`` bands: each design rebuilt from its config gives the level's own
    eigenvalues at those gains, and ∂λ/∂kpd of the rebuild equals the change of the level's
    eigenvalues between kpd ± h (an independent difference of two level builds)."""
    from droopdesign.design.nonaffine import rebuild_sensitivities, with_design
    from droopdesign.design.scenarios import build_cases

    doc = _doc()
    doc["design"] = {
        "objective": "max_damping",
        "kp": 5e-4,
        "kv": 5e-4,
        "wf": [20.0, 300.0],
        "kpd": [1e-6, 1e-5],
        "kvd": [1e-6, 1e-5],
        "per_inverter": ["kpd"],
    }
    cfg = _config(doc)
    assert [s.name for s in cfg.design.impedance] == ["kpd", "kvd"]
    (case,) = build_cases(cfg, names.DYNAMIC_NETWORK)
    g = np.zeros((7, 3))
    g[0], g[1], g[2] = 5e-4, 5e-4, 75.4
    g[5], g[6] = (3e-6, 4e-6, 5e-6), (2e-6, 2e-6, 2e-6)
    res = case.evaluator.evaluate(g[0][None], g[1][None], g[2][None], rows=g[3:, None])
    designed = with_design(cfg, g)
    assert [i.outer_param("kpd") for i in designed.inverters] == [3e-6, 4e-6, 5e-6]
    level = build_level(names.DYNAMIC_NETWORK, designed, system_from_config(designed))
    lam_level = np.linalg.eigvals(level.state_matrix())
    lam, ref = match(np.asarray(res.eigenvalues)[0], lam_level)
    assert np.max(np.abs(lam - ref)) < 1e-9 * np.max(np.abs(ref))
    modes = _modes(level)
    sens = rebuild_sensitivities(case.evaluator, g, modes)
    h = 1e-3 * g[5, 1]
    lam_pm = []
    for sign in (1.0, -1.0):
        moved = g.copy()
        moved[5, 1] += sign * h
        c = with_design(cfg, moved)
        lam_pm.append(
            np.linalg.eigvals(
                build_level(names.DYNAMIC_NETWORK, c, system_from_config(c)).state_matrix()
            )
        )
    lam_all = np.asarray(modes.eigenvalues)
    k = int(np.argmax(np.where(np.asarray(modes.structural), -np.inf, lam_all.real)))
    lam_k = np.asarray(modes.eigenvalues)[k]
    moved = [x[np.argmin(np.abs(x - lam_k))] for x in lam_pm]
    fd = (moved[0] - moved[1]) / (2 * h)
    assert abs(fd) > 1e4  # 1/s per rad/W: the derivative gain moves the least-damped mode
    assert abs(sens[k, 1, 5 - 3] - fd) < 1e-4 * abs(fd), (sens[k, 1, 2], fd)


def _modes(level):
    from droopdesign.analysis.modes import modal_analysis

    return modal_analysis(
        level.state_matrix(),
        level.op.e,
        level.system.network.inverter_names,
        structural=level.structural_vector(),
    )
