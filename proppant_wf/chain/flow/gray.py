"""Gray voxels: sub-voxel porous material (fines) in both flow backends (SI unless stated).

A voxel may be partly filled with material finer than the grid resolves. The stage contract gives it a
fraction ``B`` in ``solid_fraction.npy`` beside ``mask.npy`` (same shape, float, 0 clear fluid ... 1 solid);
voxels with ``B = 1`` are solid in ``mask.npy`` (halfway bounce-back, as before), partial ones are fluid in
``mask.npy`` and carry their ``B``.

The continuum problem both backends solve (docs/flow.md, "Gray voxels"): Stokes flow in clear voxels, the
Brinkman equation ``0 = G - grad p + mu lap u - (mu / k_s) u`` in gray voxels, with the fluid viscosity as
effective viscosity and the drive ``G`` everywhere, no slip on solid voxels, velocity and shear stress
``mu du/dn`` continuous across gray faces. ``k_s`` is the gray voxel's own permeability.

* Lattice Boltzmann: lbmpy's partially saturated cells (Noble & Torczynski 1998; ``PSMConfig``, solid
  collision 1, zero object velocity) with TRT + Guo, its viscosity and drive corrected so that the cell
  solves that equation (``lbm._build_gray_kernel``). One step changes a gray cell's momentum by
  ``F (1 - B/2) - B j`` (``j`` the momentum before the collision); against the mid-step velocity
  ``u = (j + j*)/2`` that is the full drive and the Darcy drag ``B / (1 - B/2)`` per step, so

      ``k_s = nu (1 - B/2) / B = c nu (1 - B)/B``, ``c = (1 - B/2)/(1 - B)``  (lattice units,
      ``nu = (tau - 1/2)/3``)

  exactly in a uniform medium and in series flow (measured to 1e-9), independent of the TRT magic
  parameter. The PSM drag cannot exceed ~2 per step: ``k_s`` reaches down to ``nu/2`` (0.167 voxel^2 at
  the stage's tau = 1.5) at ``B -> 1``. A denser voxel is a solid voxel (:func:`fraction_for` returns 1),
  whose through-flow is neglected; a lower tau extends the range.
* OpenFOAM: the Darcy term as a porosity source (``explicitPorositySource``, DarcyForchheimer, implicit) of
  ``1/k_s`` in the gray cells, with ``k_s`` from the same relation, plus a correction in the clear cells
  beside them (:func:`interface_sink`) that gives cell-centred finite volumes the Brinkman interface's
  shear; cells of (nearly) equal coefficient share one cellZone (:func:`sink_zones`).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from proppant_wf.errors import FlowInputError

FRACTION_FILE = "solid_fraction.npy"
DEFAULT_TAU = 1.5
"""The LB relaxation time the flow stage runs with on a pore space with gray cells (``FlowSettings.tau``): B
means k_s at this tau."""
CLEAN_TAU = 0.8
"""The smallest LB relaxation time on a pore space without gray cells (``lbm.clean_relaxation_time``). With
the TRT magic parameter fixed, k does not depend on tau (5e-7 between 0.8 and 1.5, converged); the steps to a
converged k do (docs/flow.md, "Relaxation time")."""
DEFAULT_MAGIC = 3.0 / 16.0
"""The TRT magic parameter the flow stage runs with (``FlowSettings.magic``; k_s does not depend on it)."""


def lattice_viscosity(tau: float = DEFAULT_TAU) -> float:
    """Lattice kinematic viscosity ``(tau - 1/2)/3`` (voxel^2 per step)."""
    return (tau - 0.5) / 3.0


def force_factor(fraction: np.ndarray | float) -> np.ndarray | float:
    """``1 - B/2``: the body force the gray kernel's collision adds to a cell's momentum per unit drive
    (1 in clear fluid); with the drag ``B j`` it makes the full drive against the mid-step velocity."""
    return 1.0 - 0.5 * fraction


def minimum_permeability(tau: float = DEFAULT_TAU) -> float:
    """The least permeability (voxel^2) a gray cell can stand for, ``nu/2`` at ``B -> 1``."""
    return 0.5 * lattice_viscosity(tau)


def brinkman_permeability(fraction: np.ndarray | float, tau: float = DEFAULT_TAU) -> np.ndarray | float:
    """Permeability ``k_s`` (voxel^2) of gray cells of fraction ``B`` (0 < B < 1): ``nu (1 - B/2)/B``."""
    b = np.asarray(fraction, dtype=np.float64)
    if np.any((b <= 0.0) | (b >= 1.0)):
        raise ValueError("a gray fraction must lie in (0, 1)")
    k = lattice_viscosity(tau) * force_factor(b) / b
    return float(k) if k.ndim == 0 else k


def fraction_for_permeability(k_s: np.ndarray | float, tau: float = DEFAULT_TAU) -> np.ndarray | float:
    """The fraction B whose gray cells have the permeability ``k_s`` (voxel^2): ``nu / (k_s + nu/2)``, and 1
    (a solid voxel) at or below :func:`minimum_permeability`."""
    k = np.asarray(k_s, dtype=np.float64)
    if np.any(np.isnan(k) | (k < 0.0)):
        raise ValueError("a gray permeability must be >= 0")
    nu = lattice_viscosity(tau)
    b = np.minimum(1.0, nu / (k + 0.5 * nu))
    return float(b) if b.ndim == 0 else b


def fraction_for(k_s_m2: np.ndarray | float, voxel: float, tau: float = DEFAULT_TAU) -> np.ndarray | float:
    """The fraction B of a voxel of edge ``voxel`` (m) holding material of permeability ``k_s_m2`` (m^2),
    for the flow stage's LB viscosity (``tau``): what a ``pore_space`` hook writes into ``solid_fraction``
    (1, solid, for ``k_s`` <= ``nu/2`` voxel^2; 0 for an infinite ``k_s``)."""
    return fraction_for_permeability(np.asarray(k_s_m2, dtype=np.float64) / voxel**2, tau)


def permeability_for(fraction: np.ndarray | float, voxel: float, tau: float = DEFAULT_TAU) -> np.ndarray | float:
    """The permeability (m^2) that a gray fraction in (0, 1) stands for (inverse of :func:`fraction_for`)."""
    return brinkman_permeability(fraction, tau) * voxel**2


def split(mask: np.ndarray, fraction: np.ndarray | None) -> tuple[np.ndarray, np.ndarray | None]:
    """The bounce-back solid and the gray fractions of a pore space: ``(mask | (B >= 1), B)`` with B zero
    outside the partial voxels, or ``(mask, None)`` when no voxel is partial (the plain solver then runs
    as without gray voxels)."""
    mask = np.asarray(mask, dtype=bool)
    if fraction is None:
        return mask, None
    b = np.asarray(fraction, dtype=np.float64)
    if b.shape != mask.shape:
        raise ValueError(f"solid fraction has shape {b.shape}, the mask {mask.shape}")
    if not np.all(np.isfinite(b)) or b.min() < 0.0 or b.max() > 1.0:
        raise ValueError("solid fractions must be finite and lie in [0, 1]")
    solid = mask | (b >= 1.0)
    partial = (b > 0.0) & ~solid
    if not partial.any():
        return solid, None
    return solid, np.where(partial, b, 0.0)


def load_fraction(stage_dir: Path, mask: np.ndarray) -> np.ndarray | None:
    """``solid_fraction.npy`` of a stage, checked against its ``mask.npy`` (fraction 1 exactly where the
    mask is solid); the partial fractions (0 elsewhere), or ``None`` without the file or partial voxels."""
    path = Path(stage_dir) / FRACTION_FILE
    if not path.exists():
        return None
    try:
        b = np.load(path, allow_pickle=False)
    except ValueError as exc:
        raise FlowInputError(f"{path}: not a numpy array file ({exc})") from None
    if b.shape != mask.shape or b.dtype.kind not in "fiu":
        raise FlowInputError(f"{path}: expected a float array of the mask's shape {mask.shape}, "
                             f"got {b.dtype} {b.shape}")
    b = b.astype(np.float64)
    if not np.all(np.isfinite(b)) or b.min() < 0.0 or b.max() > 1.0:
        raise FlowInputError(f"{path}: fractions must be finite and lie in [0, 1]")
    if np.any((b >= 1.0) != np.asarray(mask, dtype=bool)):
        raise FlowInputError(f"{path}: voxels of fraction 1 must be exactly the solid voxels of mask.npy")
    return split(mask, b)[1]


def summary(fraction: np.ndarray | None, voxel: float) -> dict[str, float | int]:
    """Count of gray voxels and their gray volume (sum of the partial fractions times voxel^3, m^3)."""
    if fraction is None:
        return {"gray_voxels": 0, "gray_volume": 0.0}
    b = np.asarray(fraction, dtype=np.float64)
    partial = (b > 0.0) & (b < 1.0)
    return {"gray_voxels": int(np.count_nonzero(partial)), "gray_volume": float(b[partial].sum()) * voxel**3}


def interface_sink(k_s: np.ndarray | float) -> np.ndarray | float:
    """Extra Darcy coefficient (1/voxel^2, ``nu = 1``) on the tangential velocity of a clear cell per face it
    shares with a gray cell of permeability ``k_s`` (voxel^2), so that cell-centred finite volumes carry the
    Brinkman interface's shear.

    With the sink ``1/k_s`` in the gray cell only, the face's viscous flux is ``(u_g - u_c)/dx``: the deep
    gray velocity decays by ``r`` per cell (``r + 1/r = 2 + 1/k_s``), so the flux is ``(1 - r) w_c`` (``w``
    the velocity above the Darcy one), and in the dense limit the wall sits at the gray cell's centre, half
    a voxel too far: +15 % on a 10-voxel channel beside dense fines. The sharp-interface solution gives
    ``w_c / (sqrt(k_s) + 1/2)`` (the Brinkman layer ``sqrt(k_s)`` plus the half cell to the face). The
    difference, ``1/(sqrt(k_s) + 1/2) - (1 - r)``, goes to the clear cell as a sink on the velocity parallel
    to the face: 1 (the wall at the face) for dense gray, ``O(k_s^-3/2)`` for open gray. It neglects the Darcy
    velocity ``k_s G / mu`` against the clear cell's velocity, which holds where the correction matters.
    """
    k = np.asarray(k_s, dtype=np.float64)
    s = 1.0 / k
    r = 0.5 * (2.0 + s - np.sqrt(s * s + 4.0 * s))
    out = 1.0 / (np.sqrt(k) + 0.5) - (1.0 - r)
    return float(out) if out.ndim == 0 else out


def wall_sink(k_s: np.ndarray | float) -> np.ndarray | float:
    """Extra Darcy coefficient (1/voxel^2, ``nu = 1``) of a gray cell of permeability ``k_s`` (voxel^2) per
    face it shares with a no-slip wall (a solid voxel or a plate), so that cell-centred finite volumes lose
    the flux that the Brinkman layer at the wall takes.

    Beside a wall the continuum velocity dips from the Darcy value ``U_d`` to 0 over ``sqrt(k_s)``: the
    layer lacks ``U_d sqrt(k_s)`` of flux per unit width. The finite-volume cells lack ``w_1/(1 - r)``
    with ``w_1 = -(2 + s_w) r U_d/(1 + r)`` (``r`` the decay per cell as in :func:`interface_sink`, ``s_w``
    the extra coefficient in the first cell); equal deficits give ``s_w = sqrt(k_s)(1 - r^2)/r - 2``,
    about ``1/sqrt(k_s) - 2`` for dense gray and 0 (clipped) for open gray. Without it a 4-voxel plug of
    k_s = 0.2 voxel^2 between walls came out 10 % too permeable.
    """
    k = np.asarray(k_s, dtype=np.float64)
    s = 1.0 / k
    r = 0.5 * (2.0 + s - np.sqrt(s * s + 4.0 * s))
    out = np.maximum(0.0, np.sqrt(k) * (1.0 - r * r) / r - 2.0)
    return float(out) if out.ndim == 0 else out


def resistance(fraction: np.ndarray, cells: np.ndarray, tau: float = DEFAULT_TAU,
               periodic_z: bool = False) -> np.ndarray:
    """The Darcy coefficient (1/voxel^2, ``nu = 1``) of every voxel for OpenFOAM: ``1/k_s`` in gray cells
    plus :func:`wall_sink` per face on a wall (a voxel outside the mesh ``cells``: solid, or a pocket
    subsetMesh walled off; or a plate), the sum of :func:`interface_sink` over the gray neighbours of a clear
    cell, 0 elsewhere. x and y are periodic, z too with ``periodic_z`` (else the plates bound it).

    OpenFOAM v1912's porosity sources are isotropic per zone, so a clear cell's correction acts on all its
    velocity components, also the one through the face: it adds ``interface_sink`` (< 1 voxel of clear
    channel) to the resistance of flow entering the gray cell, against at least ``1/k_s`` per voxel of gray.
    """
    b = np.where(cells, fraction, 0.0)
    gray_cells = b > 0.0
    k_s = np.zeros(b.shape)
    k_s[gray_cells] = brinkman_permeability(b[gray_cells], tau)
    coeff = np.zeros(b.shape)
    coeff[gray_cells] = 1.0 / k_s[gray_cells]
    clear = cells & ~gray_cells
    wall = ~cells
    for axis in range(3):
        for step in (1, -1):
            nb_k = np.roll(k_s, -step, axis=axis)  # the neighbour's k_s across the face (0: not gray)
            nb_wall = np.roll(wall, -step, axis=axis)
            if axis == 2 and not periodic_z:  # beyond the plates: no gray neighbour, a wall
                end = -1 if step > 0 else 0
                nb_k[:, :, end] = 0.0
                nb_wall[:, :, end] = True
            face = clear & (nb_k > 0.0)
            coeff[face] += interface_sink(nb_k[face])
            face = gray_cells & nb_wall
            coeff[face] += wall_sink(k_s[face])
    return coeff


def sink_zones(coeff: np.ndarray, tolerance: float = 0.01, max_zones: int = 48) -> tuple[np.ndarray, np.ndarray]:
    """Group cells by their Darcy coefficient (> 0, 1/voxel^2) for OpenFOAM's per-zone porosity sources.

    OpenFOAM v1912's porosity sources have one coefficient per cellZone and cost a few passes over the
    whole mesh per zone and iteration. Up to ``max_zones`` distinct values get a zone each (exact); more are
    binned in equal steps of log(coefficient), no wider than ``tolerance`` (relative) unless that would need
    more than ``max_zones`` bins, each zone at the geometric mean of its cells.

    Returns:
        ``(zone index per cell, coefficient per zone)``.
    """
    coeff = np.asarray(coeff, dtype=np.float64).reshape(-1)
    values = np.unique(coeff)
    if values.size <= max_zones:
        return np.searchsorted(values, coeff), values
    lo, hi = math.log(values[0]), math.log(values[-1])
    n = min(max_zones, max(1, math.ceil((hi - lo) / math.log1p(tolerance))))
    edges = np.linspace(lo, hi, n + 1)
    zone = np.clip(np.searchsorted(edges, np.log(coeff), side="right") - 1, 0, n - 1)
    _, zone = np.unique(zone, return_inverse=True)
    return zone, np.exp(np.bincount(zone, weights=np.log(coeff)) / np.bincount(zone))


def layered_channel_permeability(clear: float, gray: float, k_s: float) -> float:
    """Darcy permeability (m^2, over the whole height ``2 clear + gray``) of a plane channel between no-slip
    walls: clear layers of thickness ``clear`` (m) at both walls, a gray layer of thickness ``gray`` and
    permeability ``k_s`` (m^2) in the middle, flow along the layers.

    Stokes ``mu u'' = -G`` in the clear layers, Brinkman ``mu u'' - (mu / k_s) u = -G`` in the gray one
    (effective viscosity = fluid viscosity), ``u`` and ``mu u'`` continuous at the faces. Symmetric about
    the middle: ``u = -G z^2/(2 mu) + A z`` near the wall, ``u = k_s G / mu + C cosh(s / sqrt(k_s))`` about
    the middle; the two face conditions fix ``A`` and ``C`` (``C`` scaled by ``cosh`` so that thick layers
    do not overflow). ``k = mu Q / (G H)``.
    """
    a, b = float(clear), float(gray)
    delta = math.sqrt(k_s)
    th = math.tanh(b / (2.0 * delta))
    # unknowns A and C' = C cosh(b / (2 delta)), with G = mu = 1
    matrix = np.array([[a, -1.0], [1.0, th / delta]])
    rhs = np.array([k_s + 0.5 * a * a, a])
    big_a, c = np.linalg.solve(matrix, rhs)
    flux = 2.0 * (-(a**3) / 6.0 + 0.5 * big_a * a * a) + b * k_s + 2.0 * c * delta * th
    return flux / (2.0 * a + b)
