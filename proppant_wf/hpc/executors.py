"""Executors differ only in how one task command is launched; layout, state and collection are shared.

Layout of a sweep directory::

    <root>/sweep.json            the expanded points
    <root>/points/<name>/case.yaml, task.log, status.json, run/   (run/ is a normal pwf run directory)
    <root>/points/<name>/previous/<hash12>/   a result of the case the point had before (hpc/task.set_aside)
    <root>/stages/               the stage store all points share (run/stages/* link into it)
"""

from __future__ import annotations

import csv
import io
import json
import os
import re
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import jinja2
import numpy as np
import yaml

from proppant_wf.case import CaseError
from proppant_wf.hpc import batch, task
from proppant_wf.hpc.sweep import Sweep
from proppant_wf.hpc.task import run_task
from proppant_wf.workflow.workspace import atomic_write_text

TEMPLATES = Path(__file__).resolve().parent.parent / "templates"


@dataclass(frozen=True)
class PointState:
    name: str
    state: str  # done | failed | changed (finished, but for another case than case.yaml's) | pending
    returncode: int | None
    log_tail: str


def prepare(sweep: Sweep, root: Path) -> list[Path]:
    """Write each point's case file (unchanged files are left alone, so finished runs stay valid).

    A changed case file makes the point's status one of another case (:func:`state`: ``changed``)."""
    root.mkdir(parents=True, exist_ok=True)
    dirs = []
    for point in sweep.points:
        d = root / "points" / point.name
        d.mkdir(parents=True, exist_ok=True)
        _hash_old_status(d)
        text = yaml.safe_dump(point.case_data, sort_keys=False)
        case_file = d / "case.yaml"
        if not case_file.exists() or case_file.read_text() != text:
            atomic_write_text(case_file, text)
        dirs.append(d)
    atomic_write_text(root / "sweep.json", json.dumps({
        "name": sweep.name, "source": str(sweep.path),
        "points": [{"name": p.name, "values": p.values, "hash": p.digest} for p in sweep.points]}, indent=1))
    return dirs


def _hash_old_status(point_dir: Path) -> None:
    """Give a status written before statuses recorded their case the case beside it (what was assumed then),
    before a changed case file replaces that."""
    status = task.read_status(point_dir)
    if status is None or "case_hash" in status or not (point_dir / "case.yaml").exists():
        return
    atomic_write_text(point_dir / task.STATUS, json.dumps(status | {"case_hash": task.case_hash(point_dir),
                                                                    "case": task.read_case(point_dir)}))


def task_command(point_dir: Path) -> list[str]:
    """The one command every executor launches for a point."""
    return [sys.executable, "-m", "proppant_wf.hpc.task", str(point_dir)]


def state(point_dir: Path, tail_lines: int = 5) -> PointState:
    """A point's state from its files: done, failed (with the log's last lines), changed (its status is of
    another case than its ``case.yaml``: to run again) or pending."""
    status = task.read_status(point_dir)
    log = point_dir / "task.log"
    tail = "\n".join(log.read_text(errors="replace").splitlines()[-tail_lines:]) if log.exists() else ""
    if status is None:
        return PointState(point_dir.name, "pending", None, tail)
    rc = status["returncode"]
    if status.get("case_hash") != task.case_hash(point_dir):
        return PointState(point_dir.name, "changed", rc, tail)
    return PointState(point_dir.name, "done" if rc == 0 else "failed", rc, tail)


#: States that ``pwf sweep`` runs again (``--resubmit-failed``: these only; otherwise the pending ones too).
AGAIN = frozenset({"failed", "cancelled", "timeout", "changed"})


class LocalExecutor:
    """Runs the tasks in a pool of worker threads, each waiting on its own `pwf run` process."""

    def __init__(self, jobs: int | None = None) -> None:
        self.jobs = jobs or os.cpu_count() or 1

    def submit(self, point_dirs: list[Path]) -> list[int]:
        with ThreadPoolExecutor(max_workers=self.jobs) as pool:
            return list(pool.map(run_task, point_dirs))


def collect(root: Path) -> list[dict[str, object]]:
    """One row per (point, closure pressure): the swept values, then the run's results.csv columns.

    A point whose result is of another case than its current one (``changed``) gives none."""
    meta = json.loads((root / "sweep.json").read_text())
    rows: list[dict[str, object]] = []
    for point in meta["points"]:
        results = root / "points" / point["name"] / "run" / "results.csv"
        if not results.exists() or state(results.parent.parent).state == "changed":
            continue
        for row in csv.DictReader(io.StringIO(results.read_text())):
            rows.append({"point": point["name"], **point["values"], **row})
    return rows


