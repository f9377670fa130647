"""Today's levels as compositions (issue 22, items 1–2): every preset, on every shipped config
where its level builds (and the E-PLL-as-the-filter variant of each) and on random networks,
against the level's own model, an independent formulation (the level's hand-built A and its
own numpy right-hand side):

- the same states (by name: a bijection), the same equilibrium, the same right-hand side at a
  perturbed state (to rounding);
- the derived A (the exact Jacobian of the composed right-hand side, its gain polynomial
  recovered) equals the level's A at the config's gains and, in ``dispatch`` mode (where the
  equilibrium does not move with them), at other gains, entry by entry, and so do the
  eigenvalues, to the tolerance derived below;
- the batched evaluator on the derived basis gives the level's eigenvalues.

Tolerance. The hand linearizations drop the terms of the Jacobian that vanish at an exact
equilibrium (e.g. d|E|/dt·∂(e/|e|)/∂e), the derived A keeps them: at an equilibrium solved to a
residual r (the outer rows of f(x0), V/s) the two differ by at most r/|e| on the 4n entries of
the inverters' (e_d, e_q) blocks, so ‖ΔA‖₂ ≤ 2√n·r/min|e| =: δ (in ``dispatch`` mode r is
rounding, in ``droop`` mode the power flow's Newton tolerance, δ ≈ 3e-9 1/s on the Pogaku
configs). Entries: |ΔA| ≤ 2·δ + 1e-12·max|A|. Eigenvalues (first-order perturbation):
|Δλ_k| ≤ κ_k·2δ + 1e-9·max(|λ_k|, 1e-3·max|λ|), κ_k the eigenvalue's condition number.
"""

from __future__ import annotations

import glob
import tomllib

import numpy as np
import pytest
from conftest import CONFIGS
from netgen import random_network_doc, to_toml, without_capacitance
from refmodel import match

from droopdesign import names
from droopdesign.analysis import BatchEvaluator
from droopdesign.config import parse_config
from droopdesign.errors import ConfigError
from droopdesign.model import Gains, system_from_config
from droopdesign.model.levels import build_level
from droopdesign.model.presets import ComposedLevel, build_preset, level_preset

FILTER_EPLL = {"a0_v": 480.0 * np.sqrt(2.0 / 3.0), "chain": "three_phase", "filter": "epll"}


def _doc(path: str) -> dict:
    """A shipped config's document; its grid-following units (which no hand linearization
    models: their levels are the compositions) as the droop inverters of the same entries, the
    all-grid-forming network the hand levels are held on (`import --sgen-as grid_forming`)."""
    doc = tomllib.loads(open(path).read())
    doc.pop("design", None)
    doc.pop("sweep", None)
    for inv in doc.get("inverters", []):
        inv.pop("grid_following", None)
    return doc


def _config(doc: dict, level: str, epll: dict | None = None, name: str = "test"):
    doc = dict(doc)
    model = dict(doc.get("model", {}))
    model["fidelity"] = level
    if epll is not None:
        model["epll"] = epll
    doc["model"] = model
    return parse_config(to_toml(doc), name)


def _cases():
    out = []
    for path in sorted(glob.glob(str(CONFIGS / "*.toml"))):
        stem = path.rsplit("/", 1)[-1][:-5]
        out += [(stem, level, None) for level in names.LEVEL_NAMES]
        out.append((stem, names.DYNAMIC_NETWORK_EPLL, "filter"))
    return out


def _pair(doc: dict, level: str, epll: dict | None, name: str):
    config = _config(doc, level, epll, name)
    system = system_from_config(config)
    try:
        hand = build_level(level, config, system)
    except ConfigError as exc:  # the level does not apply to this config
        pytest.skip(f"{level} does not apply: {exc}")
    return config, system, hand, build_preset(level_preset(level, config), config, system)


def _permutation(composed: ComposedLevel, hand) -> np.ndarray:
    perm = np.array([composed.state_names.index(s) for s in hand.state_names])
    assert sorted(perm.tolist()) == list(range(len(perm))), "the states are not a bijection"
    return perm


def _delta(composed: ComposedLevel) -> float:
    """δ of the module docstring: 2√n·r/min|e| from the equilibrium's residual."""
    model = composed.model
    n = model.n
    r = np.abs(model.rhs(model.x0)[model.groups[0].offset : model.groups[0].size]).max()
    e = np.abs(model.eq.e)
    return 2.0 * np.sqrt(n) * r / e.min()


