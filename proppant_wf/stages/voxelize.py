"""Voxelization of a proppant pack between two rock plates into a solid mask for the flow stage.

The fracture box spans ``[0, box_x] x [0, box_y] x [z_bottom, z_top]`` (SI metres). Voxel ``(i, j, k)``
has its centre at ``((i + 0.5) * voxel, (j + 0.5) * voxel, z_bottom + (k + 0.5) * voxel)`` and is solid
when its centre lies inside a sphere, below the bottom plate face or above the top plate face.
x and y are periodic (a sphere crossing a side of the box wraps around), z is not.

The mask is ``bool`` with shape ``(nx, ny, nz)``, ``True`` = solid, which is the file contract of
:mod:`proppant_wf.stages.flow_lbm` (``mask.npy``).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

__all__ = ["Surface", "grid_shape", "solid_mask", "porosity", "porosity_profile", "surface_heights"]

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
    from scipy.interpolate import RegularGridInterpolator

    interp = RegularGridInterpolator((xs, ys), heights, method="linear")
    xq = np.clip(x, xs[0], xs[-1])
    yq = np.clip(y, ys[0], ys[-1])
    X, Y = np.meshgrid(xq, yq, indexing="ij")
    return interp(np.stack([X.ravel(), Y.ravel()], axis=1)).reshape(x.size, y.size)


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
