"""Benchmark: the cost of rough faces in the DEM, as the ratio of LIGGGHTS seconds per step between rough and
smooth rigid plates, measured in one go on the same pack.

    .venv/bin/python bench/rough_faces.py [--length MM] [--rms UM] [--short-cutoff MM]

A 20/40 ceramic monolayer between rigid sandstone plates (coupling and flow off: the DEM's own cost) at 13.8
and 27.6 MPa, run three times: smooth on the default plate grid (``dem.plate_cells`` 8), smooth on the grid the
rough faces need (4 cells per short cutoff), and with ``surface: {type: self_affine}``. Prints per run the
plate triangles, the DEM steps and seconds of every step (seating included), the seconds per 1000 steps, their
ratio to the default smooth run, and the widths.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from proppant_wf.case import from_dict  # noqa: E402
from proppant_wf.physics import surfaces  # noqa: E402
from proppant_wf.workflow import pipeline  # noqa: E402


def ceramic_case(length_mm: float, surface: dict | None, plate_cells: int | None):
    data = {"name": "bench_rough", "proppant": {"type": "ceramic", "sieve": "20/40"}, "rock": "sandstone_2h",
            "plates": {"length_x": f"{length_mm} mm", "length_y": f"{length_mm} mm", "thickness": "5 mm"},
            "closure_pressures": ["13.8 MPa", "27.6 MPa"], "coupling": {"enabled": False},
            "flow": {"enabled": False}}
    if surface:
        data["surface"] = surface
    if plate_cells:
        data["dem"] = {"plate_cells": plate_cells}
    return from_dict(data)


def measure(case, out: Path) -> dict[str, float]:
    result = pipeline.run(case, out, pipeline.Progress(quiet=True))
    records = [result.seating, *result.steps]
    steps = sum(int(r.info["steps"]) for r in records)
    seconds = sum(float(r.info["liggghts_seconds"]) for r in records)
    return {"triangles": 2 * 2 * case.dem.plate_cells**2, "steps": steps, "seconds": seconds,
            "per_kstep": 1e3 * seconds / steps, "initial": float(result.seating.info["width"]),
            "widths": [float(r.info["width"]) for r in result.steps]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--length", type=float, default=4.0, help="plate side, mm (default 4)")
    parser.add_argument("--rms", type=float, default=30.0, help="RMS height, um (default 30)")
    parser.add_argument("--short-cutoff", type=float, default=0.5, help="short cutoff, mm (default 0.5)")
    args = parser.parse_args()
    rough = {"type": "self_affine", "rms": f"{args.rms:g} um", "short_cutoff": f"{args.short_cutoff:g} mm",
             "long_cutoff": f"{args.length:g} mm", "seed": 1}
    cells = surfaces.required_cells(args.length * 1e-3, args.short_cutoff * 1e-3)
    runs = {"smooth, default grid": (None, None), f"smooth, {cells}-cell grid": (None, cells),
            "rough": (rough, None)}
    got = {}
    with tempfile.TemporaryDirectory() as tmp:
        for n, (label, (surface, plate_cells)) in enumerate(runs.items()):
            got[label] = measure(ceramic_case(args.length, surface, plate_cells), Path(tmp) / f"run{n}")
    base = got["smooth, default grid"]["per_kstep"]
    print(f"ceramic 20/40 monolayer, {args.length:g} x {args.length:g} mm, rigid plates, rough: RMS {args.rms:g} um, "
          f"short cutoff {args.short_cutoff:g} mm")
    print("run | wall triangles | DEM steps | LIGGGHTS s | s per 1000 steps | ratio | initial width mm | widths mm")
    for label, g in got.items():
        widths = ", ".join(f"{w * 1e3:.4f}" for w in g["widths"])
        print(f"{label} | {g['triangles']} | {g['steps']} | {g['seconds']:.1f} | {g['per_kstep']:.3f} | "
              f"{g['per_kstep'] / base:.2f} | {g['initial'] * 1e3:.4f} | {widths}")


if __name__ == "__main__":
    main()
