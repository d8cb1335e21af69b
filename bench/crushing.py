"""Benchmark: the cost of crushing in the solver chain, per closure pressure, as a ratio to the same DEM steps
without crushing, measured in one go on the same pack.

    .venv/bin/python bench/crushing.py [--length MM] [--sieve 20/40]

A sand monolayer between rigid sandstone plates (coupling and flow off: the DEM's own cost), run once without
and once with ``mechanisms: {crushing: {}}``. Prints, per pressure, the DEM seconds of both, their ratio, the
cascade rounds and the grains that broke.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from proppant_wf.case import from_dict  # noqa: E402
from proppant_wf.workflow import pipeline  # noqa: E402


def sand_case(length_mm: float, sieve: str, crushing: bool):
    data = {"name": "bench_crushing", "proppant": {"type": "sand", "sieve": sieve}, "rock": "sandstone_2h",
            "plates": {"length_x": f"{length_mm} mm", "length_y": f"{length_mm} mm", "thickness": "5 mm"},
            "closure_pressures": ["6.9 MPa", "13.8 MPa", "27.6 MPa", "41.4 MPa"],
            "coupling": {"enabled": False}, "flow": {"enabled": False}}
    return from_dict(data | ({"mechanisms": {"crushing": {}}} if crushing else {}))


def per_pressure(root: Path, result) -> list[tuple[float, float, int, int]]:
    """(pressure, DEM seconds of all its stages, cascade rounds, grains broken) per closure pressure."""
    rows = []
    stages = sorted(root.glob("stages/dem-p*"))
    for n, step in enumerate(result.steps):
        mine = [s for s in stages if s.name.startswith(f"dem-p{n + 1}-")]  # the first hold and its rounds
        seconds = sum(float(json.loads((s / "done.json").read_text()).get("seconds", 0.0))
                      for s in mine if (s / "done.json").exists())
        rows.append((step.info["closure_pressure"], seconds, int(step.info.get("round", 0)),
                     int(step.info.get("grains_deleted", 0))))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--length", type=float, default=4.0, help="plate side, mm (default 4)")
    parser.add_argument("--sieve", default="20/40")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        timings = {}
        for crushing in (False, True):
            out = Path(tmp) / ("crushing" if crushing else "plain")
            result = pipeline.run(sand_case(args.length, args.sieve, crushing), out, pipeline.Progress(quiet=True))
            timings[crushing] = per_pressure(out, result)
    print(f"sand {args.sieve} monolayer, {args.length:g} x {args.length:g} mm, rigid plates")
    print("pressure MPa | DEM s plain | DEM s crushing | ratio | rounds | grains broken")
    for (p, plain, _, _), (_, crush, rounds, broken) in zip(timings[False], timings[True], strict=True):
        print(f"{p / 1e6:12.1f} | {plain:11.2f} | {crush:14.2f} | {crush / plain:5.2f} | {rounds:6d} | {broken:d}")


if __name__ == "__main__":
    main()
