"""The run's results: ``results.h5`` (everything, with provenance), ``results.csv`` (one row per
closure pressure), ``width.png``, maps of the contact faces (``maps/faces_<step>.png``, coupled runs), and VTK
files of grains and plates for ParaView / pyvista.

Widths (docs/coupling.md): ``width_mm`` is the fracture width that flow sees, the aperture (the mean gap
between the deformed contact faces); ``transducer_width_mm`` is the change of the distance between the plates'
far faces, as a conductivity cell's transducers measure it (it includes the elastic compression of the plate
bodies). Without the coupling (rigid plates with Hertz contacts) the two are the same.
"""

from __future__ import annotations

import csv
import io
import json
import platform
import subprocess
import time
from pathlib import Path
from typing import TYPE_CHECKING

import h5py
import numpy as np
import yaml

from proppant_wf import __version__
from proppant_wf.case import units
from proppant_wf.case.units import exact
from proppant_wf.chain import coupling as coupling_stage
from proppant_wf.physics import fracture as metrics
from proppant_wf.workflow.workspace import atomic_write_text, data_hash

if TYPE_CHECKING:
    from proppant_wf.workflow.pipeline import RunResult

RESULT_FILES = ("results.csv", "results.h5", "width.png")
CSV_COLUMNS = (
    "closure_pressure_MPa", "closure_pressure_psi", "width_mm", "width_in", "initial_width_mm",
    "width_reduction", "quasi_static", "plate_force_N", "top_plate_contacts", "dem_steps",
    # the coupled rock plates (docs/coupling.md); NaN where a run has none
    "transducer_width_mm", "initial_transducer_width_mm", "transducer_width_reduction",
    "embedment_depth_mm", "embedment_ratio", "rigid_width_reduction_mm",
    "Rp_top_mm", "Rv_top_mm", "Ra_top_mm", "Rp_bottom_mm", "Rv_bottom_mm", "Ra_bottom_mm",
    "max_von_mises_top_MPa", "max_von_mises_bottom_MPa",
    "coupling_iterations", "coupling_converged", "coupling_residual_um", "rock_seconds",
    # the flow stage (docs/flow.md): k over the whole pore domain between the faces (paper Eq. 7), k*w (Eq. 1)
    "kx_um2", "ky_um2", "porosity", "conductivity_um2_cm", "conductivity_mD_ft", "flow_backend_difference",
)


def solver_versions() -> dict[str, str]:
    """Versions of the solvers this run used (read from the installed packages)."""
    versions = {"proppant_wf": __version__, "python": platform.python_version()}
    try:
        out = subprocess.run(["dpkg-query", "-W", "-f=${Version}", "liggghts"], capture_output=True, text=True,
                             timeout=10, check=False)
        versions["liggghts"] = out.stdout.strip() or "unknown"
    except (OSError, subprocess.TimeoutExpired):
        versions["liggghts"] = "unknown"
    return versions


def _widths(record) -> tuple[float, float]:
    """(aperture, transducer width) of a closure step (the same for a step without rock plates)."""
    info = record.info
    if "aperture" in info:
        return float(info["aperture"]), float(info["transducer_width"])
    return float(info["width"]), float(info["width"])


def rows(result: RunResult) -> list[dict[str, object]]:
    """One summary row per closure pressure."""
    initial, initial_t = _widths(result.seating)
    rigid0 = result.reference[0].info["width"] if result.reference else None
    out = []
    nan = float("nan")
    for n, record in enumerate(result.steps):
        width, transducer = _widths(record)
        with np.load(record.path("dem.npz")) as d:
            top_contacts = int(np.sum(d["wall_contact_mesh"] == 0))
            pressure = float(d["closure_pressure"])
            row: dict[str, object] = {
                "closure_pressure_MPa": units.convert(pressure, "MPa", "pressure"),
                "closure_pressure_psi": units.convert(pressure, "psi", "pressure"),
                "width_mm": width * 1e3,
                "width_in": units.convert(width, "in", "length"),
                "initial_width_mm": initial * 1e3,
                "width_reduction": metrics.width_reduction_ratio(initial, width),
                "quasi_static": bool(d["held"]),
                "plate_force_N": float(d["plate_force"]),
                "top_plate_contacts": top_contacts,
                "dem_steps": int(d["steps"]),
            }
        rigid = None
        if result.reference:
            rigid = rigid0 - result.reference[n + 1].info["width"]
        depth = metrics.embedment_depth(initial, width, rigid)
        row |= {
            "transducer_width_mm": transducer * 1e3,
            "initial_transducer_width_mm": initial_t * 1e3,
            "transducer_width_reduction": metrics.width_reduction_ratio(initial_t, transducer),
            "embedment_depth_mm": depth * 1e3,
            "embedment_ratio": metrics.embedment_ratio(depth, initial),
            "rigid_width_reduction_mm": nan if rigid is None else rigid * 1e3,
        }
        if result.coupled:
            with np.load(record.path(coupling_stage.ROCK_OUTPUT)) as c:
                for plate in coupling_stage.PLATES:
                    for key in ("rp", "rv", "ra"):
                        row[f"{key.capitalize()}_{plate}_mm"] = float(c[f"{plate}_{key}"]) * 1e3
                    row[f"max_von_mises_{plate}_MPa"] = float(np.max(c[f"{plate}_von_mises"])) / 1e6
            info = record.info
            row |= {"coupling_iterations": int(info["coupling_iterations"]),
                    "coupling_converged": bool(info["coupling_converged"]),
                    "coupling_residual_um": float(info["coupling_residual"]) * 1e6,
                    "rock_seconds": float(info["rock_seconds"])}
        else:
            for plate in coupling_stage.PLATES:
                for key in ("Rp", "Rv", "Ra"):
                    row[f"{key}_{plate}_mm"] = nan
                row[f"max_von_mises_{plate}_MPa"] = nan
            row |= {"coupling_iterations": 0, "coupling_converged": False, "coupling_residual_um": nan,
                    "rock_seconds": 0.0}
        row |= _flow_row(result, n)
        out.append(row)
    return out


