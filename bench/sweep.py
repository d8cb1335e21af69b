"""Benchmark: a 20-point sweep of a tiny case on the local pool and as one Slurm job array.

    .venv/bin/python bench/sweep.py

Starts its own single-node Slurm (scripts/slurm_cluster.sh), runs the same 20 points both ways with 2
points made to fail, resubmits the failed ones, collects, and prints the wall times, the sum of the
tasks' own times, and the scheduler overhead per task ((array wall x cores - task time) / tasks).
"""

from __future__ import annotations

import json
import os
import subprocess
import tempfile
import time
from pathlib import Path

import yaml

from proppant_wf.hpc import executors, sweep

ROOT = Path(__file__).resolve().parent.parent
BASE = {"proppant": {"type": "ceramic", "sieve": "20/40"},
        "plates": {"length_x": "2.4 mm", "length_y": "2.4 mm", "thickness": "5 mm"},
        "closure_pressures": ["6.9 MPa", "27.6 MPa"]}


def make(tmp: Path, name: str) -> tuple[sweep.Sweep, list[Path], Path]:
    (tmp / "base.yaml").write_text(yaml.safe_dump(BASE))
    moduli = [f"{e:g} GPa" for e in (0.5, 1, 2, 5, 10)]
    (tmp / f"{name}.yaml").write_text(yaml.safe_dump({"name": name, "base": "base.yaml", "grid": {
        "rock.youngs_modulus": moduli, "dem.seed": [1, 2, 3, 4]}}, sort_keys=False))
    s = sweep.load(tmp / f"{name}.yaml")
    root = tmp / name
    dirs = executors.prepare(s, root)
    for d in dirs[3:5]:  # two points made to fail
        d.joinpath("case.yaml").write_text(d.joinpath("case.yaml").read_text().replace("GPa", "TPa"))
    return s, dirs, root


def repair(dirs: list[Path]) -> None:
    for d in dirs[3:5]:
        d.joinpath("case.yaml").write_text(d.joinpath("case.yaml").read_text().replace("TPa", "GPa"))


def task_seconds(dirs: list[Path]) -> float:
    total = 0.0
    for d in dirs:
        s = json.loads((d / "status.json").read_text())
        total += s["finished"] - s["started"]
    return total


def main() -> None:
    cores = os.cpu_count() or 1
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        _, dirs, root = make(tmp, "local_sweep")
        t = time.perf_counter()
        codes = executors.LocalExecutor().submit(dirs)
        repair(dirs)
        executors.LocalExecutor().submit([d for d, c in zip(dirs, codes, strict=True) if c != 0])
        local = time.perf_counter() - t
        local_rows = len(executors.collect(root))

        state = tmp / "slurm-state"
        conf = subprocess.run(["bash", str(ROOT / "scripts/slurm_cluster.sh"), "start", str(state)],
                              check=True, capture_output=True, text=True).stdout.split()[-1]
        os.environ["SLURM_CONF"] = conf
        try:
            _, sdirs, sroot = make(tmp, "slurm_sweep")
            slurm = executors.SlurmExecutor({"cpus": 1})
            t = time.perf_counter()
            slurm.submit(sroot, sdirs)
            first = executors.wait(sroot, sdirs, 900)
            failed = [d for d, s in zip(sdirs, first, strict=True) if s.state != "done"]
            repair(sdirs)
            slurm.submit(sroot, failed)
            executors.wait(sroot, sdirs, 900)
            wall = time.perf_counter() - t
            rows = len(executors.collect(sroot))
            busy = task_seconds(sdirs)
        finally:
            subprocess.run(["bash", str(ROOT / "scripts/slurm_cluster.sh"), "stop", str(state)], check=True)
    n = len(dirs)
    print(f"20-point sweep (2 failing, resubmitted), {cores} cores")
    print(f"  local pool: {local:.1f} s, {local_rows} rows collected")
    print(f"  slurm array: {wall:.1f} s, {rows} rows collected, {len(failed)} failed first and resubmitted")
    print(f"  slurm/local wall ratio {wall / local:.2f}; task time {busy:.1f} s; "
          f"scheduler overhead per task {(wall * cores - busy) / n:.2f} s")


if __name__ == "__main__":
    main()
