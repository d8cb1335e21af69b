"""The stress inside each grain from its contact forces (paper Eqs. 3-4).

Eq. 3 averages the contact forces over the grain's volume: sigma_ij = (R/V) sum_c n_i^(c) F_j^(c), with n^(c)
the unit vector from the grain's centre toward contact c and F^(c) the force the contact exerts on the grain.
Compression is negative. (With the branch vectors x^(c) = contact point - centre instead of R n, the sum over
all grains is the pack's total stress exactly - the average-stress theorem; the two differ by each contact's
overlap over R, up to a few per cent for Hertz contacts on soft rock. ``branch="contact"`` gives that form.)
Every contact counts, grain-grain *and* grain-plate: LIGGGHTS' own ``compute stress/atom`` holds pair
contacts only, which leaves a monolayer loaded by the plates alone at zero stress (../shared/notes/solvers.md).
"""

from __future__ import annotations

import numpy as np


def _minimum_image(d: np.ndarray, box_x: float, box_y: float) -> np.ndarray:
    """Separation vectors in the periodic x-y box (the pack is periodic in x and y, bounded in z)."""
    out = np.array(d, dtype=float, copy=True)
    for axis, length in ((0, box_x), (1, box_y)):
        out[:, axis] -= length * np.round(out[:, axis] / length)
    return out


def _accumulate(stress: np.ndarray, rows: np.ndarray, branch: np.ndarray, force: np.ndarray, radius: np.ndarray,
                form: str) -> None:
    if form == "radius":  # the paper's R n
        branch = radius[rows, None] * branch / np.linalg.norm(branch, axis=1, keepdims=True)
    np.add.at(stress, rows, branch[:, :, None] * force[:, None, :])


def grain_stress(grain_id: np.ndarray, position: np.ndarray, radius: np.ndarray, *, wall_grain: np.ndarray,
                 wall_point: np.ndarray, wall_force: np.ndarray, pair_ids: np.ndarray, pair_force: np.ndarray,
                 box_x: float, box_y: float, branch: str = "radius") -> np.ndarray:
    """The symmetric stress tensor (Pa) of every grain, (N, 3, 3), from all its contacts (Eq. 3).

    ``wall_*``: one row per grain-plate contact (the grain's id, the contact point on the plate, the force on
    the grain); ``pair_ids`` (M, >=2): the two grains' ids of each grain-grain contact, ``pair_force`` the
    force on the first (the second takes its opposite). The pair's contact point lies on the line of centres
    where the two spheres' surfaces meet (at R1/(R1+R2) of the centre distance from the first). ``branch``:
    ``"radius"`` (the paper's R n) or ``"contact"`` (the branch vector to the contact point).
    """
    if branch not in ("radius", "contact"):
        raise ValueError(f"branch: {branch!r}; allowed: radius, contact")
    radius = np.asarray(radius, dtype=float)
    grain_id = np.asarray(grain_id, dtype=np.int64)
    row_of = {int(g): i for i, g in enumerate(grain_id)}
    stress = np.zeros((grain_id.size, 3, 3))
    if len(wall_grain):
        rows = np.array([row_of[int(g)] for g in wall_grain])
        vectors = _minimum_image(np.asarray(wall_point) - position[rows], box_x, box_y)
        _accumulate(stress, rows, vectors, np.asarray(wall_force, dtype=float), radius, branch)
    if len(pair_ids):
        first = np.array([row_of[int(g)] for g in pair_ids[:, 0]])
        second = np.array([row_of[int(g)] for g in pair_ids[:, 1]])
        centres = _minimum_image(position[second] - position[first], box_x, box_y)
        share = (radius[first] / (radius[first] + radius[second]))[:, None]
        force = np.asarray(pair_force, dtype=float)
        _accumulate(stress, first, share * centres, force, radius, branch)
        _accumulate(stress, second, (share - 1.0) * centres, -force, radius, branch)
    volume = 4.0 / 3.0 * np.pi * radius**3
    stress /= volume[:, None, None]
    return 0.5 * (stress + np.transpose(stress, (0, 2, 1)))


def octahedral_shear_stress(stress: np.ndarray) -> np.ndarray:
    """The characteristic stress sigma_s of Eq. 4, (1/3) sqrt((s1-s2)^2 + (s2-s3)^2 + (s1-s3)^2), per grain."""
    s = np.linalg.eigvalsh(np.asarray(stress, dtype=float))
    return np.sqrt((s[..., 0] - s[..., 1]) ** 2 + (s[..., 1] - s[..., 2]) ** 2 + (s[..., 0] - s[..., 2]) ** 2) / 3.0
