"""casadi/IPOPT on the epigraph form, with analytic eigenvalue sensitivities, multi-start.

``max_damping`` (and ``max_decay``) is a max-min of the damping ratios (decay rates) of the
counted modes, not smooth where the least-damped mode changes. Its epigraph form is smooth:

    maximize t  subject to  ζ_k(z) ≥ t  for the K least-damped counted modes,  0 ≤ z ≤ 1,

with one constraint per slot (K = 6, from 8 variables on 12: more variables equalize more
modes at the optimum); ``region`` minimizes |z − z_config|² subject to
−Re λ_k ≥ σ_min and ζ_k ≥ ζ_min on every slot; ``place`` minimizes the placement loss. The slot
values and their Jacobian come from `DesignProblem.slots` (∂λ = wᴴ·∂A·v), wrapped as a casadi
`Callback` with an analytic Jacobian; IPOPT runs with a limited-memory Hessian. Starts: the
config's gains, then the best points of a screened Latin hypercube (seeded, one batch), and
for a problem of 8 or more variables with per-inverter gains the optimum of the same design
with shared gains (`droopdesign.design.warm`; the screen is then at most 256 points, the
small problem's 32).

From 8 variables on, a max-min start also stops when its best design gained less than 1e-4
over 15 iterations (IPOPT's iteration callback; status ``Stalled``): at 10-100 inverters no
start converges, because the optimum of a damping ratio drives the least-damped modes
together until two nearly coincide (a near-double eigenvalue, where ∂ζ/∂z grows as
1/√|Δλ| and the max-min is not Lipschitz), and the 150 iterations that followed gained
nothing the polish does not. A start that stops without converging keeps the best design it
evaluated (IPOPT's last iterate need not be it) and is polished by trust-region SLP on 24
slots (`droopdesign.design.polish.slp_maximize`: an LP on all active pieces at once, a few
dozen evaluations; it states why it stopped); the best start, where it stalled, optionally
then by bounded Nelder–Mead (`nelder_mead`, one design per call, the previous polish: at 10
inverters it took 61 % of the run; always for ``place``); a polish is kept only if it
improves. Where the best start did not converge, the message ends with the result's
stationarity and eigenvalue structure (`droopdesign.design.optimality.stop_diagnosis`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from pathlib import Path

import casadi as ca
import numpy as np
import scipy.optimize

from droopdesign import names
from droopdesign._interrupt import raise_if_interrupted
from droopdesign.design.base import MethodResult, SlotCache, latin_hypercube
from droopdesign.design.objectives import in_forms
from droopdesign.design.optimality import stop_diagnosis
from droopdesign.design.polish import slp_maximize
from droopdesign.design.problem import DesignProblem
from droopdesign.design.warm import warm_start

CONVERGED = ("Solve_Succeeded", "Solved_To_Acceptable_Level")


def _polish(problem: DesignProblem, z0: np.ndarray) -> tuple[np.ndarray, int]:
    """Bounded Nelder–Mead on the problem's loss from `z0`: (z, evaluations)."""
    res = scipy.optimize.minimize(
        lambda z: float(problem.evaluate(z).loss[0]),
        z0,
        method="Nelder-Mead",
        bounds=[(0.0, 1.0)] * problem.d,
        options={"xatol": 1e-8, "fatol": 1e-11, "maxiter": 100 * problem.d},
    )
    return np.clip(res.x, 0.0, 1.0), int(res.nfev)


#: Designs of a screen evaluated per batch (the stack of 256 state matrices of a 100-inverter
#: design is 184 MB; in slices of 32 the screen ran 11 % faster).
SCREEN_BATCH = 32


