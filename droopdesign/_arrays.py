"""Small helpers for immutable numpy values."""

from __future__ import annotations

import numpy as np


def frozen(a: np.ndarray | list | tuple, dtype: type | None = None) -> np.ndarray:
    """Return a read-only copy of `a` (so frozen dataclasses hold truly immutable arrays)."""
    out = np.array(a, dtype=dtype, copy=True)
    out.flags.writeable = False
    return out


def sealed(a: np.ndarray) -> np.ndarray:
    """`a` itself made read-only, without a copy: for an array the caller has just created and
    holds the only reference to (a batch's stack of A: a copy would cost as much as its
    assembly)."""
    out = np.asarray(a)
    out.flags.writeable = False  # a view of a temporary (e.g. a reshaped product): the same
    return out
