"""The design objectives as registry objects: one class per objective, each with what the
problem, the methods, the pipeline's checks and the report ask of it (the only code that tells
one objective from another; its facts, which the config layer reads too, are
`droopdesign.names.ObjectiveInfo`).

Every objective sees a batch of designs through the guarded margins of their modes
(`droopdesign.design.problem`: ζ_k + ρ_k and −Re λ_k/`DECAY_SCALE` + ρ_k, minimized over the
modes) and one design through its smooth slots (the `slot_count` least guarded damping ratios
and decay rates with their Jacobians, `Slots`):

| objective | loss of a batch | slots of one design | claim checked after the design |
|---|---|---|---|
| ``max_damping`` | −min ζ_g | the damping slots | min ζ ≥ −loss |
| ``max_decay`` | −min decay_g | the decay slots | decay ≥ −loss·`DECAY_SCALE` |
| ``max_region`` | −t, t = min(decay/σ_ref, ζ/ζ_ref) | both, each scaled by its reference | t ≥ −loss |
| ``region`` | ‖z − z_config‖² under decay ≥ σ_min, ζ ≥ ζ_min | both, minus σ_min, ζ_min | both bounds |
| ``place`` | Σ\\|λ − τ\\|²/\\|τ\\|² (assigned modes) | the placement loss | the loss recomputed |
| ``pareto`` | the first of its two figures | — | — |
| ``response`` | (a time-domain search after its surrogate) | — | the response loss |

Adding an objective: a class here with one `OBJECTIVES` entry, its `ObjectiveInfo` in
`droopdesign.names.OBJECTIVES`, and its name in the methods that handle its form.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, ClassVar

import numpy as np

from droopdesign import names

#: Scale (1/s) of decay rates in objectives and constraints, so they are O(1) like damping.
DECAY_SCALE = 100.0
#: At most this many of the least-damped counted modes enter the smooth (epigraph) forms.
MAX_SLOTS = 6


def region_scale(
    zeta: np.ndarray, decay: np.ndarray, sigma_ref: float, zeta_ref: float
) -> np.ndarray:
    """The largest scale t of the D-region {Re λ ≤ −t·σ_ref, ζ ≥ t·ζ_ref} that holds every
    counted mode, given their least damping `zeta` and decay rate `decay` (1/s):
    min(decay/σ_ref, ζ/ζ_ref). t > 1: better than the reference on both at once."""
    return np.minimum(np.asarray(decay) / sigma_ref, np.asarray(zeta) / zeta_ref)


def fixed_rows(
    values: np.ndarray, jac: np.ndarray, d: int, k: int = MAX_SLOTS
) -> tuple[np.ndarray, np.ndarray]:
    """The k (`DesignProblem.slot_count`) smallest `values` ascending with their Jacobian
    rows, padded to exactly k rows by repeating the largest kept one (so every slot keeps its
    meaning and the smooth forms see a fixed number of constraints); 10 with a zero row when
    there is none."""
    if values.size == 0:
        return np.full(k, 10.0), np.zeros((k, d))
    order = np.argsort(values)[:k]
    pad = k - order.size
    order = np.concatenate([order, np.repeat(order[-1:], pad)])
    return values[order], jac[order]


@dataclass(frozen=True)
class Slots:
    """The smooth pieces of one design's modes (`DesignProblem.slot_rows`): every slot mode's
    guarded damping ζ + ρ and guarded decay −Re λ/`DECAY_SCALE` + ρ, with their Jacobians
    (modes, d) in z; `d` variables, `count` slots per set."""

    zeta: np.ndarray
    dzeta: np.ndarray
    decay: np.ndarray
    ddecay: np.ndarray
    d: int
    count: int

    def damping(self, shift: float = 0.0, scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """The damping slots, (ζ_g − shift)·scale."""
        return fixed_rows((self.zeta - shift) * scale, self.dzeta * scale, self.d, self.count)

    def decay_rate(self, shift: float = 0.0, scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """The decay slots, (decay_g − shift)·scale (decay in units of `DECAY_SCALE`)."""
        return fixed_rows((self.decay - shift) * scale, self.ddecay * scale, self.d, self.count)


#: A claim checked after a design: (name, value, rule, passed).
Claim = tuple[str, float, str, bool]


class Objective:
    """Base of every objective (module docstring): the defaults.

    Class attributes
    ----------------
    name : str
    metric : str
        The loss's name in an optuna study.
    slot_sets : int
        How many sets of `MAX_SLOTS` rows its slots have (damping and decay: 2).
    shaped : bool
        It needs the D-region's shape (σ_ref, ζ_ref: `DesignProblem.sigma_ref`, `zeta_ref`).
    """

    name: ClassVar[str] = ""
    metric: ClassVar[str] = "loss"
    slot_sets: ClassVar[int] = 1
    shaped: ClassVar[bool] = False

    @property
    def info(self) -> names.ObjectiveInfo:
        """Its facts (`droopdesign.names.OBJECTIVES`)."""
        return names.objective_info(self.name)

    def loss(
        self,
        problem: Any,
        z: np.ndarray,
        zeta_g: np.ndarray,
        decay_g: np.ndarray,
        none: np.ndarray,
        placement: Callable[[int], float],
    ) -> tuple[np.ndarray, np.ndarray]:
        """(loss, constraint violation) of a batch from its guarded least damping `zeta_g`
        and decay `decay_g` (units of `DECAY_SCALE`); `none`: the designs with no counted
        mode; `placement(b)`: design b's placement loss."""
        return np.full(z.shape[0], np.nan), np.zeros(z.shape[0])

    def slots(self, problem: Any, pieces: Slots) -> tuple[np.ndarray, np.ndarray]:
        """Its slot values and Jacobian (K, d) from one design's `pieces`."""
        raise NotImplementedError(f"objective {self.name!r} has no smooth slots")

    def no_equilibrium_rows(self, problem: Any, d: int, count: int) -> tuple[np.ndarray, ...]:
        """The slot rows of a case without an equilibrium at the design (as bad as a slot can
        be: −1 per slot)."""
        v, j = fixed_rows(np.array([-1.0]), np.zeros((1, d)), d, count)
        return np.tile(v, self.slot_sets), np.tile(j, (self.slot_sets, 1))

    def pieces(self, problem: Any, zeta: np.ndarray, decay: np.ndarray) -> np.ndarray:
        """Each mode's piece of the max-min (guarded ζ, decay in units of `DECAY_SCALE`)."""
        return zeta

    def case_figure(
        self, zeta: np.ndarray, decay: np.ndarray, shape: tuple[float, float] | None
    ) -> np.ndarray:
        """A case's figure of merit from its margins (ζ, decay 1/s; `shape` the D-region's)."""
        return zeta

    def claims(
        self,
        zeta: float,
        decay: float,
        loss: float,
        where: str,
        spec: Any,
        shape: tuple[float, float] | None,
    ) -> list[Claim]:
        """The checks of its claim `loss` on the margins recomputed from scratch (ζ, decay 1/s
        over the counted modes; `where` names the modes, e.g. "counted modes")."""
        return []

    def record(self, spec: Any, problem: Any) -> dict[str, Any]:
        """Its fields of the design record's ``objective`` entry."""
        return {"sigma_min_1_s": None, "zeta_min": None, "region_shape": None}

    def figure_lines(self, spec: Any, min_damping: float) -> dict[str, Any]:
        """What the eigenvalue figure draws for it: the ζ line (and what it is), the σ line,
        the targets."""
        return {
            "zeta": min_damping,
            "zeta_is": "of the worst counted mode",
            "sigma": None,
            "targets": None,
        }


