"""The run's results: ``results.h5`` (everything, with provenance), ``results.csv`` (one row per
closure pressure), ``width.png``, and VTK files of grains and plates for ParaView / pyvista."""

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

from . import __version__, units
from .units import exact
from .workspace import atomic_write_text, data_hash

if TYPE_CHECKING:
    from .pipeline import RunResult

RESULT_FILES = ("results.csv", "results.h5", "width.png")
CSV_COLUMNS = (
    "closure_pressure_MPa", "closure_pressure_psi", "width_mm", "width_in", "initial_width_mm",
    "width_reduction", "quasi_static", "plate_force_N", "top_plate_contacts", "dem_steps",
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


def rows(result: RunResult) -> list[dict[str, object]]:
    """One summary row per closure pressure."""
    initial = result.seating.info["width"]
    out = []
    for record in result.steps:
        with np.load(record.path("dem.npz")) as d:
            top_contacts = int(np.sum(d["wall_contact_mesh"] == 0))
            width = float(d["width"])
            out.append({
                "closure_pressure_MPa": units.convert(float(d["closure_pressure"]), "MPa", "pressure"),
                "closure_pressure_psi": units.convert(float(d["closure_pressure"]), "psi", "pressure"),
                "width_mm": width * 1e3,
                "width_in": units.convert(width, "in", "length"),
                "initial_width_mm": initial * 1e3,
                "width_reduction": (initial - width) / initial,
                "quasi_static": bool(d["held"]),
                "plate_force_N": float(d["plate_force"]),
                "top_plate_contacts": top_contacts,
                "dem_steps": int(d["steps"]),
            })
    return out


def write(result: RunResult) -> None:
    """Write all result files into the run directory (each atomically)."""
    root = result.workspace.root
    # the result files depend only on the stages' outputs: skip the rewrite when none changed
    key = data_hash({r.name: r.outputs for r in [result.pack, result.seating, *result.steps]})
    stamp = root / "results.key"
    if stamp.exists() and stamp.read_text() == key and all((root / f).exists() for f in RESULT_FILES):
        return
    table = rows(result)
    _write_csv(root / "results.csv", table)
    _write_h5(root / "results.h5", result, table)
    _plot_width(root / "width.png", table, result.case.name)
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
            grp = h5.create_group(f"dem/{record.name.removeprefix('dem-')}")
            grp.attrs["stage_directory"] = str(record.directory)
            with np.load(record.path("dem.npz")) as d:
                for key in d.files:
                    grp.create_dataset(key, data=d[key])
    tmp.replace(path)


def _plot_width(path: Path, table: list[dict[str, object]], title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    p = [r["closure_pressure_MPa"] for r in table]
    w = [r["width_mm"] for r in table]
    fig, ax = plt.subplots(figsize=(5.5, 4))
    ax.plot(p, w, "o-", color="tab:blue")
    ax.set_xlabel("closure pressure (MPa)")
    ax.set_ylabel("fracture width (mm)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    top = ax.secondary_xaxis("top", functions=(lambda x: x * 1e6 / units.PSI, lambda x: x * units.PSI / 1e6))
    top.set_xlabel("closure pressure (psi)")
    fig.tight_layout()
    tmp = path.with_name(".width.tmp.png")
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    tmp.replace(path)


def _write_vtk(folder: Path, result: RunResult) -> None:
    """Legacy-VTK unstructured grids: grains as vertices with radius and force, plates as triangles."""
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