def _assert_same_spectrum(a: np.ndarray, ref: np.ndarray, delta: float) -> float:
    lam_ref, vec = np.linalg.eig(ref)
    left = np.linalg.inv(vec).conj().T
    kappa = np.linalg.norm(left, axis=0) * np.linalg.norm(vec, axis=0)
    kappa /= np.abs(np.sum(left.conj() * vec, axis=0))
    lam, lam_r = match(np.linalg.eigvals(a), lam_ref)
    order = np.array([int(np.argmin(np.abs(lam_ref - x))) for x in lam_r])
    floor = np.maximum(np.abs(lam_r), 1e-3 * np.max(np.abs(lam_r)))
    tol = kappa[order] * 2.0 * delta + 1e-9 * floor
    err = np.abs(lam - lam_r)
    assert np.all(err <= tol), f"eigenvalues differ by {np.max(err / tol):.3g} × the tolerance"
    return float(np.max(err / floor))


def _check(composed: ComposedLevel, hand, system) -> None:
    perm = _permutation(composed, hand)
    np.testing.assert_allclose(
        composed.x0[perm], hand.x0, rtol=0, atol=1e-12 * np.abs(hand.x0).max()
    )
    rng = np.random.default_rng(5)
    x = np.asarray(hand.x0) + 1e-3 * np.maximum(np.abs(hand.x0), 1.0) * rng.standard_normal(
        perm.size
    )
    xc = np.empty_like(x)
    xc[perm] = x
    f_hand = hand.rhs(x)
    np.testing.assert_allclose(
        composed.rhs(xc)[perm], f_hand, rtol=0, atol=1e-11 * np.abs(f_hand).max()
    )
    delta = _delta(composed)
    g = system.gains
    # other gains only where the equilibrium does not move with them (dispatch mode)
    for scale in (1.0, 0.7) if system.mode == "dispatch" else (1.0,):
        gains = Gains(g.kp * scale, g.kv / scale, g.wf * scale)
        a = composed.state_matrix(gains)[np.ix_(perm, perm)]
        ref = hand.state_matrix(gains)
        np.testing.assert_allclose(a, ref, rtol=0, atol=2 * delta + 1e-12 * np.abs(ref).max())
        _assert_same_spectrum(a, ref, delta)


@pytest.mark.parametrize(("stem", "level", "variant"), _cases(), ids=str)
def test_preset_is_the_level_on_the_shipped_configs(stem, level, variant):
    epll = FILTER_EPLL if variant else None
    _, system, hand, composed = _pair(_doc(str(CONFIGS / f"{stem}.toml")), level, epll, stem)
    _check(composed, hand, system)


@pytest.mark.parametrize("mode", ["dispatch", "droop"])
@pytest.mark.parametrize("seed", [3, 17, 29])
@pytest.mark.parametrize(
    ("level", "variant"),
    [
        (names.QUASI_STATIC, None),
        (names.DYNAMIC_NETWORK, None),
        (names.DYNAMIC_NETWORK_EPLL, None),
        (names.DYNAMIC_NETWORK_EPLL, "filter"),
    ],
)
def test_preset_is_the_level_on_random_networks(level, variant, seed, mode):
    doc = random_network_doc(np.random.default_rng(seed), mode)
    if names.level_info(level).network_dynamics:
        doc = without_capacitance(doc)
    _, system, hand, composed = _pair(doc, level, FILTER_EPLL if variant else None, f"rand{seed}")
    _check(composed, hand, system)


@pytest.mark.parametrize("level", [names.DYNAMIC_NETWORK, names.DYNAMIC_NETWORK_EPLL])
def test_the_evaluator_on_the_derived_basis_gives_the_levels_eigenvalues(level):
    _, system, hand, composed = _pair(_doc(str(CONFIGS / "paper_case1.toml")), level, None, "c1")
    rng = np.random.default_rng(2)
    g = system.gains
    kp, kv, wf = (
        np.asarray(x)[None, :] * rng.uniform(0.5, 2.0, (4, system.n)) for x in (g.kp, g.kv, g.wf)
    )
    res_d = BatchEvaluator.prepare(composed.system, dynamic=composed).evaluate(kp, kv, wf)
    res_h = BatchEvaluator.prepare(hand.system, dynamic=hand).evaluate(kp, kv, wf)
    for k in range(4):
        lam_d, lam_h = match(np.asarray(res_d.eigenvalues[k]), np.asarray(res_h.eigenvalues[k]))
        np.testing.assert_allclose(lam_d, lam_h, rtol=0, atol=1e-9 * np.abs(lam_h).max())
    np.testing.assert_allclose(res_d.min_damping, res_h.min_damping, rtol=1e-9, atol=0)