class MaxDamping(Objective):
    name = "max_damping"
    metric = "−min damping ζ (counted modes)"

    def loss(self, problem, z, zeta_g, decay_g, none, placement):  # noqa: D102
        return -zeta_g, np.zeros(z.shape[0])

    def slots(self, problem, pieces):  # noqa: D102
        return pieces.damping()

    def case_figure(self, zeta, decay, shape):  # noqa: D102
        return zeta

    def claims(self, zeta, decay, loss, where, spec, shape):  # noqa: D102
        return [(f"min damping ({where})", zeta, f"≥ claimed {-loss:.6g}", zeta >= -loss - 1e-6)]


class MaxDecay(Objective):
    name = "max_decay"
    metric = "−decay rate/100 (1/s, counted modes)"

    def loss(self, problem, z, zeta_g, decay_g, none, placement):  # noqa: D102
        return -decay_g, np.zeros(z.shape[0])

    def slots(self, problem, pieces):  # noqa: D102
        return pieces.decay_rate()

    def pieces(self, problem, zeta, decay):  # noqa: D102
        return decay

    def case_figure(self, zeta, decay, shape):  # noqa: D102
        return decay

    def claims(self, zeta, decay, loss, where, spec, shape):  # noqa: D102
        claim = -loss * DECAY_SCALE
        return [
            (f"decay rate 1/s ({where})", decay, f"≥ claimed {claim:.6g}", decay >= claim - 1e-4)
        ]


