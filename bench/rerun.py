"""Benchmark: the time of an unchanged rerun of `pwf run` against the first run, measured in one go.

    .venv/bin/python bench/rerun.py [case.yaml]

Prints both wall times and their ratio (target: the rerun under 10 % of the first run).
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def timed_run(case: Path, out: Path) -> float:
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "proppant_wf.cli", "run", str(case), "--out", str(out), "--quiet"],
                   check=True)
    return time.perf_counter() - start


def main() -> None:
    case = Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "cases" / "quick_monolayer.yaml"
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        first = timed_run(case, out)
        again = timed_run(case, out)
    print(f"case {case.name}: first run {first:.2f} s, unchanged rerun {again:.2f} s, ratio {again / first:.3f}")


if __name__ == "__main__":
    main()
