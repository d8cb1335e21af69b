"""VTK files of a run for ParaView / pyvista (VTK's binary XML formats, zlib-compressed, written by pyvista),
in ``<run>/vtk/``, lengths in m in the DEM's frame (the grains' frame), stresses in Pa:

- ``grains_<tag>.vtp``: the grains of each DEM step as points with ``radius``, ``grain_id``, ``force`` (the net
  DEM force), ``contact_force`` (half the sum of the contact force magnitudes: the load the grain carries),
  ``stress`` (the grain's stress tensor of paper Eq. 3, 9 components), ``stress_oct`` (its octahedral shear
  stress, Eq. 4) and ``fragment`` (1 for a fragment of a crushed grain: an id above the pack's grain count);
- ``plates_<tag>.vtu``: both plates as hexahedra; coupled runs: from the far face to the deformed contact face
  with point data ``displacement`` and ``von_mises`` (0 on the far faces), ``plastic_strain`` where the rock
  stage wrote one; rigid plates: flat blocks at the faces. Cell data ``plate`` (0 bottom, 1 top);
- ``pore_<tag>.vti``: the flow stage's voxel grid, cell data ``solid`` (1 solid, 0 fluid; ``solid_fraction``
  too where a mechanism made partial voxels) and, from the
  lattice-Boltzmann solve, ``velocity`` and ``speed`` (m/s) of the flow driven along x (``velocity_along_y``,
  ``speed_along_y``: along y), scaled to a pressure gradient of :data:`REFERENCE_GRADIENT` (Stokes flow is
  linear; the LB's own gradient differs from pressure to pressure);
- ``run.pvd``: the collection, one time step per DEM step (:func:`frame_times`) with the parts grains (0),
  plates (1) and pore space (2): the closure pressure in MPa as its time (the seating step at the seating
  pressure); in a run that holds each pressure in time (creep with ``hold:``, steps ``dem-<p>-t<k>``), whose
  frames share pressures, the frame's index instead (0 the seating step, then each pressure's loading and its
  holds in order). A comment before each frame's entries names it (``p1-t2: 20.7 MPa, 50 h at pressure``), and
  the grains carry ``closure_pressure`` (Pa) and ``hold_time`` (s at that pressure) as field data.
"""

from __future__ import annotations

import itertools
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from xml.sax.saxutils import quoteattr

import numpy as np

from proppant_wf.chain import coupling as coupling_stage
from proppant_wf.chain import grains as grain_sets
from proppant_wf.workflow.record import RunResult
from proppant_wf.workflow.workspace import StageRecord, atomic_write_text

PVD = "run.pvd"
PARTS = ("grains", "plates", "pore")
REFERENCE_GRADIENT = 1e3  # Pa/m: the pressure gradient that the velocity fields are scaled to
GRAY_FRACTION = "solid_fraction.npy"  # a flow stage's partial solid fractions, where it has any (chain/flow)


@dataclass(frozen=True)
class Frame:
    """The files of one DEM step (a closure pressure or the seating step)."""

    tag: str  # "seating", "p1", "p1-t1" (a hold time's step), "p2", ...
    pressure: float  # Pa
    grains: Path
    plates: Path
    pore: Path | None  # no flow stage at this step: None
    hold_time: float = 0.0  # s at this closure pressure (0: the loading step)

    def describe(self) -> str:
        """The frame in words: ``p1-t2: 20.7 MPa, 50 h at pressure``."""
        held = f", {self.hold_time / 3600.0:.6g} h at pressure" if self.hold_time else ""
        return f"{self.tag}: {self.pressure / 1e6:.6g} MPa{held}"

    def files(self) -> dict[str, Path]:
        """The parts this step has, by name."""
        return {name: path for name, path in zip(PARTS, (self.grains, self.plates, self.pore), strict=True)
                if path is not None}


def pressure_tag(record: StageRecord) -> str:
    """``p1`` of ``dem-p1`` and of its cascade rounds (``dem-p1-round2``); ``p1-t2`` of a hold time's step
    (``dem-p1-t2``, ``dem-p1-t2-round1``); ``seating``."""
    return "-".join(part for part in record.name.removeprefix("dem-").split("-") if not part.startswith("round"))


