"""The run's results, all from one SI summary of the run (:mod:`.summary`):

- :mod:`.files`: ``results.csv`` (one row per closure pressure, in the lab's units) and ``results.h5``
  (everything, with provenance);
- :mod:`.plots`: ``width.png``, ``conductivity.png``, maps of the contact faces (``maps/faces_<step>.png``,
  coupled runs) and of the mid-plane flow speed (``maps/flow_<step>.png``);
- :mod:`.vtk`: grains, plates and pore space with the flow field for ParaView / pyvista, one ``vtk/run.pvd``
  time series over the closure pressures;
- :mod:`.render`: a 3-D picture per closure pressure (``renders/pack_<step>.png``), drawn off-screen.

Widths (docs/coupling.md): ``width_mm`` is the fracture width that flow sees, the aperture (the mean gap
between the deformed contact faces); ``transducer_width_mm`` is the change of the distance between the plates'
far faces, as a conductivity cell's transducers measure it (it includes the elastic compression of the plate
bodies). Without the coupling (rigid plates with Hertz contacts) the two are the same.
"""

from __future__ import annotations

import sys

from proppant_wf.case import units
from proppant_wf.results import files, plots, vtk
from proppant_wf.results.files import CSV_COLUMNS, csv_rows, solver_versions
from proppant_wf.results.summary import RunSummary, summarize
from proppant_wf.workflow.record import RunResult
from proppant_wf.workflow.workspace import atomic_write_text, data_hash

__all__ = ["CSV_COLUMNS", "RESULT_FILES", "RunSummary", "csv_rows", "rows", "solver_versions", "summarize", "write"]

RESULT_FILES = ("results.csv", "results.h5", "width.png", "vtk/run.pvd")
INCOMPLETE = " (renderings skipped)"  # marks a stamp whose run has no 3-D pictures yet: the next run retries


def rows(result: RunResult) -> list[dict[str, object]]:
    """One row per closure pressure, in the CSV's columns and units (see :func:`.files.csv_rows`)."""
    return csv_rows(summarize(result))


def write(result: RunResult, views: bool = True) -> None:
    """Write all result files into the run directory (each atomically).

    The VTK files and the 3-D pictures need pyvista and (the pictures) an OpenGL; without them the run's
    other files are written and one line on stderr says what was skipped. ``views=False`` leaves them out on
    purpose (the evidence loop's many chain runs); the stamp then marks the run incomplete, so that a later
    ``pwf run`` of it draws them."""
    root = result.workspace.root
    # the result files depend only on the stages' outputs and the mechanisms' record: skip the rewrite when
    # none changed
    key = data_hash({"stages": {r.name: r.outputs for r in result.records}, "mechanisms": result.mechanisms})
    stamp = root / "results.key"
    # without views an incomplete stamp will do (the evidence loop's cached reruns write nothing)
    done = {key} if views else {key, key + INCOMPLETE}
    needed = RESULT_FILES if views else tuple(f for f in RESULT_FILES if not f.startswith("vtk/"))
    if stamp.exists() and stamp.read_text() in done and all((root / f).exists() for f in needed):
        return
    summary = summarize(result)
    files.write_csv(root / "results.csv", summary)
    files.write_h5(root / "results.h5", result, summary)
    plots.plot_width(root / "width.png", summary)
    if summary.has_flow:
        plots.plot_conductivity(root / "conductivity.png", summary)
        plots.plot_flow(root / "maps", result)
    if summary.coupled:
        plots.plot_faces(root / "maps", result)
    skipped = _pictures(result, summary) if views else "VTK files and 3-D renderings not asked for"
    if skipped and views:
        print(f"pwf: note: {skipped}", file=sys.stderr, flush=True)
    atomic_write_text(stamp, key + (INCOMPLETE if skipped else ""))


def _pictures(result: RunResult, summary: RunSummary) -> str | None:
    """The VTK files and the 3-D pictures; what was skipped and why (None: all written)."""
    # imported here: `python -m proppant_wf.results.render` (the child that draws) must not find it imported
    from proppant_wf.results import render

    root = result.workspace.root
    try:
        frames = vtk.write_vtk(root / "vtk", result)
    except ImportError:
        return "VTK files and 3-D renderings skipped: pyvista is not installed (pip install 'proppant_wf[solvers]')"
    steps = frames[1:]  # the closure pressures (the seating step has no picture)
    jobs = [{"png": str(root / "renders" / f"pack_{f.tag}.png"), "title": _title(summary, n),
             "grains": str(f.grains), "plates": str(f.plates), "pore": None if f.pore is None else str(f.pore),
             "coupled": summary.coupled} for n, f in enumerate(steps)]
    reason = render.render_frames(jobs)
    return None if reason is None else f"3-D renderings skipped: {reason}"


def _title(summary: RunSummary, n: int) -> str:
    """The 3-D picture's caption: case, pressure (MPa, psi), aperture and k."""
    p = float(summary.closure_pressure[n])
    text = (f"{summary.case_name}: {units.format_quantity(p, 'MPa', 'pressure')} "
            f"({units.format_quantity(p, 'psi', 'pressure')}), aperture "
            f"{units.convert(float(summary.aperture[n]), 'mm', 'length'):.4g} mm")
    k = float(summary.permeability[n])
    return text + (f", k {units.convert(k, 'um2', 'permeability'):.4g} µm²" if k == k else "")
