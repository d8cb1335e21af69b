"""The deformed contact faces of the two rock plates as height fields on the flow stage's voxel columns.

A coupled closure step (chain/coupling.py) leaves, per plate, the FE face displacement at mesh scale
(``<plate>_face_u`` on the face nodes, ~1/3 mm cells) and the contacts that loaded it. The FE field alone is
too coarse for the pore space: it spreads each contact's own response over a cell and has no crater. Here
each contact's own mesh-scale FE response is taken back out (force times the plate's unit response, the
coupling's *kernel*) and replaced by the Hertz crater of an elastic half-space under that contact,

    u_z(r) = -s * delta * g(r / a),   g(rho) = (2 - rho^2) / 2                                    (rho <= 1)
                                      g(rho) = [(2 - rho^2) asin(1/rho) + sqrt(rho^2 - 1)] / pi  (rho > 1)

(Johnson, *Contact Mechanics*, Eq. 3.41; ``a`` the Hertz contact radius, ``delta`` the Hertz approach, ``s``
the plate's share of it), so that under each grain the face lies where the coupling put it
(``<plate>_embedded_uz``: the other contacts' field plus the own indentation) and between grains it is the
FE field. Both terms tend to the same Boussinesq tail ``(1 - nu^2) F / (pi E r)`` a few cells away; the swap
is made within :data:`SWAP_CELLS` FE cells of each contact, where the two differ.

Heights are in the DEM frame of the step: the bottom face's mean at ``bottom_z`` and the top face's mean at
``top_z`` (the coupling takes each face's mean off the DEM plates).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from proppant_wf.case import Case
from proppant_wf.chain.coupling import PLATES, Kernel
from proppant_wf.physics import contact, hertz
from proppant_wf.physics.interpolation import bilinear

__all__ = ["SWAP_CELLS", "FaceHeights", "crater_profile", "deformed_faces"]

#: Radius (in FE face cells) around a contact within which its FE response is swapped for the Hertz crater.
SWAP_CELLS = 2.0


@dataclass(frozen=True)
class FaceHeights:
    """The two contact faces on voxel columns: ``bottom``, ``top`` ``(nx, ny)`` heights (m) at column
    centres ``x`` (nx,), ``y`` (ny,)."""

    x: np.ndarray
    y: np.ndarray
    bottom: np.ndarray
    top: np.ndarray


def crater_profile(rho: np.ndarray) -> np.ndarray:
    """``g(r / a)``: the surface depression of a half-space under Hertz pressure, relative to the approach
    at the centre, at distance ``rho = r / a`` (1 at the centre, 1/2 at the contact edge, ~4/(3 pi rho) far)."""
    rho = np.abs(np.asarray(rho, dtype=float))
    inner = 0.5 * (2.0 - rho**2)
    safe = np.maximum(rho, 1.0)
    outer = ((2.0 - safe**2) * np.arcsin(1.0 / safe) + np.sqrt(safe**2 - 1.0)) / np.pi
    return np.where(rho <= 1.0, inner, outer)


def _periodic_offsets(values: np.ndarray, centre: float, length: float) -> np.ndarray:
    d = values - centre
    return d - length * np.round(d / length)


def _local_face(coupling: dict[str, np.ndarray], plate: str, kernel: Kernel, case: Case, x: np.ndarray,
                y: np.ndarray) -> np.ndarray:
    """Face displacement ``u_z`` (plate frame, m) of one plate on the columns, with craters: ``(nx, ny)``."""
    face_x, face_y, face_u = coupling["face_x"], coupling["face_y"], coupling[f"{plate}_face_u"]
    X, Y = np.meshgrid(x, y, indexing="ij")
    u = bilinear(face_x, face_y, face_u[:, :, 2], X, Y)
    xy = coupling[f"{plate}_contact_xy"]
    if not len(xy) or not contact.wall_contact_indents_plate(case.dem.contact_model):
        return u  # paper_linear: rigid-wall springs; the FE field with each contact's own dimple is the face
    grain, rock = case.proppant, case.rock
    e_star = hertz.effective_modulus(grain.youngs_modulus, grain.poisson_ratio, rock.youngs_modulus,
                                     rock.poisson_ratio)
    normal = -coupling[f"{plate}_contact_force"][:, 2]
    grains = coupling[f"{plate}_contact_grain"]
    radius = coupling["radius"][grains]
    a = hertz.hertz_radius(normal, radius, e_star)
    indentation = coupling[f"{plate}_hertz_plate"]  # s * delta: the plate's part of each Hertz approach
    lx, ly = case.plates.length_x, case.plates.length_y
    cell = max(face_x[1] - face_x[0], face_y[1] - face_y[0])
    reach = SWAP_CELLS * cell
    for (px, py), f, ak, ind in zip(xy, normal, a, indentation, strict=True):
        dx = _periodic_offsets(x, px, lx)
        dy = _periodic_offsets(y, py, ly)
        ix, iy = np.flatnonzero(np.abs(dx) < reach), np.flatnonzero(np.abs(dy) < reach)
        if not ix.size or not iy.size:
            continue
        DX, DY = np.meshgrid(dx[ix], dy[iy], indexing="ij")
        r = np.hypot(DX, DY)
        own_fe = f * kernel.response(px, py, px + DX, py + DY)  # depression (into the plate) of the FE's own part
        crater = ind * crater_profile(r / ak) if ak > 0 else np.zeros_like(r)
        swap = np.where(r < reach, own_fe - crater, 0.0)  # u_z + own FE depression - crater depression
        u[np.ix_(ix, iy)] += swap
    return u


def deformed_faces(coupling_npz: Path, dem_npz: Path, kernel_npz: Path, case: Case, x: np.ndarray,
                   y: np.ndarray) -> FaceHeights:
    """Both contact faces of a coupled closure step on the voxel columns ``x`` (nx,), ``y`` (ny,), DEM frame.

    Args:
        coupling_npz: the step's ``coupling.npz`` (FE face fields and contacts).
        dem_npz: the step's ``dem.npz`` (grain radii, plate positions).
        kernel_npz: the coupling's ``kernel.npz`` (the plate's unit response).
        case: the case (moduli of grain and rock, plate size).
        x, y: column-centre coordinates, m.
    """
    with np.load(coupling_npz) as c:
        coupling = {k: c[k] for k in c.files}
    with np.load(dem_npz) as d:
        coupling["radius"] = d["radius"]
        bottom_z, top_z = float(d["bottom_z"]), float(d["top_z"])
    kernel = Kernel.load(kernel_npz)
    local = {plate: _local_face(coupling, plate, kernel, case, x, y) for plate in PLATES}
    mean = {plate: float(coupling[f"{plate}_mean_uz"]) for plate in PLATES}
    # bottom: plate-frame z is global z; top: mirrored (a depression of the top face moves it up)
    bottom = bottom_z + local["bottom"] - mean["bottom"]
    top = top_z - (local["top"] - mean["top"])
    return FaceHeights(np.asarray(x, float), np.asarray(y, float), bottom, top)