def write_table(rows: list[dict[str, object]], path: Path) -> None:
    """The collected rows as CSV (columns in first-seen order)."""
    columns: list[str] = []
    for row in rows:
        columns += [k for k in row if k not in columns]
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_text(path, buf.getvalue())


_SAFE_PATH = re.compile(r"[A-Za-z0-9_./+-]+")  # matched whole (fullmatch): no newline can follow a path


class BatchScript:
    """A job-array script for a batch scheduler, rendered from ``templates/<scheduler>/array.sh.j2``.

    Every string that reaches the script is matched whole against a strict pattern first
    (:func:`proppant_wf.hpc.batch.check_batch`), so nothing from a sweep file is ever executed by a shell or
    adds a line to the script.
    """

    scheduler = "slurm"

    def __init__(self, settings: dict[str, object] | None = None) -> None:
        self.settings = batch.check_batch(self.scheduler, settings)

    def render(self, root: Path, point_dirs: list[Path]) -> Path:
        """Write the array script and its points list under ``root/<scheduler>/``; return the script.

        Array index i runs the point on line i+1 of the list, so a resubmission of some points is an
        array 0..n-1 over just those (PBS's ``-J`` takes only ranges).
        """
        for path in [root, *point_dirs, Path(sys.executable)]:
            if not _SAFE_PATH.fullmatch(str(path)):
                raise CaseError(f"path {str(path)!r}: only letters, digits and _ . / + - may reach a batch script")
        # one folder per submission: a pending array keeps reading its own points list
        base = root / self.scheduler
        base.mkdir(parents=True, exist_ok=True)
        folder = base / f"submission-{len(list(base.glob('submission-*'))):03d}"
        folder.mkdir()
        atomic_write_text(folder / "points.txt", "".join(f"{d}\n" for d in point_dirs))
        env = jinja2.Environment(loader=jinja2.FileSystemLoader(TEMPLATES / self.scheduler),
                                 undefined=jinja2.StrictUndefined)
        path = folder / "array.sh"
        script = env.get_template("array.sh.j2").render(
            name=json.loads((root / "sweep.json").read_text())["name"], root=str(root), python=sys.executable,
            folder=str(folder), script=str(path), array=f"0-{len(point_dirs) - 1}" if len(point_dirs) > 1 else "0",
            cpus=self.settings.get("cpus", 1),
            partition=self.settings.get("partition") or self.settings.get("queue"), time=self.settings.get("time"),
            memory=self.settings.get("memory"), account=self.settings.get("account"))
        atomic_write_text(path, script)
        return path


class PbsScript(BatchScript):
    """Writes the PBS Professional array script (``qsub`` it on the cluster); no PBS runs here."""

    scheduler = "pbs"


class SlurmExecutor(BatchScript):
    """Submits the tasks as one Slurm job array (``sbatch``); state comes from ``scontrol``."""

    scheduler = "slurm"

    def submit(self, root: Path, point_dirs: list[Path], hold: bool = False) -> str:
        """Submit the points (all, or e.g. only the failed ones) as one array; return the job id."""
        only = list(point_dirs)
        for d in only:
            task.set_aside(d)
        script = self.render(root, only)
        cmd = ["sbatch", "--parsable"] + (["--hold"] if hold else []) + [str(script)]
        out = subprocess.run(cmd, capture_output=True, text=True, check=False)
        if out.returncode != 0:
            raise RuntimeError(f"sbatch failed: {out.stderr.strip()}")
        job = out.stdout.strip().split(";")[0]
        jobs_file = root / self.scheduler / "jobs.json"
        jobs = json.loads(jobs_file.read_text()) if jobs_file.exists() else []
        jobs.append({"job": job, "points": [d.name for d in only]})
        atomic_write_text(jobs_file, json.dumps(jobs, indent=1))
        return job

    @staticmethod
    def scheduler_states(job: str) -> dict[int, str]:
        """Array task index -> Slurm state (PENDING, RUNNING, COMPLETED, FAILED, CANCELLED, TIMEOUT, ...)."""
        out = subprocess.run(["scontrol", "show", "job", "-o", job], capture_output=True, text=True, check=False)
        states: dict[int, str] = {}
        for line in out.stdout.splitlines():
            fields = dict(f.split("=", 1) for f in line.split() if "=" in f)
            task, state = fields.get("ArrayTaskId", ""), fields.get("JobState", "UNKNOWN")
            for part in task.split(","):
                if "-" in part:
                    lo, hi = part.split("%")[0].split("-")
                    states.update({i: state for i in range(int(lo), int(hi) + 1)})
                elif part.isdigit():
                    states[int(part)] = state
        return states

    @classmethod
    def point_states(cls, root: Path) -> dict[str, str]:
        """Point name -> the scheduler's state of its latest submission (empty if never submitted)."""
        jobs_file = root / cls.scheduler / "jobs.json"
        if not jobs_file.exists():
            return {}
        view: dict[str, str] = {}
        for entry in json.loads(jobs_file.read_text()):  # later submissions override earlier ones
            states = cls.scheduler_states(entry["job"])
            for index, name in enumerate(entry["points"]):
                view[name] = states.get(index, view.get(name, "UNKNOWN"))
        return view


