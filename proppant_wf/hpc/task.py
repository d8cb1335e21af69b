"""One sweep task: ``python -m proppant_wf.hpc.task POINT_DIR`` runs ``pwf run`` on the point's case.

Every executor launches exactly this command, so the stage cache makes a resubmission redo only
what is not done. The task writes ``task.log`` (the run's output) and, at the end, ``status.json``
(exit code, times and the hash of the case it ran) atomically; a task without ``status.json`` is running,
queued or was killed. A status is of one case: when the point's ``case.yaml`` has changed since (an edited sweep
file or base case), the point is run again, and the result of the old case is first set aside under
``previous/<hash12>/`` (:func:`set_aside`), never overwritten.
All points of a sweep share one stage store, ``<sweep dir>/stages`` (``pwf run --stage-store``), so points
that differ only downstream (e.g. in ``flow.voxel``) compute their pack and DEM stages once.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import yaml

from proppant_wf.chain import solver_process
from proppant_wf.workflow.workspace import atomic_write_text, data_hash

STATUS = "status.json"
PREVIOUS = "previous"  # <point>/previous/<hash12>/: the results of the cases the point ran before
_SET_ASIDE = (STATUS, "task.log", "run")  # what belongs to one case's run of the point


def stage_store(point_dir: Path) -> Path | None:
    """The sweep's shared stage store for a point at ``<sweep dir>/points/<name>`` (None elsewhere)."""
    point_dir = Path(point_dir).absolute()
    return point_dir.parent.parent / "stages" if point_dir.parent.name == "points" else None


def run_command(point_dir: Path) -> list[str]:
    """The ``pwf run`` command of a point (built here: nothing from the sweep file names a program)."""
    store = stage_store(point_dir)
    return [sys.executable, "-m", "proppant_wf.cli", "run", str(point_dir / "case.yaml"),
            "--out", str(point_dir / "run"), *(["--stage-store", str(store)] if store else [])]


def read_case(point_dir: Path) -> Any:
    """The point's case mapping from ``case.yaml`` (None: no file; its text where it is not YAML, so that a
    hash of it still changes with it)."""
    case_file = Path(point_dir) / "case.yaml"
    if not case_file.exists():
        return None
    text = case_file.read_text()
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError:
        return text


def case_hash(point_dir: Path) -> str | None:
    """SHA-256 of the point's case mapping (:func:`read_case`) as canonical JSON (None: no case file).

    Its first 12 characters are the point's digest of ``pwf sweep --dry-run``: the mapping read back from
    the YAML is the one the sweep expanded."""
    case = read_case(point_dir)
    return None if case is None else data_hash(case)


def read_status(point_dir: Path) -> dict[str, Any] | None:
    """The point's ``status.json`` (None: none)."""
    status = Path(point_dir) / STATUS
    return json.loads(status.read_text()) if status.exists() else None


def set_aside(point_dir: Path) -> Path | None:
    """Clear a point's status before it runs again. A status of the case in ``case.yaml`` (a failed attempt) is
    dropped, its run folder reused; a status of another case moves with that case's ``task.log`` and ``run/``
    (and its case, where the status has it) to ``previous/<hash12>/`` (``-2``, ``-3``, ... when that is taken).
    Returns the folder they moved to (None: nothing moved)."""
    point_dir = Path(point_dir)
    status = read_status(point_dir)
    if status is None:
        return None
    if status.get("case_hash") == case_hash(point_dir):
        (point_dir / STATUS).unlink()
        return None
    key = str(status.get("case_hash") or "unhashed")[:12]
    dest = point_dir / PREVIOUS / key
    n = 1
    while dest.exists():
        n += 1
        dest = point_dir / PREVIOUS / f"{key}-{n}"
    dest.mkdir(parents=True)
    for name in _SET_ASIDE:
        if (point_dir / name).exists():
            _move_keeping_links(point_dir / name, dest / name)
    if "case" in status:
        atomic_write_text(dest / "case.yaml", yaml.safe_dump(status["case"], sort_keys=False))
    return dest


def _move_keeping_links(src: Path, dest: Path) -> None:
    """Move ``src`` to ``dest`` and re-point the symbolic links under it (``run/stages/*``: relative links into
    the sweep's stage store) so that each still reaches what it did."""
    src, dest = src.absolute(), dest.absolute()
    os.replace(src, dest)
    if not dest.is_dir() or dest.is_symlink():
        return
    for folder, dirs, files in os.walk(dest):
        for name in [*dirs, *files]:
            link = Path(folder) / name
            if not link.is_symlink():
                continue
            written = os.readlink(link)
            target = Path(os.path.normpath(src / link.parent.relative_to(dest) / written))
            inside = target == src or src in target.parents  # a link within the moved folder moves with it
            if inside:
                target = dest / target.relative_to(src)
            elif os.path.isabs(written):
                continue  # an absolute link to elsewhere still reaches it
            link.unlink()
            link.symlink_to(target if os.path.isabs(written) else os.path.relpath(target, link.parent))


def run_task(point_dir: Path) -> int:
    """Run the point's case into ``point_dir/run``; return the exit code of ``pwf run``.

    ``status.json`` records the case's hash and mapping (:func:`case_hash`), read before ``pwf run`` starts."""
    point_dir = Path(point_dir)
    status = point_dir / STATUS
    set_aside(point_dir)
    case = read_case(point_dir)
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
    atomic_write_text(status, json.dumps({"returncode": returncode, "started": started, "finished": time.time(),
                                          "case_hash": None if case is None else data_hash(case), "case": case}))
    return returncode


if __name__ == "__main__":
    with solver_process.ending_solvers_on_signals():  # scancel's SIGTERM ends the point's pwf run too
        sys.exit(run_task(Path(sys.argv[1])))
