"""The run's result files: ``results.csv`` (one row per closure pressure, in the units of the lab: MPa, psi, mm,
in, um, um2, um2*cm, mD*ft) and ``results.h5`` (everything, with provenance; its ``summary`` group holds the
CSV's columns). Both are written from the SI :class:`~proppant_wf.results.summary.RunSummary`; the units are
converted here, with :mod:`proppant_wf.case.units`, and nowhere before.
"""

from __future__ import annotations

import csv
import io
import json
import os
import platform
import subprocess
import time
from pathlib import Path

import h5py
import numpy as np
import yaml

from proppant_wf._version import __version__
from proppant_wf.case import units
from proppant_wf.chain import coupling as coupling_stage
from proppant_wf.results.summary import RunSummary
from proppant_wf.workflow.record import RunResult
from proppant_wf.workflow.workspace import atomic_write_text

# CSV column -> (RunSummary field, display unit, dimension); no unit: the SI value as it is (N, s, ratios, counts)
COLUMNS: dict[str, tuple[str, str | None, str | None]] = {
    "closure_pressure_MPa": ("closure_pressure", "MPa", "pressure"),
    "closure_pressure_psi": ("closure_pressure", "psi", "pressure"),
    "width_mm": ("aperture", "mm", "length"),
    "width_in": ("aperture", "in", "length"),
    "initial_width_mm": ("initial_aperture", "mm", "length"),
    "width_reduction": ("width_reduction", None, None),
    "quasi_static": ("quasi_static", None, None),
    "plate_force_N": ("plate_force", None, None),
    "top_plate_contacts": ("top_plate_contacts", None, None),
    "dem_steps": ("dem_steps", None, None),
    # the coupled rock plates (docs/coupling.md); NaN where a run has none
    "transducer_width_mm": ("transducer_width", "mm", "length"),
    "initial_transducer_width_mm": ("initial_transducer_width", "mm", "length"),
    "transducer_width_reduction": ("transducer_width_reduction", None, None),
    "embedment_depth_mm": ("embedment_depth", "mm", "length"),
    "embedment_ratio": ("embedment_ratio", None, None),
    "rigid_width_reduction_mm": ("rigid_width_reduction", "mm", "length"),
    "Rp_top_mm": ("rp_top", "mm", "length"),
    "Rv_top_mm": ("rv_top", "mm", "length"),
    "Ra_top_mm": ("ra_top", "mm", "length"),
    "Rp_bottom_mm": ("rp_bottom", "mm", "length"),
    "Rv_bottom_mm": ("rv_bottom", "mm", "length"),
    "Ra_bottom_mm": ("ra_bottom", "mm", "length"),
    "max_von_mises_top_MPa": ("max_von_mises_top", "MPa", "pressure"),
    "max_von_mises_bottom_MPa": ("max_von_mises_bottom", "MPa", "pressure"),
    "coupling_iterations": ("coupling_iterations", None, None),
    "coupling_converged": ("coupling_converged", None, None),
    "coupling_residual_um": ("coupling_residual", "um", "length"),
    "rock_seconds": ("rock_seconds", None, None),
    # the flow stage (docs/flow.md): k over the whole pore domain between the faces (paper Eq. 7), k*w (Eq. 1)
    "kx_um2": ("kx", "um2", "permeability"),
    "ky_um2": ("ky", "um2", "permeability"),
    "porosity": ("porosity", None, None),
    "conductivity_um2_cm": ("conductivity", "um2*cm", "conductivity"),
    "conductivity_mD_ft": ("conductivity", "mD*ft", "conductivity"),
    "flow_backend_difference": ("flow_backend_difference", None, None),
    # crushing (mechanisms.crushing in the chain): 0 without it
    "grains": ("grains", None, None),
    "crushed_grains": ("crushed_grains", None, None),
    "fragment_volume_fraction": ("fragment_volume_fraction", None, None),
    # flow.directions [x, y]: kx / ky (NaN when only x is solved, the default)
    "anisotropy": ("anisotropy", None, None),
    # fines (mechanisms.fines): the same pack re-solved with the fines cleared, the fines' share of the loss
    "conductivity_without_fines_mD_ft": ("conductivity_without_fines", "mD*ft", "conductivity"),
    # time at the closure pressure (creep with hold:, one row per time; 0 without)
    "hold_time_h": ("hold_time", "h", "time"),
    # the faces before any load (surface:, roughness; 0 for smooth faces), beside the deformed Rp/Rv/Ra above
    "initial_Rp_top_mm": ("initial_rp_top", "mm", "length"),
    "initial_Rv_top_mm": ("initial_rv_top", "mm", "length"),
    "initial_Ra_top_mm": ("initial_ra_top", "mm", "length"),
    "initial_Rp_bottom_mm": ("initial_rp_bottom", "mm", "length"),
    "initial_Rv_bottom_mm": ("initial_rv_bottom", "mm", "length"),
    "initial_Ra_bottom_mm": ("initial_ra_bottom", "mm", "length"),
    # plastic plates (mechanisms.plasticity): rock yielded so far, both plates; 0 elastic plates, NaN rigid ones
    "plastic_volume_m3": ("plastic_volume", None, None),
    # grains pressed through a plate so far (chain/dem.py drops them; 0 almost always)
    "grains_through_plates": ("grains_through_plates", None, None),
}
CSV_COLUMNS = tuple(COLUMNS)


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


