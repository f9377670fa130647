"""The three-phase EMT backend against independent references.

References used here, none of which shares numerics with `droopdesign.simulate.emt`:

- a dynamic-phasor (rotating-frame R-L) model of the paper's network written below, which is an
  exact equivalent of a balanced abc circuit: the EMT run must follow it over the whole run;
- the droop equilibrium with every reactance evaluated at the equilibrium frequency, solved below
  from the raw TOML document: the EMT run must settle to it;
- the quasi-static ``phasor`` backend: it neglects the line dynamics and evaluates reactances at
  the nominal frequency, so it agrees only in the settled values (to ~1 % of the step, the
  reactance change with a 0.06 % frequency shift) and roughly in the transient.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from netgen import random_network_doc, to_toml
from scipy.integrate import solve_ivp
from scipy.optimize import fsolve
from twosolvers import assert_solvers_agree

from droopdesign.config import EpllSpec, EventSpec, SimulationSpec, parse_config
from droopdesign.errors import ConfigError
from droopdesign.model import operating_point, system_from_config
from droopdesign.network import build_network
from droopdesign.simulate import get_simulator

ROOT = Path(__file__).resolve().parents[1]
QUANTITIES = ("p_w", "q_var", "v_ll_v", "f_hz")
STEPS = (EventSpec(0.5, "p_step_rel", "DG2", 0.10), EventSpec(0.5, "q_step_rel", "DG3", 0.10))


def _prepare(doc: dict):
    cfg = parse_config(to_toml(doc))
    system = system_from_config(cfg)
    return cfg, system, operating_point(system)


def _paper_doc() -> dict:
    return tomllib.loads((ROOT / "configs" / "paper_case1.toml").read_text())


def _scenario(**kw) -> SimulationSpec:
    base = {"backend": "emt", "t_end_s": 1.0, "dt_s": 1e-4, "events": STEPS}
    return dataclasses.replace(SimulationSpec(), **{**base, **kw})


def _y_reduced_at(
    doc: dict, w_rel: float, load_scale: dict | None = None, tripped: tuple = ()
) -> np.ndarray:
    """Kron-reduced Y (S) with every reactance and susceptance at w_rel × nominal frequency;
    lines are named "from-to" and the `tripped` ones left out."""
    names = [b["name"] for b in doc["buses"]]
    idx = {n: k for k, n in enumerate(names)}
    y = np.zeros((len(names), len(names)), complex)
    for ln in doc["lines"]:
        if f"{ln['from']}-{ln['to']}" in tripped:
            continue
        a, b = idx[ln["from"]], idx[ln["to"]]
        ys = 1 / complex(ln["r_ohm"], ln["x_ohm"] * w_rel)
        sh = 0.5j * ln.get("b_siemens", 0.0) * w_rel
        y[a, a] += ys + sh
        y[b, b] += ys + sh
        y[a, b] -= ys
        y[b, a] -= ys
    v2 = doc["system"]["voltage_v"] ** 2
    for k, bus in enumerate(doc["buses"]):
        if "load" not in bus:
            continue
        s = (load_scale or {}).get(bus["name"], 1.0) * complex(
            bus["load"]["p_w"], bus["load"]["q_var"]
        )
        if s == 0:
            continue
        if s.real == 0 and s.imag < 0:  # pure capacitor
            y[k, k] += -1j * s.imag / v2 * w_rel
            continue
        z = v2 / np.conj(s)  # R + jX at nominal frequency
        x = z.imag * w_rel if z.imag >= 0 else z.imag / w_rel  # inductor or capacitor
        y[k, k] += 1 / complex(z.real, x)
    inv = [idx[i["bus"]] for i in doc["inverters"]]
    oth = [k for k in range(len(names)) if k not in inv]
    yr = y[np.ix_(inv, inv)]
    if oth:
        yr = yr - y[np.ix_(inv, oth)] @ np.linalg.solve(y[np.ix_(oth, oth)], y[np.ix_(oth, inv)])
    return yr


def _settled_reference(
    doc, system, op, p0, q0, load_scale=None, tripped=()
) -> dict[str, np.ndarray]:
    """Droop equilibrium for set-points p0, q0 with frequency-dependent reactances."""
    n = system.n
    kp, kv = system.gains.kp, system.gains.kv / system.basis_scale
    w_nom = system.omega_nom

    def powers(u):
        th = np.concatenate([[0.0], u[: n - 1]])
        e = u[n - 1 : 2 * n - 1] * np.exp(1j * th)
        return e, e * np.conj(_y_reduced_at(doc, u[-1] / w_nom, load_scale, tripped) @ e)

    def f(u):
        e, s = powers(u)
        return np.concatenate(
            [
                (op.omega0 - u[-1]) / kp - (s.real - p0),
                (op.e0_ll_v - np.abs(e)) / kv - (s.imag - q0),
            ]
        )

    u0 = np.concatenate([np.angle(op.e[1:] / op.e[0]), np.abs(op.e), [op.omega_rad_s]])
    u = fsolve(f, u0, xtol=1e-13)
    assert np.max(np.abs(f(u))) < 1e-6
    e, s = powers(u)
    return {
        "p_w": s.real,
        "q_var": s.imag,
        "v_ll_v": np.abs(e),
        "f_hz": np.full(n, u[-1] / (2 * np.pi)),
    }


def _dynamic_phasor_reference(doc, system, op, t_s) -> dict[str, np.ndarray]:
    """The paper case (every bus has an inverter, no shunt capacitance) as a rotating-frame
    model: phase-a rms phasors V = E/√3·e^{jδ}, L·dI/dt = V_from − V_to − (R + jω*L)·I for every
    line and load branch, S = 3·V·conj(I_inv). Exact for a balanced abc circuit. The paper's
    droop law ω = ω0 − kp·(P_m − P0): at the set-point step Δω and E jump by kp·ΔP0, kv·ΔQ0."""
    names = [b["name"] for b in doc["buses"]]
    idx = {n: k for k, n in enumerate(names)}
    w_nom = 2 * math.pi * doc["system"]["frequency_hz"]
    v2 = doc["system"]["voltage_v"] ** 2
    br = []  # (from, to or -1, R, L)
    for ln in doc["lines"]:
        br.append((idx[ln["from"]], idx[ln["to"]], ln["r_ohm"], ln["x_ohm"] / w_nom))
    for k, bus in enumerate(doc["buses"]):
        z = v2 / complex(bus["load"]["p_w"], -bus["load"]["q_var"])
        br.append((k, -1, z.real, z.imag / w_nom))
    inv_of = {idx[i["bus"]]: k for k, i in enumerate(doc["inverters"])}
    n, nb = system.n, len(br)
    inc = np.zeros((nb, n))
    for j, (a, b, _, _) in enumerate(br):
        inc[j, inv_of[a]] = 1
        if b >= 0:
            inc[j, inv_of[b]] = -1
    r = np.array([b[2] for b in br])
    ell = np.array([b[3] for b in br])
    ws = op.omega_rad_s
    g = system.gains
    p0 = np.array(op.p0_w)
    q0 = np.array(op.q0_var)
    p1, q1 = p0.copy(), q0.copy()
    p1[1] += 0.1 * abs(op.p0_w[1])
    q1[2] += 0.1 * abs(op.q0_var[2])

    def unpack(x):
        dw, e, dl = x[0 : 3 * n : 3], x[1 : 3 * n : 3], x[2 : 3 * n : 3]
        cur = x[3 * n : 3 * n + nb] + 1j * x[3 * n + nb :]
        v = e / math.sqrt(3) * np.exp(1j * dl)
        s = 3 * v * np.conj(inc.T @ cur)
        return dw, e, v, cur, s

    def rhs(t, x):
        dw, e, v, cur, s = unpack(x)
        pp, qq = (p1, q1) if t >= 0.5 else (p0, q0)
        di = (inc @ v - (r + 1j * ws * ell) * cur) / ell
        out = np.empty_like(x)
        out[0 : 3 * n : 3] = -g.wf * (dw + ws - op.omega0) - g.kp * g.wf * (s.real - pp)
        out[1 : 3 * n : 3] = -g.wf * (e - op.e0_ll_v) - g.kv * g.wf * (s.imag - qq)
        out[2 : 3 * n : 3] = dw
        out[3 * n : 3 * n + nb], out[3 * n + nb :] = di.real, di.imag
        return out

    x = np.empty(3 * n + 2 * nb)
    x[0 : 3 * n : 3], x[1 : 3 * n : 3], x[2 : 3 * n : 3] = 0, np.abs(op.e), np.angle(op.e)
    i0 = inc @ (op.e / math.sqrt(3)) / (r + 1j * ws * ell)
    x[3 * n : 3 * n + nb], x[3 * n + nb :] = i0.real, i0.imag
    rows = []
    for a, b in ((0.0, 0.5), (0.5, t_s[-1])):
        sel = t_s[(t_s >= a) & (t_s <= b)] if a == 0 else t_s[(t_s > a) & (t_s <= b)]
        if a > 0:  # P_m, Q_m continuous: ω and E move with the set-points at once
            x[0 : 3 * n : 3] += g.kp * (p1 - p0)
            x[1 : 3 * n : 3] += g.kv * (q1 - q0)
        sol = solve_ivp(rhs, (a, b), x, method="DOP853", t_eval=sel, rtol=1e-11, atol=1e-9)
        x = sol.y[:, -1].copy()
        rows.append(sol.y.T)
    xs = np.concatenate(rows)
    out = {}
    for k, name in enumerate(i["name"] for i in doc["inverters"]):
        s = np.array([unpack(xx)[4][k] for xx in xs])
        out[f"{name}.p_w"], out[f"{name}.q_var"] = s.real, s.imag
        out[f"{name}.v_ll_v"] = xs[:, 3 * k + 1]
        out[f"{name}.f_hz"] = (xs[:, 3 * k] + ws) / (2 * math.pi)
    return out


def _step_sizes(res, names) -> dict[str, float]:
    """Largest change of each quantity over the inverters in a run (the 'step')."""
    return {
        q: max(abs(res.outputs[f"{m}.{q}"][-1] - res.outputs[f"{m}.{q}"][0]) for m in names)
        for q in QUANTITIES
    }


def _settled_errors(res, ref, names, steps) -> dict[str, float]:
    """Worst |final EMT − reference| over the inverters, as a fraction of the step."""
    return {
        q: max(abs(res.outputs[f"{m}.{q}"][-1] - ref[q][k]) for k, m in enumerate(names)) / steps[q]
        for q in QUANTITIES
    }


@pytest.fixture(scope="module")
def paper():
    doc = _paper_doc()
    cfg, system, op = _prepare(doc)
    phasor = get_simulator("phasor", "cvodes").run(
        cfg, system, op, dataclasses.replace(_scenario(), backend="phasor")
    )
    assert phasor.status == "ok"
    p0, q0 = np.array(op.p0_w), np.array(op.q0_var)
    p0[1] += 0.1 * abs(op.p0_w[1])
    q0[2] += 0.1 * abs(op.q0_var[2])
    ref = _settled_reference(doc, system, op, p0, q0)
    return doc, cfg, system, op, phasor, ref


def test_lowpass_follows_dynamic_phasor_and_settles_like_phasor_backend(paper):
    doc, cfg, system, op, phasor, ref = paper
    res = get_simulator("emt", "cvodes").run(cfg, system, op, _scenario())
    assert res.status == "ok", res.message
    assert res.backend == "emt/cvodes"
    np.testing.assert_array_equal(res.t_s, phasor.t_s)
    names = system.network.inverter_names
    steps = _step_sizes(phasor, names)
    # the whole trajectory equals the exact rotating-frame model of the same circuit
    dyn = _dynamic_phasor_reference(doc, system, op, res.t_s)
    for m in names:
        for q in QUANTITIES:
            dev = np.max(np.abs(res.outputs[f"{m}.{q}"] - dyn[f"{m}.{q}"])) / steps[q]
            assert dev < 2e-4, (m, q, dev)
    # settles to the equilibrium with reactances at the new frequency ...
    for q, err in _settled_errors(res, ref, names, steps).items():
        assert err < 1e-3, (q, err)
    # ... which is within 2 % of the step of the quasi-static phasor run's (X at nominal f)
    late = res.t_s >= 0.7
    before = res.t_s < 0.5
    for m in names:
        for q in QUANTITIES:
            a, b = res.outputs[f"{m}.{q}"], phasor.outputs[f"{m}.{q}"]
            assert abs(a[-1] - b[-1]) < 0.02 * steps[q], (m, q)
            assert np.max(np.abs(a[late] - b[late])) < 0.02 * steps[q], (m, q)
            assert np.max(np.abs(a[before] - b[before])) < 2e-5 * steps[q], (m, q)
            # in the transient they differ by the line dynamics the quasi-static model
            # neglects (up to about one step for ~10 ms: the paper's law moves E and ω at the
            # set-point step at once, which the R-L lines follow over their L/R); the exact
            # comparison above covers the transient
    # load powers: instantaneous, balanced, at the load impedances
    for bus, y in zip(("1", "2", "3"), system.network.load_admittance, strict=True):
        v = phasor.outputs[f"DG{bus}.v_ll_v"][0]
        s = v**2 * np.conj(y)
        assert res.outputs[f"load@{bus}.p_w"][0] == pytest.approx(s.real, rel=1e-9)
        assert res.outputs[f"load@{bus}.q_var"][0] == pytest.approx(s.imag, rel=1e-9)


def test_epll_settles_and_estimates_frequency_and_amplitude(paper):
    doc, cfg, system, op, phasor, ref = paper
    # a faster E-PLL than the paper's (see test_paper_epll_destabilizes_case1), A0 = phase peak
    spec = EpllSpec(a0_v=480.0 * math.sqrt(2 / 3), k1=300.0, xi=0.85, wn_rad_s=300.0)
    res = get_simulator("emt", "cvodes").run(
        cfg, system, op, _scenario(measurement="epll", epll=spec)
    )
    assert res.status == "ok", res.message
    names = system.network.inverter_names
    steps = _step_sizes(phasor, names)
    for q, err in _settled_errors(res, ref, names, steps).items():
        assert err < 0.01, (q, err)
    for k, m in enumerate(names):
        # before the step: locked, at the equilibrium
        assert abs(res.outputs[f"{m}.p_w"][4999] - op.p_w[k]) < 1e-5 * steps["p_w"]
        f_est, amp = res.outputs[f"{m}.epll_f_hz"], res.outputs[f"{m}.epll_v_amp_v"]
        assert f_est[-1] == pytest.approx(res.outputs[f"{m}.f_hz"][-1], abs=1e-3 * steps["f_hz"])
        v_peak = math.sqrt(2 / 3) * res.outputs[f"{m}.v_ll_v"][-1]
        assert amp[-1] == pytest.approx(v_peak, rel=1e-6)
        assert amp[0] == pytest.approx(math.sqrt(2 / 3) * abs(op.e[k]), rel=1e-12)


def test_paper_epll_destabilizes_case1(paper):
    """A finding, pinned: the paper's E-PLL (ωn = 200 rad/s, k1 = 200) in series with the wf
    low-pass adds enough lag to make the ζ ≈ 0.27 droop mode (−36.5 ± 132j) grow."""
    doc, cfg, system, op, phasor, ref = paper
    res = get_simulator("emt", "cvodes").run(
        cfg, system, op, _scenario(measurement="epll", t_end_s=0.8)
    )
    assert res.status in ("ok", "diverged")
    x = res.outputs["DG1.f_hz"] - res.outputs["DG3.f_hz"]
    early = np.max(np.abs(x[(res.t_s > 0.55) & (res.t_s < 0.65)]))
    late = np.max(np.abs(x[(res.t_s > 0.7) & (res.t_s < 0.8)]))
    assert late > 1.5 * early


@pytest.mark.parametrize("measurement", ["lowpass", "epll"])
def test_equilibrium_stays_put(paper, measurement):
    doc, cfg, system, op, phasor, ref = paper
    res = get_simulator("emt", "cvodes").run(
        cfg, system, op, _scenario(measurement=measurement, t_end_s=0.1, events=())
    )
    assert res.status == "ok"
    for k, m in enumerate(system.network.inverter_names):
        p, q = res.outputs[f"{m}.p_w"], res.outputs[f"{m}.q_var"]
        s = abs(complex(op.p_w[k], op.q_var[k]))
        assert np.max(np.abs(p - op.p_w[k])) < 1e-6 * s  # no 120 Hz ripple: balanced
        assert np.max(np.abs(q - op.q_var[k])) < 1e-6 * s
        assert np.ptp(res.outputs[f"{m}.f_hz"]) < 1e-6


def _random_doc() -> dict:
    """A dispatch-mode random network with a load-only bus and a pi-section line."""
    for seed in range(200):
        doc = random_network_doc(np.random.default_rng(seed), "dispatch", n_inv=3)
        inv_buses = {i["bus"] for i in doc["inverters"]}
        load_only = [b for b in doc["buses"] if b["name"] not in inv_buses and "load" in b]
        if load_only and any(ln.get("b_siemens", 0) > 0 for ln in doc["lines"]):
            return doc
    raise AssertionError("no suitable random network")


def test_random_network_with_load_bus_and_pi_line_against_phasor():
    doc = _random_doc()
    cfg, system, op = _prepare(doc)
    inv_buses = {i["bus"] for i in doc["inverters"]}
    bus = next(b["name"] for b in doc["buses"] if b["name"] not in inv_buses and "load" in b)
    events = (EventSpec(0.1, "p_step_rel", "G0", 0.2), EventSpec(0.3, "load_scale", bus, 1.5))
    sc = _scenario(t_end_s=1.2, dt_s=2e-4, events=events)
    res = get_simulator("emt", "cvodes").run(cfg, system, op, sc)
    phasor = get_simulator("phasor", "cvodes").run(
        cfg, system, op, dataclasses.replace(sc, backend="phasor")
    )
    assert res.status == "ok" and phasor.status == "ok", (res.message, phasor.message)
    names = system.network.inverter_names
    steps = _step_sizes(phasor, names)
    before = res.t_s < 0.1
    for k, m in enumerate(names):  # starts at the equilibrium and stays there
        assert np.ptp(res.outputs[f"{m}.p_w"][before]) < 1e-5 * steps["p_w"]
        assert res.outputs[f"{m}.q_var"][0] == pytest.approx(op.q_var[k], abs=1e-6 * steps["q_var"])
    p0, q0 = np.array(op.p0_w), np.array(op.q0_var)
    p0[0] += 0.2 * abs(op.p0_w[0])
    ref = _settled_reference(doc, system, op, p0, q0, load_scale={bus: 1.5})
    for q, err in _settled_errors(res, ref, names, steps).items():
        assert err < 0.01, (q, err)
    for m in names:
        for q in QUANTITIES:
            a, b = res.outputs[f"{m}.{q}"][-1], phasor.outputs[f"{m}.{q}"][-1]
            assert abs(a - b) < 0.03 * steps[q], (m, q)


def test_cvodes_and_scipy_agree_on_random_network():
    doc = _random_doc()
    cfg, system, op = _prepare(doc)
    sc = _scenario(t_end_s=0.15, dt_s=5e-4, events=(EventSpec(0.02, "p_step_rel", "G1", 0.2),))
    # within each solver's own error estimate (tests/twosolvers.py; measured 3-30x under it,
    # every output moving ≥ 100x it): CVODES' error here is 40 × rtol of a load's Q
    _, b = assert_solvers_agree(
        lambda solver, spec: get_simulator("emt", solver).run(cfg, system, op, spec), sc
    )
    assert b.backend == "emt/scipy"


def test_unstable_design_reports_divergence_not_exception():
    doc = _paper_doc()
    doc["droop"]["kp"] = 50 * doc["droop"]["kp"]
    cfg, system, op = _prepare(doc)
    res = get_simulator("emt", "cvodes").run(cfg, system, op, _scenario(t_end_s=1.0))
    assert res.status in ("ok", "diverged", "failed")
    if res.status == "ok":  # then the oscillation grows
        x = res.outputs["DG1.f_hz"] - res.outputs["DG3.f_hz"]
        k = x.size // 2
        assert np.max(np.abs(x[k:])) > 10 * np.max(np.abs(x[k // 2 : k]))
    else:
        assert res.message
        assert res.t_s.size == res.states.shape[0] == res.outputs["DG1.p_w"].size


def test_line_trip_at_a_load_bus_settles_to_the_post_trip_equilibrium():
    """A trip next to a bus whose voltage is algebraic (the KCL projection of the currents)."""
    doc = _random_doc()
    cfg, system, op = _prepare(doc)
    inv_buses = {i["bus"] for i in doc["inverters"]}
    load_only = {b["name"] for b in doc["buses"] if b["name"] not in inv_buses and "load" in b}
    line = None
    for ln in doc["lines"]:
        name = f"{ln['from']}-{ln['to']}"
        if {ln["from"], ln["to"]} & load_only and ln.get("b_siemens", 0) == 0:
            try:
                build_network(cfg, tripped={name})
            except ConfigError:
                continue
            line = name
            break
    assert line is not None
    sc = _scenario(t_end_s=1.0, dt_s=2e-4, events=(EventSpec(0.2, "trip", line, 1.0),))
    res = get_simulator("emt", "cvodes").run(cfg, system, op, sc)
    assert res.status == "ok", res.message
    names = system.network.inverter_names
    ref = _settled_reference(
        doc, system, op, np.array(op.p0_w), np.array(op.q0_var), tripped=(line,)
    )
    steps = {
        q: max(max(abs(ref[q][k] - res.outputs[f"{m}.{q}"][0]) for k, m in enumerate(names)), 1e-9)
        for q in QUANTITIES
    }
    for q, err in _settled_errors(res, ref, names, steps).items():
        assert err < 0.01, (q, err)
