"""Coupling of the FE rock plates (chain/rock.py) to the DEM (chain/dem.py) at each closure pressure.

The split of the deformation (docs/coupling.md has the derivation and the checks):

* The DEM's Hertz grain-plate contact, with the rock's E and nu as the plate material, carries the local
  indentation of each contact: the Hertz approach is the approach of the grain centre to the plate measured
  from far away, so it contains the contact's whole own displacement field of a half-space.
* The FE plate carries the deformation at mesh scale and above: each contact force is spread over a patch of
  ``coupling.patch_cells`` face cells, and the plate is solved with the far face held.
* The DEM plate surface under grain k is the FE face displacement *minus the contact's own FE response*
  (F_k times the FE's self-compliance at x_k), i.e. the field of all the other contacts and of the plate's
  body. Nothing is counted twice: a contact's own field is in its Hertz approach only, every other contact's
  field and the body compression are in the plate surface only.

The own FE response of a contact at any position comes from the plate's unit response (the *kernel*: an FE
solve with a unit load at a centre node, stage ``rock-kernel``), moved to the contact and scaled by a sub-cell
factor fitted to two more solves a quarter and half a cell off the node. What the plate's sides add near them
is not removed (Hertz is a half-space; with rollers the mirror images are the periodic neighbours).

The DEM plate surface is one flat patch per grain near the plate (its periodic Voronoi cell, ``dem.patch_*``)
at that grain's height: the field of the other contacts under a loaded grain, the FE field under the others.
LIGGGHTS then makes one contact per grain and plate (a triangulated height grid gives several in every
concave spot). Each face's mean is taken off its patches, so that the DEM's plate z is the aperture and the
servo does not travel the plates' body compression every iteration. The iteration is relaxed with Aitken's
dynamic factor (:func:`relax`): on soft rock the plain iteration oscillates or runs away.

Rough faces (the run's ``initial_faces.npz``: ``surface:`` and ``plate_faces`` hooks; :func:`run_faces`): the FE
plates' face cells are the plate grid's and their contact-face nodes sit on the rough face (rock stage input
``face_height``); the DEM plates are then the faces' height grids, not patches (a flat patch per grain would
flatten the face): rough height + FE field + each contact's own FE response in its zone
(:func:`own_response_grid`), relaxed node by node (:func:`relax_grids`).

Loop at one closure pressure (all stages cached in ``<run>/coupling/stages/``; the per-pressure result is the
outer stage ``dem-<tag>`` of the run's own workspace)::

    dem-<tag>-i0   LIGGGHTS from the previous pressure's restart with the previous pressure's plates
    rock-<tag>-i0  contact loads -> FE solve of top and bottom plate -> plate surface for the next DEM run
    dem-<tag>-i1   LIGGGHTS from dem-<tag>-i0's restart with the new (relaxed) plates (new mesh fix IDs)
    ...            until the width change of a full step < coupling.tolerance, or coupling.max_iterations

In the words of a partitioned coupling (as preCICE names them):

* participants: the DEM (LIGGGHTS, the grains) and the FE plates (dolfinx, top and bottom), solved one after
  the other at each closure pressure (an implicit, serial scheme: DEM, then FE, repeated until converged);
* exchanged data, DEM -> FE: the *contact loads* (:class:`ContactLoads`: one contact per grain and plate, the
  force on the plate); FE -> DEM: the *plate surface* (:class:`PlateSurface`, relative to each face's mean:
  the patch heights of :class:`proppant_wf.chain.dem.PlateMeshes` for the next DEM run);
* acceleration: Aitken's dynamic under-relaxation of the plate surface (:func:`relax`): the first step at a
  pressure uses the constant ``coupling.relaxation`` (from flat plates the rock side's surface is taken as it
  is), the later ones Aitken's factor (``coupling.acceleration: false`` keeps the constant);
* residual: the plate-surface residual ``r = G(x) - x`` (what the rock side asks for minus what the DEM ran
  with; Aitken works on it, its largest entry is ``surface_change``); the loop stops when the aperture change
  of a full step (the change over min(1, omega), ``residual`` in ``history.npz``) is below
  ``coupling.tolerance``.

File formats (all npz, SI units) are listed in docs/coupling.md.
"""

from __future__ import annotations

import dataclasses
import hashlib
import shutil
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from proppant_wf.case import Case
from proppant_wf.chain import dem, rock
from proppant_wf.chain.pack import Pack
from proppant_wf.errors import CaseError
from proppant_wf.physics import contact, fracture, hertz, surfaces
from proppant_wf.physics.interpolation import bilinear
from proppant_wf.workflow.workspace import StageRecord, Workspace, atomic_save_npz, data_hash

KERNEL_OUTPUT = "kernel.npz"
ROCK_OUTPUT = "coupling.npz"
HISTORY_OUTPUT = "history.npz"
INITIAL_FACES_OUTPUT = "initial_faces.npz"  # the run's faces before any load (workflow/pipeline.py writes it)
GRID_OUTPUT = "plate_grid.npz"  # rough faces: the plate height grids an inner DEM stage ran with
OUTPUTS = ("dem.npz", "restart.bin", ROCK_OUTPUT, HISTORY_OUTPUT)
PLATES = ("top", "bottom")
MESH_ID = {"top": 0, "bottom": 1}  # order of the meshes in the deck's wall/gran fix

NEAR_GAP = 0.5  # grains closer to a plate than this fraction of the mean diameter get their own patch


# ----------------------------------------------------------------------------------------------------------
# settings
# ----------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Settings:
    """The coupling numbers of one case (SI)."""

    cells: tuple[int, int, int]
    grading: float
    support: str
    patch_radius: float  # m, radius of each contact's FE load patch
    tolerance: float  # m, on the aperture change of a full step (the loop's convergence measure)
    max_iterations: int
    relaxation: float  # constant under-relaxation factor of the plate surface at a pressure's first step
    acceleration: bool  # Aitken's dynamic relaxation from the second step on
    python: str | None


def settings(case: Case, faces: RoughFaces | None = None) -> Settings:
    """The case's coupling numbers; with rough faces the FE face cells are the plate grid's (:func:`rough_cells`)."""
    c = case.coupling
    cells = c.rock_cells(case.plates) if faces is None else rough_cells(case, faces)
    cell = max(case.plates.length_x / cells[0], case.plates.length_y / cells[1])
    return Settings(cells=cells, grading=c.grading, support=c.support, patch_radius=c.patch_cells * cell,
                    tolerance=c.tolerance,
                    max_iterations=c.max_iterations, relaxation=c.relaxation, acceleration=c.acceleration,
                    python=None)  # rock.run_rock_stage: $PWF_DOLFINX_PYTHON or this interpreter, never the case


def rough_cells(case: Case, faces: RoughFaces) -> tuple[int, int, int]:
    """The FE mesh of plates with rough faces: the plate grid's cells on the face, so that every face node of the
    FE plate is a node of the rough face (taken by index, exactly), the case's cells through the thickness.
    A ``coupling.cells`` that sets other face cells is refused (CaseError, one line)."""
    given = case.coupling.cells
    nx, ny = faces.cells
    if given is not None and tuple(given[:2]) != (nx, ny):
        raise CaseError(f"coupling.cells: {list(given)} cannot carry the rough faces' {nx} x {ny} plate grid; "
                        f"allowed: auto or [{nx}, {ny}, nz]")
    return nx, ny, case.coupling.rock_cells(case.plates)[2]