class MaxRegion(Objective):
    name = "max_region"
    metric = "−D-region scale (counted modes)"
    slot_sets = 2
    shaped = True

    def loss(self, problem, z, zeta_g, decay_g, none, placement):  # noqa: D102
        t = region_scale(zeta_g, decay_g * DECAY_SCALE, problem.sigma_ref, problem.zeta_ref)
        return -t, np.zeros(z.shape[0])

    def slots(self, problem, pieces):  # noqa: D102
        vd, jd = pieces.decay_rate(scale=DECAY_SCALE / problem.sigma_ref)
        vz, jz = pieces.damping(scale=1.0 / problem.zeta_ref)
        return np.concatenate([vd, vz]), np.concatenate([jd, jz])

    def pieces(self, problem, zeta, decay):  # noqa: D102
        return np.minimum(zeta / problem.zeta_ref, decay * DECAY_SCALE / problem.sigma_ref)

    def case_figure(self, zeta, decay, shape):  # noqa: D102
        return zeta if shape is None else region_scale(zeta, decay, *shape)

    def claims(self, zeta, decay, loss, where, spec, shape):  # noqa: D102
        if shape is None:
            return []
        t = float(region_scale(zeta, decay, *shape))
        rule = f"≥ claimed {-loss:.6g}"
        name = f"D-region scale t (σ {shape[0]:.4g} 1/s, ζ {shape[1]:.4g}; {where})"
        return [(name, t, rule, t >= -loss - 1e-6)]

    def record(self, spec, problem):  # noqa: D102
        shape = {"sigma_1_s": problem.sigma_ref, "zeta": problem.zeta_ref}
        return super().record(spec, problem) | {"region_shape": shape}


class Region(Objective):
    name = "region"
    metric = "distance² from the config's gains (unit box), inside the region"
    slot_sets = 2

    def loss(self, problem, z, zeta_g, decay_g, none, placement):  # noqa: D102
        spec = problem.spec
        loss = np.sum((z - problem.z_nominal) ** 2, axis=1)
        violation = np.maximum(
            0.0, np.maximum(spec.sigma_min / DECAY_SCALE - decay_g, spec.zeta_min - zeta_g)
        )
        violation[none] = np.inf
        return loss, violation

    def slots(self, problem, pieces):  # noqa: D102
        spec = problem.spec
        vd, jd = pieces.decay_rate(shift=spec.sigma_min / DECAY_SCALE)
        vz, jz = pieces.damping(shift=spec.zeta_min)
        return np.concatenate([vd, vz]), np.concatenate([jd, jz])

    def claims(self, zeta, decay, loss, where, spec, shape):  # noqa: D102
        return [
            (f"decay rate 1/s ({where})", decay, f"≥ σ_min {spec.sigma_min:g}",
             decay >= spec.sigma_min - 1e-6),
            (f"min damping ({where})", zeta, f"≥ ζ_min {spec.zeta_min:g}",
             zeta >= spec.zeta_min - 1e-6),
        ]  # fmt: skip

    def record(self, spec, problem):  # noqa: D102
        return super().record(spec, problem) | {
            "sigma_min_1_s": spec.sigma_min,
            "zeta_min": spec.zeta_min,
        }

    def figure_lines(self, spec, min_damping):  # noqa: D102
        sigma = spec.sigma_min if spec.sigma_min > 0 else None
        return {"zeta": spec.zeta_min, "zeta_is": "ζ_min of the region", "sigma": sigma,
                "targets": None}  # fmt: skip


class Place(Objective):
    name = "place"
    metric = "placement loss Σ|λ−τ|²/|τ|²"

    def loss(self, problem, z, zeta_g, decay_g, none, placement):  # noqa: D102
        return np.array([placement(b) for b in range(z.shape[0])]), np.zeros(z.shape[0])

    def no_equilibrium_rows(self, problem, d, count):  # noqa: D102
        return np.array([1e3]), np.zeros((1, d))

    def figure_lines(self, spec, min_damping):  # noqa: D102
        return super().figure_lines(spec, min_damping) | {"targets": np.asarray(spec.targets)}


class Pareto(Objective):
    name = "pareto"

    def loss(self, problem, z, zeta_g, decay_g, none, placement):  # noqa: D102
        raise NotImplementedError("the Pareto loss is its first figure (`DesignProblem`)")


class Response(Objective):
    name = "response"


#: The registry: objective name → its object (the only mapping of names to behaviour).
OBJECTIVES = MappingProxyType(
    {cls.name: cls() for cls in (MaxDamping, MaxDecay, Region, Place, Pareto, Response, MaxRegion)}
)
if tuple(OBJECTIVES) != names.DESIGN_OBJECTIVES:  # pragma: no cover - a registration mistake
    raise ImportError(f"objectives {tuple(OBJECTIVES)} differ from {names.DESIGN_OBJECTIVES}")


def objective(name: str) -> Objective:
    """The registered objective `name` (KeyError for an unknown one: the config layer rejects
    such a name first)."""
    return OBJECTIVES[name]


def in_forms(*forms: str) -> frozenset[str]:
    """The objectives posed in one of `forms` (`names.ObjectiveInfo.form`): what a method that
    handles those forms declares (`DesignMethod.objectives`)."""
    return frozenset(n for n, i in names.OBJECTIVES.items() if i.form in forms)


def claims_of(
    spec: Any, zeta: float, decay: float, loss: float, where: str, shape: Sequence[float] | None
) -> list[Claim]:
    """`Objective.claims` of `spec`'s objective."""
    return objective(spec.objective).claims(
        zeta, decay, loss, where, spec, None if shape is None else tuple(shape)
    )