def _flow_row(result: RunResult, n: int) -> dict[str, object]:
    """Permeability and conductivity of the n-th closure pressure (NaN without a flow stage)."""
    nan = float("nan")
    if not result.flow:
        return {k: nan for k in ("kx_um2", "ky_um2", "porosity", "conductivity_um2_cm", "conductivity_mD_ft",
                                 "flow_backend_difference")}
    info = result.flow[n].info
    backends = info["backends"].values()
    return {
        "kx_um2": float(np.mean([b.get("kx", nan) for b in backends])) * 1e12,
        "ky_um2": float(np.mean([b.get("ky", nan) for b in backends])) * 1e12,
        "porosity": float(info["porosity"]),
        "conductivity_um2_cm": float(info["conductivity_um2_cm"]),
        "conductivity_mD_ft": float(info["conductivity_mD_ft"]),
        "flow_backend_difference": float(info.get("backend_difference", nan)),
    }


def write(result: RunResult) -> None:
    """Write all result files into the run directory (each atomically)."""
    root = result.workspace.root
    # the result files depend only on the stages' outputs: skip the rewrite when none changed
    key = data_hash({r.name: r.outputs for r in [result.pack, result.seating, *result.steps, *result.reference,
                                                  *result.flow]})
    stamp = root / "results.key"
    if stamp.exists() and stamp.read_text() == key and all((root / f).exists() for f in RESULT_FILES):
        return
    table = rows(result)
    _write_csv(root / "results.csv", table)
    _write_h5(root / "results.h5", result, table)
    _plot_width(root / "width.png", table, result.case.name)
    if result.flow:
        _plot_conductivity(root / "conductivity.png", table, result.case.name)
    if result.coupled:
        _plot_faces(root / "maps", result)
    _write_vtk(root / "vtk", result)
    atomic_write_text(stamp, key)


def _write_csv(path: Path, table: list[dict[str, object]]) -> None:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=CSV_COLUMNS, lineterminator="\n")
    writer.writeheader()
    for row in table:
        writer.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})
    atomic_write_text(path, buf.getvalue())


def _write_h5(path: Path, result: RunResult, table: list[dict[str, object]]) -> None:
    tmp = path.with_name(".results.h5.tmp")
    with h5py.File(tmp, "w") as h5:
        h5.attrs["case_yaml"] = yaml.safe_dump(result.case.source, sort_keys=False)
        h5.attrs["case_resolved"] = json.dumps({k: result.case.section(k) for k in (
            "proppant", "size_distribution", "concentration", "rock", "plates", "closure_pressures", "dem")})
        h5.attrs["created"] = time.strftime("%Y-%m-%dT%H:%M:%S")
        for key, value in solver_versions().items():
            h5.attrs[f"version_{key}"] = value
        with np.load(result.pack.path("pack.npz")) as p:
            grp = h5.create_group("pack")
            for key in p.files:
                grp.create_dataset(key, data=p[key])
        summary = h5.create_group("summary")
        for col in CSV_COLUMNS:
            summary.create_dataset(col, data=np.array([row[col] for row in table]))
        for record in [result.seating, *result.steps]:
            tag = record.name.removeprefix("dem-")
            grp = h5.create_group(f"dem/{tag}")
            grp.attrs["stage_directory"] = str(record.directory)
            with np.load(record.path("dem.npz")) as d:
                for key in d.files:
                    grp.create_dataset(key, data=d[key])
            if result.coupled:
                grp = h5.create_group(f"coupling/{tag}")
                grp.attrs["stage_directory"] = str(record.directory)
                for key, value in record.info.items():
                    if isinstance(value, (bool, int, float, str)):
                        grp.attrs[key] = value
                for name, sub in ((coupling_stage.HISTORY_OUTPUT, "history"), (coupling_stage.ROCK_OUTPUT, "final")):
                    with np.load(record.path(name)) as c:
                        for key in c.files:
                            value = c[key]
                            if value.dtype.kind == "U":  # HDF5 stores text as bytes
                                value = np.char.encode(value, "utf-8")
                            grp.create_dataset(f"{sub}/{key}", data=value)
        for record in result.reference:
            grp = h5.create_group(f"reference/{record.name.removeprefix('reference-dem-')}")
            grp.attrs["stage_directory"] = str(record.directory)
            grp.attrs["rock"] = "steel"
            with np.load(record.path("dem.npz")) as d:
                for key in d.files:
                    grp.create_dataset(key, data=d[key])
    tmp.replace(path)


