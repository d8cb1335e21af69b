"""A crushed grain's fragments (paper Fig. 4, Zheng and Tannant 2019): two of R/2 and two of R/3, all scaled by
``FRAGMENT_SCALE`` = (2/8 + 2/27)^(-1/3) = 1.455857 so that their volume (and so their mass) is the parent's
exactly. (The paper rounds it to 1.4559 and writes 0.33 R, which together keep 0.9934 of the volume.)

Placed unscaled, the four fit inside the parent without overlapping: the R/2 pair at +-R/2 along the grain's
minor principal axis (its least compressive direction), the R/3 pair at +-2R/3 along the intermediate axis
(touching both R/2 fragments and the parent's surface). A grain loaded between two plates so splits sideways,
in the plane normal to its load, and the pack loses height where it broke. The chain inserts the fragments so
and grows them to full size in the running DEM (chain/grains.py).
"""

from __future__ import annotations

import numpy as np

FRAGMENT_RADII = (0.5, 0.5, 1.0 / 3.0, 1.0 / 3.0)  # of the parent's radius, before scaling
FRAGMENT_SCALE = float(sum(f**3 for f in FRAGMENT_RADII) ** (-1.0 / 3.0))
# Sauter diameter of the fragments over the parent's: their volume over their surface, relative
SAUTER_RATIO = FRAGMENT_SCALE * sum(f**3 for f in FRAGMENT_RADII) / sum(f**2 for f in FRAGMENT_RADII)


def fragments(center: np.ndarray, radius: float, stress: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The four fragments of a grain: their centres (4, 3), unscaled inside the parent, and their full radii (4,).

    ``stress`` is the parent's stress tensor (compression negative): the R/2 pair lies along its minor
    (least compressive) principal axis, the R/3 pair along the intermediate one.
    """
    _, axes = np.linalg.eigh(np.asarray(stress, dtype=float))  # columns, ascending: most compressive first
    minor, middle = axes[:, 2], axes[:, 1]
    offsets = np.array([minor / 2, -minor / 2, middle * 2 / 3, -middle * 2 / 3]) * radius
    return np.asarray(center, dtype=float) + offsets, FRAGMENT_SCALE * radius * np.array(FRAGMENT_RADII)
