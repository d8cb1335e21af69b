"""Statistics of a contact face (pure numpy): its area mean and the paper's Rp, Rv, Ra over 3 x 3 blocks.

Conventions (docs/coupling.md):

* A *face displacement* is ``u_z`` of a plate's contact face in the plate-local frame of the rock stage: the
  face is ``z = 0``, the body ``z < 0``, so embedment (the face pushed into the rock) is negative.
* A face field lives on the nodes of a rectangular grid, ``(ny+1, nx+1)`` indexed ``[j, i]`` over the node
  coordinates ``face_x`` (nx+1,) and ``face_y`` (ny+1,), and is bilinear in each cell (the Q1 face of the FE
  plate).
* The *mean line* is the area mean of the face displacement (the trapezoid mean of the node grid, exact for
  the bilinear face field). Heights are measured from it: ``h = u_z - mean``.
* Paper Eqs. 8-10, over ``m`` equal blocks (3 x 3): in block ``i`` the peak height ``P_i`` is the largest
  height above the mean line and the valley depth ``V_i`` the largest depth below it (0 where a block has no
  point on that side); ``Rp = mean |P_i|``, ``Rv = mean |V_i|``, ``Ra = (Rp + Rv) / 2``.
* Besides the node grid, a surface may carry extra sample points (``points`` with ``values``): the contact
  points with the face displacement under each grain (the FE field at mesh scale plus the Hertz indentation at
  contact scale). They join the blocks they lie in; they do not change the mean line.

Callers: ``chain/rock.py`` (means of the FE faces, in the rock subprocess: numpy only), ``chain/coupling.py``
(mean lines and roughness of each rock iteration).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Roughness:
    """Paper Eqs. 8-10 of one surface (m): mean peak height, mean valley depth, mean peak-to-valley height."""

    rp: float
    rv: float
    ra: float
    peaks: np.ndarray  # (by, bx) P_i per block
    valleys: np.ndarray  # (by, bx) V_i per block
    mean_line: float


def face_mean(face_x: np.ndarray, face_y: np.ndarray, field: np.ndarray) -> float:
    """Area mean of a node field (ny+1, nx+1) on a rectangular grid (trapezoid rule: exact for bilinear cells)."""
    face_x, face_y, field = np.asarray(face_x, float), np.asarray(face_y, float), np.asarray(field, float)
    area = (face_x[-1] - face_x[0]) * (face_y[-1] - face_y[0])
    return float(np.trapezoid(np.trapezoid(field, face_x, axis=1), face_y) / area)


def block_index(coord: np.ndarray, lo: float, hi: float, blocks: int) -> np.ndarray:
    """Block number (0 .. blocks-1) of coordinates in [lo, hi]; a point on an inner boundary goes to the upper
    block, the last boundary belongs to the last block."""
    k = np.floor((np.asarray(coord, float) - lo) / (hi - lo) * blocks + 1e-12).astype(np.int64)
    return np.clip(k, 0, blocks - 1)


def roughness(face_x: np.ndarray, face_y: np.ndarray, uz: np.ndarray, points: np.ndarray | None = None,
              values: np.ndarray | None = None, blocks: tuple[int, int] = (3, 3),
              mean_line: float | None = None) -> Roughness:
    """Rp, Rv, Ra of the face displacement ``uz`` (ny+1, nx+1) over ``blocks`` = (bx, by) equal blocks.

    ``points`` (N, 2) with ``values`` (N,) are extra samples of the same surface (e.g. under each contact).
    ``mean_line`` defaults to the area mean of the grid field.
    """
    face_x, face_y, uz = np.asarray(face_x, float), np.asarray(face_y, float), np.asarray(uz, float)
    if uz.shape != (face_y.size, face_x.size):
        raise ValueError(f"uz has shape {uz.shape}; expected (len(face_y), len(face_x)) = "
                         f"{(face_y.size, face_x.size)}")
    bx, by = blocks
    mean = face_mean(face_x, face_y, uz) if mean_line is None else float(mean_line)
    xx, yy = np.meshgrid(face_x, face_y)
    xs, ys, hs = [xx.ravel()], [yy.ravel()], [uz.ravel() - mean]
    if points is not None and len(points):
        pts = np.asarray(points, float).reshape(-1, 2)
        vals = np.asarray(values, float).ravel()
        if vals.size != len(pts):
            raise ValueError(f"{len(pts)} points but {vals.size} values")
        xs.append(pts[:, 0])
        ys.append(pts[:, 1])
        hs.append(vals - mean)
    x, y, h = np.concatenate(xs), np.concatenate(ys), np.concatenate(hs)
    ix = block_index(x, face_x[0], face_x[-1], bx)
    iy = block_index(y, face_y[0], face_y[-1], by)
    flat = iy * bx + ix
    peaks = np.zeros(bx * by)
    valleys = np.zeros(bx * by)
    np.maximum.at(peaks, flat, np.maximum(h, 0.0))
    np.maximum.at(valleys, flat, np.maximum(-h, 0.0))
    rp, rv = float(np.mean(np.abs(peaks))), float(np.mean(np.abs(valleys)))
    return Roughness(rp, rv, 0.5 * (rp + rv), peaks.reshape(by, bx), valleys.reshape(by, bx), mean)
