"""Modal analysis of A: eigenvalues, damping, frequencies, participation factors.

The structural zero eigenvalue (a common rotation of every voltage phasor, present in any network
without an infinite bus) is identified by its right eigenvector and excluded from every margin.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from droopdesign._arrays import frozen
from droopdesign.model.components.inverter import FILTER_PREFIX, INNER_PREFIX
from droopdesign.model.dynamic_epll import MEASUREMENT_PREFIX
from droopdesign.model.state_matrix import structural_vector

#: Mode labels, from the states that participate most (``measurement``: the E-PLL states of the
#: ``dynamic_network_epll`` level, named with `MEASUREMENT_PREFIX`; ``inner_loop`` and
#: ``filter``: the PI-loop integrators and the LC-filter states of the ``inverter_dynamics``
#: level, named with `INNER_PREFIX` and `FILTER_PREFIX`; ``pll``: a grid-following unit's SRF-PLL,
#: its voltage low-pass and its current-loop integrators, by their `State.group`).
MODE_GROUPS = ("droop", "voltage", "inner_loop", "filter", "network", "pll", "measurement")
#: The mode group of a state after the first 3n, by the prefix of its name (else ``network``).
STATE_PREFIX_GROUPS = (
    (MEASUREMENT_PREFIX, "measurement"),
    (INNER_PREFIX, "inner_loop"),
    (FILTER_PREFIX, "filter"),
)
#: A mode is a droop/voltage mode for margins when those states carry this share of it.
DROOP_SHARE = 0.1
#: The label of the structural zero mode (a common rotation of every phasor; not a group).
STRUCTURAL_LABEL = "structural"


@dataclass(frozen=True)
class Modes:
    """Modes of one state matrix, least damped (largest real part) first.

    Attributes
    ----------
    eigenvalues : ndarray of complex, shape (m,)
        λ (1/s).
    structural : ndarray of bool, shape (m,)
        True for the structural zero mode (common angle shift).
    damping : ndarray, shape (m,)
        ζ = −Re λ / |λ| (NaN for the structural mode).
    freq_hz : ndarray, shape (m,)
        Damped oscillation frequency |Im λ| / 2π (Hz).
    natural_freq_hz : ndarray, shape (m,)
        |λ| / 2π (Hz).
    right, left : ndarray of complex, shape (m, m)
        Right and left eigenvectors (columns) in A's states, scaled so left[:, k]ᴴ·right[:, k] = 1.
    participation : ndarray, shape (m, m)
        [state, mode] normalized participation factors |p| / Σ|p| in the polar states of
        `participation_states` ([ω, angle, |E|] per inverter), so each mode's column sums to 1.
    participation_states : tuple of str
    labels : tuple of str
        Per mode, ``structural`` for the structural mode, else the group with the largest
        participation: ``droop`` (frequency and angle states), ``voltage`` (|E| states), ``inner_loop`` (the inverters' PI integrators),
        ``filter`` (their LC-filter states), ``network`` (branch and node states) or
        ``measurement`` (E-PLL states).
    group_participation : ndarray, shape (m, len(MODE_GROUPS))
        Each mode's participation summed per group, in the order of `MODE_GROUPS`.
    certified_re : float or None
        None: these are all m modes of A. A number (1/s): only the few modes that matter were
        computed (`droopdesign.analysis.fewmodes`), and every eigenvalue of A with a larger
        real part is among them; `right` and `left` then have one column per computed mode.
    state_count : int or None
        m, the number of states of A (None: the number of modes).
    """

    eigenvalues: np.ndarray
    structural: np.ndarray
    damping: np.ndarray
    freq_hz: np.ndarray
    natural_freq_hz: np.ndarray
    right: np.ndarray
    left: np.ndarray
    participation: np.ndarray
    participation_states: tuple[str, ...]
    labels: tuple[str, ...] = ()
    group_participation: np.ndarray | None = None
    certified_re: float | None = None
    state_count: int | None = None

    @property
    def complete(self) -> bool:
        """True when these are all the modes of A (the dense path); False for the few modes
        of `droopdesign.analysis.fewmodes`, which hold every mode with Re λ > `certified_re`."""
        return self.certified_re is None

    def selected(
        self, groups: tuple[str, ...] = ("droop", "voltage"), min_share: float = DROOP_SHARE
    ) -> np.ndarray:
        """Mask of the non-structural modes in which the states of `groups` take part.

        A mode counts when the participation of those states adds up to at least `min_share`
        (so a network mode that the droop states visibly take part in counts too).
        """
        cols = [MODE_GROUPS.index(g) for g in groups]
        share = np.asarray(self.group_participation)[:, cols].sum(axis=1)
        return (share >= min_share) & ~np.asarray(self.structural)

    def margins(
        self, groups: tuple[str, ...] = ("droop", "voltage"), min_share: float = DROOP_SHARE
    ) -> tuple[float, float]:
        """(minimum damping ratio, decay rate 1/s) over the modes `selected` by `groups`."""
        sel = self.selected(groups, min_share)
        if not sel.any():
            return float("nan"), float("nan")
        return float(np.min(self.damping[sel])), float(-np.max(self.eigenvalues.real[sel]))

    @property
    def min_damping(self) -> float:
        """Smallest damping ratio over the non-structural modes."""
        return float(np.min(self.damping[~self.structural]))

    @property
    def decay_rate(self) -> float:
        """−max Re λ over the non-structural modes (1/s); positive means stable."""
        return float(-np.max(self.eigenvalues.real[~self.structural]))

    def dominant_states(self, k: int, count: int = 2) -> list[tuple[str, float]]:
        """The `count` states with the largest participation in mode `k`."""
        order = np.argsort(-self.participation[:, k])[:count]
        return [(self.participation_states[j], float(self.participation[j, k])) for j in order]


def damping_ratio(lam: np.ndarray) -> np.ndarray:
    """ζ = −Re λ / |λ| (NaN where λ = 0)."""
    lam = np.asarray(lam)
    mag = np.abs(lam)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(mag > 0, -lam.real / np.where(mag > 0, mag, 1.0), np.nan)


def mode_order(lam: np.ndarray) -> np.ndarray:
    """Indices sorting modes by real part descending, +Im before −Im within a pair."""
    scale = max(float(np.max(np.abs(lam))), 1.0)
    re = np.round(lam.real / scale, 10)
    return np.lexsort((-lam.imag, -re))


def polar_transform(e: np.ndarray) -> np.ndarray:
    """T with [Δω, Δangle (rad), Δ|e| (V)] = T·[Δω, Δe_d, Δe_q] per inverter, shape (3n, 3n)."""
    n = e.size
    t = np.zeros((3 * n, 3 * n))
    blocks = polar_blocks(e)
    for i in range(n):
        t[3 * i : 3 * i + 3, 3 * i : 3 * i + 3] = blocks[i]
    return t


def polar_blocks(e: np.ndarray) -> np.ndarray:
    """The diagonal 3×3 blocks of `polar_transform`, shape (n, 3, 3)."""
    mag = np.abs(e)
    c, s = e.real / mag, e.imag / mag
    blocks = np.zeros((e.size, 3, 3))
    blocks[:, 0, 0] = 1.0
    blocks[:, 1, 1], blocks[:, 1, 2] = -s / mag, c / mag
    blocks[:, 2, 1], blocks[:, 2, 2] = c, s
    return blocks


def polar_participation(e: np.ndarray, right: np.ndarray, left: np.ndarray) -> np.ndarray:
    """Normalized participation |p| / Σ|p| (states × modes) in the polar states: the first 3n
    states transformed block by block (`polar_blocks`), the others as they are."""
    n, k = e.size, right.shape[1]
    blocks = polar_blocks(e)
    right_p, left_p = right.copy(), left.copy()
    right_p[: 3 * n] = np.einsum("nij,njk->nik", blocks, right[: 3 * n].reshape(n, 3, k)).reshape(
        3 * n, k
    )
    # rows of left_pᴴ = leftᴴ·T⁻¹: left_p = (T⁻ᵀ·conj(left))*, block by block
    solved = np.linalg.solve(blocks.transpose(0, 2, 1), left[: 3 * n].conj().reshape(n, 3, k))
    left_p[: 3 * n] = solved.reshape(3 * n, k).conj()
    part = np.abs(left_p.conj() * right_p)
    return part / part.sum(axis=0, keepdims=True)


def _state_group(name: str) -> str:
    """The mode group of a non-droop state (`STATE_PREFIX_GROUPS`, else ``network``)."""
    return next((g for p, g in STATE_PREFIX_GROUPS if name.startswith(p)), "network")


def modal_analysis(
    a: np.ndarray,
    e: np.ndarray,
    inverter_names: tuple[str, ...],
    *,
    structural: np.ndarray | None = None,
    extra_states: tuple[str, ...] = (),
    state_groups: tuple[tuple[str, ...], tuple[str, ...]] | None = None,
    extra_groups: tuple[str, ...] | None = None,
) -> Modes:
    """Eigen-decomposition of A with damping, frequencies, participation factors and labels.

    Parameters
    ----------
    a : ndarray, shape (m, m)
        State matrix whose first 3n states are [ω, e_d, e_q] per inverter.
    e : ndarray of complex, shape (n,)
        Equilibrium voltages (V, LL rms), which define the polar states (and, by default, the
        structural mode).
    inverter_names : tuple of str
    structural : ndarray, shape (m,), optional
        The structural right null vector of `a` (default: `structural_vector(e)`, for m = 3n).
    extra_states : tuple of str
        Names of the states after the first 3n (network and measurement states of the dynamic
        levels); they count as ``measurement`` when named with `MEASUREMENT_PREFIX`, else as
        ``network``, in the mode labels.
    state_groups : (names, groups), optional
        Every state's name and `MODE_GROUPS` group, for a model whose first 3n states are not
        [ω, e_d, e_q] (then no polar transform; `extra_states` is not used).
    extra_groups : tuple of str, optional
        The `MODE_GROUPS` group of each of `extra_states`, where the model states them (a
        composition's `State.group`); None: from their names.
    """
    lam, vl, vr = scipy.linalg.eig(a, left=True, right=True)
    return modes_from_vectors(
        lam,
        vl,
        vr,
        e,
        inverter_names,
        structural=structural,
        extra_states=extra_states,
        state_groups=state_groups,
        extra_groups=extra_groups,
    )


def modes_from_vectors(
    lam: np.ndarray,
    vl: np.ndarray,
    vr: np.ndarray,
    e: np.ndarray,
    inverter_names: tuple[str, ...],
    *,
    structural: np.ndarray | None = None,
    extra_states: tuple[str, ...] = (),
    certified_re: float | None = None,
    state_groups: tuple[tuple[str, ...], tuple[str, ...]] | None = None,
    extra_groups: tuple[str, ...] | None = None,
) -> Modes:
    """`Modes` of the eigenpairs (λ_k, left vl[:, k], right vr[:, k]) of an (m × m) A: all of
    them (`certified_re` None), or the few that matter (every eigenvalue with Re λ >
    `certified_re` among them). Other arguments as `modal_analysis`."""
    order = mode_order(lam)
    lam, vl, vr = lam[order], vl[:, order], vr[:, order]
    scale = np.einsum("ik,ik->k", vl.conj(), vr)
    vl = vl / scale.conj()[None, :]  # now vl[:, k]^H vr[:, k] = 1
    m = vr.shape[0]

    v0 = structural_vector(e) if structural is None else np.asarray(structural)
    align = np.abs(vr.conj().T @ v0) / (np.linalg.norm(vr, axis=0) * np.linalg.norm(v0))
    is_structural = np.zeros(lam.size, bool)
    is_structural[int(np.argmax(align))] = True

    n3 = 3 * e.size
    if state_groups is None:
        part = polar_participation(e, vr, vl)
    else:  # no polar block: the states as they are
        part = np.abs(vl.conj() * vr)
        part = part / part.sum(axis=0, keepdims=True)
    names = tuple(f"{inv}.{s}" for inv in inverter_names for s in ("omega", "angle", "E"))
    names += tuple(extra_states)
    extra = list(extra_groups) if extra_groups is not None else []
    extra = extra or [_state_group(s) for s in names[n3:]]
    extra += ["network"] * (m - n3 - len(extra))
    group = np.array(["droop", "droop", "voltage"] * e.size + extra)
    if state_groups is not None:
        names, group = tuple(state_groups[0]), np.array(state_groups[1])
    shares = np.stack([part[group == g].sum(axis=0) for g in MODE_GROUPS])  # (groups, modes)
    labels = tuple(
        STRUCTURAL_LABEL if is_structural[j] else MODE_GROUPS[k]
        for j, k in enumerate(np.argmax(shares, axis=0))
    )

    damping = damping_ratio(lam)
    damping[is_structural] = np.nan
    return Modes(
        eigenvalues=frozen(lam),
        structural=frozen(is_structural),
        damping=frozen(damping),
        freq_hz=frozen(np.abs(lam.imag) / (2 * np.pi)),
        natural_freq_hz=frozen(np.abs(lam) / (2 * np.pi)),
        right=frozen(vr),
        left=frozen(vl),
        participation=frozen(part),
        participation_states=names,
        labels=labels,
        group_participation=frozen(shares.T),
        certified_re=certified_re,
        state_count=m,
    )
