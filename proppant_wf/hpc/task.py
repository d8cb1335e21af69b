"""One sweep task: ``python -m proppant_wf.hpc.task POINT_DIR`` runs ``pwf run`` on the point's case.

Every executor launches exactly this command, so the stage cache makes a resubmission redo only
what is not done. The task writes ``task.log`` (the run's output) and, at the end, ``status.json``
(exit code and times) atomically; a task without ``status.json`` is running, queued or was killed.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

from proppant_wf.workflow.workspace import atomic_write_text


def run_task(point_dir: Path) -> int:
    """Run the point's case into ``point_dir/run``; return the exit code of ``pwf run``."""
    point_dir = Path(point_dir)
    status = point_dir / "status.json"
    status.unlink(missing_ok=True)
    started = time.time()
    with open(point_dir / "task.log", "a") as log:
        log.write(f"--- task started {time.strftime('%Y-%m-%dT%H:%M:%S')}\n")
        log.flush()
        proc = subprocess.run([sys.executable, "-m", "proppant_wf.cli", "run", str(point_dir / "case.yaml"),
                               "--out", str(point_dir / "run")], stdout=log, stderr=subprocess.STDOUT, check=False)
    atomic_write_text(status, json.dumps({"returncode": proc.returncode, "started": started,
                                          "finished": time.time()}))
    return proc.returncode


if __name__ == "__main__":
    sys.exit(run_task(Path(sys.argv[1])))
