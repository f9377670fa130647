"""One fidelity level analysed: its model, A, labelled modes and ∂λ/∂gains, and its batched
evaluator, for any registered level (`droopdesign.model.levels`)."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from functools import singledispatch

import numpy as np
import scipy.sparse

from droopdesign import names
from droopdesign._arrays import frozen
from droopdesign.analysis.batch import BatchEvaluator
from droopdesign.analysis.fewmodes import rightmost_modes
from droopdesign.analysis.modes import Modes, modal_analysis, modes_from_vectors
from droopdesign.analysis.moving_sensitivity import rebuilt_sensitivities
from droopdesign.analysis.sensitivity import dynamic_eigen_sensitivities, eigen_sensitivities
from droopdesign.config import Config
from droopdesign.errors import ConfigError
from droopdesign.model.dynamic import DynamicModel
from droopdesign.model.epll_filter import EpllFilterModel
from droopdesign.model.inverter_level import InverterModel, assemble_inverter_model
from droopdesign.model.levels import LevelModel, QuasiStaticModel, build_level, get_level
from droopdesign.model.operating_point import OperatingPoint
from droopdesign.model.system import DroopSystem


@dataclass(frozen=True)
class LevelAnalysis:
    """One level of one config.

    Attributes
    ----------
    level : str
        Its name (`droopdesign.names.LEVEL_NAMES`).
    model : LevelModel
        Its equilibrium, state names and affine A.
    a : ndarray, shape (m, m)
        A; a read-only CSR matrix where the level was built sparse (more than ``[model]
        dense_max_states`` states, `droopdesign.model.dynamic_sparse`).
    modes : Modes
        Labelled ``droop``, ``voltage``, ``network`` or ``measurement``.
    sensitivities : ndarray of complex, shape (m, n, 3) or None
        ∂λ/∂(kp_i, kv_i, wf_i); in ``droop`` mode with the motion of the equilibrium. None
        where the level's model has no equilibrium motion implemented in ``droop`` mode
        (`level_sensitivities`).
    """

    level: str
    model: LevelModel
    a: np.ndarray
    modes: Modes
    sensitivities: np.ndarray | None

    @property
    def info(self) -> names.LevelInfo:
        return names.level_info(self.level)

    @property
    def state_names(self) -> tuple[str, ...]:
        return self.model.state_names


def affine_sensitivities(model: LevelModel, system: DroopSystem, modes: Modes) -> np.ndarray:
    """∂λ/∂gains at an equilibrium that does not move with the gains (``dispatch`` mode), from
    the model's gain parts: w_kᴴ·∂A/∂g·v_k, ∂A/∂g living on the inverter's rows only.

    Returns
    -------
    ndarray of complex, shape (m, n, 3)
        As `eigen_sensitivities`; the structural mode's row is 0.
    """
    g, n = system.gains, system.n
    left, right = np.asarray(modes.left), np.asarray(modes.right)
    rows = 3 * n

    def per_inverter(x: np.ndarray) -> np.ndarray:
        """w_kᴴ·X_i·v_k for every inverter i (n, m): one product over the inverter rows (X
        dense, or CSR from a sparse build)."""
        x_rows = x[:rows] if scipy.sparse.issparse(x) else np.asarray(x)[:rows]
        contrib = left[:rows].conj() * (x_rows @ right)
        return contrib.reshape(n, 3, -1).sum(axis=1)

    s_w, s_p, s_v = (per_inverter(x) for x in model.parts[1:])
    c = system.basis_scale
    sens = np.empty((left.shape[1], n, 3), complex)
    sens[:, :, 0] = (g.wf[:, None] * s_p).T
    sens[:, :, 1] = (g.wf[:, None] / c * s_v).T
    sens[:, :, 2] = (s_w + g.kp[:, None] * s_p + (g.kv / c)[:, None] * s_v).T
    sens[np.asarray(modes.structural)] = 0.0
    return frozen(sens)


@singledispatch
def level_sensitivities(model: LevelModel, system: DroopSystem, modes: Modes) -> np.ndarray | None:
    """∂λ/∂gains of `model`'s modes (`system`: the system the level was built for).

    A model with no equilibrium motion implemented (``droop`` mode) gives None.
    """
    if system.fixed_equilibrium:
        return affine_sensitivities(model, system, modes)
    return None


@level_sensitivities.register
def _(model: QuasiStaticModel, system: DroopSystem, modes: Modes) -> np.ndarray:
    if system.fixed_equilibrium and scipy.sparse.issparse(model.parts[1]):
        return affine_sensitivities(model, system, modes)  # the same products, sparse parts
    return eigen_sensitivities(system, model.op, modes)


@level_sensitivities.register
def _(model: DynamicModel, system: DroopSystem, modes: Modes) -> np.ndarray:
    if system.fixed_equilibrium:
        return affine_sensitivities(model, system, modes)
    return dynamic_eigen_sensitivities(system, model, modes)


@level_sensitivities.register
def _(model: InverterModel, system: DroopSystem, modes: Modes) -> np.ndarray:
    if system.fixed_equilibrium:
        return affine_sensitivities(model, system, modes)

    def rebuild(other: DroopSystem) -> np.ndarray:
        return assemble_inverter_model(model.network, model.loops, other).state_matrix()

    return rebuilt_sensitivities(rebuild, system, modes)


@level_sensitivities.register
def _(model: EpllFilterModel, system: DroopSystem, modes: Modes) -> np.ndarray:
    # the E-PLL-filter model: w_kᴴ·∂A/∂g·v_k from its own gain derivatives (all rows)
    left, right = np.asarray(modes.left), np.asarray(modes.right)
    d = model.gain_derivatives(system.gains)  # (n, 3, m, m)
    sens = np.einsum("rk,igrc,ck->kig", left.conj(), d, right)
    sens[np.asarray(modes.structural)] = 0.0
    return frozen(sens)


def _state_groups(model: LevelModel) -> tuple[tuple[str, ...], tuple[str, ...]] | None:
    """A model's own (state names, mode groups) when its droop block is not [Δω, e_d, e_q]."""
    groups = getattr(model, "state_groups", None)
    return None if groups is None else (tuple(model.state_names), tuple(groups))


