"""Benchmark: one fast-model curve (four closure pressures) with the mechanisms the evidence loop fits most,
against the same curve without mechanisms, measured in the same run.

    .venv/bin/python bench/fast_model.py [--repeat 200]

Cases: a paper-scale (10 x 10 mm) 20/40 sand monolayer on ``sandstone_2h`` (polydisperse: its crushing is judged
grain by grain, models/fast.py) and the same ceramic monolayer. Prints the milliseconds per curve and their ratio
to the curve without mechanisms: the cost the evidence loop pays per likelihood evaluation.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from proppant_wf import case as case_mod  # noqa: E402
from proppant_wf import mechanisms as mech_mod  # noqa: E402
from proppant_wf.models import fast  # noqa: E402

SETS = {"none": {}, "crushing": {"crushing": {}},
        "crushing + fines + softening": {"crushing": {}, "fines": {}, "softening": {"soak_time": "21 d"}}}


def per_curve(case, mechanisms, repeat: int) -> float:
    """Seconds per fast-model curve of ``case`` with ``mechanisms`` (after one warm-up call)."""
    fast.predict(case, mechanisms=mechanisms)
    start = time.perf_counter()
    for _ in range(repeat):
        fast.predict(case, mechanisms=mechanisms)
    return (time.perf_counter() - start) / repeat


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=200)
    args = parser.parse_args()
    for proppant in ("sand", "ceramic"):
        case = case_mod.from_dict({"proppant": {"type": proppant, "sieve": "20/40"}, "rock": "sandstone_2h",
                                   "plates": {"length_x": "10 mm", "length_y": "10 mm", "thickness": "5 mm"}})
        reference = None
        for label, sections in SETS.items():
            seconds = per_curve(case, mech_mod.resolve(case, sections), args.repeat)
            reference = reference or seconds
            print(f"{proppant:8s} {label:30s} {seconds * 1e3:8.2f} ms per curve   x{seconds / reference:6.2f}")


if __name__ == "__main__":
    main()
