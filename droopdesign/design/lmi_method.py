"""The ``lmi`` design method: raise the decay rate certified by one quadratic Lyapunov function.

Starting from the config's gains (clipped into the box), `droopdesign.design.lmi.improve_decay`
alternates certification (P free) and a gain step (P fixed, A affine in the coefficients
[wf, kp·wf, kv'·wf]) over the polytope of operating points of ``[design.robust]`` (10 % loads
and 10 % line impedances when not given), so every accepted step raises the *certified* σ over
the whole polytope. Objective: ``max_decay`` (robust). The variables must be the gains
themselves (``design.kp`` / ``kv`` / ``wf`` bands), shared or per inverter; slopes stated as
droop specifications at rated power are not supported by this method (a clear error).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from droopdesign import names
from droopdesign.design.base import MethodResult
from droopdesign.design.problem import DesignProblem
from droopdesign.errors import ConfigError

DEFAULT_PCT = 10.0


@dataclass(frozen=True)
class LmiMethod:
    """Iterative LMI improvement of the certified decay rate (``design.lmi_iterations``)."""

    name: str = "lmi"
    objectives: frozenset[str] = frozenset(names.objectives_where(lmi=True))
    needs: frozenset[str] = frozenset({"sdp"})

    def solve(self, problem: DesignProblem, *, workdir: Path | None = None) -> MethodResult:
        """Improve from the config's gains; the result's loss is the nominal decay objective."""
        from droopdesign.design.lmi import improve_decay

        spec = problem.spec
        free, shared, bounds = [], [], {}
        for gs in spec.gains:
            if gs.fixed:
                continue
            if gs.key != f"design.{gs.gain}":
                raise ConfigError(
                    gs.key,
                    "method 'lmi' needs the gains themselves as variables (design.kp, design.kv,"
                    " design.wf), not droop specifications at rated power",
                )
            free.append(gs.gain)
            bounds[gs.gain] = (min(gs.lo), max(gs.hi))
            if not gs.per_inverter:
                shared.append(gs.gain)
        z0 = np.asarray(problem.z_nominal)
        kp, kv, wf = problem.variables.gains(z0[None])[:, 0]
        load = spec.robust_load_pct if spec.robust_load_pct is not None else DEFAULT_PCT
        imp = spec.robust_impedance_pct if spec.robust_impedance_pct is not None else DEFAULT_PCT
        config = problem.config.with_gains(kp, kv, wf)
        imp_res = improve_decay(
            config,
            kp,
            kv,
            wf,
            free=free,
            bounds=bounds,
            shared=shared,
            load_pct=load,
            impedance_pct=imp,
            iterations=spec.lmi_iterations,
            level=spec.fidelity,
            max_vertices=spec.max_vertices,
            seed=spec.seed,
        )
        z = problem.variables.z_of(imp_res.kp, imp_res.kv, imp_res.wf)
        ev = problem.evaluate(z)
        sig = np.asarray(imp_res.sigma_history, float)
        history = np.column_stack([np.arange(1, sig.size + 1), -sig / 100.0])
        return MethodResult(
            z=z,
            loss=float(ev.loss[0]),
            violation=float(ev.violation[0]),
            history=history,
            evaluations=int(sig.size),
            message=f"iterative LMI: certified σ {sig[0]:.4g} → {sig[-1]:.4g} 1/s over loads "
            f"±{load:g} %, impedances ±{imp:g} % ({sig.size - 1} iterations)",
            info={
                "certified_sigma_history_1_s": sig.tolist(),
                "load_pct": load,
                "impedance_pct": imp,
            },
        )
