"""One fidelity level analysed: its model, A, labelled modes and ∂λ/∂gains, and its batched
evaluator, for any registered level (`droopdesign.model.levels`)."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from functools import singledispatch
from typing import Any

import numpy as np
import scipy.sparse
import scipy.sparse.linalg

from droopdesign import names
from droopdesign._arrays import frozen
from droopdesign.analysis.batch import BatchEvaluator
from droopdesign.analysis.fewmodes import FewModesError, rightmost_modes
from droopdesign.analysis.modes import Modes, modal_analysis, modes_from_vectors
from droopdesign.analysis.moving_sensitivity import rebuilt_sensitivities
from droopdesign.analysis.sensitivity import dynamic_eigen_sensitivities, eigen_sensitivities
from droopdesign.config import Config
from droopdesign.errors import ConfigError
from droopdesign.model.descriptor import Descriptor
from droopdesign.model.dynamic import DynamicModel
from droopdesign.model.epll_filter import EpllFilterModel
from droopdesign.model.inverter_level import InverterModel, assemble_inverter_model
from droopdesign.model.levels import LevelModel, QuasiStaticModel, build_level, get_level
from droopdesign.model.linear import composed_gain_derivatives
from droopdesign.model.operating_point import OperatingPoint
from droopdesign.model.presets import ComposedLevel, composed_law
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
        dense_max_states`` states, `droopdesign.model.dynamic_sparse`), a `Descriptor` (its
        sparse pencil, A never formed) where that build keeps eliminated buses' unknowns.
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
    constraint = getattr(model, "constraint", None)
    if constraint is not None:  # descriptor parts: the vectors' algebraic parts too
        right = Descriptor(model.parts[0], constraint).augment(right)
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


@level_sensitivities.register
def _(model: ComposedLevel, system: DroopSystem, modes: Modes) -> np.ndarray | None:
    # a composition: the affine path where its parts are the standard ones, else
    # w_kᴴ·∂A/∂g·v_k from its basis's gain derivatives (a composition whose inverters are not
    # all droop laws: the gains live on the droop inverters' rows only)
    if not system.fixed_equilibrium:
        return None
    if model.parts is not None:
        return affine_sensitivities(model, system, modes)
    g = system.gains
    c = system.basis_scale
    d = composed_gain_derivatives(model.basis, g.kp, np.asarray(g.kv) / c, g.wf, c)
    left, right = np.asarray(modes.left), np.asarray(modes.right)
    sens = np.einsum("rk,igrc,ck->kig", left.conj(), d, right)
    sens[np.asarray(modes.structural)] = 0.0
    return frozen(sens)


def _state_groups(model: LevelModel) -> tuple[tuple[str, ...], tuple[str, ...]] | None:
    """A model's own (state names, mode groups) when its droop block is not [Δω, e_d, e_q]."""
    groups = getattr(model, "state_groups", None)
    return None if groups is None else (tuple(model.state_names), tuple(groups))


#: Bytes per entry of A a dense eigen-decomposition holds at its peak: `scipy.linalg.eig` with
#: both eigenvector sets and the participation of `modes_from_vectors` (126, by tracemalloc at
#: 764 states), and A itself as an array (8).
DENSE_BYTES_PER_ENTRY = 136


@dataclass(frozen=True)
class FewModesSpec:
    """How a level's modes are computed (``[model]``): densely up to `dense_max_states`
    states, else the `few_modes` rightmost (`droopdesign.analysis.fewmodes`), with a dense
    fallback of at most `dense_memory_gib` GiB."""

    dense_max_states: int
    few_modes: int
    dense_memory_gib: float = 4.0

    @classmethod
    def of(cls, config: Config) -> FewModesSpec:
        mdl = config.model
        return cls(mdl.dense_max_states, mdl.few_modes, mdl.dense_memory_gib)


def dense_memory_gib(m: int) -> float:
    """GiB the dense eigen-decomposition of an m-state A takes (`DENSE_BYTES_PER_ENTRY`)."""
    return DENSE_BYTES_PER_ENTRY * float(m) ** 2 / 2.0**30


def model_modes(
    model: LevelModel,
    a: Any = None,
    few: FewModesSpec | tuple[int, int] | None = None,
    level: str = "",
) -> Modes:
    """The labelled modes of `model`'s A (`a` when already computed): its states after the
    first 3n are network or measurement states.

    `few` (`FewModesSpec`, or (dense_max_states, few_modes)): with more states than the
    first, only the rightmost modes (at least `few_modes` of them;
    `droopdesign.analysis.fewmodes`), kept only where a droop or voltage mode lies right of
    their certified line (else their margins would not be A's); a search that cannot certify
    them within the time of the dense decomposition falls back to every mode, densely,
    within `dense_memory_gib` (above it the search may take ten times that time, then the
    level is refused). None: every mode (the dense decomposition). `level`: the level's
    name, for the messages.

    Raises
    ------
    ConfigError
        The dense fallback would need more than ``[model] dense_memory_gib`` (its states and
        GiB named), checked before anything is allocated.
    """
    net = model.system.network
    a = model.state_matrix() if a is None else a
    kwargs = {
        "structural": model.structural_vector(),
        "extra_states": model.state_names[3 * model.system.n :],
        "state_groups": _state_groups(model),
        "extra_groups": getattr(model, "extra_state_groups", None),
    }
    spec = FewModesSpec(*few) if isinstance(few, tuple) else few
    reason = ""
    if spec is not None and a.shape[0] > spec.dense_max_states:
        fits = dense_memory_gib(a.shape[0]) <= spec.dense_memory_gib
        try:  # as long as the dense decomposition takes, or ten times that if it is refused
            modes = _few_modes(model, a, spec.few_modes, kwargs, 1.0 if fits else 10.0)
            if modes is not None:
                return modes
            reason = "the few-modes search found no droop or voltage mode right of its line"
        except (FewModesError, scipy.sparse.linalg.ArpackError, RuntimeError) as exc:
            reason = str(exc)  # not certified or not converged: every mode, densely
        _check_dense_memory(a.shape[0], spec.dense_memory_gib, level, reason)
        logging.getLogger("droopdesign.progress").warning(
            "%s%s; every mode computed densely (dense path)", f"{level}: " if level else "", reason
        )
    dense = a.toarray() if not isinstance(a, np.ndarray) else a  # the fallback of a sparse build
    return modal_analysis(dense, model.op.e, net.inverter_names, **kwargs)


