"""Voxelization of a proppant pack between two rock plates into a solid mask for the flow stage.

The fracture box spans ``[0, box_x] x [0, box_y] x [z_bottom, z_top]`` (SI metres). Voxel ``(i, j, k)``
has its centre at ``((i + 0.5) * voxel, (j + 0.5) * voxel, z_bottom + (k + 0.5) * voxel)`` and is solid
when its centre lies inside a sphere, below the bottom plate face or above the top plate face.
x and y are periodic (a sphere crossing a side of the box wraps around), z is not.

The mask is ``bool`` with shape ``(nx, ny, nz)``, ``True`` = solid, which is the file contract of
:mod:`proppant_wf.chain.flow.lbm` (``mask.npy``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from proppant_wf.physics.interpolation import at_points

__all__ = ["Surface", "FittedGrid", "fitted_grid", "grid_shape", "solid_mask", "porosity", "porosity_profile",
           "surface_heights"]

#: A plate face: a constant height (m), a callable ``h(x, y)`` evaluated on arrays (m), or a height field
#: ``(x_coords, y_coords, heights)`` on a regular grid with ``heights.shape == (len(x), len(y))`` (m).
Surface = float | Callable[[np.ndarray, np.ndarray], np.ndarray] | tuple[np.ndarray, np.ndarray, np.ndarray]

# Spheres are rasterised in batches of bounding-box cells so that the temporaries stay small
# (a 0.84 mm sphere at 0.02 mm voxels has a 43^3 = 80 k cell box).
_CHUNK_CELLS = 4_000_000


def grid_shape(box_x: float, box_y: float, voxel: float, z_bottom: float,
               z_top: float) -> tuple[int, int, int]:
    """Return ``(nx, ny, nz)``: the box extents divided by the voxel size, rounded to the nearest integer."""
    if voxel <= 0:
        raise ValueError(f"voxel must be positive, got {voxel!r}")
    shape = (round(box_x / voxel), round(box_y / voxel), round((z_top - z_bottom) / voxel))
    if min(shape) < 1:
        raise ValueError(f"box {box_x} x {box_y} x ({z_bottom}..{z_top}) m gives an empty grid {shape} "
                         f"at voxel {voxel} m")
    return shape


@dataclass(frozen=True)
class FittedGrid:
    """A voxel grid fitted to a fracture: ``voxel`` (m) and the z range ``z_bottom`` .. ``z_top`` (m)."""

    voxel: float
    z_bottom: float
    z_top: float
    wall_misfit: float
    """How far (in voxels) the two reference planes' distance is from a whole number of voxels."""


def fitted_grid(box_x: float, voxel: float, bottom_plane: float, top_plane: float, z_min: float | None = None,
                z_max: float | None = None, spread: float = 0.05) -> FittedGrid:
    """The voxel size within ``spread`` of ``voxel`` that divides ``box_x`` into whole voxels and puts both
    plate faces' reference planes on voxel boundaries, and the z range that covers ``z_min`` .. ``z_max``.

    Halfway bounce-back puts a wall on the boundary between a solid and a fluid voxel. A plane face between
    two voxel centres therefore moves to the nearer boundary: up to half a voxel per face, which at 18 voxels
    across a monolayer is ~3 % of the width and ~8 % of the conductivity - more than the change between two
    closure pressures. Choosing the voxel so that the aperture spans a whole number of voxels, with the grid
    starting on the bottom plane, puts both walls where the faces are (to ``wall_misfit`` voxels).

    Args:
        box_x: periodic length along x, m (the voxel divides it exactly).
        voxel: the nominal voxel size, m.
        bottom_plane, top_plane: the faces' reference heights (the face between the grains), m.
        z_min, z_max: lowest and highest point of the faces (default: the planes), m.
        spread: the largest relative change of the voxel size allowed.
    """
    if not top_plane > bottom_plane:
        raise ValueError(f"top plane {top_plane} must lie above the bottom plane {bottom_plane}")
    z_min = bottom_plane if z_min is None else min(z_min, bottom_plane)
    z_max = top_plane if z_max is None else max(z_max, top_plane)
    n0 = box_x / voxel
    counts = np.arange(max(1, int(np.floor(n0 * (1 - spread)))), int(np.ceil(n0 * (1 + spread))) + 1)
    layers = (top_plane - bottom_plane) * counts / box_x
    misfit = np.abs(layers - np.round(layers))
    # the nearest voxel size among those (almost) as good as the best
    good = counts[misfit <= misfit.min() + 0.02]
    n = int(good[np.argmin(np.abs(good - n0))])
    v = box_x / n
    fit = float(misfit[counts == n][0])
    below = int(np.ceil((bottom_plane - z_min) / v - 1e-9))
    above = int(np.ceil((z_max - top_plane) / v - 1e-9))
    z_bottom = bottom_plane - below * v
    z_top = z_bottom + (below + round((top_plane - bottom_plane) / v) + above) * v
    return FittedGrid(v, z_bottom, z_top, fit)


