"""The batched evaluator equals the one-design-at-a-time path."""

from __future__ import annotations

import numpy as np
import pytest
from netgen import random_network_doc, to_toml
from refmodel import match

from droopdesign.analysis import evaluate_batch, modal_analysis
from droopdesign.config import load_config, parse_config
from droopdesign.model import Gains, operating_point, state_matrix, system_from_config


def _single(system, kp, kv, wf):
    s = system.with_gains(Gains(kp=kp, kv=kv, wf=wf))
    op = operating_point(s)
    a = state_matrix(op.e, s.network.y_reduced, kp, kv / s.basis_scale, wf)
    return a, modal_analysis(a, op.e, s.network.inverter_names)


def _random_gains(rng, batch, n):
    kp = 10 ** rng.uniform(-4.3, -3.0, (batch, n))
    kv = 10 ** rng.uniform(-4.3, -3.0, (batch, n))
    wf = rng.uniform(10, 300, (batch, n))
    return kp, kv, wf


@pytest.mark.parametrize("mode", ["dispatch", "droop"])
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_batch_equals_single(mode, seed):
    rng = np.random.default_rng(seed)
    system = system_from_config(parse_config(to_toml(random_network_doc(rng, mode))))
    batch = 12
    kp, kv, wf = _random_gains(rng, batch, system.n)
    res = evaluate_batch(system, kp, kv, wf)
    assert res.a.shape == (batch, 3 * system.n, 3 * system.n)
    assert res.eigenvalues.shape == (batch, 3 * system.n)
    assert res.ok.all()
    for b in range(batch):
        a, modes = _single(system, kp[b], kv[b], wf[b])
        np.testing.assert_allclose(res.a[b], a, rtol=0, atol=1e-10 * np.max(np.abs(a)))
        lam = np.asarray(modes.eigenvalues)[~modes.structural]
        got, want = match(res.eigenvalues[b, 1:], lam)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-8 * np.max(np.abs(want)))
        assert res.min_damping[b] == pytest.approx(modes.min_damping, rel=1e-7, abs=1e-10)
        assert res.decay_rate[b] == pytest.approx(modes.decay_rate, rel=1e-7, abs=1e-8)


def test_shared_gains_broadcast_and_paper_case():
    system = system_from_config(load_config("configs/paper_case1.toml"))
    kp = np.array([5e-4, 1e-3])
    res = evaluate_batch(system, kp, np.full(2, 5e-4), np.full(2, 75.4))
    for b in range(2):
        _, modes = _single(system, np.full(3, kp[b]), np.full(3, 5e-4), np.full(3, 75.4))
        assert res.min_damping[b] == pytest.approx(modes.min_damping, rel=1e-9)


def test_droop_batch_flags_designs_without_operating_point():
    rng = np.random.default_rng(11)
    doc = random_network_doc(rng, "droop", n_inv=3)
    for inv in doc["inverters"]:
        inv["q_var"] = 0.0  # Q0 = 0: each inverter's Q is a few kvar away from its set-point
    system = system_from_config(parse_config(to_toml(doc)))
    kp = np.full((3, 3), 5e-4)
    kv = np.array([[5e-4] * 3, [5.0] * 3, [5e-4] * 3])  # kv = 5 V/var collapses the voltage
    wf = np.full((3, 3), 75.4)
    res = evaluate_batch(system, kp, kv, wf)
    assert res.ok.tolist() == [True, False, True]
    assert np.isnan(res.eigenvalues[1]).all() and np.isnan(res.min_damping[1])
    np.testing.assert_allclose(res.eigenvalues[0], res.eigenvalues[2])
