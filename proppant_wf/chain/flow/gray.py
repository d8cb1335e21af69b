"""Gray voxels (EXPERIMENT skeleton)."""

from __future__ import annotations

import numpy as np


def check_fraction(fraction: np.ndarray | None, mask: np.ndarray) -> np.ndarray | None:
    """EXPERIMENT"""
    if fraction is None:
        return None
    b = np.array(fraction, dtype=np.float64)
    b[mask] = 0.0
    if not np.any(b > 0):
        return None
    return b


def applied_force_factor(b, wo):
    from proppant_wf.chain.flow import lbm
    v = lbm._GRAY_VARIANT["force"]
    if v == "lbmpy":
        return (1.0 - b) * (1.0 + 0.5 * b - 0.5 * b * wo)
    if v == "normalized":
        return 1.0 - b
    return 1.0 + 0.0 * b