# Slurm states of a task that ended without writing status.json, and what `pwf status` calls them.
_ENDED = {"CANCELLED": "cancelled", "TIMEOUT": "timeout", "DEADLINE": "timeout", "FAILED": "failed",
          "NODE_FAIL": "failed", "OUT_OF_MEMORY": "failed", "BOOT_FAIL": "failed", "PREEMPTED": "cancelled",
          "COMPLETED": "failed"}
_WAITING = {"PENDING": "queued", "CONFIGURING": "queued", "REQUEUED": "queued", "RUNNING": "running",
            "COMPLETING": "running", "SUSPENDED": "queued"}
FINISHED = {"done", "failed", "cancelled", "timeout"}


def combined_state(point_dir: Path, scheduler_state: str | None) -> PointState:
    """The point's own files first (done/failed), else what the scheduler says of its task."""
    own = state(point_dir)
    if own.state != "pending" or scheduler_state is None:
        return own
    name = _ENDED.get(scheduler_state) or _WAITING.get(scheduler_state, "pending")
    return PointState(own.name, name, None, own.log_tail)


def wait(root: Path, point_dirs: list[Path], timeout: float, poll: float = 0.5) -> list[PointState]:
    """Wait until every point is finished (done, failed, cancelled or timed out) or ``timeout`` s pass."""
    import time

    deadline = time.time() + timeout
    while True:
        view = SlurmExecutor.point_states(root)
        states = [combined_state(d, view.get(d.name)) for d in point_dirs]
        if all(s.state in FINISHED for s in states) or time.time() > deadline:
            return states
        time.sleep(poll)


def write_collection(rows: list[dict[str, object]], root: Path, swept: list[str]) -> list[Path]:
    """The collected table as ``collected.csv`` and ``collected.h5``, and one PNG per swept parameter
    (against width, and against embedment and conductivity where the runs report them)."""
    import h5py
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    write_table(rows, root / "collected.csv")
    with h5py.File(root / ".collected.h5.tmp", "w") as h5:
        columns: list[str] = []
        for row in rows:
            columns += [k for k in row if k not in columns]
        for col in columns:
            values = [str(r.get(col, "")) for r in rows]
            try:
                h5.create_dataset(col, data=np.array([float(v) for v in values]))
            except ValueError:
                h5.create_dataset(col, data=np.array(values, dtype=h5py.string_dtype()))
    (root / ".collected.h5.tmp").replace(root / "collected.h5")
    outputs = [root / "collected.csv", root / "collected.h5"]
    quantities = [q for q in ("width_mm", "embedment_depth_mm", "conductivity_mD_ft") if rows and q in rows[0]]
    for field_path in swept:
        fig, axes = plt.subplots(1, len(quantities), figsize=(4.2 * len(quantities), 3.6), squeeze=False)
        for ax, q in zip(axes[0], quantities, strict=True):
            by_pressure: dict[str, list[tuple[float, float]]] = {}
            for r in rows:
                x = _number(r.get(field_path))
                y = _number(r.get(q))
                if x is not None and y is not None:
                    by_pressure.setdefault(str(r.get("closure_pressure_MPa")), []).append((x, y))
            for pressure, pts in sorted(by_pressure.items(), key=lambda kv: float(kv[0])):
                pts.sort()
                ax.plot([p[0] for p in pts], [p[1] for p in pts], "o-", label=f"{pressure} MPa")
            ax.set_xlabel(field_path)
            ax.set_ylabel(q.replace("_", " "))
            ax.grid(alpha=0.3)
        axes[0][0].legend(fontsize=7)
        fig.tight_layout()
        path = root / f"collected_{field_path.replace('.', '_')}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        outputs.append(path)
    return outputs


def _number(value: object) -> float | None:
    """A swept value or result as a number (the number of a quantity with units), else None."""
    if value is None:
        return None
    try:
        return float(str(value).split()[0])
    except ValueError:
        return None
