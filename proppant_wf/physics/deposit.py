"""Fines lodged in the pore space: a volume of sub-voxel material placed in the fluid voxels nearest to where it
was shed (the contact necks), each voxel filled up to the packing of the fines before the next one takes any.

Stateless: arrays in, arrays out. Positions are in metres in the pore space's frame, whose voxel (0, 0, 0)
spans ``origin`` to ``origin + voxel``; x and y are periodic, z is not.
"""

from __future__ import annotations

import numpy as np


def _ball(point: np.ndarray, reach: float, voxel: float, origin: np.ndarray, shape: tuple[int, int, int]
          ) -> tuple[np.ndarray, np.ndarray]:
    """Flat indices of the voxels whose centres lie within ``reach`` of ``point``, nearest first, and their
    distances (x, y periodic)."""
    n = int(np.ceil(reach / voxel))
    centre = np.floor((point - origin) / voxel).astype(int)
    offsets = np.arange(-n, n + 1)
    ix, iy, iz = (centre[a] + offsets for a in range(3))
    iz = iz[(iz >= 0) & (iz < shape[2])]
    gx, gy, gz = np.meshgrid(ix, iy, iz, indexing="ij")
    centres = origin + (np.stack([gx, gy, gz], axis=-1) + 0.5) * voxel
    dist = np.linalg.norm(centres - point, axis=-1).ravel()
    flat = np.ravel_multi_index((np.mod(gx, shape[0]).ravel(), np.mod(gy, shape[1]).ravel(), gz.ravel()), shape)
    near = dist <= reach
    order = np.argsort(dist[near], kind="stable")
    return flat[near][order], dist[near][order]


def deposit_fines(solid: np.ndarray, voxel: float, origin: np.ndarray, points: np.ndarray, volumes: np.ndarray,
                  packing: float, reach: float) -> tuple[np.ndarray, float]:
    """The fines' solid volume fraction per voxel (same shape as ``solid``) and the volume that found no room.

    Each source ``points[i]`` sheds ``volumes[i]`` (m^3); it fills the fluid voxels (``solid`` False) within
    ``reach`` of it, nearest first, each up to ``packing`` (the fines' own solid fraction). What finds no room
    within reach is returned (the caller reports it), so that the volume placed plus the volume left is the
    volume shed exactly.
    """
    fines = np.zeros(solid.shape)
    flat_fines, flat_solid = fines.reshape(-1), np.asarray(solid, dtype=bool).reshape(-1)
    cell = voxel**3
    left = 0.0
    for point, volume in zip(np.asarray(points, dtype=float), np.asarray(volumes, dtype=float), strict=True):
        remaining = float(volume)
        idx, _ = _ball(point, reach, voxel, np.asarray(origin, dtype=float), solid.shape)
        _, first = np.unique(idx, return_index=True)  # a reach beyond half the periodic box wraps onto itself
        idx = idx[np.sort(first)]
        idx = idx[~flat_solid[idx]]
        room = (packing - flat_fines[idx]) * cell
        filled = np.cumsum(room)
        full = int(np.searchsorted(filled, remaining))  # voxels filled to the packing before the last one
        flat_fines[idx[:full]] = packing
        if full < idx.size:
            before = filled[full - 1] if full else 0.0
            flat_fines[idx[full]] += (remaining - before) / cell
            remaining = 0.0
        else:
            remaining -= float(filled[-1]) if idx.size else 0.0
        left += max(remaining, 0.0)
    return fines, left
