"""Compare droopdesign's eigenvalues of the paper's cases with the published Tables II and IV,
and reproduce the model the published numbers most plausibly come from.

Run from the repository root:  python3 docs/paper_reconstruction.py

The reconstruction ("paper-literal") is deliberately *not* physical: it takes the Q rows of
the paper's eq. 15 as printed (Q = e_d·i_q − e_q·i_d = −Q_physical, which turns the voltage
droop into positive feedback) and a network voltage level V0 ≈ 129 V instead of 480 V. With
admittances fixed, scaling every voltage by α = V0/480 and every power by α² is the same, for
the eigenvalues, as keeping the 480 V operating point and using kp·α² and kv·α, which is how it
is computed here.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment

from droopdesign.config import load_config
from droopdesign.model import (
    combine_parts,
    operating_point,
    state_matrix_parts,
    system_from_config,
)
from droopdesign.pipeline import run_analysis

ROOT = Path(__file__).resolve().parents[1]

PUBLISHED = {
    "paper_case1": np.array(
        [
            -75.2728 + 0.1148j,
            -75.2728 - 0.1148j,
            -69.9089 + 1.3368j,
            -69.9089 - 1.3368j,
            -62.8054,
            -49.1977,
        ]
    ),
    "paper_case2": np.array(
        [-75.7868, -75.1241, -70.1289 - 0.8190j, -70.1289 + 0.8190j, -63.1924, -49.5064]
    ),
}
#: Voltage level (V) of the paper-literal reconstruction, fitted to both tables together.
V0_LITERAL = 129.1


def paper_literal_eigenvalues(case: str, v0: float = V0_LITERAL) -> np.ndarray:
    """Eigenvalues of the paper-literal model (eq. 15's Q sign, voltage level v0)."""
    system = system_from_config(load_config(ROOT / "configs" / f"{case}.toml"))
    op = operating_point(system)
    parts = state_matrix_parts(op.e.real, op.e.imag, system.network.y_reduced)
    g = system.gains
    alpha = v0 / system.network.voltage_v
    # eq. 15's Q is −Q: the voltage-droop part enters with the opposite sign
    a = combine_parts(parts, g.kp * alpha**2, -g.kv * alpha, g.wf)
    return np.linalg.eigvals(a)


def match(computed: np.ndarray, published: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Hungarian matching of the published eigenvalues to computed ones.

    Returns (matched computed values in published order, |difference|, the unmatched computed).
    """
    cost = np.abs(published[:, None] - computed[None, :])
    r, c = linear_sum_assignment(cost)
    order = np.argsort(r)
    r, c = r[order], c[order]
    return computed[c], cost[r, c], np.delete(computed, c)


def _fmt(z: complex) -> str:
    if abs(z.imag) < 5e-5:
        return f"{z.real:.4f}"
    return f"{z.real:.4f} {'+' if z.imag >= 0 else '−'} {abs(z.imag):.4f}i"


def report() -> str:
    out = []
    for case, label in (("paper_case1", "I (Table II)"), ("paper_case2", "II (Table IV)")):
        an = run_analysis(load_config(ROOT / "configs" / f"{case}.toml"))
        lam = np.asarray(an.paper.modes.eigenvalues)
        pub = PUBLISHED[case]
        lit = paper_literal_eigenvalues(case)
        lit_m, lit_err, lit_left = match(lit, pub)
        out.append(f"### Case {label}\n")
        out.append("| published | paper-literal reconstruction | |Δ| |")
        out.append("|---|---|---|")
        for z, y, d in zip(pub, lit_m, lit_err, strict=True):
            out.append(f"| {_fmt(z)} | {_fmt(y)} | {d:.3f} |")
        left = ", ".join(_fmt(z) for z in sorted(lit_left, key=lambda z: -z.real))
        out.append(f"| — | {left} (not in the table) | |\n")
        out.append("droopdesign (S = V·I*, 480 V line-to-line rms, solved dispatch):\n")
        out.append("| mode | eigenvalue (1/s) | damping | freq (Hz) |")
        out.append("|---|---|---|---|")
        for k, z in enumerate(lam):
            zeta = (
                "structural" if an.paper.modes.structural[k] else f"{an.paper.modes.damping[k]:.4f}"
            )
            out.append(f"| λ{k + 1} | {_fmt(z)} | {zeta} | {an.paper.modes.freq_hz[k]:.3f} |")
        phys_err = match(lam, pub)[1]
        out.append(
            f"\nmax |Δ| to the published values: paper-literal {lit_err.max():.3f} rad/s, "
            f"droopdesign {phys_err.max():.1f} rad/s.\n"
        )
    return "\n".join(out)


if __name__ == "__main__":
    sys.stdout.write(report())
