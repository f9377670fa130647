"""Components: each physical element's equations, written once.

- `droop`: the droop controller with its low-pass power measurement (the P–ω and Q–E laws of
  the paper, eqs. 1–4), in Cartesian and in polar voltage states.
- `epll`: the enhanced PLL (eqs. 25–28) and its gains.

Each component's equations use arithmetic only (``+ − × ÷``, ``** 0.5``) or the array module
passed to it, so one definition serves numpy arrays (the numpy right-hand sides and the
scipy cross-check) and casadi SX (the CVODES and IPOPT right-hand sides). The levels and the
simulators compose them; their state matrices are hand linearizations checked against the
Jacobians of these equations (`tests/contract/test_levels.py`).
"""
