"""Benchmark: one closure-pressure curve end to end, today's path against the former one, in one run.

    .venv/bin/python bench/curve.py [case.yaml] [--plates MM] [--voxel MM] [--out DIR]

Default: ``cases/ceramic_monolayer_sandstone_2h.yaml`` (the paper-scale 20/40 ceramic monolayer, 10 x 10 mm,
coupled FE plates, LB at 0.04 mm); ``--plates 4`` shrinks the plates for a quick look.

The former path is kept selectable through the case's flow section: both in-plane directions and the change
criterion alone with the index-list bounce-back at the former fixed relaxation time (``flow.directions: [x, y]``,
``flow.error_tolerance: null``, ``flow.bounce_back: links``, ``flow.relaxation_time: 1.5``), and the rock and LB
stages in a fresh process each (``PWF_SOLVER_SERVERS=0``). The
two runs have stores of their own, so each runs its DEM, FE and coupling stages. Prints the time per part
(pack, DEM + coupling per pressure, LB per pressure and direction), the
ratio of the curves, and k and the widths of both. ``--fine-voxel 0.02`` adds today's path at the paper's
voxels, timed against the former curve at the case's.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from proppant_wf import case as case_mod  # noqa: E402
from proppant_wf.chain import solver_server  # noqa: E402
from proppant_wf.workflow import pipeline  # noqa: E402

FORMER_FLOW = {"directions": ("x", "y"), "error_tolerance": None, "bounce_back": "links", "relaxation_time": 1.5}


def _case(path: Path, plates_mm: float | None, voxel_mm: float | None) -> case_mod.Case:
    case = case_mod.load(path)
    if plates_mm is not None:
        case = dataclasses.replace(case, plates=dataclasses.replace(case.plates, length_x=plates_mm * 1e-3,
                                                                     length_y=plates_mm * 1e-3))
    if voxel_mm is not None:
        case = dataclasses.replace(case, flow=dataclasses.replace(case.flow, voxel=voxel_mm * 1e-3))
    return case


def _lb_parts(result) -> list[tuple[str, str, int, float]]:
    """(pressure tag, direction, steps, seconds) of every LB solve of a run."""
    parts = []
    for n, record in enumerate(result.flow):
        out = json.loads(record.path("lbm/flow_output.json").read_text())
        for direction, d in out["directions"].items():
            parts.append((f"p{n + 1}", direction, int(d["steps"]), float(d["wall_s"])))
    return parts


def _dem_seconds(result) -> float:
    """The DEM, FE and coupling stages' seconds (as measured when they ran; a cached stage keeps its own)."""
    return sum(r.seconds for r in result.steps + result.reference) + result.seating.seconds


def _report(name: str, result, dem_seconds: float | None = None) -> float:
    dem_seconds = _dem_seconds(result) if dem_seconds is None else dem_seconds
    flow_seconds = sum(r.seconds for r in result.flow)
    total = result.pack.seconds + dem_seconds + flow_seconds
    print(f"\n{name}: total {total:.1f} s = pack {result.pack.seconds:.1f} + DEM/FE/coupling {dem_seconds:.1f} "
          f"+ flow stages {flow_seconds:.1f}")
    for tag, direction, steps, seconds in _lb_parts(result):
        print(f"  LB {tag} {direction}: {steps:6d} steps, {seconds:7.1f} s")
    for n, record in enumerate(result.flow):
        info = record.info
        print(f"  p{n + 1}: aperture {info['aperture'] * 1e3:.5f} mm, k {info['k'] * 1e12:.2f} um2, "
              f"conductivity {info['conductivity_mD_ft']:.0f} mD*ft")
    return total


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("case", nargs="?", type=Path, default=ROOT / "cases" / "ceramic_monolayer_sandstone_2h.yaml")
    parser.add_argument("--plates", type=float, help="plate length in mm (both sides)")
    parser.add_argument("--voxel", type=float, help="nominal voxel in mm")
    parser.add_argument("--out", type=Path, help="keep the runs here (default: a temporary folder)")
    parser.add_argument("--fine-voxel", type=float, metavar="MM",
                        help="also run today's path at this nominal voxel (the paper's 0.02) and time it against "
                             "the former curve (bar: <= 1.0)")
    args = parser.parse_args()
    case = _case(args.case, args.plates, args.voxel)
    former = dataclasses.replace(case, flow=dataclasses.replace(case.flow, **FORMER_FLOW))
    with tempfile.TemporaryDirectory() as tmp:
        root = args.out or Path(tmp)
        store = root / "stages"
        quiet = pipeline.Progress(quiet=True)
        os.environ[solver_server.ENV] = "0"  # the former path: a fresh process per rock and LB stage
        try:
            old = pipeline.run(former, root / "former", quiet, stage_store=root / "stages_former")
        finally:
            os.environ.pop(solver_server.ENV)
        new = pipeline.run(case, root / "today", quiet, stage_store=store)
        t_old = _report("former path (x and y, change criterion 1e-5, link bounce-back, tau 1.5, a process per solve)",
                        old)
        t_new = _report("today's path (x, estimated error 1e-3, fused, tau per pore space, solver servers)", new)
        if args.fine_voxel:
            fine_case = dataclasses.replace(case, flow=dataclasses.replace(case.flow, voxel=args.fine_voxel * 1e-3))
            fine = pipeline.run(fine_case, root / "today_fine", quiet, stage_store=store)
            t_fine = _report(f"today's path at {args.fine_voxel:g} mm voxels (DEM/FE/coupling shared with today's)",
                             fine, _dem_seconds(new))
    k_ratio = [a.info["k"] / b.info["k"] for a, b in zip(new.flow, old.flow, strict=True)]
    kx_ratio = [a.info["backends"]["lbm"]["kx"] / b.info["backends"]["lbm"]["kx"]
                for a, b in zip(new.flow, old.flow, strict=True)]
    widths = [abs(a.info["aperture"] - b.info["aperture"]) * 1e6 for a, b in zip(new.flow, old.flow, strict=True)]
    print(f"\ncurve time ratio today / former: {t_new / t_old:.3f}  (bar: <= 0.25)")
    print(f"k today / former: {', '.join(f'{r:.4f}' for r in k_ratio)} (today's k is kx; the former's (kx+ky)/2)")
    print(f"kx today / former (the same direction, the stopping rule alone): {', '.join(f'{r:.5f}' for r in kx_ratio)}"
          " (bar: within 1 %)")
    print(f"largest width difference: {max(widths):.3f} um (bar: 0.1 um)")
    if args.fine_voxel:
        k_fine = [a.info["k"] / b.info["k"] for a, b in zip(fine.flow, new.flow, strict=True)]
        print(f"\ncurve at {args.fine_voxel:g} mm / former curve: {t_fine / t_old:.3f} (bar: <= 1.0); its k / today's "
              f"k at {case.flow.voxel * 1e3:g} mm: {', '.join(f'{r:.4f}' for r in k_fine)} (the resolution's effect)")


if __name__ == "__main__":
    main()
