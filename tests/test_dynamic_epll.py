"""The ``dynamic_network_epll`` level: Jacobian, averaging, limits, EMT agreement, integration.

The EMT references are runs of the three-phase backend with ``measurement = "epll"``, identified
by the matrix pencil; they share no numerics with `droopdesign.model.dynamic_epll`.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from netgen import random_network_doc, to_toml
from refmodel import central_jacobian, match

from droopdesign.config import EpllSpec, SimulationSpec, parse_config
from droopdesign.config.types import EventSpec
from droopdesign.errors import ConfigError
from droopdesign.model import Gains, operating_point, system_from_config
from droopdesign.model.dynamic import build_dynamic_model
from droopdesign.model.dynamic_epll import (
    MEASUREMENT_PREFIX,
    build_epll_model,
    epll_averaged_rhs,
)
from droopdesign.simulate import get_simulator
from droopdesign.validate import matrix_pencil

ROOT = Path(__file__).resolve().parents[1]
A0_PAPER = 480.0 * math.sqrt(2.0)  # the paper's A0, a line-to-line peak
#: Relative eigenvalue agreement required for the dominant EMT modes (the issue's 5 %).
MODE_REL = 0.05
#: Share of the identified response energy that makes a mode dominant (as the verdict's).
DOMINANT_ENERGY = 0.05


def _doc(case: str = "paper_case1") -> dict:
    return tomllib.loads((ROOT / "configs" / f"{case}.toml").read_text())


def _prepare(doc: dict):
    cfg = parse_config(to_toml(doc))
    return cfg, system_from_config(cfg)


def _spec(k: float) -> EpllSpec:
    """The paper's E-PLL with k1 = ωn = `k` (A0 and ξ as the paper's)."""
    return EpllSpec(a0_v=A0_PAPER, k1=k, xi=0.85, wn_rad_s=k)


def _random_doc(seed: int) -> dict:
    """A dispatch-mode random network the dynamic level models (inductive loads, no shunt B at
    the inverter buses), dispatched at its own droop power flow."""
    doc = random_network_doc(np.random.default_rng([91, seed]), "droop")
    inv_buses = {i["bus"] for i in doc["inverters"]}
    for b in doc["buses"]:
        if "load" in b:
            b["load"]["q_var"] = abs(b["load"]["q_var"])
    for ln in doc["lines"]:
        if ln["from"] in inv_buses or ln["to"] in inv_buses:
            ln.pop("b_siemens", None)
    op = operating_point(system_from_config(parse_config(to_toml(doc))))
    doc["operating_point"] = {"mode": "dispatch"}
    for k, inv in enumerate(doc["inverters"]):
        inv.pop("e0_v"), inv.pop("f0_hz")
        inv["p_w"], inv["q_var"] = float(op.p_w[k]), float(op.q_var[k])
    return doc


JACOBIAN_CASES = [
    ("paper_case1", 1),
    ("paper_case2", 1),
    ("paper_case1", 0),
    ("paper_case1", 2),
    ("random0", 1),
    ("random1", 1),
]


@pytest.mark.parametrize(
    ("name", "harmonics"), JACOBIAN_CASES, ids=[f"{c}-H{h}" for c, h in JACOBIAN_CASES]
)
def test_a_equals_jacobian_of_its_nonlinear_model(name, harmonics):
    doc = _doc(name) if name.startswith("paper") else _random_doc(int(name[-1]))
    cfg, system = _prepare(doc)
    em = build_epll_model(cfg, system, harmonics=harmonics)
    a = em.state_matrix()
    x0 = np.asarray(em.x0)
    assert a.shape[0] == em.n_base + 6 * system.n * (2 * harmonics + 1) == len(em.state_names)
    assert np.max(np.abs(em.rhs(x0))) < 1e-8 * np.max(np.abs(a @ np.maximum(np.abs(x0), 1.0)))
    jac = central_jacobian(em.rhs, x0, 1e-4 * np.maximum(np.abs(x0), 1.0))
    np.testing.assert_allclose(a, jac, rtol=0, atol=1e-6 * np.max(np.abs(a)))
    lam_a, lam_j = match(np.linalg.eigvals(a), np.linalg.eigvals(jac))
    err = np.abs(lam_a - lam_j) / np.maximum(np.abs(lam_j), 1e-3 * np.max(np.abs(lam_j)))
    assert err.max() < 1e-6
    v = em.structural_vector()
    assert np.max(np.abs(a @ v)) < 1e-9 * np.max(np.abs(a)) * np.max(np.abs(x0))


def test_generalized_average_of_order_0_is_the_closed_form_average():
    """The quadrature of the instantaneous E-PLL equations (H = 0) equals the averaged
    equations derived by hand, away from the equilibrium too."""
    cfg, system = _prepare(_doc())
    em = build_epll_model(cfg, system, harmonics=0)
    n, nb = system.n, em.n_base
    rng = np.random.default_rng(3)
    x = np.asarray(em.x0) * (1 + 0.02 * rng.standard_normal(em.x0.size))
    out = em.rhs(x)
    z = np.concatenate(
        [x[1 : 3 * n : 3] + 1j * x[2 : 3 * n : 3], x[3 * n : nb : 2] + 1j * x[3 * n + 1 : nb : 2]]
    )
    cur = em.linear.h @ z
    xe = x[nb:].reshape(n, 6)
    lp = em.loop
    want_v = epll_averaged_rhs(z[:n] / math.sqrt(3), *xe[:, :3].T, lp.k1, lp.k2_v, lp.k3_v)
    want_i = epll_averaged_rhs(cur / math.sqrt(3), *xe[:, 3:].T, lp.k1, lp.k2_i, lp.k3_i)
    want = np.stack([*want_v, *want_i], axis=1).reshape(-1)
    np.testing.assert_allclose(out[nb:], want, rtol=1e-10, atol=1e-9 * np.max(np.abs(want)))


def test_gains_and_locked_state_are_the_emt_backends():
    from droopdesign.simulate import emt

    cfg, system = _prepare(_doc())
    op = operating_point(system)
    spec = _spec(300.0)
    em = build_epll_model(cfg, system, epll=spec)
    sc = SimulationSpec(backend="emt", measurement="epll", epll=spec)
    mdl = emt._model(cfg, system, op, sc, emt._topology(cfg, system))
    np.testing.assert_allclose(em.loop.k2_v, mdl.gains_v.k2, rtol=1e-12)
    np.testing.assert_allclose(em.loop.k3_v, mdl.gains_v.k3, rtol=1e-12)
    np.testing.assert_allclose(em.loop.k2_i, mdl.gains_i.k2, rtol=1e-9)
    np.testing.assert_allclose(em.loop.k3_i, mdl.gains_i.k3, rtol=1e-9)
    np.testing.assert_allclose(em.loop.k1, mdl.gains_i.k1, rtol=1e-12)
    topo = emt._topology(cfg, system)
    y_load = system.network.load_admittance
    net = emt._emt_network(cfg, topo, y_load, set(), cfg.system.omega_rad_s)
    x_emt = emt._initial_state(mdl, net, op)[-6 * system.n :]
    np.testing.assert_allclose(
        np.asarray(em.x0)[em.n_base : em.n_base + 6 * system.n], x_emt, rtol=1e-9, atol=1e-9
    )
    s = em.measured_power(em.x0)
    np.testing.assert_allclose(s, em.op.p_w + 1j * em.op.q_var, rtol=1e-10)


def _emt_identified(cfg, system, spec: EpllSpec, t_end: float = 0.4):
    """EMT run (epll measurement) after a 0.2 % power step of DG2; matrix pencil on the
    derivatives of every inverter's P and Q (which removes the step's offset). The step passes
    the low-pass ([droop] setpoint = "filtered"): under the paper's law its jump of Δω also
    excites the fast network and E-PLL modes (~330 rad/s), which the identification then fits
    among the dominant ones, where the EMT's and the averaged level's differ by more than 5 %."""
    cfg = dataclasses.replace(cfg, setpoint="filtered")
    sc = SimulationSpec(
        backend="emt",
        measurement="epll",
        epll=spec,
        t_end_s=t_end,
        dt_s=2e-4,
        rtol=1e-9,
        atol=1e-7,
        events=(EventSpec(0.02, "p_step_rel", "DG2", 0.002),),
    )
    res = get_simulator("emt", "cvodes").run(cfg, system, operating_point(system), sc)
    assert res.status == "ok", res.message
    i0 = int(np.searchsorted(res.t_s, 0.02)) + 5
    names = [k for k in res.outputs if k.endswith((".p_w", ".q_var")) and not k.startswith("load")]
    sig = np.diff(np.array([res.outputs[k][i0::5] for k in names]), axis=1)
    ident = matrix_pencil(sig, 1e-3, order=12)
    dominant = [
        complex(z)
        for z, en in zip(ident.eigenvalues, ident.energy, strict=True)
        if en >= DOMINANT_ENERGY and z.imag > 1.0
    ]
    return res, dominant


def _least_damped(lam: np.ndarray) -> complex:
    lam = lam[np.abs(lam) > 1e-6]
    return complex(lam[np.argmax(lam.real)])


# measured (docs/epll_model.md): level vs EMT-identified dominant mode
#   case I,  paper's E-PLL (k1 = ωn = 200): +8.15+151.48j vs +9.27+150.30j (1.1 %)
#   case I,  k1 = ωn = 230 (near the boundary): +2.53+158.75j vs +4.38+157.47j (1.4 %)
#   case I,  k1 = ωn = 270 (near the boundary): −7.40+166.25j vs −4.13+165.45j (2.0 %)
#   case I,  k1 = ωn = 300: −16.54+168.57j vs −12.18+169.01j (2.6 %)
#   case II, paper's E-PLL: +6.27+148.37j vs +7.36+147.34j (1.0 %)
EMT_POINTS = [
    ("paper_case1", 200.0, True),
    ("paper_case1", 230.0, True),
    ("paper_case1", 270.0, False),
    ("paper_case1", 300.0, False),
    ("paper_case2", 200.0, True),
]


@pytest.mark.parametrize(
    ("case", "k", "unstable"), EMT_POINTS, ids=[f"{c}-k{k:g}" for c, k, _ in EMT_POINTS]
)
def test_eigenvalues_agree_with_emt_epll_runs(case, k, unstable):
    cfg, system = _prepare(_doc(case))
    spec = _spec(k)
    lam = np.linalg.eigvals(build_epll_model(cfg, system, epll=spec).state_matrix())
    least = _least_damped(lam)
    assert bool(least.real > 0) is unstable, least
    res, dominant = _emt_identified(cfg, system, spec)
    assert len(dominant) >= 2, dominant
    for z in dominant:  # every dominant EMT mode is an eigenvalue of the level, to 5 %
        assert np.min(np.abs(lam - z)) < MODE_REL * abs(z), (z, lam[np.argmin(np.abs(lam - z))])
    # the level's least-damped mode is the EMT's, and the EMT run does what it predicts
    near = min(dominant, key=lambda z: abs(z - least))
    assert abs(near - least) < MODE_REL * abs(near), (near, least)
    assert bool(near.real > 0) is unstable, near
    d = res.outputs["DG1.p_w"] - res.outputs["DG3.p_w"]
    t = res.t_s
    early, late = np.ptp(d[(t > 0.1) & (t < 0.2)]), np.ptp(d[t > 0.3])
    assert bool(late > early) is unstable, (early, late)


def test_first_order_average_misses_the_emt_instability():
    """Pinned finding: without the E-PLL's double-frequency ripple (harmonics = 0) the level
    predicts the paper's case stable (−0.53 ± 136.7j), 11 % from the EMT's +9.27 ± 150.3j."""
    cfg, system = _prepare(_doc())
    lam0 = np.linalg.eigvals(build_epll_model(cfg, system, harmonics=0).state_matrix())
    least = _least_damped(lam0)
    assert least.real < 0 and abs(least - (9.27 + 150.30j)) > 0.1 * 150.6


def test_fast_epll_limit_of_the_average_is_dynamic_network_with_the_same_wf():
    """With k1, ωn → ∞ the first-order average tends to ``dynamic_network`` at the same wf (the
    E-PLL lags vanish); the error falls like 1/k."""
    cfg, system = _prepare(_doc())
    lam_d = np.linalg.eigvals(build_dynamic_model(cfg, system).state_matrix())
    lam_d = lam_d[np.abs(lam_d) < 500]
    errs = []
    for k in (1e3, 1e4, 1e5):
        lam = np.linalg.eigvals(
            build_epll_model(cfg, system, epll=_spec(k), harmonics=0).state_matrix()
        )
        errs.append(max(np.min(np.abs(lam - z)) for z in lam_d))
    assert errs[0] > 5 * errs[1] > 25 * errs[2] and errs[2] < 0.1, errs


def test_fast_single_phase_epll_is_itself_unstable():
    """The ripple model, like EMT, finds the single-phase E-PLL's own parametric instability
    for loop gains near 2ω* (here k1 = ωn = 600: a measurement mode at about +60 1/s), which the
    first-order average cannot have; so the level does not tend to dynamic_network for fast
    gains, and neither does the EMT model."""
    from droopdesign.analysis import modal_analysis

    cfg, system = _prepare(_doc())
    spec = _spec(600.0)
    em = build_epll_model(cfg, system, epll=spec)
    modes = modal_analysis(
        em.state_matrix(),
        em.op.e,
        system.network.inverter_names,
        structural=em.structural_vector(),
        extra_states=em.state_names[3 * system.n :],
    )
    k = int(np.argmax(np.where(modes.structural, -np.inf, np.asarray(modes.eigenvalues).real)))
    assert modes.eigenvalues[k].real > 40 and modes.labels[k] == "measurement"
    sc = SimulationSpec(
        backend="emt",
        measurement="epll",
        epll=spec,
        t_end_s=0.3,
        dt_s=2e-4,
        events=(EventSpec(0.02, "p_step_rel", "DG2", 0.002),),
    )
    res = get_simulator("emt", "cvodes").run(cfg, system, operating_point(system), sc)
    p = res.outputs["DG1.p_w"]
    t = res.t_s
    assert res.status == "diverged" or np.ptp(p[t > 0.25]) > 10 * np.ptp(p[(t > 0.03) & (t < 0.08)])


def test_affine_basis_and_batch_equal_rebuilds():
    from droopdesign.analysis import BatchEvaluator

    cfg, system = _prepare(_doc())
    em = build_epll_model(cfg, system)
    gains = Gains(kp=[4e-4, 6e-4, 5e-4], kv=[3e-4, 7e-4, 5e-4], wf=[60.0, 90.0, 75.4])
    rebuilt = build_epll_model(cfg, dataclasses.replace(system, gains=gains))
    a = em.affine().evaluate(np.asarray(gains.kp), np.asarray(gains.kv), np.asarray(gains.wf))
    np.testing.assert_allclose(a, rebuilt.state_matrix(), rtol=0, atol=1e-9 * np.max(np.abs(a)))
    ev = BatchEvaluator.prepare(system, dynamic=em)
    rng = np.random.default_rng(4)
    kp, kv = 10 ** rng.uniform(-4, -3, (4, 3)), 10 ** rng.uniform(-4, -3, (4, 3))
    wf = rng.uniform(20, 250, (4, 3))
    res = ev.evaluate(kp, kv, wf)
    assert res.eigenvalues.shape == (4, em.x0.size)
    for b in range(4):
        ref = build_epll_model(
            cfg, dataclasses.replace(system, gains=Gains(kp=kp[b], kv=kv[b], wf=wf[b]))
        )
        lam = np.linalg.eigvals(ref.state_matrix())
        lam = lam[np.argsort(np.abs(lam))][1:]  # drop the structural zero
        got, want = match(res.eigenvalues[b, 1:], lam)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-8 * np.max(np.abs(want)))


def _epll_doc(**model) -> dict:
    doc = _doc()
    doc["model"] = {"fidelity": "dynamic_network_epll", **model}
    return doc


def test_config_keys():
    cfg, _ = _prepare(_epll_doc())
    assert cfg.model.epll is None and cfg.model.epll_harmonics == 1
    from droopdesign.model.dynamic_epll import epll_spec

    assert epll_spec(cfg) == cfg.simulation.epll  # falls back to [simulation] epll
    doc = _epll_doc(epll={"k1": 300.0, "wn_rad_s": 300.0}, epll_harmonics=2)
    cfg, _ = _prepare(doc)
    assert epll_spec(cfg) == EpllSpec(k1=300.0, wn_rad_s=300.0)
    assert cfg.model.epll_harmonics == 2
    doc.pop("simulation"), doc.pop("design")
    doc["model"].pop("epll")
    cfg, _ = _prepare(doc)
    assert epll_spec(cfg) == EpllSpec()  # neither table: the paper's E-PLL
    assert cfg.simulation is None
    bad = [
        (_epll_doc(epll={"k": 1.0}), "model.epll.k: unknown key"),
        (_epll_doc(epll={"xi": 0.0}), "model.epll.xi: must be > 0"),
        (_epll_doc(epll_harmonics=4), "model.epll_harmonics: must be an integer from 0 to 3"),
        (_epll_doc(epll_harmonics=1.0), "model.epll_harmonics: must be an integer"),
        (_epll_doc(compare_levels=False), "model.compare_levels"),
    ]
    doc = _doc()
    doc["model"] = {"fidelity": "dynamic_network", "epll_harmonics": 1}
    bad.append((doc, "model.epll_harmonics: only used with fidelity = 'dynamic_network_epll'"))
    for d, msg in bad:
        with pytest.raises(ConfigError, match=msg.replace(".", r"\.")):
            parse_config(to_toml(d))
    # the simulation and the design follow [model] fidelity
    cfg, _ = _prepare(_epll_doc())
    assert cfg.simulation.fidelity == "dynamic_network_epll"
    assert cfg.design.fidelity == "dynamic_network_epll"
    # the phasor backend's measurement is its level's
    doc = _epll_doc()
    doc["simulation"].update(backend="phasor", measurement="lowpass")
    with pytest.raises(ConfigError, match=r"simulation\.measurement: the phasor backend at"):
        parse_config(to_toml(doc))
    doc["simulation"]["measurement"] = "epll"
    assert parse_config(to_toml(doc)).simulation.measurement == "epll"
    doc["simulation"]["fidelity"] = "dynamic_network"
    with pytest.raises(ConfigError, match=r"low-pass only"):
        parse_config(to_toml(doc))
    # EMT at the E-PLL level measures with the E-PLLs unless told otherwise
    doc = _epll_doc()
    doc["simulation"].pop("measurement")
    assert parse_config(to_toml(doc)).simulation.measurement == "epll"
    # and a phasor run of the level integrates the level's E-PLLs ([model] epll)
    from droopdesign.pipeline.simulate import scenario_for

    doc = _epll_doc(epll={"k1": 300.0, "wn_rad_s": 300.0})
    doc["simulation"].update(backend="phasor", measurement="epll")
    cfg = parse_config(to_toml(doc))
    assert cfg.simulation.epll != epll_spec(cfg)
    sc, notes = scenario_for(cfg)
    assert sc.epll == epll_spec(cfg) and any("[model] epll" in n for n in notes)


def test_analysis_at_the_epll_level():
    from droopdesign.analysis.modes import MODE_GROUPS
    from droopdesign.pipeline import run_analysis

    an = run_analysis(parse_config(to_toml(_epll_doc())))
    assert an.fidelity == "dynamic_network_epll" and "dynamic_network_epll" in an.levels
    assert "dynamic_network" in an.levels and an.level("dynamic_network").level == "dynamic_network"
    assert (
        an.primary.modes is an.level("dynamic_network_epll").modes
        and an.primary.state_names == an.level("dynamic_network_epll").model.state_names
    )
    assert an.trust.level == "dynamic_network_epll" and an.trust.trusted is False
    assert an.trust.decay_dynamic < 0 < an.trust.decay_quasi_static  # E-PLL tips it over
    modes = an.level("dynamic_network_epll").modes
    gp = np.asarray(modes.group_participation)
    assert (
        gp.shape == (modes.eigenvalues.size, len(MODE_GROUPS)) and MODE_GROUPS[-1] == "measurement"
    )
    np.testing.assert_allclose(gp.sum(axis=1), 1.0)
    lam = np.asarray(modes.eigenvalues)
    k = int(np.argmin(np.abs(lam - (8.148 + 151.475j))))
    assert abs(lam[k] - (8.148 + 151.475j)) < 0.01 and modes.labels[k] == "droop"
    assert "measurement" in modes.labels and "voltage" in modes.labels
    epll_states = [s for s in modes.participation_states if s.startswith(MEASUREMENT_PREFIX)]
    assert len(epll_states) == 18 * 3
    # the sensitivities of the level, against central differences of rebuilt models
    system = an.system
    sens = an.level("dynamic_network_epll").sensitivities
    base = np.array([system.gains.kp, system.gains.kv, system.gains.wf])
    for j in range(3):
        h = 1e-5 * base[j, 1]
        vals = []
        for sign in (1.0, -1.0):
            b = base.copy()
            b[j, 1] += sign * h
            pert = np.linalg.eigvals(
                build_epll_model(
                    an.config, dataclasses.replace(system, gains=Gains(*b))
                ).state_matrix()
            )
            vals.append(pert[np.argmin(np.abs(pert - lam[k]))])
        fd = (vals[0] - vals[1]) / (2 * h)
        assert abs(sens[k, 1, j] - fd) < 1e-5 * abs(fd), (j, sens[k, 1, j], fd)
