"""The run's results, all from one SI summary of the run (:mod:`.summary`):

- :mod:`.files`: ``results.csv`` (one row per closure pressure, in the lab's units) and ``results.h5``
  (everything, with provenance);
- :mod:`.plots`: ``width.png``, ``conductivity.png`` and maps of the contact faces (``maps/faces_<step>.png``,
  coupled runs);
- :mod:`.vtk`: grains and plates for ParaView / pyvista.

Widths (docs/coupling.md): ``width_mm`` is the fracture width that flow sees, the aperture (the mean gap
between the deformed contact faces); ``transducer_width_mm`` is the change of the distance between the plates'
far faces, as a conductivity cell's transducers measure it (it includes the elastic compression of the plate
bodies). Without the coupling (rigid plates with Hertz contacts) the two are the same.
"""

from __future__ import annotations

from proppant_wf.results import files, plots, vtk
from proppant_wf.results.files import CSV_COLUMNS, csv_rows, solver_versions
from proppant_wf.results.summary import RunSummary, summarize
from proppant_wf.results.vtk import vtk_deformed_plates, vtk_plates, vtk_points
from proppant_wf.workflow.record import RunResult
from proppant_wf.workflow.workspace import atomic_write_text, data_hash

__all__ = ["CSV_COLUMNS", "RESULT_FILES", "RunSummary", "csv_rows", "rows", "solver_versions", "summarize",
           "vtk_deformed_plates", "vtk_plates", "vtk_points", "write"]

RESULT_FILES = ("results.csv", "results.h5", "width.png")


def rows(result: RunResult) -> list[dict[str, object]]:
    """One row per closure pressure, in the CSV's columns and units (see :func:`.files.csv_rows`)."""
    return csv_rows(summarize(result))


def write(result: RunResult) -> None:
    """Write all result files into the run directory (each atomically)."""
    root = result.workspace.root
    # the result files depend only on the stages' outputs and the mechanisms' record: skip the rewrite when
    # none changed
    key = data_hash({"stages": {r.name: r.outputs for r in result.records}, "mechanisms": result.mechanisms})
    stamp = root / "results.key"
    if stamp.exists() and stamp.read_text() == key and all((root / f).exists() for f in RESULT_FILES):
        return
    summary = summarize(result)
    files.write_csv(root / "results.csv", summary)
    files.write_h5(root / "results.h5", result, summary)
    plots.plot_width(root / "width.png", summary)
    if summary.has_flow:
        plots.plot_conductivity(root / "conductivity.png", summary)
    if summary.coupled:
        plots.plot_faces(root / "maps", result)
    vtk.write_vtk(root / "vtk", result)
    atomic_write_text(stamp, key)
