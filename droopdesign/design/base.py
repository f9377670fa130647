"""The design-method interface and its registry.

Every method takes a `DesignProblem` (the unit box of normalized log-gains and a pure
objective) and returns a `MethodResult`. A method declares the objectives it can handle and what
it needs (``gradients``: analytic eigenvalue sensitivities; ``batch``: vectorized batches of
designs; ``storage``: a study storage for resume and many workers); `get_method` refuses an
unknown name or an objective the method cannot handle, and never swaps in another method.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Protocol

import numpy as np

from droopdesign._arrays import frozen
from droopdesign.design.problem import DesignProblem, Evaluation
from droopdesign.errors import ConfigError


@dataclass(frozen=True)
class MethodResult:
    """What a design method found.

    Attributes
    ----------
    z : ndarray, shape (d,)
        The best design in the unit box (feasible first, then by loss).
    loss, violation : float
        Its loss and constraint violation as the method saw them.
    history : ndarray, shape (k, 2)
        [evaluations so far, best loss so far] after each step (the optimizer trajectory).
    evaluations : int
        Number of designs evaluated.
    message : str
        The method's own account (solver status, number of starts, trials).
    pareto_z : ndarray, shape (p, d) or None
        ``pareto``: the non-dominated designs.
    pareto_values : ndarray, shape (p, 2) or None
        Their two figures as losses (see `Evaluation.pareto`).
    info : dict
        Method-specific figures (JSON-serializable).
    """

    z: np.ndarray
    loss: float
    violation: float
    history: np.ndarray
    evaluations: int
    message: str
    pareto_z: np.ndarray | None = None
    pareto_values: np.ndarray | None = None
    info: dict = field(default_factory=dict)


class DesignMethod(Protocol):
    """A design method (registry entry)."""

    name: str
    #: Objectives the method handles.
    objectives: frozenset[str]
    #: What it needs from the problem: "gradients", "batch", "storage".
    needs: frozenset[str]

    def solve(self, problem: DesignProblem, *, workdir: Path | None = None) -> MethodResult:
        """Design; `workdir` holds files the method keeps (e.g. an optuna journal)."""
        ...


class Tracker:
    """Counts evaluations and keeps the best design and the trajectory (a method's helper)."""

    def __init__(self, problem: DesignProblem) -> None:
        self.problem = problem
        self.count = 0
        self.best_z: np.ndarray | None = None
        self.best_key = (np.inf, np.inf)
        self.history: list[tuple[int, float]] = []

    def evaluate(self, z: np.ndarray) -> Evaluation:
        """Evaluate a batch and update the best (feasible first, then loss)."""
        ev = self.problem.evaluate(z)
        self.count += ev.loss.size
        viol = np.where(ev.violation <= 1e-6, 0.0, ev.violation)
        b = int(np.lexsort((ev.loss, viol))[0])  # feasible first, then the loss
        key = (float(viol[b]), float(ev.loss[b]))
        if key < self.best_key:
            self.best_key = key
            self.best_z = np.array(ev.z[b])
        self.history.append((self.count, self.best_key[1]))
        return ev

    def result(self, message: str, **kw: object) -> MethodResult:
        """The `MethodResult` of the best design seen."""
        assert self.best_z is not None
        return MethodResult(
            z=frozen(self.best_z),
            loss=self.best_key[1],
            violation=self.best_key[0],
            history=frozen(np.array(self.history, float).reshape(-1, 2)),
            evaluations=self.count,
            message=message,
            **kw,  # type: ignore[arg-type]
        )


class SlotCache:
    """`DesignProblem.slots` at the last z asked for, so a solver that asks for the values and
    then the Jacobian at the same point pays for one eigen-decomposition (`count` of them)."""

    def __init__(self, problem: DesignProblem) -> None:
        self.problem = problem
        self.z: np.ndarray | None = None
        self.values = self.jac = np.zeros(0)
        self.count = 0

    @property
    def k(self) -> int:
        """Number of slots (fixed for a problem, see `DesignProblem.slots`)."""
        return self.values.size

    def at(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(values (K,), Jacobian (K, d)) at z.

        The cache keeps its own copy of z: a solver that changes its iterate in place (SciPy
        1.17's SLSQP does) must not change the point the cached values belong to."""
        z = np.array(z, float).ravel()  # a copy, never a view of the caller's array
        if self.z is None or not np.array_equal(z, self.z):
            self.values, self.jac = self.problem.slots(z)
            self.z = z
            self.count += 1
            self._new(z)
        return self.values, self.jac

    def _new(self, z: np.ndarray) -> None:
        """Hook after a fresh evaluation (subclasses record a trajectory)."""


def scalar_loss(ev: Evaluation) -> np.ndarray:
    """Loss with the constraint violation as an exact penalty (for derivative-free methods)."""
    return np.where(ev.violation > 1e-6, 1e3 * (1.0 + ev.violation), ev.loss)


def latin_hypercube(count: int, d: int, rng: np.random.Generator) -> np.ndarray:
    """`count` Latin-hypercube points in [0, 1]^d."""
    u = rng.permuted(np.tile(np.arange(count), (d, 1)), axis=1).T + rng.random((count, d))
    return u / count


#: name → "module:class" of every design method (imported when asked for).
METHODS = MappingProxyType(
    {
        "ipopt": "droopdesign.design.ipopt:IpoptMethod",
        "lmi": "droopdesign.design.lmi_method:LmiMethod",
        "optuna": "droopdesign.design.optuna_method:OptunaMethod",
        "scipy": "droopdesign.design.scipy_method:ScipyMethod",
    }
)


def method_names() -> tuple[str, ...]:
    """Registered method names."""
    return tuple(sorted(METHODS))


def get_method(name: str, objective: str) -> DesignMethod:
    """The method `name`, checked to handle `objective`.

    Raises
    ------
    ConfigError
        (key ``design.method``) unknown method, or one that cannot handle the objective.
    """
    if name not in METHODS:
        raise ConfigError(
            "design.method", f"unknown design method {name!r} (known: {', '.join(method_names())})"
        )
    module, cls = METHODS[name].split(":")
    try:
        method = getattr(importlib.import_module(module), cls)()
    except ImportError as exc:
        raise ConfigError(
            "design.method",
            f"method {name!r} is not available: {exc} (install it, or choose "
            f"another of {', '.join(method_names())})",
        ) from None
    if objective not in method.objectives:
        ok = ", ".join(sorted(method.objectives))
        raise ConfigError(
            "design.method",
            f"method {name!r} cannot handle objective {objective!r} (it handles: {ok})",
        )
    return method