def _axis_indices(center: float, radius: float, voxel: float, n: int, periodic: bool,
                  origin: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Cell indices along one axis whose centres may lie within ``radius`` of ``center``, and the squared
    distance from each centre to ``center`` (minimum image when periodic)."""
    lo = int(np.floor((center - radius - origin) / voxel - 0.5))
    hi = int(np.ceil((center + radius - origin) / voxel - 0.5))
    if periodic:
        if hi - lo + 1 >= n:  # the sphere spans the whole period: every column is a candidate
            idx = np.arange(n)
        else:
            idx = np.arange(lo, hi + 1) % n
        length = n * voxel
        d = (origin + (idx + 0.5) * voxel) - center
        d -= length * np.round(d / length)  # minimum image: the closest periodic copy of the sphere
    else:
        idx = np.arange(max(lo, 0), min(hi, n - 1) + 1)
        d = (origin + (idx + 0.5) * voxel) - center
    return idx, d * d


def surface_heights(surface: Surface, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Evaluate a plate face at the voxel-column centres ``x`` (nx,), ``y`` (ny,): ``(nx, ny)`` heights, m.

    A gridded height field is interpolated bilinearly; points outside its grid take the nearest edge value
    (a plate mesh usually has nodes on ``0`` and ``box``, so this only matters for coarser grids).
    """
    if callable(surface):
        h = np.asarray(surface(x[:, None], y[None, :]), dtype=float)
        return np.broadcast_to(h, (x.size, y.size)).copy()
    if np.isscalar(surface):
        return np.full((x.size, y.size), float(surface))
    try:
        xs, ys, heights = (np.asarray(a, dtype=float) for a in surface)
    except (TypeError, ValueError) as exc:
        raise TypeError("a plate surface is a height (m), a callable h(x, y) or a tuple "
                        "(x_coords, y_coords, heights)") from exc
    if heights.shape != (xs.size, ys.size):
        raise ValueError(f"height field shape {heights.shape} does not match its coordinates "
                         f"({xs.size}, {ys.size})")
    if xs.size < 2 or ys.size < 2 or np.any(np.diff(xs) <= 0) or np.any(np.diff(ys) <= 0):
        raise ValueError("height-field coordinates must be strictly increasing with at least two points each")
    xq = np.clip(x, xs[0], xs[-1])
    yq = np.clip(y, ys[0], ys[-1])
    X, Y = np.meshgrid(xq, yq, indexing="ij")
    # heights are indexed [x, y]; the face interpolator takes [y, x] (physics/interpolation.py)
    return at_points(xs, ys, heights.T, np.stack([X.ravel(), Y.ravel()], axis=1)).reshape(x.size, y.size)


def solid_mask(centers: np.ndarray, radii: np.ndarray, box_x: float, box_y: float, voxel: float,
               z_bottom: float, z_top: float, bottom_surface: Surface | None = None,
               top_surface: Surface | None = None) -> np.ndarray:
    """Voxelize spheres (and optionally the two plate faces) into a solid mask.

    Args:
        centers: sphere centres, shape ``(N, 3)``, m. x and y may lie outside the box (they are wrapped).
        radii: sphere radii, shape ``(N,)``, m.
        box_x, box_y: periodic box lengths, m.
        voxel: voxel edge length, m.
        z_bottom, z_top: the z range of the grid, m; ``nz = round((z_top - z_bottom) / voxel)``.
        bottom_surface: the bottom plate face; cells whose centre lies below it are solid.
        top_surface: the top plate face; cells whose centre lies above it are solid.

    Returns:
        ``bool`` array ``(nx, ny, nz)``, ``True`` where solid.
    """
    nx, ny, nz = grid_shape(box_x, box_y, voxel, z_bottom, z_top)
    centers = np.asarray(centers, dtype=float).reshape(-1, 3)
    radii = np.broadcast_to(np.asarray(radii, dtype=float), (centers.shape[0],))
    if np.any(radii < 0):
        raise ValueError("sphere radii must be non-negative")
    mask = np.zeros((nx, ny, nz), dtype=bool)

    for (cx, cy, cz), r in zip(centers, radii, strict=True):
        if r <= 0 or cz + r < z_bottom or cz - r > z_top:
            continue
        ix, dx2 = _axis_indices(cx, r, voxel, nx, periodic=True)
        iy, dy2 = _axis_indices(cy, r, voxel, ny, periodic=True)
        iz, dz2 = _axis_indices(cz, r, voxel, nz, periodic=False, origin=z_bottom)
        if ix.size == 0 or iy.size == 0 or iz.size == 0:
            continue
        r2 = r * r
        # Slab over x keeps the (x, y, z) temporary below _CHUNK_CELLS even for huge spheres.
        step = max(1, _CHUNK_CELLS // (iy.size * iz.size))
        for s in range(0, ix.size, step):
            sl = slice(s, s + step)
            inside = (dx2[sl, None, None] + dy2[None, :, None] + dz2[None, None, :]) <= r2
            sub = np.ix_(ix[sl], iy, iz)
            mask[sub] |= inside  # indices along each axis are distinct, so fancy |= is safe

    if bottom_surface is not None or top_surface is not None:
        x = (np.arange(nx) + 0.5) * voxel
        y = (np.arange(ny) + 0.5) * voxel
        z = z_bottom + (np.arange(nz) + 0.5) * voxel
        if bottom_surface is not None:
            hb = surface_heights(bottom_surface, x, y)
            mask |= z[None, None, :] < hb[:, :, None]
        if top_surface is not None:
            ht = surface_heights(top_surface, x, y)
            mask |= z[None, None, :] > ht[:, :, None]
    return mask


def porosity(mask: np.ndarray) -> float:
    """Fluid volume fraction of a solid mask (``True`` = solid) over the whole grid."""
    mask = np.asarray(mask, dtype=bool)
    return 1.0 - float(np.count_nonzero(mask)) / mask.size


def porosity_profile(mask: np.ndarray) -> np.ndarray:
    """Porosity of each z layer, shape ``(nz,)``: shows the plates and the wall-ordering of the pack."""
    mask = np.asarray(mask, dtype=bool)
    return 1.0 - mask.mean(axis=(0, 1))