def column(summary: RunSummary, name: str) -> list[object]:
    """One CSV column in its display unit, as Python floats, ints and bools."""
    field, unit, dimension = COLUMNS[name]
    values = np.asarray(getattr(summary, field))
    if unit is not None:
        assert dimension is not None
        values = units.convert(values.astype(float), unit, dimension)
    return values.tolist()


def csv_rows(summary: RunSummary) -> list[dict[str, object]]:
    """The results table: one row per closure pressure, the CSV's columns in their display units."""
    columns = {name: column(summary, name) for name in CSV_COLUMNS}
    return [{name: values[i] for name, values in columns.items()} for i in range(len(summary))]


def write_csv(path: Path, summary: RunSummary) -> None:
    """``results.csv``: a header, one row per closure pressure, floats to 6 significant digits."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=CSV_COLUMNS, lineterminator="\n")
    writer.writeheader()
    for row in csv_rows(summary):
        writer.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})
    atomic_write_text(path, buf.getvalue())


def write_h5(path: Path, result: RunResult, summary: RunSummary) -> None:
    """``results.h5``: the case (as read and resolved), versions, the pack, the summary table, every DEM step
    (and its coupling history and final plate state) and the rigid-plate reference."""
    tmp = path.with_name(f".results.h5.{os.getpid()}.tmp")  # two processes may write one run's results
    with h5py.File(tmp, "w") as h5:
        h5.attrs["case_yaml"] = yaml.safe_dump(result.case.source, sort_keys=False)
        h5.attrs["case_resolved"] = json.dumps({k: result.case.section(k) for k in (
            "proppant", "size_distribution", "concentration", "rock", "plates", "closure_pressures", "dem")})
        h5.attrs["created"] = time.strftime("%Y-%m-%dT%H:%M:%S")
        h5.attrs["mechanisms"] = json.dumps(result.mechanisms)  # applied through the chain hooks, and left out
        for key, value in solver_versions().items():
            h5.attrs[f"version_{key}"] = value
        _copy_npz(h5.create_group("pack"), result.pack.path("pack.npz"))
        table = h5.create_group("summary")
        for name in CSV_COLUMNS:
            table.create_dataset(name, data=np.array(column(summary, name)))
        for record in [result.seating, *result.steps]:
            tag = record.name.removeprefix("dem-")
            grp = h5.create_group(f"dem/{tag}")
            grp.attrs["stage_directory"] = str(record.directory)
            _copy_npz(grp, record.path("dem.npz"))
            if result.coupled:
                grp = h5.create_group(f"coupling/{tag}")
                grp.attrs["stage_directory"] = str(record.directory)
                for key, value in record.info.items():
                    if isinstance(value, (bool, int, float, str)):
                        grp.attrs[key] = value
                for name, sub in ((coupling_stage.HISTORY_OUTPUT, "history"), (coupling_stage.ROCK_OUTPUT, "final")):
                    _copy_npz(grp, record.path(name), prefix=f"{sub}/")
        for record in result.reference:
            grp = h5.create_group(f"reference/{record.name.removeprefix('reference-dem-')}")
            grp.attrs["stage_directory"] = str(record.directory)
            grp.attrs["rock"] = "steel"
            _copy_npz(grp, record.path("dem.npz"))
    tmp.replace(path)


def _copy_npz(group: h5py.Group, npz: Path, prefix: str = "") -> None:
    """Every array of an ``.npz`` as a dataset of ``group`` (text as UTF-8 bytes, which HDF5 stores)."""
    with np.load(npz) as data:
        for key in data.files:
            value = data[key]
            if value.dtype.kind == "U":
                value = np.char.encode(value, "utf-8")
            group.create_dataset(f"{prefix}{key}", data=value)
