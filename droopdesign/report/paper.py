"""The reference paper's published eigenvalue tables, for the comparison in reports.

Saadeh & McCann, *Improved Stability Design of Interconnected Distributed Generation
Resources*: Table II (case I) and Table IV (case II). The same values are in
``docs/paper_reconstruction.py`` (a test keeps the two equal); ``docs/paper_comparison.md``
explains where the published numbers come from and why droopdesign does not reproduce them.
"""

from __future__ import annotations

import math
from typing import Any

#: Published eigenvalues (1/s) by the config's ``[system] name``: (table label, values).
PUBLISHED: dict[str, tuple[str, tuple[complex, ...]]] = {
    "Paper case I": (
        "Table II",
        (
            complex(-75.2728, 0.1148),
            complex(-75.2728, -0.1148),
            complex(-69.9089, 1.3368),
            complex(-69.9089, -1.3368),
            complex(-62.8054, 0.0),
            complex(-49.1977, 0.0),
        ),
    ),
    "Paper case II": (
        "Table IV",
        (
            complex(-75.7868, 0.0),
            complex(-75.1241, 0.0),
            complex(-70.1289, -0.8190),
            complex(-70.1289, 0.8190),
            complex(-63.1924, 0.0),
            complex(-49.5064, 0.0),
        ),
    ),
}

#: The paper's gains (both cases): kp (rad/s/W), kv (V/var), wf (rad/s).
PAPER_GAINS = {"kp_rad_s_per_w": 5e-4, "kv_v_per_var": 5e-4, "wf_rad_s": 75.4}

#: What the paper-literal reconstruction of docs/paper_comparison.md reaches (rad/s).
LITERAL_FIT_RAD_S = 0.50


def match_published(
    computed: list[complex], published: tuple[complex, ...] | list[complex]
) -> tuple[list[tuple[complex, complex, float]], list[complex]]:
    """Pair every published eigenvalue with a distinct computed one, minimizing the total
    distance (Hungarian assignment).

    Parameters
    ----------
    computed : list of complex
        At least as many as `published`.
    published : sequence of complex

    Returns
    -------
    pairs : list of (published, computed, abs difference), in the published order
    unmatched : list of complex
        The computed eigenvalues no published one was paired with.
    """
    from scipy.optimize import linear_sum_assignment

    cost = [[abs(p - c) for c in computed] for p in published]
    rows, cols = linear_sum_assignment(cost)
    chosen = dict(zip((int(r) for r in rows), (int(c) for c in cols), strict=True))
    pairs = [(p, computed[chosen[i]], cost[i][chosen[i]]) for i, p in enumerate(published)]
    used = set(chosen.values())
    return pairs, [c for k, c in enumerate(computed) if k not in used]


def paper_case(system_name: Any) -> tuple[str, tuple[complex, ...]] | None:
    """The published table of a paper case by its system name, or None for other systems."""
    if not isinstance(system_name, str):
        return None
    return PUBLISHED.get(system_name.strip())


def damping(z: complex) -> float:
    """Damping ratio −Re λ / |λ| (1 for λ = 0 is not defined: NaN)."""
    mag = abs(z)
    return -z.real / mag if mag > 0 else math.nan