def write_vtk(folder: Path, result: RunResult) -> list[Frame]:
    """Write every step's grains, plates and pore space and the run's ``run.pvd``; returns the frames.

    Raises ImportError when pyvista is not installed (the caller skips the VTK files with a note)."""
    import pyvista  # noqa: F401 - fail here, before any file is written

    folder.mkdir(exist_ok=True)
    for old in folder.glob("*.vtk"):  # the legacy ASCII files of earlier versions
        old.unlink()
    pack_grains = int(result.pack.info["grains"])
    flows = dict(zip([pressure_tag(s) for s in result.steps], result.flow, strict=False))
    frames = []
    for record in [result.seating, *result.steps]:
        tag = pressure_tag(record)
        with np.load(record.path("dem.npz")) as d:
            dem = {k: d[k] for k in d.files}
        stresses = grain_sets.grain_set(record.path("dem.npz"), result.case)
        hold_time = float(record.info.get("hold_time", 0.0))  # a held step's (pipeline's DemStep)
        save(grains_polydata(dem, stresses.stress, stresses.octahedral_shear_stress, pack_grains, hold_time),
             folder / f"grains_{tag}.vtp")
        if result.coupled:
            with np.load(record.path(coupling_stage.ROCK_OUTPUT)) as c:
                plates = deformed_plates_grid({k: c[k] for k in c.files}, result.case.plates.thickness)
        else:
            plates = rigid_plates_grid(result.case.plates.length_x, result.case.plates.length_y,
                                       float(dem["bottom_z"]), float(dem["top_z"]), result.case.plates.thickness)
        save(plates, folder / f"plates_{tag}.vtu")
        pore = None
        if tag in flows:
            pore = folder / f"pore_{tag}.vti"
            save(pore_image(flows[tag].directory, dem, result.case.flow.fit_voxel), pore)
        frames.append(Frame(tag, float(dem["closure_pressure"]), folder / f"grains_{tag}.vtp",
                            folder / f"plates_{tag}.vtu", pore, hold_time))
    atomic_write_text(folder / PVD, pvd_text(frames, folder))
    return frames


def save(mesh: Any, path: Path) -> None:
    """Write a pyvista data set as binary, zlib-compressed VTK XML, atomically (the writer picks the format by
    the suffix, so the temporary file keeps it)."""
    tmp = path.with_name(f".{path.stem}.tmp{os.getpid()}{path.suffix}")
    mesh.save(tmp, binary=True, compression="zlib")
    tmp.replace(path)


def contact_load(grain_id: np.ndarray, dem: dict[str, np.ndarray]) -> np.ndarray:
    """Half the sum of the contact force magnitudes on each grain (N): a grain squeezed by F between two
    contacts carries F (its net force, ``force``, is ~0 at equilibrium)."""
    row = {int(g): i for i, g in enumerate(grain_id)}
    load = np.zeros(grain_id.size)
    wall = np.linalg.norm(dem["wall_contact_force"], axis=1)
    np.add.at(load, np.array([row[int(g)] for g in dem["wall_contact_grain"]], dtype=int), wall)
    pair = np.linalg.norm(dem["pair_contact_force"], axis=1)
    for column in (0, 1):
        np.add.at(load, np.array([row[int(g)] for g in dem["pair_contact_ids"][:, column]], dtype=int), pair)
    return 0.5 * load


def grains_polydata(dem: dict[str, np.ndarray], stress: np.ndarray, stress_oct: np.ndarray, pack_grains: int,
                    hold_time: float = 0.0) -> Any:
    """The grains of one DEM step as a pyvista point cloud (module docstring for the arrays)."""
    import pyvista as pv

    ids = np.asarray(dem["grain_id"], dtype=np.int64)
    cloud = pv.PolyData(np.asarray(dem["position"], dtype=np.float64))
    cloud.point_data["radius"] = np.asarray(dem["radius"], dtype=np.float64)
    cloud.point_data["grain_id"] = ids
    cloud.point_data["force"] = np.asarray(dem["force"], dtype=np.float64)
    cloud.point_data["contact_force"] = contact_load(ids, dem)
    cloud.point_data["stress"] = np.asarray(stress, dtype=np.float64).reshape(-1, 9)
    cloud.point_data["stress_oct"] = np.asarray(stress_oct, dtype=np.float64)
    # the pack's grains have the ids 1..N; crushing gives each fragment a new id above them
    cloud.point_data["fragment"] = (ids > pack_grains).astype(np.uint8)
    cloud.field_data["closure_pressure"] = np.array([float(dem["closure_pressure"])])
    cloud.field_data["hold_time"] = np.array([float(hold_time)])
    return cloud