def _few_modes(
    model: LevelModel, a: Any, count: int, kwargs: dict, work: float = 1.0
) -> Modes | None:
    """The few-modes `Modes` of A, or None where no droop or voltage mode (`Modes.selected`)
    lies right of the certified line (`model_modes`; `work`: the search's budget, as
    `rightmost_modes`).

    Raises
    ------
    FewModesError
        The search could not certify its modes.
    """
    fm = rightmost_modes(a, min(count, a.shape[0] - 2), structural=kwargs["structural"], work=work)
    modes = modes_from_vectors(
        np.asarray(fm.eigenvalues),
        np.asarray(fm.left),
        np.asarray(fm.right),
        model.op.e,
        model.system.network.inverter_names,
        certified_re=fm.certified_re,
        **kwargs,
    )
    counted = modes.selected() & (np.asarray(modes.eigenvalues).real > fm.certified_re)
    return modes if counted.any() else None


def _check_dense_memory(m: int, limit_gib: float, level: str, reason: str) -> None:
    """Refuse a dense decomposition of m states above `limit_gib` GiB, before allocating.

    Raises
    ------
    ConfigError
        Naming the level, its states, the GiB needed and the bound.
    """
    need = dense_memory_gib(m)
    if need > limit_gib:
        raise ConfigError(
            "model.dense_memory_gib",
            f"{level or 'the level'}: {reason}, and the dense eigen-decomposition of its {m} "
            f"states needs "
            f"{need:.3g} GiB, above the bound of {limit_gib:.3g} GiB (raise "
            "[model] dense_memory_gib if the machine has the memory, or analyse a smaller "
            "network)",
        )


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
    if not _finite(a):
        raise ConfigError(
            "droop", "the state matrix is not finite: a gain or network value is out of range"
        )
    modes = model_modes(model, a, FewModesSpec.of(config), level)
    sens = _bounded_sensitivities(model, system, modes, config.model.dense_memory_gib, level)
    if not isinstance(a, Descriptor):  # a descriptor's blocks are sealed by its build
        a = _sealed_sparse(a) if scipy.sparse.issparse(a) else frozen(a)
    return LevelAnalysis(level=level, model=model, a=a, modes=modes, sensitivities=sens)


#: Bytes per entry of A the ``droop``-mode sensitivities take at their peak (the equilibrium's
#: motion through dense network operators: 766–780 by tracemalloc at 228–1530 states, for 60
#: modes as for all of them).
SENSITIVITY_BYTES_PER_ENTRY = 800


def _bounded_sensitivities(
    model: LevelModel, system: DroopSystem, modes: Modes, limit_gib: float, level: str
) -> np.ndarray | None:
    """`level_sensitivities`, or None (warned, the record then has none) where they take the
    equilibrium's motion (``droop`` mode) through dense operators whose memory,
    `SENSITIVITY_BYTES_PER_ENTRY` per entry of A, is above ``[model] dense_memory_gib``
    (checked before anything is allocated)."""
    m = int(modes.state_count or np.asarray(modes.eigenvalues).size)
    need = SENSITIVITY_BYTES_PER_ENTRY * float(m) ** 2 / 2.0**30
    if system.mode == "droop" and need > limit_gib:
        logging.getLogger("droopdesign.progress").warning(
            "%s: the droop-mode sensitivities of its %d states need %.3g GiB, above "
            "[model] dense_memory_gib = %.3g GiB: not computed",
            level,
            m,
            need,
            limit_gib,
        )
        return None
    return level_sensitivities(model, system, modes)


def _finite(a: Any) -> bool:
    """Whether every entry of A (an array, CSR or a `Descriptor`'s blocks) is finite."""
    if isinstance(a, Descriptor):
        return bool(np.all(np.isfinite(a.top.data)) and np.all(np.isfinite(a.constraint.data)))
    return bool(np.all(np.isfinite(a.data if scipy.sparse.issparse(a) else a)))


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
        model = build_level(level, config, system)
        return BatchEvaluator.prepare(model.system, dynamic=model)  # type: ignore[arg-type]
    if composed_law(config):
        raise ConfigError(
            "operating_point.mode",
            f"batched evaluation with [droop] law = {config.droop_law!r} needs dispatch mode",
        )
    if not lv.info.droop_batch:
        raise ConfigError(
            "operating_point.mode",
            f"batched evaluation at {level} needs dispatch mode (droop mode: "
            f"{', '.join(names.levels_where(droop_batch=True))})",
        )
    net = None if lv.droop_network is None else lv.droop_network(config)
    return BatchEvaluator.prepare(system, dynamic=net)