def _screened(problem: DesignProblem, pool: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(loss, violation) of the screened designs `pool` (`DesignProblem.evaluate` with
    ``screen``: to rank the candidate starts), in slices of `SCREEN_BATCH`."""
    parts = [
        problem.evaluate(pool[k : k + SCREEN_BATCH], screen=True)
        for k in range(0, len(pool), SCREEN_BATCH)
    ]
    return np.concatenate([e.loss for e in parts]), np.concatenate([e.violation for e in parts])


class _Cached(SlotCache):
    """`SlotCache` that also records the trajectory (evaluations, loss) of the run."""

    def __init__(self, problem: DesignProblem) -> None:
        super().__init__(problem)
        self.trace: list[tuple[int, float]] = []
        self.best: tuple[float, np.ndarray | None] = (np.inf, None)

    def _new(self, z: np.ndarray) -> None:
        loss = self._loss(z, self.values)
        self.trace.append((self.count, loss))
        if loss < self.best[0]:
            self.best = (loss, z)

    def best_of(self, z: np.ndarray) -> np.ndarray:
        """`z`, or the best design evaluated on the way where it is better (IPOPT's last
        iterate after it stalls need not be the best it saw)."""
        vals, _ = self.at(z)
        return z if self._loss(z, vals) <= self.best[0] else np.array(self.best[1])

    def _loss(self, z: np.ndarray, vals: np.ndarray) -> float:
        form = self.problem.objective.info.form
        if form == names.MAXMIN_FORM:
            return float(-vals.min())
        if form == names.CONSTRAINED_FORM:
            feasible = vals.min() >= -1e-6
            return float(np.sum((z - self.problem.z_nominal) ** 2)) if feasible else np.inf
        return float(vals[0])


class _Progress(ca.Callback):
    """IPOPT's iteration callback: stops a run whose best design (`_Cached.best`, the true
    max-min, not IPOPT's epigraph variable) gained less than `tol` over the last `window`
    iterations (IPOPT stalls where the max-min is not differentiable; see the module
    docstring)."""

    def __init__(self, name: str, cache: _Cached, nx: int, ng: int, window: int, tol: float):
        ca.Callback.__init__(self)
        self._cache, self._nx, self._ng = cache, nx, ng
        self._window, self._tol = window, tol
        self.history: list[float] = []
        self.stalled = False
        self.construct(name, {})

    def get_n_in(self) -> int:
        return ca.nlpsol_n_out()

    def get_n_out(self) -> int:
        return 1

    def get_name_in(self, i: int) -> str:
        return ca.nlpsol_out(i)

    def get_name_out(self, i: int) -> str:
        return "ret"

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        name = ca.nlpsol_out(i)
        if name == "f":
            return ca.Sparsity.scalar()
        if name in ("x", "lam_x"):
            return ca.Sparsity.dense(self._nx)
        if name in ("g", "lam_g"):
            return ca.Sparsity.dense(self._ng)
        return ca.Sparsity(0, 0)

    def eval(self, arg: list) -> list:
        self.history.append(self._cache.best[0])
        h, w = self.history, self._window
        self.stalled = len(h) > w and np.isfinite(h[-1]) and h[-w - 1] - h[-1] < self._tol
        return [1 if self.stalled else 0]


class _Slots(ca.Callback):
    def __init__(self, name: str, cache: _Cached, d: int) -> None:
        ca.Callback.__init__(self)
        self._cache, self._d = cache, d
        self._jac_fn: _SlotsJacobian | None = None
        self.construct(name, {})

    def get_n_in(self) -> int:
        return 1

    def get_n_out(self) -> int:
        return 1

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(self._d, 1)

    def get_sparsity_out(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(self._cache.k, 1)

    def eval(self, arg: list) -> list:
        vals, _ = self._cache.at(np.array(arg[0]))
        return [ca.DM(vals)]

    def has_jacobian(self) -> bool:
        return True

    def get_jacobian(self, name: str, inames: list, onames: list, opts: dict) -> ca.Function:
        self._jac_fn = _SlotsJacobian(name, self._cache, self._d, opts)
        return self._jac_fn


class _SlotsJacobian(ca.Callback):
    def __init__(self, name: str, cache: _Cached, d: int, opts: dict) -> None:
        ca.Callback.__init__(self)
        self._cache, self._d = cache, d
        self.construct(name, opts)

    def get_n_in(self) -> int:
        return 2

    def get_n_out(self) -> int:
        return 1

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(self._d, 1) if i == 0 else ca.Sparsity.dense(self._cache.k, 1)

    def get_sparsity_out(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(self._cache.k, self._d)

    def eval(self, arg: list) -> list:
        _, jac = self._cache.at(np.array(arg[0]))
        return [ca.DM(jac)]


@dataclass(frozen=True)
class IpoptMethod:
    """casadi/IPOPT, epigraph form, analytic gradients, multi-start (``design.starts``)."""

    name: str = "ipopt"
    objectives: frozenset[str] = in_forms(
        names.MAXMIN_FORM, names.CONSTRAINED_FORM, names.SCALAR_FORM
    )
    needs: frozenset[str] = frozenset({"gradients"})
    max_iter: int = 150
    tol: float = 1e-7
    #: Latin-hypercube points screened per variable and start (one batch) to pick the starts.
    screen: int = 64
    #: At most this many screened points ...
    max_screen: int = 2048
    #: ... and this many where the warm start gives a start (a screen of 2048 designs was 60 %
    #: of a 30-inverter design; in 60 dimensions it covers the box only thinly anyway).
    max_screen_warm: int = 256
    #: With per-inverter gains, one more start: the optimum of the shared-gain design
    #: (`droopdesign.design.warm`).
    warm_start: bool = True
    #: ... solved with at most this many screened points (it has a few variables) and from
    #: this many starts (its first, the config's shared gains, reached the optimum of the
    #: second at 10, 30 and 100 inverters: a second start doubled its cost for nothing) ...
    warm_screen: int = 32
    warm_starts: int = 1
    #: ... from this many variables on (below, IPOPT's own starts are cheap and enough).
    warm_start_min_d: int = 8
    #: From `warm_start_min_d` variables on, IPOPT's epigraph form holds this many slots of
    #: each set (`DesignProblem.slot_count`; below, MAX_SLOTS): more variables equalize more
    #: modes at the optimum (ζ 0.7032/0.6404/0.5458 at 10/30/100 inverters with 6 slots,
    #: 0.7157/0.6714/0.5778 with 12; benchmarks/bench_design_scale.py).
    large_slots: int = 12
    #: A start that stops without converging ends at the best design it evaluated.
    keep_best: bool = True
    #: From `warm_start_min_d` variables on, a max-min start stops when its best design gained
    #: less than `stall_tol` (loss: ζ, decay/100, ...) over the last `stall_window` iterations
    #: (0: IPOPT's own tests only; smaller problems converge, and the rule would only cut
    #: their last iterations short) ...
    stall_window: int = 15
    stall_tol: float = 1e-4
    #: Polish every stalled start by trust-region SLP on the slots (`slp_maximize`;
    #: ``max_damping``, ``max_decay``) ...
    slp: bool = True
    #: ... on this many slots of each set (`DesignProblem.slot_count`; IPOPT's six miss the
    #: seventh least-damped mode where six or more are equal, and the LP then fails at every
    #: radius: 100 inverters, ζ 0.5317 with 6 slots against 0.58 with 24) ...
    polish_slots: int = 24
    #: ... and the best stalled one then by Nelder–Mead (one design per call, up to 100·d
    #: iterations; always for ``place``, which has no max-min slots).
    nelder_mead: bool = False
    #: From `warm_start_min_d` variables on, only the stalled starts whose best design is
    #: within this much (loss: ζ, decay/100) of the best start's are polished (a polish is
    #: most of a start's evaluations, 17–64 at 100 inverters, and gained 0.005–0.031 on
    #: the benchmark's designs: a start further behind stays behind); 0: every start.
    polish_within: float = 0.02

    def solve(self, problem: DesignProblem, *, workdir: Path | None = None) -> MethodResult:
        """Run IPOPT from every start; the best final design (feasible first) wins."""
        d = problem.d
        if d >= self.warm_start_min_d and problem.slot_count < self.large_slots:
            problem = replace(problem, slot_count=self.large_slots)
        starts, total = self._starts(problem)
        trace: list[tuple[int, float]] = []
        runs = []
        for k, z0 in enumerate(starts):
            logging.getLogger("droopdesign.progress").info(
                "ipopt: start %d of %d", k + 1, len(starts)
            )
            runs.append(self._start(problem, z0, f"slots{k}"))
        polished = self._polished(problem, runs)
        finals = [z_opt for z_opt, _, _ in polished]
        statuses = [status for _, status, _ in polished]
        # counted and traced in the order they ran: every start's IPOPT, then the polishes
        for cache in [c[0] for _, _, c in polished] + [c[1] for _, _, c in polished if c[1:]]:
            trace += [(total + c, v) for c, v in cache.trace]
            total += cache.count
        ev = problem.evaluate(np.array(finals))
        viol = np.where(ev.violation <= 1e-6, 0.0, ev.violation)
        total += len(finals)
        form = problem.objective.info.form
        if form == names.CONSTRAINED_FORM and np.all(viol > 0):
            # no start reached the region: find the least largest violation instead (the best
            # margin there is), from the least-violating final point
            k0 = int(np.argmin(viol))
            cache = _Cached(problem)
            cache.at(finals[k0])
            z_lv, status = self._one(problem, cache, finals[k0], "least_violation", True)
            total += cache.count
            finals.append(z_lv)
            statuses.append(f"{status} (least violation)")
            ev = problem.evaluate(np.array(finals))
            viol = np.where(ev.violation <= 1e-6, 0.0, ev.violation)
        best = min(range(len(finals)), key=lambda b: (viol[b], ev.loss[b]))
        nelder_mead = self.nelder_mead or not problem.objective.info.slp
        if statuses[best] not in CONVERGED and form != names.CONSTRAINED_FORM and nelder_mead:
            # IPOPT stalls at a nonsmooth point (two eigenvalues coalescing): polish there
            polished, count = _polish(problem, np.asarray(ev.z[best]))
            total += count
            ev_p = problem.evaluate(polished)
            if ev_p.loss[0] < ev.loss[best]:
                finals[best] = polished
                statuses[best] += " + Nelder-Mead polish"
                ev = problem.evaluate(np.array(finals))
            trace.append((total, float(min(ev_p.loss[0], ev.loss[best]))))
        hist = np.array(trace, float)
        hist[:, 1] = np.minimum.accumulate(np.where(np.isfinite(hist[:, 1]), hist[:, 1], np.inf))
        ok = sum(s in CONVERGED for s in statuses)
        message = (
            f"IPOPT from {len(starts)} starts: {ok} converged; best start {best} ({statuses[best]})"
        )
        info = {"statuses": statuses, "start_losses": [float(x) for x in ev.loss]}
        if statuses[best] not in CONVERGED and form == names.MAXMIN_FORM:
            diagnosis = stop_diagnosis(problem, np.asarray(ev.z[best]))  # why it stopped
            total += 1
            message += f"; at the result: {diagnosis.text()}"
            info |= {"stationarity": diagnosis.stationarity, "separation": diagnosis.separation}
        return MethodResult(
            z=np.array(ev.z[best]),
            loss=float(ev.loss[best]),
            violation=float(viol[best]),
            history=hist,
            evaluations=total,
            message=message,
            info=info,
        )

    def _starts(self, problem: DesignProblem) -> tuple[list[np.ndarray], int]:
        """The starts (the config's gains, the best of a screened Latin hypercube, the
        shared-gain warm start) and the evaluations spent finding them."""
        spec, d = problem.spec, problem.d
        rng = np.random.default_rng(spec.seed)
        starts = [np.asarray(problem.z_nominal)]
        total = 0
        warm = self.warm_start and d >= self.warm_start_min_d
        if spec.starts > 1:  # screen a Latin hypercube in one batch, start from its best
            cap = self.max_screen_warm if warm else self.max_screen
            pool = latin_hypercube(min(self.screen * d * spec.starts, cap), d, rng)
            loss, violation = _screened(problem, pool)
            total += len(pool)
            order = np.lexsort((loss, np.where(violation <= 1e-6, 0.0, violation)))
            starts += list(pool[order[: spec.starts - 1]])
        if warm:  # the shared-gain design first
            small: list[MethodResult] = []
            inner = replace(self, max_screen=self.warm_screen)

            def shared(p: DesignProblem) -> np.ndarray:
                small.append(inner.solve(replace(p, spec=replace(p.spec, starts=self.warm_starts))))
                return small[0].z

            z_warm = warm_start(problem, shared)
            if z_warm is not None:
                starts.append(z_warm)
                total += small[0].evaluations
        return starts, total

    def _start(
        self, problem: DesignProblem, z0: np.ndarray, name: str
    ) -> tuple[np.ndarray, str, list[_Cached]]:
        """One start's IPOPT run, ending (stalled) at its best design; (design, status, the
        cache of its evaluations)."""
        cache = _Cached(problem)
        cache.at(z0)
        z_opt, status = self._one(problem, cache, z0, name)
        if status not in CONVERGED and self.keep_best:
            z_opt = cache.best_of(z_opt)
        return z_opt, status, [cache]

    def _polished(
        self, problem: DesignProblem, runs: list[tuple[np.ndarray, str, list[_Cached]]]
    ) -> list[tuple[np.ndarray, str, list[_Cached]]]:
        """The starts' results with each stalled one polished by SLP on `polish_slots` slots
        (``max_damping``, ``max_decay``); from `warm_start_min_d` variables on only those
        within `polish_within` of the best start (the others are marked so)."""
        if not (self.slp and problem.objective.info.slp):
            return runs
        best = min(caches[0].best[0] for _, _, caches in runs)
        large = problem.d >= self.warm_start_min_d and self.polish_within > 0
        count = max(self.polish_slots, problem.slot_count)
        out = []
        for z_opt, status, caches in runs:
            if status in CONVERGED:
                out.append((z_opt, status, caches))
            elif large and caches[0].best[0] > best + self.polish_within:
                out.append((z_opt, f"{status} (not polished: behind the best start)", caches))
            else:
                polish = _Cached(replace(problem, slot_count=count))
                res = slp_maximize(polish.at, z_opt)
                out.append((res.z, f"{status} + SLP polish ({res.reason})", [*caches, polish]))
        return out

    def _one(
        self,
        problem: DesignProblem,
        cache: _Cached,
        z0: np.ndarray,
        name: str,
        least_violation: bool = False,
    ) -> tuple[np.ndarray, str]:
        """One IPOPT run from z0; `least_violation`: ``region`` as max-min of its slots (the
        least largest violation, for a region no design reaches)."""
        d = problem.d
        fn = _Slots(name, cache, d)
        z = ca.MX.sym("z", d)
        slots = fn(z)
        opts = {
            "print_time": False,
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "ipopt.hessian_approximation": "limited-memory",
            "ipopt.max_iter": self.max_iter,
            "ipopt.tol": self.tol,
            "ipopt.acceptable_tol": 1e-5,
            "ipopt.acceptable_iter": 5,
        }
        vals0 = cache.values
        form = problem.objective.info.form
        if form == names.MAXMIN_FORM or least_violation:
            t = ca.MX.sym("t")
            x = ca.vertcat(z, t)
            nlp = {"x": x, "f": -t, "g": slots - t}
            x0 = np.concatenate([z0, [float(vals0.min())]])
            lbx = np.concatenate([np.zeros(d), [-10.0]])
            ubx = np.concatenate([np.ones(d), [10.0]])
            lbg, ubg = np.zeros(cache.k), np.full(cache.k, np.inf)
        elif form == names.CONSTRAINED_FORM:
            x = z
            nlp = {"x": x, "f": ca.sumsqr(z - problem.z_nominal), "g": slots}
            x0, lbx, ubx = z0, np.zeros(d), np.ones(d)
            lbg, ubg = np.zeros(cache.k), np.full(cache.k, np.inf)
        else:  # place
            x = z
            nlp = {"x": x, "f": slots[0]}
            x0, lbx, ubx = z0, np.zeros(d), np.ones(d)
            lbg = ubg = np.zeros(0)
        progress = None
        maxmin = form == names.MAXMIN_FORM or least_violation
        if self.stall_window > 0 and maxmin and d >= self.warm_start_min_d:
            progress = _Progress(
                f"progress_{name}", cache, x0.size, lbg.size, self.stall_window, self.stall_tol
            )
            opts["iteration_callback"] = progress
        solver = ca.nlpsol(f"ipopt_{name}", "ipopt", nlp, opts)
        kw = {"x0": x0, "lbx": lbx, "ubx": ubx}
        if lbg.size:
            kw |= {"lbg": lbg, "ubg": ubg}
        try:
            sol = solver(**kw)
            status = solver.stats().get("return_status", "unknown")
            raise_if_interrupted()  # IPOPT catches a SIGINT and stops (User_Requested_Stop)
            if progress is not None and progress.stalled:
                status = f"Stalled (gain < {self.stall_tol:g} over {self.stall_window} iterations)"
            z_opt = np.clip(np.array(sol["x"]).ravel()[:d], 0.0, 1.0)
        except RuntimeError as exc:  # an evaluation failed inside IPOPT: keep the start
            raise_if_interrupted()
            status, z_opt = f"error: {str(exc).splitlines()[0]}", np.asarray(z0)
        return z_opt, status
