"""Bilinear (Q1) interpolation of face fields (pure numpy): the one place for the chain's face interpolation.

A face field lives on the nodes of a rectangular grid: ``field`` (ny+1, nx+1[, k]) indexed ``[j, i]`` over the
node coordinates ``gx`` (nx+1,) and ``gy`` (ny+1,) (the convention of ``physics/surfaces.py``). In a cell
with local coordinates ``(xi, eta)`` in [0, 1]^2 the value is the sum of the four corner values weighted by the
Q1 shape functions :func:`q1_weights`, in the corner order ``(i, j), (i+1, j), (i, j+1), (i+1, j+1)``.

Two ways to find a point's cell, both kept because each caller's numbers depend on its own rounding:

* :func:`bilinear` (coupling, contact faces, the plate kernel): a *uniform* grid, the cell from the spacing
  ``(x - gx[0]) / h``; arrays of any shape broadcast; off the grid it clamps, returns a fill value, or wraps
  around a periodic face (``periodic=True``: the DEM box is periodic in x and y).
* :func:`node_weights` / :func:`at_points` (the rock stage's FE face, the voxelizer's height fields): any
  *rectilinear* grid, the cell found among the node coordinates themselves, so a point on a node takes that
  node's value exactly (the FE's node coordinates are uniform only to round-off; a voxel column on a height
  node reads the height as it is). The rock stage spreads its contact forces with the same weights (the
  transpose), so its loads and its interpolated displacements use one basis.

Both give the same value to round-off (about 1e-11 relative on a 30 x 30 face); they are not merged because the
stages' results would then change in the last digits.
"""

from __future__ import annotations

import numpy as np

__all__ = ["at_points", "bilinear", "node_weights", "q1_weights"]

_GRID_TOL = 1e-9  # in cells: how far off the grid a point may lie and still count as on it (round-off)


def q1_weights(xi: np.ndarray, eta: np.ndarray) -> np.ndarray:
    """The four Q1 shape functions at cell coordinates ``(xi, eta)``, stacked on a new last axis in the corner
    order ``(i, j), (i+1, j), (i, j+1), (i+1, j+1)``; they sum to 1."""
    return np.stack(((1 - xi) * (1 - eta), xi * (1 - eta), (1 - xi) * eta, xi * eta), axis=-1)


def bilinear(gx: np.ndarray, gy: np.ndarray, field: np.ndarray, x: np.ndarray, y: np.ndarray,
             outside: float | None = None, periodic: bool = False) -> np.ndarray:
    """Bilinear value of a node field (ny+1, nx+1) on a uniform grid at points ``x``, ``y`` (broadcast).

    Off the grid (beyond round-off): ``outside`` if given, else the value clamped to the grid's edge; with
    ``periodic`` the grid is one period of a periodic field (node nx repeats node 0) and points wrap around.
    """
    x, y = np.asarray(x, float), np.asarray(y, float)
    nx, ny = gx.size - 1, gy.size - 1
    hx, hy = (gx[-1] - gx[0]) / nx, (gy[-1] - gy[0]) / ny
    sx, sy = (x - gx[0]) / hx, (y - gy[0]) / hy
    if periodic:
        sx, sy = np.mod(sx, nx), np.mod(sy, ny)
    off = (sx < -_GRID_TOL) | (sx > nx + _GRID_TOL) | (sy < -_GRID_TOL) | (sy > ny + _GRID_TOL)
    sx, sy = np.clip(sx, 0.0, nx), np.clip(sy, 0.0, ny)
    i = np.minimum(np.floor(sx).astype(np.int64), nx - 1)
    j = np.minimum(np.floor(sy).astype(np.int64), ny - 1)
    w = q1_weights(sx - i, sy - j)
    value = (w[..., 0] * field[j, i] + w[..., 1] * field[j, i + 1]
             + w[..., 2] * field[j + 1, i] + w[..., 3] * field[j + 1, i + 1])
    if outside is not None:
        value = np.where(off, outside, value)
    return value


def node_weights(gx: np.ndarray, gy: np.ndarray, x: np.ndarray, y: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Q1 shape functions of a rectilinear node grid at points (x, y) (M,).

    Returns node indices ``i`` (M, 4), ``j`` (M, 4) into the grid and weights (M, 4) that sum to 1. A point's
    cell is found among the node coordinates; points beyond the grid take the edge cell (extrapolation). On the
    FE plate's contact face z = 0 these are the trilinear hexahedron functions of the face's nodes (those of
    the nodes below the face vanish there).
    """
    nx, ny = len(gx) - 1, len(gy) - 1
    ci = np.clip(np.searchsorted(gx, x, side="right") - 1, 0, nx - 1)
    cj = np.clip(np.searchsorted(gy, y, side="right") - 1, 0, ny - 1)
    xi = (x - gx[ci]) / (gx[ci + 1] - gx[ci])
    eta = (y - gy[cj]) / (gy[cj + 1] - gy[cj])
    i = np.stack((ci, ci + 1, ci, ci + 1), axis=1)
    j = np.stack((cj, cj, cj + 1, cj + 1), axis=1)
    return i, j, q1_weights(xi, eta)


def at_points(gx: np.ndarray, gy: np.ndarray, field: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Q1 value of a node field (ny+1, nx+1[, k]) on a rectilinear grid at points (N, 2): (N[, k])."""
    if len(points) == 0:
        return np.zeros((0,) + field.shape[2:])
    i, j, w = node_weights(gx, gy, points[:, 0], points[:, 1])
    vals = field[j, i]  # (N, 4[, k])
    return np.einsum("nq,nq...->n...", w, vals)
