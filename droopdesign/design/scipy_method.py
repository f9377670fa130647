"""The baseline: scipy's differential evolution (vectorized batches), then a local polish.

DE searches the unit box on the penalized loss (`scalar_loss`), each generation evaluated as
one batch; the polish is SLSQP on the same epigraph form IPOPT solves (analytic Jacobians of
the slots) for ``max_damping``, ``max_decay`` and ``region``, and bounded Nelder–Mead for
``place``. The polished point replaces the DE point only if it is better.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.optimize

from droopdesign import names
from droopdesign.design.base import MethodResult, SlotCache, Tracker, scalar_loss
from droopdesign.design.objectives import in_forms
from droopdesign.design.problem import DesignProblem


@dataclass(frozen=True)
class ScipyMethod:
    """Differential evolution (``design.trials`` generations at most) and a local polish."""

    name: str = "scipy"
    objectives: frozenset[str] = in_forms(
        names.MAXMIN_FORM, names.CONSTRAINED_FORM, names.SCALAR_FORM
    )
    needs: frozenset[str] = frozenset({"batch", "gradients"})
    popsize: int = 15

    def solve(self, problem: DesignProblem, *, workdir: Path | None = None) -> MethodResult:
        """Run DE, then polish its best point."""
        spec = problem.spec
        d = problem.d
        tracker = Tracker(problem)

        def batch_loss(zt: np.ndarray) -> np.ndarray:
            z = np.atleast_2d(zt.T) if zt.ndim == 2 else zt[None]
            return scalar_loss(tracker.evaluate(np.clip(z, 0.0, 1.0)))

        de = scipy.optimize.differential_evolution(
            batch_loss,
            [(0.0, 1.0)] * d,
            seed=spec.seed,
            maxiter=spec.trials,
            popsize=self.popsize,
            tol=1e-8,
            atol=1e-10,
            polish=False,
            vectorized=True,
            updating="deferred",
            x0=np.asarray(problem.z_nominal),
        )
        z_de = np.clip(de.x, 0.0, 1.0)
        polish = self._polish(problem, z_de)
        tracker.evaluate(np.array([polish]))
        return tracker.result(
            f"differential evolution: {de.nit} generations ({de.message}); polished by "
            f"{'Nelder-Mead' if _scalar(problem) else 'SLSQP'}",
            info={"de_loss": float(de.fun)},
        )

    @staticmethod
    def _polish(problem: DesignProblem, z0: np.ndarray) -> np.ndarray:
        d = problem.d
        bounds = [(0.0, 1.0)] * d
        if _scalar(problem):  # no slots with gradients: the loss itself
            res = scipy.optimize.minimize(
                lambda z: float(scalar_loss(problem.evaluate(z))[0]),
                z0,
                method="Nelder-Mead",
                bounds=bounds,
                options={"xatol": 1e-7, "fatol": 1e-10, "maxiter": 400},
            )
            return np.clip(res.x, 0.0, 1.0)
        cache = SlotCache(problem)  # SLSQP asks for values and Jacobian at the same points
        if problem.objective.info.form == names.CONSTRAINED_FORM:
            z_ref = np.asarray(problem.z_nominal)
            res = scipy.optimize.minimize(
                lambda z: float(np.sum((z - z_ref) ** 2)),
                z0,
                jac=lambda z: 2 * (z - z_ref),
                method="SLSQP",
                bounds=bounds,
                constraints=[
                    {
                        "type": "ineq",
                        "fun": lambda z: cache.at(z)[0],
                        "jac": lambda z: cache.at(z)[1],
                    }
                ],
                options={"maxiter": 100, "ftol": 1e-12},
            )
            return np.clip(res.x, 0.0, 1.0)
        # epigraph: x = [z, t], maximize t with slots(z) ≥ t (a fixed number of slots)
        t0 = float(cache.at(z0)[0].min())
        k = cache.k
        res = scipy.optimize.minimize(
            lambda x: -x[-1],
            np.concatenate([z0, [t0]]),
            jac=lambda x: np.concatenate([np.zeros(d), [-1.0]]),
            method="SLSQP",
            bounds=bounds + [(-10.0, 10.0)],
            constraints=[
                {
                    "type": "ineq",
                    "fun": lambda x: cache.at(x[:d])[0] - x[-1],
                    "jac": lambda x: np.hstack([cache.at(x[:d])[1], -np.ones((k, 1))]),
                }
            ],
            options={"maxiter": 100, "ftol": 1e-12},
        )
        return np.clip(res.x[:d], 0.0, 1.0)


def _scalar(problem: DesignProblem) -> bool:
    """The objective is one scalar without slot gradients (the placement loss)."""
    return problem.objective.info.form == names.SCALAR_FORM