def model_modes(
    model: LevelModel, a: np.ndarray | None = None, few: tuple[int, int] | None = None
) -> Modes:
    """The labelled modes of `model`'s A (`a` when already computed): its states after the
    first 3n are network or measurement states.

    `few` = (dense_max_states, few_modes): with more states than the first, only the rightmost
    modes (at least the second number of them; `droopdesign.analysis.fewmodes`); None: every
    mode (the dense decomposition).
    """
    net = model.system.network
    a = model.state_matrix() if a is None else a
    kwargs = {
        "structural": model.structural_vector(),
        "extra_states": model.state_names[3 * model.system.n :],
        "state_groups": _state_groups(model),
    }
    fm = None
    if few is not None and a.shape[0] > few[0]:
        try:
            fm = rightmost_modes(a, min(few[1], a.shape[0] - 2))
        except ValueError as exc:  # not certified or not converged: every mode, densely
            logging.getLogger("droopdesign.progress").warning("few modes: %s; dense path", exc)
    if fm is not None:
        return modes_from_vectors(
            np.asarray(fm.eigenvalues),
            np.asarray(fm.left),
            np.asarray(fm.right),
            model.op.e,
            net.inverter_names,
            certified_re=fm.certified_re,
            **kwargs,
        )
    dense = a.toarray() if scipy.sparse.issparse(a) else a  # the fallback of a sparse build
    return modal_analysis(dense, model.op.e, net.inverter_names, **kwargs)


def level_analysis(
    config: Config, system: DroopSystem, level: str, op: OperatingPoint | None = None
) -> LevelAnalysis:
    """Level `level` of `config`: its model at its own equilibrium, A, the labelled modes and
    ∂λ/∂gains (`op`: the quasi-static operating point of `system` when already solved).

    Raises
    ------
    InputError
        A network or operating point the level cannot model.
    """
    model = build_level(level, config, system, op, sparse=True)
    a = model.state_matrix()
    if not np.all(np.isfinite(a.data if scipy.sparse.issparse(a) else a)):
        raise ConfigError(
            "droop", "the state matrix is not finite: a gain or network value is out of range"
        )
    modes = model_modes(model, a, (config.model.dense_max_states, config.model.few_modes))
    sens = level_sensitivities(model, system, modes)
    a = _sealed_sparse(a) if scipy.sparse.issparse(a) else frozen(a)
    return LevelAnalysis(level=level, model=model, a=a, modes=modes, sensitivities=sens)


def _sealed_sparse(a: scipy.sparse.spmatrix) -> scipy.sparse.csr_matrix:
    """A CSR copy of `a` with read-only arrays (the sparse build's A)."""
    out = scipy.sparse.csr_matrix(a, copy=True)
    for arr in (out.data, out.indices, out.indptr):
        arr.flags.writeable = False
    return out


def level_evaluator(config: Config, system: DroopSystem, level: str) -> BatchEvaluator:
    """The batched evaluator of `level` for `system`'s network.

    ``dispatch`` mode: the level's model at its equilibrium (affine A, structural vector).
    ``droop`` mode: the network operators only; every batch solves its designs' equilibria.

    Raises
    ------
    ConfigError
        ``droop`` mode at a level whose batch needs ``dispatch`` (`LevelInfo.droop_batch`).
    InputError
        A network or operating point the level cannot model.
    """
    lv = get_level(level)
    if system.fixed_equilibrium:
        model = lv.build(config, system)
        return BatchEvaluator.prepare(model.system, dynamic=model)  # type: ignore[arg-type]
    if not lv.info.droop_batch:
        raise ConfigError(
            "operating_point.mode",
            f"batched evaluation at {level} needs dispatch mode (droop mode: "
            f"{', '.join(names.levels_where(droop_batch=True))})",
        )
    net = None if lv.droop_network is None else lv.droop_network(config)
    return BatchEvaluator.prepare(system, dynamic=net)
