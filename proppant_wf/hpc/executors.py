"""Executors differ only in how one task command is launched; layout, state and collection are shared.

Layout of a sweep directory::

    <root>/sweep.json            the expanded points
    <root>/points/<name>/case.yaml, task.log, status.json, run/   (run/ is a normal pwf run directory)
"""

from __future__ import annotations

import csv
import io
import json
import os
import sys
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import yaml

from ..workspace import atomic_write_text
from .sweep import Sweep
from .task import run_task


@dataclass(frozen=True)
class PointState:
    name: str
    state: str  # done | failed | pending
    returncode: int | None
    log_tail: str


def prepare(sweep: Sweep, root: Path) -> list[Path]:
    """Write each point's case file (unchanged files are left alone, so finished runs stay valid)."""
    root.mkdir(parents=True, exist_ok=True)
    dirs = []
    for point in sweep.points:
        d = root / "points" / point.name
        d.mkdir(parents=True, exist_ok=True)
        text = yaml.safe_dump(point.case_data, sort_keys=False)
        case_file = d / "case.yaml"
        if not case_file.exists() or case_file.read_text() != text:
            atomic_write_text(case_file, text)
        dirs.append(d)
    atomic_write_text(root / "sweep.json", json.dumps({
        "name": sweep.name, "source": str(sweep.path),
        "points": [{"name": p.name, "values": p.values, "hash": p.digest} for p in sweep.points]}, indent=1))
    return dirs


def task_command(point_dir: Path) -> list[str]:
    """The one command every executor launches for a point."""
    return [sys.executable, "-m", "proppant_wf.hpc.task", str(point_dir)]


def state(point_dir: Path, tail_lines: int = 5) -> PointState:
    """A point's state from its files: done, failed (with the log's last lines) or pending."""
    status = point_dir / "status.json"
    log = point_dir / "task.log"
    tail = "\n".join(log.read_text(errors="replace").splitlines()[-tail_lines:]) if log.exists() else ""
    if not status.exists():
        return PointState(point_dir.name, "pending", None, tail)
    rc = json.loads(status.read_text())["returncode"]
    return PointState(point_dir.name, "done" if rc == 0 else "failed", rc, tail)


class LocalExecutor:
    """Runs the tasks in a pool of worker threads, each waiting on its own `pwf run` process."""

    def __init__(self, jobs: int | None = None) -> None:
        self.jobs = jobs or os.cpu_count() or 1

    def submit(self, point_dirs: list[Path]) -> list[int]:
        with ThreadPoolExecutor(max_workers=self.jobs) as pool:
            return list(pool.map(run_task, point_dirs))


def collect(root: Path) -> list[dict[str, object]]:
    """One row per (point, closure pressure): the swept values, then the run's results.csv columns."""
    meta = json.loads((root / "sweep.json").read_text())
    rows: list[dict[str, object]] = []
    for point in meta["points"]:
        results = root / "points" / point["name"] / "run" / "results.csv"
        if not results.exists():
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
