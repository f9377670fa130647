"""The phasor backend's right-hand side (the composition of a level's preset,
`droopdesign.simulate.composed_phasor`) against a level's own numpy right-hand side, written
separately in `droopdesign.model` (the level's `rhs`, whose Jacobian is its hand A): the states
matched by name, at a state away from the equilibrium."""

from __future__ import annotations

import casadi as ca
import numpy as np

from droopdesign.model.compose import compose
from droopdesign.model.presets import composition, level_preset


def phasor_rhs_against_level(hand, config, system, level, epll=None, seed=5, sym=ca.SX):
    """(the phasor backend's casadi dx/dt, the level's numpy dx/dt), both in the level's state
    order, at hand.x0 perturbed by 1e-3 of each state (and 1e-3 absolute)."""
    opts = {} if epll is None else {"epll": epll}
    comp = composition(level_preset(level, config, epll), config, **opts)
    model = compose(comp, config, system)
    perm = np.array([model.state_names.index(s) for s in hand.state_names])
    assert sorted(perm.tolist()) == list(range(perm.size)), "the states are not a bijection"
    rng = np.random.default_rng(seed)
    x0 = np.asarray(hand.x0)
    x = x0 * (1 + 1e-3 * rng.standard_normal(x0.size)) + 1e-3 * rng.standard_normal(x0.size)
    xc = np.empty_like(x)
    xc[perm] = x
    xs, p, ode = model.casadi_rhs(sym)
    got = np.asarray(ca.Function("f", [xs, p], [ode])(xc, model.param_vector())).ravel()[perm]
    return got, np.asarray(hand.rhs(x))