@pytest.mark.parametrize(
    ("level", "variant"),
    [(lv, None) for lv in names.LEVEL_NAMES] + [(names.DYNAMIC_NETWORK_EPLL, "filter")],
)
def test_the_analysis_labels_the_composed_modes_as_the_levels(level, variant):
    """The mode labels and margins of `analysis.levels.model_modes` (participation in the
    polar droop frame, or the model's own frame for the E-PLL filter) on the composed level."""
    from droopdesign.analysis.levels import model_modes

    doc = _doc(str(CONFIGS / "pogaku_design.toml"))
    _, _, hand, composed = _pair(doc, level, FILTER_EPLL if variant else None, "pogaku")
    modes_h, modes_c = model_modes(hand), model_modes(composed)
    lam_h, lam_c = np.asarray(modes_h.eigenvalues), np.asarray(modes_c.eigenvalues)
    order = [int(np.argmin(np.abs(lam_c - x))) for x in lam_h]
    assert [modes_c.labels[k] for k in order] == list(modes_h.labels)
    np.testing.assert_allclose(modes_c.margins(), modes_h.margins(), rtol=1e-7)


@pytest.mark.parametrize("level", [names.QUASI_STATIC, names.DYNAMIC_NETWORK])
def test_the_sparse_build_is_held_to_the_derived_a(level):
    """The sparse parts (`model/dynamic_sparse.py` over `array_ops.SPARSE`, the large-network
    path) against the derived A, the build forced sparse on the CIGRE LV network."""
    doc = _doc(str(CONFIGS / "cigre_lv.toml"))
    doc["model"] = {"dense_max_states": 10}  # the smallest allowed: cigre has 24 and 68
    config = _config(doc, level, None, "cigre")
    system = system_from_config(config)
    sparse = build_level(level, config, system, sparse=True)
    composed = build_preset(level_preset(level, config), config, system)
    perm = _permutation(composed, sparse)
    a = sparse.state_matrix()
    assert hasattr(a, "toarray"), "the build was not sparse"
    ref = a.toarray()
    delta = _delta(composed)
    derived = composed.state_matrix()[np.ix_(perm, perm)]
    np.testing.assert_allclose(derived, ref, rtol=0, atol=2 * delta + 1e-12 * np.abs(ref).max())


@pytest.mark.parametrize("level", [names.QUASI_STATIC, names.DYNAMIC_NETWORK])
def test_the_droop_mode_batch_is_held_to_the_derived_a(level):
    """The vectorized droop-mode batch (every design's own equilibrium; `dynamic_batch.py` at
    the dynamic level) against the composition built at each design's gains."""
    from droopdesign.analysis.levels import level_evaluator

    config = _config(_doc(str(CONFIGS / "paper_case1_scenarios.toml")), level, None, "scen")
    system = system_from_config(config)
    g = system.gains
    factors = np.array([[1.0], [0.8], [1.3]])
    kp, kv, wf = (factors * np.asarray(x)[None, :] for x in (g.kp, g.kv, g.wf))
    res = level_evaluator(config, system, level).evaluate(kp, kv, wf)
    assert np.all(res.ok)
    for k in range(3):
        design = system.with_gains(Gains(kp[k], kv[k], wf[k]))
        composed = build_preset(level_preset(level, config), config, design)
        a = composed.state_matrix()
        ref = np.asarray(res.a[k])
        delta = _delta(composed)
        np.testing.assert_allclose(a, ref, rtol=0, atol=2 * delta + 1e-10 * np.abs(ref).max())
        _assert_same_spectrum(a, ref, delta + 1e-10 * np.abs(ref).max())


#: The E-PLL conventions of ``[model.epll]`` (``combine``, ``phase_loop``), each a variant of the
#: three-phase chain in series with the low-pass or as the filter.
CONVENTIONS = {
    "sum": {"chain": "three_phase", "combine": "sum"},
    "filter_sum": FILTER_EPLL | {"combine": "sum"},
    "filter_tied": FILTER_EPLL | {"phase_loop": "wf"},
    "filter_sum_tied": FILTER_EPLL | {"combine": "sum", "phase_loop": "wf"},
}


@pytest.mark.parametrize("convention", sorted(CONVENTIONS))
@pytest.mark.parametrize("stem", ["paper_case1", "pogaku_design"])
def test_the_epll_presets_honour_the_conventions(stem, convention):
    """``epll.combine = "sum"`` (every gain of the chain's average × 3) and ``epll.phase_loop =
    "wf"`` (ωn tied to wf: A quadratic in wf) on the composed E-PLL components, against the
    level's hand model of each convention."""
    doc = _doc(str(CONFIGS / f"{stem}.toml"))
    epll = dict(CONVENTIONS[convention])
    epll.setdefault("a0_v", FILTER_EPLL["a0_v"])
    _, system, hand, composed = _pair(doc, names.DYNAMIC_NETWORK_EPLL, epll, stem)
    _check(composed, hand, system)
