"""One sweep task: ``python -m proppant_wf.hpc.task POINT_DIR`` runs ``pwf run`` on the point's case.

Every executor launches exactly this command, so the stage cache makes a resubmission redo only
what is not done. The task writes ``task.log`` (the run's output) and, at the end, ``status.json``
(exit code and times) atomically; a task without ``status.json`` is running, queued or was killed.
All points of a sweep share one stage store, ``<sweep dir>/stages`` (``pwf run --stage-store``), so points
that differ only downstream (e.g. in ``flow.voxel``) compute their pack and DEM stages once.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

from proppant_wf.chain import solver_process
from proppant_wf.workflow.workspace import atomic_write_text


def stage_store(point_dir: Path) -> Path | None:
    """The sweep's shared stage store for a point at ``<sweep dir>/points/<name>`` (None elsewhere)."""
    point_dir = Path(point_dir).absolute()
    return point_dir.parent.parent / "stages" if point_dir.parent.name == "points" else None


def run_command(point_dir: Path) -> list[str]:
    """The ``pwf run`` command of a point (built here: nothing from the sweep file names a program)."""
    store = stage_store(point_dir)
    return [sys.executable, "-m", "proppant_wf.cli", "run", str(point_dir / "case.yaml"),
            "--out", str(point_dir / "run"), *(["--stage-store", str(store)] if store else [])]


def run_task(point_dir: Path) -> int:
    """Run the point's case into ``point_dir/run``; return the exit code of ``pwf run``."""
    point_dir = Path(point_dir)
    status = point_dir / "status.json"
    status.unlink(missing_ok=True)
    started = time.time()
    with open(point_dir / "task.log", "a") as log:
        log.write(f"--- task started {time.strftime('%Y-%m-%dT%H:%M:%S')}\n")
        log.flush()
        # like a solver: its own process group, ended with the task (a signal, or the task killed outright)
        proc = subprocess.Popen(run_command(point_dir), stdout=log, stderr=subprocess.STDOUT,
                                **solver_process.child_options())
        with solver_process.tracked(proc):
            try:
                returncode = proc.wait()
            except BaseException:
                solver_process.kill_group(proc)
                proc.wait()
                raise
    atomic_write_text(status, json.dumps({"returncode": returncode, "started": started,
                                          "finished": time.time()}))
    return returncode


if __name__ == "__main__":
    with solver_process.ending_solvers_on_signals():  # scancel's SIGTERM ends the point's pwf run too
        sys.exit(run_task(Path(sys.argv[1])))