def _hexahedra(points: np.ndarray, nx: int, ny: int, blocks: int) -> Any:
    """``blocks`` layers of nx x ny hexahedra on a point array of 2 * blocks layers of (nx+1) x (ny+1) nodes
    (each block: its lower layer, then its upper one; x fastest)."""
    import pyvista as pv

    layer = (nx + 1) * (ny + 1)
    j, i = np.meshgrid(np.arange(ny), np.arange(nx), indexing="ij")
    quad = np.stack([j * (nx + 1) + i, j * (nx + 1) + i + 1, (j + 1) * (nx + 1) + i + 1, (j + 1) * (nx + 1) + i],
                    axis=-1).reshape(-1, 4)
    cells = np.vstack([np.hstack([quad + 2 * b * layer, quad + (2 * b + 1) * layer]) for b in range(blocks)])
    return pv.UnstructuredGrid({pv.CellType.HEXAHEDRON: cells}, np.asarray(points, dtype=np.float64))


def deformed_plates_grid(data: dict[str, np.ndarray], thickness: float) -> Any:
    """Both plates as one layer of hexahedra per face cell, from the far face to the deformed contact face
    (the FE face displacement), in the DEM's frame: point data displacement (global frame), von Mises stress
    (on the contact-face nodes; 0 on the far faces) and, where the rock stage wrote it, plastic strain."""
    fx, fy = data["face_x"], data["face_y"]
    gx, gy = np.meshgrid(fx, fy)
    shift_b = float(data["used_shift_bottom"])
    # DEM frame = physical frame - shift_bottom: bottom far face at -h, top far face at transducer + h
    transducer = float(data["transducer_width"])
    points, fields = [], {"displacement": [], "von_mises": [], "plastic_strain": []}
    plastic = all(f"{p}_plastic_strain" in data for p in coupling_stage.PLATES)
    for plate in ("bottom", "top"):
        u = data[f"{plate}_face_u"]
        if plate == "bottom":
            layers = [np.full(u.shape[:2], -thickness - shift_b), u[:, :, 2] - shift_b]
            glob = u
        else:  # the top plate's FE frame points into the plate: z flipped
            layers = [transducer - shift_b - u[:, :, 2], np.full(u.shape[:2], transducer + thickness - shift_b)]
            glob = u * np.array([1.0, 1.0, -1.0])
        face = 1 if plate == "bottom" else 0  # which of the two layers is the contact face
        for n, z in enumerate(layers):
            on_face = n == face
            points.append(np.column_stack([gx.ravel(), gy.ravel(), z.ravel()]))
            fields["displacement"].append((glob if on_face else np.zeros_like(u)).reshape(-1, 3))
            fields["von_mises"].append((data[f"{plate}_von_mises"] if on_face else np.zeros(u.shape[:2])).ravel())
            if plastic:
                strain = np.asarray(data[f"{plate}_plastic_strain"], dtype=float).reshape(u.shape[0], u.shape[1], -1)
                fields["plastic_strain"].append((strain if on_face else np.zeros_like(strain)).reshape(gx.size, -1))
    grid = _hexahedra(np.vstack(points), fx.size - 1, fy.size - 1, 2)
    for name, values in fields.items():
        if values:
            grid.point_data[name] = np.concatenate(values) if values[0].ndim == 1 else np.vstack(values)
    grid.cell_data["plate"] = np.repeat(np.array([0, 1], dtype=np.uint8), grid.n_cells // 2)
    return grid


def rigid_plates_grid(lx: float, ly: float, bottom_z: float, top_z: float, thickness: float) -> Any:
    """The two rigid plates as hexahedral blocks (the contact faces at ``bottom_z`` and ``top_z``)."""
    corners = np.array([[0.0, 0.0], [lx, 0.0], [0.0, ly], [lx, ly]])
    points = [np.column_stack([corners, np.full(4, z)])
              for z in (bottom_z - thickness, bottom_z, top_z, top_z + thickness)]
    grid = _hexahedra(np.vstack(points), 1, 1, 2)
    grid.cell_data["plate"] = np.array([0, 1], dtype=np.uint8)
    return grid


def grid_bottom(flow_dir: Path, dem: dict[str, np.ndarray], voxel: float, fitted: bool) -> float:
    """The z of the voxel grid's lowest boundary, as the flow stage placed it (chain/flow/stage.py: from the
    lowest point of the bottom face; with a fitted voxel, whole voxels below the face's median plane)."""
    faces = flow_dir / "faces.npz"
    if faces.exists():
        with np.load(faces) as f:
            bottom = np.asarray(f["bottom"], dtype=float)
    else:
        bottom = np.array([float(dem["bottom_z"])])
    if not fitted:
        return float(bottom.min())
    median = float(np.median(bottom))
    return median - math.ceil((median - float(bottom.min())) / voxel - 1e-9) * voxel


def _velocity_scale(lbm_dir: Path, direction: str) -> float:
    """Lattice velocity -> m/s at :data:`REFERENCE_GRADIENT` (from the solve's own gradient and units)."""
    out = json.loads((lbm_dir / "flow_output.json").read_text())["directions"][direction]
    per_lattice = out["mean_velocity_m_per_s"] / out["mean_velocity_lattice"]
    return per_lattice * REFERENCE_GRADIENT / out["pressure_gradient_pa_per_m"]


@dataclass(frozen=True)
class FlowFields:
    """A flow stage's voxel grid and its LB velocity fields (m/s at :data:`REFERENCE_GRADIENT`)."""

    mask: np.ndarray  # (nx, ny, nz) bool, True where solid
    voxel: float  # m
    z0: float  # m, the grid's lowest boundary in the DEM frame
    velocity: dict[str, np.ndarray]  # driving direction -> (nx, ny, nz, 3)
    permeability: float  # m^2, the stage's k


def flow_fields(flow_dir: Path, dem: dict[str, np.ndarray], fitted: bool) -> FlowFields:
    """Read a flow stage's mask and velocity files (``lbm/velocity_<direction>.npz``)."""
    info = json.loads((flow_dir / "flow.json").read_text())
    mask = np.load(flow_dir / "mask.npy")
    voxel = float(info["voxel"])
    velocity = {}
    for path in sorted((flow_dir / "lbm").glob("velocity_*.npz")):
        direction = path.stem.removeprefix("velocity_")
        with np.load(path) as v:
            field = np.asarray(v["velocity"], dtype=np.float64)
        if field.shape[:3] == mask.shape:  # the flow stage writes them on its own mask
            velocity[direction] = field * _velocity_scale(flow_dir / "lbm", direction)
    return FlowFields(mask, voxel, grid_bottom(flow_dir, dem, voxel, fitted), velocity, float(info["k"]))


def pore_image(flow_dir: Path, dem: dict[str, np.ndarray], fitted: bool) -> Any:
    """The pore space of a flow stage on its voxel grid with the LB velocity fields (module docstring)."""
    import pyvista as pv

    f = flow_fields(flow_dir, dem, fitted)
    image = pv.ImageData(dimensions=tuple(n + 1 for n in f.mask.shape), spacing=(f.voxel,) * 3,
                         origin=(0.0, 0.0, f.z0))
    image.cell_data["solid"] = f.mask.ravel(order="F").astype(np.uint8)  # VTK cells: x fastest
    fraction = flow_dir / GRAY_FRACTION
    if fraction.exists():  # partial voxels (a pore_space hook, e.g. fines): the whole field beside the mask
        image.cell_data["solid_fraction"] = np.load(fraction).ravel(order="F").astype(np.float32)
    for direction, velocity in f.velocity.items():
        suffix = "" if direction == "x" else f"_along_{direction}"
        cells = velocity.transpose(2, 1, 0, 3).reshape(-1, 3).astype(np.float32)
        image.cell_data[f"velocity{suffix}"] = cells
        image.cell_data[f"speed{suffix}"] = np.linalg.norm(cells, axis=1)
    image.field_data["pressure_gradient_Pa_per_m"] = np.array([REFERENCE_GRADIENT])
    image.field_data["permeability_m2"] = np.array([f.permeability])
    return image


def frame_times(frames: list[Frame]) -> list[float]:
    """The time of each frame in ``run.pvd``, distinct and increasing: the closure pressure in MPa while the
    pressures increase from frame to frame, else (the hold frames of a creep run share their pressure) the
    frame's index."""
    pressures = [f.pressure / 1e6 for f in frames]
    if all(f"{b:.12g}" != f"{a:.12g}" and b > a for a, b in itertools.pairwise(pressures)):  # as written
        return pressures
    return [float(i) for i in range(len(frames))]


def pvd_text(frames: list[Frame], folder: Path) -> str:
    """The ParaView collection: each frame's parts at its time (:func:`frame_times`), after a comment that
    names the frame."""
    lines = ['<?xml version="1.0"?>',
             '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">', "  <Collection>"]
    for frame, time in zip(frames, frame_times(frames), strict=True):
        lines.append(f"    <!-- {frame.describe().replace('--', '- -')} -->")  # "--" may not be in a comment
        for part, path in frame.files().items():
            lines.append(f'    <DataSet timestep="{time:.12g}" group="" '
                         f'part="{PARTS.index(part)}" name={quoteattr(part)} '
                         f'file={quoteattr(path.relative_to(folder).as_posix())}/>')
    lines += ["  </Collection>", "</VTKFile>"]
    return "\n".join(lines) + "\n"
