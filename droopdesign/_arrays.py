"""Small helpers for immutable numpy values."""

from __future__ import annotations

import numpy as np


def frozen(a: np.ndarray | list | tuple, dtype: type | None = None) -> np.ndarray:
    """Return a read-only copy of `a` (so frozen dataclasses hold truly immutable arrays)."""
    out = np.array(a, dtype=dtype, copy=True)
    out.flags.writeable = False
    return out
