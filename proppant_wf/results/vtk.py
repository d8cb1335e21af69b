"""VTK files of a run for ParaView / pyvista / meshio (legacy ASCII unstructured grids): the grains of each DEM
step as vertices with radius and force, the plates as blocks whose contact faces are at the faces' mean
positions, and (coupled runs) the deformed plates. Lengths in m, in the DEM's frame; coordinates written as
the shortest decimals that read back as the same doubles.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from proppant_wf.case.units import exact
from proppant_wf.chain import coupling as coupling_stage
from proppant_wf.workflow.record import RunResult
from proppant_wf.workflow.workspace import atomic_write_text


def write_vtk(folder: Path, result: RunResult) -> None:
    """Legacy-VTK unstructured grids: grains as vertices with radius and force; the plates as blocks whose
    contact faces are at the faces' mean positions, and (coupled runs) the deformed plates."""
    folder.mkdir(exist_ok=True)
    case = result.case
    for record in [result.seating, *result.steps]:
        tag = record.name.removeprefix("dem-")
        with np.load(record.path("dem.npz")) as d:
            pos, radius, force = d["position"], d["radius"], d["force"]
            top_z, bottom_z = float(d["top_z"]), float(d["bottom_z"])
        ids = np.arange(1, len(radius) + 1)
        grains = vtk_points(pos, {"radius": radius, "id": ids}, {"force": force})
        atomic_write_text(folder / f"grains_{tag}.vtk", grains)
        atomic_write_text(folder / f"plates_{tag}.vtk", vtk_plates(case.plates.length_x, case.plates.length_y,
                                                                   bottom_z, top_z, case.plates.thickness))
        if result.coupled:
            with np.load(record.path(coupling_stage.ROCK_OUTPUT)) as c:
                data = {k: c[k] for k in c.files}
            atomic_write_text(folder / f"plates_deformed_{tag}.vtk", vtk_deformed_plates(data, case.plates.thickness))


def vtk_deformed_plates(data: dict[str, np.ndarray], thickness: float) -> str:
    """Both plates as one layer of hexahedra per face cell, from the far face to the deformed contact face
    (the FE face displacement), in the DEM's frame (the grains' frame): point data displacement (global
    frame) and von Mises stress (on the contact-face nodes; 0 on the far faces); cell data plate (0 bottom, 1 top).
    """
    fx, fy = data["face_x"], data["face_y"]
    nx, ny = fx.size - 1, fy.size - 1
    gx, gy = np.meshgrid(fx, fy)
    shift_b = float(data["used_shift_bottom"])
    # DEM frame = physical frame - shift_bottom: bottom far face at -h, top far face at transducer + h
    top_far = float(data["transducer_width"]) + thickness - shift_b
    points, disp, vm = [], [], []
    for plate in ("bottom", "top"):
        u = data[f"{plate}_face_u"]
        if plate == "bottom":
            face_z = u[:, :, 2] - shift_b
            far_z = np.full_like(face_z, -thickness - shift_b)
            glob = u
        else:
            face_z = float(data["transducer_width"]) - shift_b - u[:, :, 2]
            far_z = np.full_like(face_z, top_far)
            glob = u * np.array([1.0, 1.0, -1.0])
        for z, d, s in ((far_z, np.zeros_like(u), np.zeros(u.shape[:2])), (face_z, glob, data[f"{plate}_von_mises"])):
            points.append(np.column_stack([gx.ravel(), gy.ravel(), z.ravel()]))
            disp.append(d.reshape(-1, 3))
            vm.append(s.ravel())
    pts, dsp, mis = np.vstack(points), np.vstack(disp), np.concatenate(vm)
    layer = (nx + 1) * (ny + 1)
    cells = []
    for p_index in range(2):
        base = 2 * p_index * layer
        for j in range(ny):
            for i in range(nx):
                q = [j * (nx + 1) + i, j * (nx + 1) + i + 1, (j + 1) * (nx + 1) + i + 1, (j + 1) * (nx + 1) + i]
                cells.append([base + v for v in q] + [base + layer + v for v in q])
    ncell = len(cells)
    out = ["# vtk DataFile Version 4.2", "proppant_wf deformed plates", "ASCII", "DATASET UNSTRUCTURED_GRID",
           f"POINTS {len(pts)} double"] + [f"{exact(x)} {exact(y)} {exact(z)}" for x, y, z in pts]
    out += [f"CELLS {ncell} {9 * ncell}"] + ["8 " + " ".join(str(v) for v in c) for c in cells]
    out += [f"CELL_TYPES {ncell}"] + ["12"] * ncell
    out += [f"CELL_DATA {ncell}", "SCALARS plate int 1", "LOOKUP_TABLE default"]
    out += ["0"] * (ncell // 2) + ["1"] * (ncell // 2)
    out += [f"POINT_DATA {len(pts)}", "VECTORS displacement double"]
    out += [f"{exact(a)} {exact(b)} {exact(c)}" for a, b, c in dsp]
    out += ["SCALARS von_mises double 1", "LOOKUP_TABLE default"] + [repr(float(v)) for v in mis]
    return "\n".join(out) + "\n"


def vtk_points(points: np.ndarray, scalars: dict[str, np.ndarray], vectors: dict[str, np.ndarray]) -> str:
    """Points as VTK_VERTEX cells with point data (legacy ASCII, readable by ParaView, pyvista, meshio)."""
    n = len(points)
    out = ["# vtk DataFile Version 4.2", "proppant_wf grains", "ASCII", "DATASET UNSTRUCTURED_GRID",
           f"POINTS {n} double"]
    out += [f"{exact(x)} {exact(y)} {exact(z)}" for x, y, z in points]
    out += [f"CELLS {n} {2 * n}"] + [f"1 {i}" for i in range(n)]
    out += [f"CELL_TYPES {n}"] + ["1"] * n
    out += [f"POINT_DATA {n}"]
    for name, values in scalars.items():
        out += [f"SCALARS {name} double 1", "LOOKUP_TABLE default"] + [repr(float(v)) for v in values]
    for name, values in vectors.items():
        out += [f"VECTORS {name} double"] + [f"{exact(a)} {exact(b)} {exact(c)}" for a, b, c in values]
    return "\n".join(out) + "\n"


def vtk_plates(lx: float, ly: float, bottom_z: float, top_z: float, thickness: float) -> str:
    """The two plates as hexahedral blocks (the contact faces at ``bottom_z`` and ``top_z``)."""
    blocks = [(bottom_z - thickness, bottom_z), (top_z, top_z + thickness)]
    points = []
    for z0, z1 in blocks:
        for z in (z0, z1):
            points += [(0.0, 0.0, z), (lx, 0.0, z), (lx, ly, z), (0.0, ly, z)]
    out = ["# vtk DataFile Version 4.2", "proppant_wf plates", "ASCII", "DATASET UNSTRUCTURED_GRID",
           f"POINTS {len(points)} double"] + [f"{exact(x)} {exact(y)} {exact(z)}" for x, y, z in points]
    out += ["CELLS 2 18", "8 0 1 2 3 4 5 6 7", "8 8 9 10 11 12 13 14 15", "CELL_TYPES 2", "12", "12",
            "CELL_DATA 2", "SCALARS plate int 1", "LOOKUP_TABLE default", "0", "1"]
    return "\n".join(out) + "\n"