@dataclass(frozen=True)
class RoughFaces:
    """A run's rough contact faces as the coupled FE plates take them: heights (ny+1, nx+1) ``[j, i]`` on the plate
    grid's nodes ``x``, ``y``, each in its plate's local frame (above the face's plane, toward the fracture:
    the bottom face as it is, the top face mirrored)."""

    x: np.ndarray
    y: np.ndarray
    bottom: np.ndarray
    top: np.ndarray

    @property
    def cells(self) -> tuple[int, int]:
        return self.x.size - 1, self.y.size - 1

    def local(self, plate: str) -> np.ndarray:
        """The face's heights in its plate's frame (the rock stage's ``face_height``)."""
        return self.bottom if plate == "bottom" else self.top

    def key(self) -> str:
        """A content hash of the faces (part of the coupled stages' keys)."""
        return data_hash({"x": self.x, "y": self.y, "bottom": self.bottom, "top": self.top})


def run_faces(inner: Workspace) -> RoughFaces | None:
    """The rough faces of the run that owns the coupling's cache ``inner`` (its ``initial_faces.npz``, which the
    pipeline writes before any DEM step: the case's ``surface:`` and the ``plate_faces`` hooks); None when the
    faces are flat or the run has no such file."""
    path = inner.root.parent / INITIAL_FACES_OUTPUT
    if not path.is_file():
        return None
    with np.load(path) as f:
        x, y, bottom, top = f["x"], f["y"], f["bottom"], f["top"]
    if not (np.any(bottom) or np.any(top)):
        return None
    # the files hold [x, y] heights along +z; the top face's plate frame is mirrored
    return RoughFaces(x, y, np.ascontiguousarray(bottom.T), np.ascontiguousarray(-top.T))


def hashed_inputs(case: Case) -> dict[str, Any]:
    """What the coupled stages read from the case (the interpreter's path is not part of the result)."""
    section = case.section("coupling")
    section.pop("python", None)
    if section.get("plasticity") is None:  # elastic plates: the keys of before
        section.pop("plasticity", None)
    return {"coupling": section, "rock_cells": list(case.coupling.rock_cells(case.plates))}


