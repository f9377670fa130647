"""The "EMT identified" column of docs/epll_model.md §6, under both set-point forms.

Run from the repository root:  PYTHONPATH=. python3 docs/epll_model_emt.py

For each row of §6's table (paper cases I and II, the paper's E-PLL with k1 = ωn = k, A0 =
480·√2 V, ξ = 0.85): the least-damped mode of the `dynamic_network_epll` level (H = 1) and
the dominant modes identified from an EMT run with the single-phase E-PLL measurement after a
+0.2 % step of DG2's P0 at 20 ms (cvodes, rtol 1e-9, 0.4 s; matrix pencil of order 12 on the
time derivatives of every inverter's P and Q at 1 ms; dominant: energy share ≥ 0.05; the
procedure of tests/test_dynamic_epll.py), once with ``[droop] setpoint = "filtered"`` (the
step passes the low-pass, as the tests run it) and once with ``"step"`` (the default, the
paper's law: Δω jumps by kp·ΔP0 at the step). A and the modes do not depend on the form; what
the step excites does.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import tomllib
from pathlib import Path

import numpy as np

from droopdesign.config import EpllSpec, SimulationSpec, parse_config
from droopdesign.config.types import EventSpec
from droopdesign.model import operating_point, system_from_config
from droopdesign.model.dynamic_epll import build_epll_model
from droopdesign.simulate import get_simulator
from droopdesign.validate import matrix_pencil

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
from netgen import to_toml  # noqa: E402

A0_PAPER = 480.0 * math.sqrt(2.0)
#: Energy share of an identified mode that counts it as dominant.
DOMINANT_ENERGY = 0.05
ROWS = [
    ("paper_case1", 200.0),
    ("paper_case1", 230.0),
    ("paper_case1", 270.0),
    ("paper_case1", 300.0),
    ("paper_case2", 200.0),
    ("paper_case2", 300.0),
]
FORMS = ("filtered", "step")


def _level_mode(cfg, system, spec: EpllSpec) -> complex:
    """The least-damped non-structural eigenvalue of the level (1/s)."""
    lam = np.linalg.eigvals(build_epll_model(cfg, system, epll=spec).state_matrix())
    lam = lam[np.abs(lam) > 1e-6]
    return complex(lam[np.argmax(lam.real)])


def _identified(cfg, system, spec: EpllSpec, form: str) -> list[tuple[complex, float]]:
    """The dominant (mode, energy share) of the EMT run with set-point form `form`."""
    cfg = dataclasses.replace(cfg, setpoint=form)
    sc = SimulationSpec(
        backend="emt",
        measurement="epll",
        epll=spec,
        t_end_s=0.4,
        dt_s=2e-4,
        rtol=1e-9,
        atol=1e-7,
        events=(EventSpec(0.02, "p_step_rel", "DG2", 0.002),),
    )
    res = get_simulator("emt", "cvodes").run(cfg, system, operating_point(system), sc)
    if res.status != "ok":
        return []
    i0 = int(np.searchsorted(res.t_s, 0.02)) + 5
    keys = [k for k in res.outputs if k.endswith((".p_w", ".q_var")) and not k.startswith("load")]
    sig = np.diff(np.array([res.outputs[k][i0::5] for k in keys]), axis=1)
    ident = matrix_pencil(sig, 1e-3, order=12)
    return [
        (complex(z), float(en))
        for z, en in zip(ident.eigenvalues, ident.energy, strict=True)
        if en >= DOMINANT_ENERGY and z.imag > 1.0
    ]


def _fmt(z: complex) -> str:
    return f"{z.real:+.2f} {'+' if z.imag >= 0 else '−'} {abs(z.imag):.2f}j"


def main() -> None:
    print("| case | k (rad/s) | level (H = 1) | EMT identified, least-damped dominant "
          "(filtered / step) | level vs EMT (filtered / step) | dominant modes, step |")  # fmt: skip
    print("|---|---|---|---|---|---|")
    for case, k in ROWS:
        doc = tomllib.loads((ROOT / "configs" / f"{case}.toml").read_text())
        cfg = parse_config(to_toml(doc))
        system = system_from_config(cfg)
        spec = EpllSpec(a0_v=A0_PAPER, k1=k, xi=0.85, wn_rad_s=k)
        lam = _level_mode(cfg, system, spec)
        cells, gaps, step_modes = [], [], ""
        for form in FORMS:
            dom = _identified(cfg, system, spec, form)
            if not dom:
                cells.append("—")
                gaps.append("—")
                continue
            z = max(dom, key=lambda m: m[0].real)[0]
            cells.append(_fmt(z))
            gaps.append(f"{100 * abs(lam - z) / abs(z):.1f} %")
            if form == "step":
                step_modes = ", ".join(f"{_fmt(m)} ({e:.2f})" for m, e in dom)
        label = "I" if case == "paper_case1" else "II"
        print(
            f"| {label} | {k:g} | {_fmt(lam)} | {' / '.join(cells)} | {' / '.join(gaps)} | "
            f"{step_modes} |"
        )


if __name__ == "__main__":
    main()