def _pressure_axes(title: str, ylabel: str):
    """A figure with closure pressure in MPa below and psi above (matplotlib imported only when plotting)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 4))
    ax.set_xlabel("closure pressure (MPa)")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3, which="both")
    top = ax.secondary_xaxis("top", functions=(lambda x: x * 1e6 / units.PSI, lambda x: x * units.PSI / 1e6))
    top.set_xlabel("closure pressure (psi)")
    return fig, ax


def _save(fig, path: Path) -> None:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    tmp = path.with_name(f".{path.stem}.tmp.png")
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    tmp.replace(path)


def _plot_conductivity(path: Path, table: list[dict[str, object]], title: str) -> None:
    """Conductivity against closure pressure on a log scale, in mD*ft (µm²·cm on the right)."""
    fig, ax = _pressure_axes(title, "fracture conductivity (mD·ft)")
    ax.semilogy([r["closure_pressure_MPa"] for r in table], [r["conductivity_mD_ft"] for r in table], "s-",
                color="tab:red")
    per = units.UNITS["conductivity"]["mD*ft"] / units.UNITS["conductivity"]["um2*cm"]
    right = ax.secondary_yaxis("right", functions=(lambda y: y * per, lambda y: y / per))
    right.set_ylabel("fracture conductivity (µm²·cm)")
    _save(fig, path)


def _plot_width(path: Path, table: list[dict[str, object]], title: str) -> None:
    """Aperture (and the transducer width where it differs) against closure pressure."""
    fig, ax = _pressure_axes(title, "fracture width (mm)")
    p = [r["closure_pressure_MPa"] for r in table]
    w = [r["width_mm"] for r in table]
    t = [r["transducer_width_mm"] for r in table]
    ax.plot(p, w, "o-", color="tab:blue", label="aperture (flow)")
    if any(abs(a - b) > 1e-12 for a, b in zip(w, t, strict=True)):
        ax.plot(p, t, "s--", color="tab:orange", label="transducer (far faces)")
        ax.legend()
    _save(fig, path)


def _plot_faces(folder: Path, result: RunResult) -> None:
    """Per closure pressure: von Mises stress and u_z of both contact faces, with the contacts (paper Figs. 15,
    18, 20)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(exist_ok=True)
    for record in result.steps:
        tag = record.name.removeprefix("dem-")
        with np.load(record.path(coupling_stage.ROCK_OUTPUT)) as c:
            data = {k: c[k] for k in c.files}
        fx, fy = data["face_x"] * 1e3, data["face_y"] * 1e3
        fig, axes = plt.subplots(2, 2, figsize=(9.5, 8.2))
        for row, plate in enumerate(coupling_stage.PLATES):
            xy, force = data[f"{plate}_contact_xy"] * 1e3, -data[f"{plate}_contact_force"][:, 2]
            size = 4.0 + 60.0 * force / max(float(force.max()) if force.size else 1.0, 1e-30)
            for col, (field, label, cmap) in enumerate((
                    (data[f"{plate}_von_mises"] / 1e6, "von Mises stress (MPa)", "inferno"),
                    (data[f"{plate}_face_u"][:, :, 2] * 1e6, "u_z (um, into the plate < 0)", "viridis"))):
                ax = axes[row, col]
                mesh = ax.pcolormesh(fx, fy, field, shading="gouraud", cmap=cmap)
                ax.scatter(xy[:, 0], xy[:, 1], s=size, facecolors="none", edgecolors="white", linewidths=0.6)
                ax.set_aspect("equal")
                ax.set_title(f"{plate} plate: {label}", fontsize=9)
                ax.set_xlabel("x (mm)")
                ax.set_ylabel("y (mm)")
                fig.colorbar(mesh, ax=ax, shrink=0.85)
        pressure = float(record.info["closure_pressure"])
        fig.suptitle(f"{result.case.name}: {units.format_quantity(pressure, 'MPa', 'pressure')} "
                     f"({units.format_quantity(pressure, 'psi', 'pressure')}), Ra top "
                     f"{float(data['top_ra']) * 1e6:.1f} um, bottom {float(data['bottom_ra']) * 1e6:.1f} um")
        fig.tight_layout()
        tmp = folder / f".faces_{tag}.tmp.png"
        fig.savefig(tmp, dpi=110)
        plt.close(fig)
        tmp.replace(folder / f"faces_{tag}.png")


def _write_vtk(folder: Path, result: RunResult) -> None:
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