# ----------------------------------------------------------------------------------------------------------
# the plate's unit response (kernel)
# ----------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Kernel:
    """The FE plate's own response to one contact at mesh scale, for any contact position (docs/coupling.md).

    ``depression`` is ``-u_z`` of the contact face (m/N, positive into the plate) under a unit load spread over
    the coupling's patch at the centre node ``(xc, yc)``. A load at ``p`` has the own response
    ``f(p) D(x - p)``: the centre response moved to ``p`` and scaled by the sub-cell factor
    ``f = g(xi) g(eta)`` of the load's position in its face cell, ``g(s) = 1 - a sin^2(pi s) - b sin^2(2 pi s)``.
    What the plate's sides add to a contact near them (mirror images for rollers, the extra compliance of a
    free side) is not part of it: the Hertz contact is a half-space, so that part stays with the FE plate.
    """

    face_x: np.ndarray
    face_y: np.ndarray
    depression: np.ndarray  # (ny+1, nx+1)
    xc: float
    yc: float
    a: float
    b: float

    @property
    def self_node(self) -> float:
        """Self-compliance (m/N) of a load at a node."""
        return float(self._sample(np.zeros(1), np.zeros(1))[0])

    @classmethod
    def load(cls, path: Path) -> Kernel:
        with np.load(path) as k:
            return cls(k["face_x"], k["face_y"], k["depression"], float(k["xc"]), float(k["yc"]), float(k["a"]),
                       float(k["b"]))

    def _sample(self, dx: np.ndarray, dy: np.ndarray) -> np.ndarray:
        """Bilinear value of the centre-load depression at offsets (dx, dy) from the load; 0 off the grid."""
        return bilinear(self.face_x, self.face_y, self.depression, self.xc + dx, self.yc + dy, outside=0.0)

    def subcell(self, px: np.ndarray, py: np.ndarray) -> np.ndarray:
        hx = self.face_x[1] - self.face_x[0]
        hy = self.face_y[1] - self.face_y[0]
        xi = np.mod((np.asarray(px) - self.face_x[0]) / hx, 1.0)
        eta = np.mod((np.asarray(py) - self.face_y[0]) / hy, 1.0)
        return _subcell_g(xi, self.a, self.b) * _subcell_g(eta, self.a, self.b)

    def response(self, px: np.ndarray, py: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Own depression (m/N) at (x, y) of unit loads at (px, py) (arrays broadcast together)."""
        px, py, x, y = np.broadcast_arrays(*(np.asarray(v, float) for v in (px, py, x, y)))
        return self.subcell(px, py) * self._sample(x - px, y - py)

    def self_compliance(self, px: np.ndarray, py: np.ndarray) -> np.ndarray:
        """Own depression (m/N) at each load point."""
        return self.response(px, py, px, py)


def _subcell_g(s: np.ndarray, a: float, b: float) -> np.ndarray:
    return 1.0 - a * np.sin(np.pi * s) ** 2 - b * np.sin(2.0 * np.pi * s) ** 2


def _rock_args(case: Case, st: Settings, points: np.ndarray, forces: np.ndarray, youngs: float | None = None,
               plastic_state: dict[str, np.ndarray] | None = None, face_height: np.ndarray | None = None
               ) -> dict[str, Any]:
    rough = {} if face_height is None else {"face_height": face_height}  # the plate's rough contact face
    return dict(length_x=case.plates.length_x, length_y=case.plates.length_y, thickness=case.plates.thickness,
                cells=np.array(st.cells), grading=st.grading, youngs_modulus=youngs or case.rock.youngs_modulus,
                poisson_ratio=case.rock.poisson_ratio, support=st.support,
                contact_points=np.asarray(points, float).reshape(-1, 2),
                contact_forces=np.asarray(forces, float).reshape(-1, 3),
                patch_radius=np.full(len(points), st.patch_radius)) | _plastic_args(case, plastic_state) | rough


def _plastic_args(case: Case, state: dict[str, np.ndarray] | None) -> dict[str, Any]:
    """A plastic plate's rock-input keys (none for elastic plates): the case's Drucker–Prager rock
    (``coupling.plasticity``, from the plasticity mechanism) and the plastic state its load step starts from
    (``None``: virgin rock). The kernel's unit loads run on the same (B-bar) plate and stay elastic."""
    rock_pl = case.coupling.plasticity
    if rock_pl is None:
        return {}
    args = {"cohesion": rock_pl.cohesion, "friction_angle": rock_pl.friction_angle,
            "tensile_strength": rock_pl.tensile_strength}
    if state is not None:
        args |= {"initial_plastic_strain": state["strain"], "initial_equivalent_plastic_strain": state["equivalent"]}
    return args


PLASTIC_KEYS = {"strain": "plastic_state_strain", "equivalent": "plastic_state_equivalent"}


def plastic_state(coupling_npz: Path) -> dict[str, dict[str, np.ndarray]] | None:
    """Each plate's converged plastic state in a rock iteration's ``coupling.npz`` (None: elastic plates), the
    start of the next closure pressure's load step."""
    with np.load(coupling_npz) as c:
        if f"top_{PLASTIC_KEYS['strain']}" not in c.files:
            return None
        return {plate: {k: c[f"{plate}_{name}"] for k, name in PLASTIC_KEYS.items()} for plate in PLATES}


def _previous_plastic_state(previous: StageRecord | None) -> tuple[dict[str, dict[str, np.ndarray]] | None,
                                                                   dict[str, str]]:
    """Plastic plates: the previous pressure's converged plastic state, which every rock iteration of this
    pressure starts from, and its part of their stage key (none for elastic plates or the first step)."""
    plastic = None if previous is None else plastic_state(previous.path(ROCK_OUTPUT))
    return plastic, ({} if plastic is None else {"plastic_state": _state_hash(plastic)})


def _state_hash(state: dict[str, dict[str, np.ndarray]]) -> str:
    """SHA-256 of the plastic state's arrays (their bytes: JSON would spell out a million floats)."""
    digest = hashlib.sha256()
    for plate in sorted(state):
        for key in sorted(state[plate]):
            arr = np.ascontiguousarray(state[plate][key], dtype=np.float64)
            digest.update(f"{plate}/{key}/{arr.shape}".encode())
            digest.update(arr.tobytes())
    return digest.hexdigest()


def _plastic_fields(out: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """A plastic plate's entries of ``coupling.npz``: the state for the next pressure, the face map of the
    equivalent plastic strain (``<plate>_plastic_strain``, on the face nodes) and the plastic volume."""
    fields: dict[str, Any] = {}
    for plate in PLATES:
        fe = out[plate]
        if "plastic_state_strain" not in fe:
            continue
        fields |= {f"{plate}_{name}": fe[name] for name in PLASTIC_KEYS.values()}
        fields |= {f"{plate}_plastic_strain": fe["plastic_strain_face"],
                   f"{plate}_plastic_volume": np.float64(fe["plastic_volume"]),
                   f"{plate}_plastic_iterations": np.int64(fe["plastic_iterations"])}
    return fields


def _run_rock(jobs: dict[str, dict[str, Any]], root: Path, python: str | None) -> dict[str, dict[str, Any]]:
    """Run rock stages in sub-folders of ``root`` (two at a time) and return their outputs by name."""

    def one(name: str) -> dict[str, Any]:
        folder = root / name
        folder.mkdir(parents=True, exist_ok=True)
        rock.write_rock_input(folder, **jobs[name])
        return rock.run_rock_stage(folder, python=python)  # a RockError names its log, with the tail

    with ThreadPoolExecutor(max_workers=2) as pool:
        return dict(zip(jobs, pool.map(one, jobs), strict=True))


def kernel_stage(directory: Path, case: Case, faces: RoughFaces | None = None) -> dict[str, Any]:
    """Unit-load FE solves that give the plate's own response to one contact anywhere (``kernel.npz``).

    Three solves with a unit compressive load on the coupling's patch: at the centre node (the kernel), and a
    quarter and a half cell off it in x (the sub-cell factor g). A fourth, half a cell from the side y = 0,
    is kept for the record (``side_self``: how much more compliant the plate is there). With rough faces the
    solves run on the flat plate of the rough faces' mesh: one kernel serves both faces (a rough face changes
    the self-compliance by ~2 %; docs/coupling.md, "Rough faces on the coupled plates").
    """
    st = settings(case, faces)
    nx, ny, _ = st.cells
    lx, ly = case.plates.length_x, case.plates.length_y
    hx, hy = lx / nx, ly / ny
    xc, yc = (nx // 2) * hx, (ny // 2) * hy
    where = {"node": (xc, yc), "quarter": (xc + 0.25 * hx, yc), "half": (xc + 0.5 * hx, yc),
             "side": (xc, 0.5 * hy)}
    unit = np.array([[0.0, 0.0, -1.0]])
    jobs = {name: _rock_args(case, st, np.array([p]), unit) for name, p in where.items()}
    start = time.perf_counter()
    out = _run_rock(jobs, directory, st.python)
    seconds = time.perf_counter() - start
    face_x, face_y = out["node"]["face_x"], out["node"]["face_y"]
    depression = -out["node"]["face_u"][:, :, 2]
    c = float(-out["node"]["contact_uz"][0])
    g_quarter = float(-out["quarter"]["contact_uz"][0]) / c
    g_half = float(-out["half"]["contact_uz"][0]) / c
    a = 1.0 - g_half
    b = 1.0 - 0.5 * a - g_quarter
    side = float(-out["side"]["contact_uz"][0])
    atomic_save_npz(directory / KERNEL_OUTPUT, face_x=face_x, face_y=face_y, depression=depression,
                    xc=np.float64(face_x[nx // 2]), yc=np.float64(face_y[ny // 2]), a=np.float64(a),
                    b=np.float64(b), self_node=np.float64(c), g_quarter=np.float64(g_quarter),
                    g_half=np.float64(g_half), side_self=np.float64(side),
                    patch_radius=np.float64(st.patch_radius), youngs_modulus=np.float64(case.rock.youngs_modulus),
                    poisson_ratio=np.float64(case.rock.poisson_ratio), cells=np.array(st.cells),
                    support=np.array(st.support))
    return {"self_compliance": c, "g_quarter": g_quarter, "g_half": g_half, "side_self": side,
            "rock_seconds": seconds, "solve_seconds": [float(o["solve_seconds"]) for o in out.values()]}


# ----------------------------------------------------------------------------------------------------------
# one coupling iteration: contact loads (DEM -> FE) -> FE plates -> plate surface (FE -> DEM)
# ----------------------------------------------------------------------------------------------------------


def merge_grain_contacts(points: np.ndarray, forces: np.ndarray, grains: np.ndarray, lx: float, ly: float
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One contact per grain and plate: a grain that touches two triangles of a plate mesh gets one contact at
    the force-weighted mean point (periodic in x and y) carrying the sum of the forces."""
    uniq, inverse = np.unique(grains, return_inverse=True)
    weight = np.abs(forces[:, 2]) + 1e-300
    total = np.zeros((uniq.size, 3))
    np.add.at(total, inverse, forces)
    out = np.zeros((uniq.size, 2))
    for axis, length in ((0, lx), (1, ly)):
        angle = 2.0 * np.pi * points[:, axis] / length
        c, s = np.zeros(uniq.size), np.zeros(uniq.size)
        np.add.at(c, inverse, weight * np.cos(angle))
        np.add.at(s, inverse, weight * np.sin(angle))
        out[:, axis] = np.mod(np.arctan2(s, c), 2.0 * np.pi) * length / (2.0 * np.pi)
    return np.clip(out, 0.0, [lx, ly]), total, uniq


def _used_plates(d: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float, float]:
    """The plate patches a DEM step ran with (none for flat plates: every height 0)."""
    if "plate_bottom_points" not in d.files:
        empty = np.zeros((0, 2))
        return empty, np.zeros(0), empty, np.zeros(0), 0.0, 0.0
    return (d["plate_bottom_points"], d["plate_bottom_heights"], d["plate_top_points"], d["plate_top_offsets"],
            float(d["plate_shift_bottom"]), float(d["plate_shift_top"]))


@dataclass(frozen=True)
class PlateGrids:
    """The DEM plates of rough faces: both faces as height grids (ny+1, nx+1) ``[j, i]`` on the plate grid's nodes
    (STL, two triangles per cell), in the DEM frame: ``bottom`` the bottom face's z, ``top`` the top face's z
    above the servo's plate z. ``shift_bottom``, ``shift_top``: the FE means taken off them (recorded only)."""

    bottom: np.ndarray
    top: np.ndarray
    shift_bottom: float = 0.0
    shift_top: float = 0.0

    def of(self, plate: str) -> np.ndarray:
        return self.bottom if plate == "bottom" else self.top

    def save(self, path: Path) -> None:
        atomic_save_npz(path, bottom=self.bottom, top=self.top, shift_bottom=np.float64(self.shift_bottom),
                        shift_top=np.float64(self.shift_top))

    @classmethod
    def load(cls, path: Path) -> PlateGrids:
        with np.load(path) as g:
            return cls(g["bottom"], g["top"], float(g["shift_bottom"]), float(g["shift_top"]))


@dataclass(frozen=True)
class DemStep:
    """What one DEM run of the loop hands to the rock side: its ``dem.npz`` and the plate surface it ran with
    (by plate: the patch points and their heights in the DEM frame, and each face's mean taken off them; with
    rough faces the plate grids, ``grids``)."""

    data: dict[str, np.ndarray]
    surface_points: dict[str, np.ndarray]
    surface_heights: dict[str, np.ndarray]
    shift_bottom: float
    shift_top: float
    grids: PlateGrids | None = None

    @property
    def plate_z(self) -> float:
        """The servo's plate z (bottom_z is 0), at the target force."""
        return float(self.data["width_at_target"])

    def surface_at(self, plate: str, x: np.ndarray, y: np.ndarray, lx: float, ly: float) -> np.ndarray:
        """The plate surface the DEM ran with at points (x, y), DEM frame (the top one above the plate z)."""
        xy = np.column_stack([x, y])
        if self.grids is None:
            return dem.patch_height_at(self.surface_points[plate], self.surface_heights[plate], lx, ly, xy)
        grid = self.grids.of(plate)
        return surfaces.stl_face_height(np.linspace(0.0, lx, grid.shape[1]), np.linspace(0.0, ly, grid.shape[0]),
                                        grid.T, xy[:, 0], xy[:, 1])


def read_dem_step(dem_dir: Path) -> DemStep:
    with np.load(dem_dir / "dem.npz") as d:
        data = {k: d[k] for k in d.files}
        used = _used_plates(d)
    grids = PlateGrids.load(dem_dir / GRID_OUTPUT) if (dem_dir / GRID_OUTPUT).is_file() else None
    shifts = (used[4], used[5]) if grids is None else (grids.shift_bottom, grids.shift_top)
    return DemStep(data, {"bottom": used[0], "top": used[2]}, {"bottom": used[1], "top": used[3]}, *shifts, grids)


@dataclass(frozen=True)
class ContactLoads:
    """Exchanged data DEM -> FE: the contact loads on one plate.

    One contact per grain (:func:`merge_grain_contacts`), the force ON the plate in the plate-local frame
    (contact face z = 0, body below, compression -z), scaled so that the plate carries the target force.
    """

    xy: np.ndarray  # (N, 2) contact points on the face, m
    force: np.ndarray  # (N, 3) force on the plate, N
    grain: np.ndarray  # (N,) index into the DEM step's grains
    scale: np.float64  # the factor that took the DEM's forces to the target (the held state is within tolerance)


def contact_loads(step: DemStep, plate: str, lx: float, ly: float) -> ContactLoads:
    """The contact loads of one plate from the DEM step's wall contacts."""
    data = step.data
    order = {int(g): n for n, g in enumerate(data["grain_id"])}
    sel = (data["wall_contact_mesh"] == MESH_ID[plate]) & (np.abs(data["wall_contact_force"][:, 2]) > 0.0)
    xy, on_plate, grains = merge_grain_contacts(
        data["wall_contact_point"][sel, :2], -data["wall_contact_force"][sel],  # the DEM's force is on the grain
        np.array([order[int(g)] for g in data["wall_contact_grain"][sel]], dtype=np.int64), lx, ly)
    if plate == "top":
        on_plate[:, 2] *= -1.0  # mirror z into the plate-local frame (contact face z = 0, body below)
    total = -on_plate[:, 2].sum()
    scale = float(data["target_force"]) / total if total > 0 else 1.0  # held within dem.force_tolerance
    on_plate *= scale
    return ContactLoads(xy, on_plate, grains, np.float64(scale))


@dataclass(frozen=True)
class PlateSurface:
    """Exchanged data FE -> DEM: the plate surface ``u_z`` (plate-local frame, m) under each grain near one plate.

    Under a loaded grain it is the field of the other contacts (the FE face minus the contact's own FE
    response: that part is in the grain's Hertz approach); under the other near grains the FE field.
    """

    points: np.ndarray  # (M, 2): the loaded contacts first, then the other near grains
    uz: np.ndarray  # (M,)
    grains: np.ndarray  # (M,) index into the DEM step's grains


@dataclass(frozen=True)
class PlateResponse:
    """One FE plate's answer to its contact loads: the face's mean line, the plate surface for the DEM, the
    face's Rp/Rv/Ra and this plate's entries of ``coupling.npz``."""

    mean_uz: float
    surface: PlateSurface
    roughness: surfaces.Roughness
    fields: dict[str, Any]
    grid: np.ndarray | None = None  # rough faces: the plate surface on the face nodes (ny+1, nx+1), plate frame


def _grains_near(step: DemStep, plate: str, loaded: np.ndarray, lx: float, ly: float) -> np.ndarray:
    """Grains other than ``loaded`` within ``NEAR_GAP`` mean diameters of the plate surface the DEM step used
    (DEM frame: the bottom face near z = 0)."""
    radius_of, position = step.data["radius"], step.data["position"]
    mean_d = float(np.mean(2.0 * radius_of))
    grain_xy = np.mod(position[:, :2], [lx, ly])
    surface_z = step.surface_at(plate, grain_xy[:, 0], grain_xy[:, 1], lx, ly)
    if plate == "bottom":
        gap = position[:, 2] - radius_of - surface_z
    else:
        gap = step.plate_z + surface_z - position[:, 2] - radius_of
    return np.setdiff1d(np.flatnonzero(gap < NEAR_GAP * mean_d), loaded)


def plate_response(step: DemStep, plate: str, loads: ContactLoads, fe: dict[str, Any], kernel: Kernel,
                   case: Case, faces: RoughFaces | None = None) -> PlateResponse:
    """The plate surface under the grains, the Hertz indentation under each contact and the face's roughness
    from one plate's FE solve ``fe`` (the rock stage's output). With rough ``faces`` the face is the rough
    heights plus the FE displacement (``<plate>_face_u`` holds that face; ``<plate>_face_height`` the FE face
    nodes' heights) and the plate surface is also given on the face nodes (:func:`own_response_grid`)."""
    lx, ly = case.plates.length_x, case.plates.length_y
    grain, rock_mat = case.proppant, case.rock
    e_star = hertz.effective_modulus(grain.youngs_modulus, grain.poisson_ratio, rock_mat.youngs_modulus,
                                     rock_mat.poisson_ratio)
    share = hertz.plate_share(grain.youngs_modulus, grain.poisson_ratio, rock_mat.youngs_modulus,
                              rock_mat.poisson_ratio)
    face_x, face_y, face_u = fe["face_x"], fe["face_y"], fe["face_u"]
    mean_uz = surfaces.face_mean(face_x, face_y, face_u[:, :, 2])  # of the displacement: the aperture's
    if faces is not None:  # the deformed rough face (the heights' mean is 0: the mean line stays)
        face_u = face_u.copy()
        face_u[:, :, 2] += faces.local(plate)
    near = _grains_near(step, plate, loads.grain, lx, ly)
    near_xy = np.mod(step.data["position"][:, :2], [lx, ly])[near]
    normal = -loads.force[:, 2]
    # the plate under each contact without the contact's own FE response (Hertz holds it); under the other grains
    # the FE field. paper_linear: a rigid-wall spring holds none of it, so the own FE response stays in the surface
    own = normal * kernel.self_compliance(loads.xy[:, 0], loads.xy[:, 1])
    indents = contact.wall_contact_indents_plate(case.dem.contact_model)
    others = bilinear(face_x, face_y, face_u[:, :, 2], loads.xy[:, 0], loads.xy[:, 1]) + (own if indents else 0.0)
    near_u = bilinear(face_x, face_y, face_u[:, :, 2], near_xy[:, 0], near_xy[:, 1])
    surface = PlateSurface(np.vstack([loads.xy, near_xy]), np.concatenate([others, near_u]),
                           np.concatenate([loads.grain, near]))
    hertz_plate = share * hertz.hertz_approach(normal, step.data["radius"][loads.grain], e_star) * indents
    embedded = others - hertz_plate  # face u_z under each grain: field of the others + own Hertz indentation
    rough = surfaces.roughness(face_x, face_y, face_u[:, :, 2], loads.xy, embedded)
    fields = {
        f"{plate}_contact_xy": loads.xy, f"{plate}_contact_force": loads.force,
        f"{plate}_contact_grain": loads.grain, f"{plate}_force_scale": loads.scale,
        f"{plate}_face_u": face_u, f"{plate}_von_mises": fe["von_mises_face"],
        f"{plate}_mean_uz": np.float64(mean_uz), f"{plate}_contact_uz": fe["contact_uz"],
        f"{plate}_own": own, f"{plate}_hertz_plate": hertz_plate, f"{plate}_contact_surface": others,
        f"{plate}_embedded_uz": embedded, f"{plate}_near_grains": near, f"{plate}_near_xy": near_xy,
        f"{plate}_near_uz": near_u,
        f"{plate}_rp": np.float64(rough.rp), f"{plate}_rv": np.float64(rough.rv),
        f"{plate}_ra": np.float64(rough.ra), f"{plate}_solve_seconds": np.float64(fe["solve_seconds"]),
    }
    if faces is None:
        return PlateResponse(mean_uz, surface, rough, fields)
    fields[f"{plate}_face_height"] = fe["face_z"]
    own_grid = own_response_grid(face_x, face_y, loads.xy, normal * indents, near_xy, kernel, lx, ly)
    return PlateResponse(mean_uz, surface, rough, fields, face_u[:, :, 2] + own_grid)


def own_response_grid(face_x: np.ndarray, face_y: np.ndarray, points: np.ndarray, normal: np.ndarray,
                      near_xy: np.ndarray, kernel: Kernel, lx: float, ly: float) -> np.ndarray:
    """Each contact's own FE response (m, depression > 0) on the face nodes (ny+1, nx+1) of its zone: the nodes
    nearer to it (periodic) than to any other contact or near grain. Added to the FE face there, it leaves the
    field of the other contacts under each grain, at every node of its zone rather than on one flat patch, so
    that a rough face keeps its shape under the grain; a node in an unloaded grain's zone keeps the FE field."""
    from scipy.spatial import cKDTree

    X, Y = np.meshgrid(face_x, face_y)
    own = np.zeros(X.size)
    if not len(points):
        return own.reshape(X.shape)
    seeds = _wrap(np.vstack([points, near_xy.reshape(-1, 2)]), lx, ly)
    nodes = _wrap(np.column_stack([X.ravel(), Y.ravel()]), lx, ly)
    _, owner = cKDTree(seeds, boxsize=[lx, ly]).query(nodes)
    mine = np.flatnonzero(owner < len(points))
    k = owner[mine]
    # the FE plate is a window, not periodic: a contact's own response across a seam is not in its field
    own[mine] = normal[k] * kernel.response(points[k, 0], points[k, 1], X.ravel()[mine], Y.ravel()[mine])
    return own.reshape(X.shape)


def _wrap(xy: np.ndarray, lx: float, ly: float) -> np.ndarray:
    """Points moved into [0, lx) x [0, ly) (a periodic tree refuses a point on the far side)."""
    box = np.array([lx, ly])
    out = np.mod(xy, box)
    return np.where(out >= box, out - box, out)


def next_plate_grids(step: DemStep, responses: dict[str, PlateResponse]) -> tuple[PlateGrids, float]:
    """Rough faces: the plate grids G(x) for the next DEM run (each face's plate surface on its nodes, the
    face's FE mean taken off, the top one mirrored into the DEM frame) and the surface residual
    ``max |G(x) - x|`` against the grids the DEM step ran with."""
    grids = {}
    for plate in PLATES:
        surface, mean = responses[plate].grid, responses[plate].mean_uz
        assert surface is not None
        grids[plate] = surface - mean if plate == "bottom" else mean - surface
    out = PlateGrids(grids["bottom"], grids["top"], responses["bottom"].mean_uz, responses["top"].mean_uz)
    ran_with = step.grids
    if ran_with is None:
        return out, float("inf")
    change = max(float(np.abs(out.of(p) - ran_with.of(p)).max()) for p in PLATES)
    return out, change


def next_plate_surface(step: DemStep, responses: dict[str, PlateResponse], lx: float, ly: float
                       ) -> tuple[dict[str, np.ndarray], float]:
    """The plate surface G(x) for the next DEM run, by plate: each face's patch heights in the DEM frame minus
    the face's mean (the DEM's plate z is then the aperture); and the surface residual
    ``max |G(x) - x|`` against the surface x the DEM step ran with (``surface_change``; the loop relaxes G(x),
    :func:`relax`)."""
    heights: dict[str, np.ndarray] = {}
    change = 0.0
    for plate in PLATES:
        surface, mean = responses[plate].surface, responses[plate].mean_uz
        heights[plate] = surface.uz - mean if plate == "bottom" else mean - surface.uz
        ran_with = dem.patch_height_at(step.surface_points[plate], step.surface_heights[plate], lx, ly,
                                       surface.points)
        if len(surface.points):
            change = max(change, float(np.abs(heights[plate] - ran_with).max()))
    return heights, change


def rock_iteration(directory: Path, case: Case, kernel: Kernel, dem_dir: Path,
                   plastic: dict[str, dict[str, np.ndarray]] | None = None, faces: RoughFaces | None = None
                   ) -> dict[str, Any]:
    """The rock side of one coupling iteration, written to ``coupling.npz`` (docs/coupling.md):

    1. the DEM run's contact loads on each plate (:func:`contact_loads`; data DEM -> FE);
    2. both plates' FE solves (two rock stages at once);
    3. each plate's response (:func:`plate_response`): the plate surface under the grains, the Hertz
       indentation, Rp/Rv/Ra; the aperture from both faces' mean lines;
    4. the plate surface for the next DEM run and its residual (:func:`next_plate_surface`; data FE -> DEM).

    Plastic plates start from ``plastic`` (each plate's state at the previous closure pressure; None: virgin) at
    every iteration of a pressure: the iterations are fixed-point iterates of one load step. Rough ``faces``:
    the FE plates' contact faces carry them, and the next DEM plates are height grids (:func:`next_plate_grids`).
    """
    st = settings(case, faces)
    lx, ly = case.plates.length_x, case.plates.length_y
    step = read_dem_step(dem_dir)
    loads = {plate: contact_loads(step, plate, lx, ly) for plate in PLATES}
    start = time.perf_counter()
    out = _run_rock({plate: _rock_args(case, st, loads[plate].xy, loads[plate].force,
                                       plastic_state=(plastic or {}).get(plate),
                                       face_height=None if faces is None else faces.local(plate)) for plate in PLATES},
                    directory, st.python)
    rock_seconds = time.perf_counter() - start
    responses = {plate: plate_response(step, plate, loads[plate], out[plate], kernel, case, faces)
                 for plate in PLATES}
    heights, surface_change = next_plate_surface(step, responses, lx, ly)
    grids = None
    if faces is not None:
        grids, surface_change = next_plate_grids(step, responses)
    transducer = step.plate_z + step.shift_top + step.shift_bottom
    aperture = fracture.aperture(transducer, responses["top"].mean_uz, responses["bottom"].mean_uz)

    data = step.data
    result: dict[str, Any] = {"target_force": np.float64(float(data["target_force"])),
                              "plate_force": data["plate_force"], "dem_width": data["width"],
                              "dem_width_at_target": np.float64(step.plate_z),
                              "used_shift_bottom": np.float64(step.shift_bottom),
                              "used_shift_top": np.float64(step.shift_top),
                              "rock_seconds": np.float64(rock_seconds), "patch_radius": np.float64(st.patch_radius)}
    for plate in PLATES:
        result |= responses[plate].fields
    result["face_x"], result["face_y"] = out["bottom"]["face_x"], out["bottom"]["face_y"]
    bottom, top = responses["bottom"].surface, responses["top"].surface
    result |= {"transducer_width": np.float64(transducer), "aperture": np.float64(aperture),
               "next_bottom_points": bottom.points, "next_bottom_heights": heights["bottom"],
               "next_bottom_grains": bottom.grains, "next_top_grains": top.grains,
               "next_top_points": top.points, "next_top_offsets": heights["top"],
               "next_shift_bottom": np.float64(responses["bottom"].mean_uz),
               "next_shift_top": np.float64(responses["top"].mean_uz),
               "surface_change": np.float64(surface_change)}
    if grids is not None:
        result |= {"next_bottom_grid": grids.bottom, "next_top_grid": grids.top}
    result |= _plastic_fields(out)
    atomic_save_npz(directory / ROCK_OUTPUT, **result)
    return {"aperture": aperture, "transducer_width": transducer, "rock_seconds": rock_seconds,
            "surface_change": surface_change, "ra_top": responses["top"].roughness.ra,
            "ra_bottom": responses["bottom"].roughness.ra, "contacts_top": int(len(loads["top"].xy)),
            "contacts_bottom": int(len(loads["bottom"].xy)), "multi_contacts": _multi_contacts(data)} | {
            f"plastic_volume_{p}": float(result[f"{p}_plastic_volume"])
            for p in PLATES if f"{p}_plastic_volume" in result}


def _multi_contacts(data: dict[str, np.ndarray]) -> int:
    """Grains with more than one loaded contact on the same plate (a mesh artefact worth watching)."""
    loaded = np.abs(data["wall_contact_force"][:, 2]) > 0.0
    keys = data["wall_contact_grain"][loaded] * 2 + data["wall_contact_mesh"][loaded]
    _, counts = np.unique(keys, return_counts=True)
    return int(np.sum(counts > 1))


def _surface_by_grain(plates: dem.PlateMeshes, grains: dict[str, np.ndarray]) -> dict[tuple[str, int], float]:
    """A plate surface as a vector: patch heights by (plate, grain)."""
    out: dict[tuple[str, int], float] = {}
    for plate in PLATES:
        heights = plates.bottom_heights if plate == "bottom" else plates.top_offsets
        out |= {(plate, int(g)): float(h) for g, h in zip(grains[plate], heights, strict=True)}
    return out


def relax(current: dem.PlateMeshes | None, current_grains: dict[str, np.ndarray] | None, output: dem.PlateMeshes,
          output_grains: dict[str, np.ndarray], previous_residual: dict[tuple[str, int], float] | None,
          previous_omega: float, first_omega: float, auto: bool
          ) -> tuple[dem.PlateMeshes, float, dict[tuple[str, int], float]]:
    """The coupling's acceleration: the next DEM plate surface from the surface x this iteration's DEM ran with
    (``current``) and the one the rock side answered, G(x) (``output``; docs/coupling.md).

    x_next = x + omega r with the plate-surface residual r = G(x) - x on the patches both have (a grain's new
    patch takes G(x)). omega is Aitken's dynamic relaxation factor (Irons and Tuck; as in partitioned
    fluid-structure coupling): omega_k = -omega_(k-1) r_(k-1).(r_k - r_(k-1)) / |r_k - r_(k-1)|^2, limited to
    [0.05, 2], when ``auto``; else the constant ``first_omega`` (the first iteration at a pressure). It damps the
    oscillating mode in which neighbouring grains take the load from each other through the soft plate (a plain
    iteration diverges there on soft rock) and speeds up slow monotone modes. Returns the plates, omega and the
    residual (by plate and grain, for the next call's ``previous_residual``).
    """
    if current is None or current_grains is None:
        return output, 1.0, {}
    x, gx = _surface_by_grain(current, current_grains), _surface_by_grain(output, output_grains)
    residual = {k: gx[k] - x[k] for k in gx if k in x}
    omega = first_omega
    if auto and previous_residual:
        common = [k for k in residual if k in previous_residual]
        omega = aitken(np.array([previous_residual[k] for k in common]), np.array([residual[k] for k in common]),
                       previous_omega)
    heights = {}
    for plate in PLATES:
        values = []
        for g in output_grains[plate]:
            key = (plate, int(g))
            values.append(x[key] + omega * residual[key] if key in residual else gx[key])
        heights[plate] = np.array(values)
    nxt = dataclasses.replace(output, bottom_heights=heights["bottom"], top_offsets=heights["top"])
    return nxt, omega, residual


def aitken(r1: np.ndarray, r2: np.ndarray, previous_omega: float) -> float:
    """Aitken's factor from two successive residuals (limited to [0.05, 2]; the previous one when they agree)."""
    d = r2 - r1
    if not r1.size or float(d @ d) == 0.0:
        return previous_omega
    return float(np.clip(-previous_omega * float(r1 @ d) / float(d @ d), 0.05, 2.0))


def relax_grids(current: PlateGrids, output: PlateGrids, previous_residual: np.ndarray | None,
                previous_omega: float, first_omega: float, auto: bool) -> tuple[PlateGrids, float, np.ndarray]:
    """:func:`relax` for rough faces' plate grids: the residual is G(x) - x at every node of both grids."""
    x = np.concatenate([current.bottom.ravel(), current.top.ravel()])
    residual = np.concatenate([output.bottom.ravel(), output.top.ravel()]) - x
    omega = first_omega
    if auto and previous_residual is not None:
        omega = aitken(previous_residual, residual, previous_omega)
    nxt = (x + omega * residual).reshape(2, *current.bottom.shape)
    return dataclasses.replace(output, bottom=nxt[0], top=nxt[1]), omega, residual


def plate_grains(coupling_npz: Path) -> dict[str, np.ndarray]:
    with np.load(coupling_npz) as c:
        return {plate: c[f"next_{plate}_grains"] for plate in PLATES}


def next_plates(coupling_npz: Path) -> dem.PlateMeshes | PlateGrids:
    """The DEM plate patches (rough faces: grids) a rock iteration produced for the next DEM run."""
    with np.load(coupling_npz) as c:
        if "next_bottom_grid" in c.files:
            return PlateGrids(c["next_bottom_grid"], c["next_top_grid"], float(c["next_shift_bottom"]),
                              float(c["next_shift_top"]))
        return dem.PlateMeshes(bottom_points=c["next_bottom_points"], bottom_heights=c["next_bottom_heights"],
                               top_points=c["next_top_points"], top_offsets=c["next_top_offsets"],
                               shift_bottom=float(c["next_shift_bottom"]), shift_top=float(c["next_shift_top"]))


# ----------------------------------------------------------------------------------------------------------
# the loop at one closure pressure
# ----------------------------------------------------------------------------------------------------------


def inner_workspace(ws: Workspace) -> Workspace:
    """The cache of the coupling's kernel and iteration stages (``<run>/coupling/stages``; in a store shared
    by several runs, ``<store>/coupling``)."""
    return Workspace(ws.root / "coupling", store=ws.nested_store("coupling"))


def kernel_inputs(case: Case, faces: RoughFaces | None = None) -> dict[str, Any]:
    inputs = {k: case.section(k) for k in ("rock", "plates")} | hashed_inputs(case)
    return inputs if faces is None else inputs | {"rock_cells": list(settings(case, faces).cells)}


def kernel_record(inner: Workspace, case: Case) -> StageRecord:
    """The plate's unit response (stage ``rock-kernel`` of the coupling's cache; computed once per case, on the
    mesh of the run's rough faces where it has them)."""
    faces = run_faces(inner)
    return inner.stage("rock-kernel", inputs=kernel_inputs(case, faces), upstream=[],
                       run=lambda d: kernel_stage(d, case, faces), outputs=[KERNEL_OUTPUT])


def pressure_stage(directory: Path, inner: Workspace, case: Case, pack: Pack, tag: str, pressure: float,
                   previous: StageRecord | None, upstream: StageRecord,
                   log: Callable[[str], None] = lambda _m: None, edits: str | None = None) -> dict[str, Any]:
    """All coupling iterations at one closure pressure; the final state and the history go to ``directory``.

    ``previous`` is the outer stage of the pressure before (None: start from the pack with flat plates),
    ``upstream`` the record the outer stage depends on (for the inner stages' keys). When a solver fails, its
    logs are copied into ``directory`` too (the failed inner stage keeps its own). ``edits``: LIGGGHTS
    commands that change the grain set at the start of the first DEM iteration (chain/grains.py).
    """
    started = time.time()
    try:
        return _pressure_loop(directory, inner, case, pack, tag, pressure, previous, upstream, log, edits)
    except Exception:
        _copy_failed_logs(inner, directory, started)
        raise


def _copy_failed_logs(inner: Workspace, directory: Path, since: float) -> None:
    """The solver logs of inner stages that started after ``since`` and are not done, into ``directory``."""
    for stage_dir in inner.stages.iterdir():
        if not stage_dir.is_dir() or (stage_dir / "done.json").exists() or stage_dir.stat().st_mtime < since - 1:
            continue
        logs = [*stage_dir.glob("*.out"), *stage_dir.glob("*.log"), *stage_dir.glob("*/*.log")]
        for log_file in logs:
            name = log_file.name if log_file.parent == stage_dir else f"{log_file.parent.name}_{log_file.name}"
            shutil.copyfile(log_file, directory / name)


def _relaxed_plates(plates, grains_now, rock_record: StageRecord, residual_prev, omega: float, st, k: int):
    """The next iteration's plates: the rock side's answer relaxed (patches, or the height grids of rough faces);
    with the new relaxation factor, residual and the grains on the plates."""
    output = next_plates(rock_record.path(ROCK_OUTPUT))
    output_grains = plate_grains(rock_record.path(ROCK_OUTPUT))
    first, accelerate = (st.relaxation if k == 0 else omega), st.acceleration and k > 0
    if isinstance(output, PlateGrids):
        assert isinstance(plates, PlateGrids)
        relaxed = relax_grids(plates, output, residual_prev, omega, first, accelerate)
    else:
        assert not isinstance(plates, PlateGrids)
        relaxed = relax(plates, grains_now, output, output_grains, residual_prev, omega, first, accelerate)
    return (*relaxed, output_grains)


def _save_pressure(directory: Path, dem_record: StageRecord, rock_record: StageRecord, rows: list[dict[str, Any]],
                   converged: bool, reason: str, st, pressure: float) -> None:
    """The pressure's outputs: the last iteration's DEM state and plates, and the loop's history."""
    for name in ("dem.npz", "restart.bin", GRID_OUTPUT):
        if name == GRID_OUTPUT and not dem_record.path(name).is_file():
            continue  # patch plates: their surface is in dem.npz
        shutil.copyfile(dem_record.path(name), directory / name)
    shutil.copyfile(rock_record.path(ROCK_OUTPUT), directory / ROCK_OUTPUT)
    history = {key: np.array([r[key] for r in rows]) for key in rows[0]}
    atomic_save_npz(directory / HISTORY_OUTPUT, **history, converged=np.bool_(converged), reason=np.array(reason),
                    tolerance=np.float64(st.tolerance), max_iterations=np.int64(st.max_iterations),
                    closure_pressure=np.float64(pressure))


def _pressure_loop(directory: Path, inner: Workspace, case: Case, pack: Pack, tag: str, pressure: float,
                   previous: StageRecord | None, upstream: StageRecord, log: Callable[[str], None],
                   edits: str | None = None) -> dict[str, Any]:
    faces = run_faces(inner)
    st = settings(case, faces)
    kernel_stage_record = kernel_record(inner, case)
    if not kernel_stage_record.cached:
        log(f"rock kernel (unit-load FE solves): {kernel_stage_record.seconds:.1f} s, self-compliance "
            f"{kernel_stage_record.info['self_compliance']:.3e} m/N")
    kernel = Kernel.load(kernel_stage_record.path(KERNEL_OUTPUT))
    base_inputs = {k: case.section(k) for k in ("proppant", "rock", "plates", "dem")} | hashed_inputs(case) | {
        "closure_pressure": pressure} | ({} if edits is None else {"grain_edits": data_hash(edits)})
    if faces is not None:
        base_inputs["rough_faces"] = faces.key()
    plates: dem.PlateMeshes | PlateGrids | None
    if previous is None:  # the pack's own faces: flat, or the rough faces as they are (rigid)
        plates, grains_now, dem_prev = None, None, None
        if faces is not None:
            plates = PlateGrids(faces.bottom, -faces.top)
    else:  # the previous pressure's plates as they are (scaling them by p / p_prev fails when the contacts change)
        plates = next_plates(previous.path(ROCK_OUTPUT))
        grains_now, dem_prev = plate_grains(previous.path(ROCK_OUTPUT)), previous.directory
    plastic, plastic_key = _previous_plastic_state(previous)
    chain: list[StageRecord] = [upstream, kernel_stage_record]
    rows: list[dict[str, Any]] = []
    omega, residual_prev = 1.0, None
    converged, reason = False, "max_iterations"
    dem_record = rock_record = None
    for k in range(st.max_iterations):
        dem_record = inner.stage(
            f"dem-{tag}-i{k}", inputs=base_inputs | {"iteration": k, "plates": _plates_key(plates)},
            upstream=chain,
            run=lambda d, prev=dem_prev, pl=plates, k=k: _dem_iteration(d, case, pack, pressure, f"{tag}_i{k}", prev,
                                                                        pl, edits if k == 0 else None, log),
            outputs=list(dem.OUTPUTS) + ([GRID_OUTPUT] if isinstance(plates, PlateGrids) else []))
        rock_record = inner.stage(
            f"rock-{tag}-i{k}", inputs=base_inputs | {"iteration": k} | plastic_key,
            upstream=[dem_record, kernel_stage_record],
            run=lambda d, dd=dem_record.directory: rock_iteration(d, case, kernel, dd, plastic, faces),
            outputs=[ROCK_OUTPUT])
        info_d, info_r = dem_record.info, rock_record.info
        change = abs(info_r["aperture"] - rows[-1]["aperture"]) if rows else float("nan")
        # the width change of a full step: the step to this iteration's plates was omega times the residual
        residual = change / min(1.0, omega) if rows else float("nan")
        rows.append({"iteration": k, "aperture": info_r["aperture"], "transducer_width": info_r["transducer_width"],
                     "dem_width": info_d["width"], "dem_width_at_target": info_d["width_at_target"],
                     "width_change": change, "residual": residual, "relaxation": omega,
                     "surface_change": info_r["surface_change"],
                     "plate_force": _plate_force(dem_record), "held": info_d["held"], "dem_steps": info_d["steps"],
                     "dem_seconds": dem_record.seconds, "rock_seconds": info_r["rock_seconds"],
                     "multi_contacts": info_r["multi_contacts"],
                     "cached": dem_record.cached and rock_record.cached})
        how = "reused" if rows[-1]["cached"] else f"dem {dem_record.seconds:.1f} s, rock {rock_record.seconds:.1f} s"
        log(f"coupling {tag} i{k}: {how}; aperture {info_r['aperture'] * 1e3:.5f} mm, width change "
            f"{change * 1e6:.3g} um (relaxation {omega:.2f}, residual {residual * 1e6:.3g} um)"
            + ("" if info_d["held"] else ", DEM NOT held"))
        if not info_d["held"]:
            reason = "dem_not_held"
            break
        if k > 0 and residual < st.tolerance:
            converged, reason = True, "tolerance"
            break
        chain = [dem_record, rock_record]
        plates, omega, residual_prev, grains_now = _relaxed_plates(plates, grains_now, rock_record, residual_prev,
                                                                   omega, st, k)
        dem_prev = dem_record.directory
    assert dem_record is not None and rock_record is not None
    _save_pressure(directory, dem_record, rock_record, rows, converged, reason, st, pressure)
    final = rows[-1]
    info = dict(dem_record.info)
    info |= {"closure_pressure": pressure, "width": final["aperture"], "dem_width": info_d["width"],
             "aperture": final["aperture"], "transducer_width": final["transducer_width"],
             "coupling_iterations": len(rows), "coupling_converged": converged, "coupling_stop": reason,
             "coupling_residual": final["residual"], "rock_seconds": float(sum(r["rock_seconds"] for r in rows)),
             "dem_seconds": float(sum(r["dem_seconds"] for r in rows)),
             "kernel_self_compliance": kernel_stage_record.info["self_compliance"]}
    info |= {key: value for key, value in rock_record.info.items() if key.startswith("plastic_volume_")}
    return info


def _dem_iteration(directory: Path, case: Case, pack: Pack, pressure: float, tag: str, previous: Path | None,
                   plates: dem.PlateMeshes | PlateGrids | None, edits: str | None,
                   log: Callable[[str], None]) -> dict[str, object]:
    """One DEM run of the loop: on patch plates, or on rough faces' plate grids (STL; kept in ``plate_grid.npz``
    for the rock side)."""
    if isinstance(plates, PlateGrids):
        plates.save(directory / GRID_OUTPUT)
        return dem.run_step(directory, case, pack, pressure, tag, previous, edits=edits,
                            faces=(plates.bottom, plates.top), watch=log)
    return dem.run_step(directory, case, pack, pressure, tag, previous, plates, edits=edits, watch=log)


def _plates_key(plates: dem.PlateMeshes | PlateGrids | None) -> str | None:
    """A content hash of the plate patches a DEM run starts with (part of its stage key)."""
    if plates is None:
        return None
    return data_hash({f.name: getattr(plates, f.name) for f in dataclasses.fields(plates)})


def _plate_force(record: StageRecord) -> float:
    with np.load(record.path("dem.npz")) as d:
        return float(d["plate_force"])


def load_history(record: StageRecord) -> dict[str, np.ndarray]:
    with np.load(record.path(HISTORY_OUTPUT)) as h:
        return {k: h[k] for k in h.files}


def with_rock(case: Case, youngs_modulus: float) -> Case:
    """The case with another rock modulus (for sweeps and tests)."""
    return dataclasses.replace(case, rock=dataclasses.replace(case.rock, youngs_modulus=youngs_modulus))
