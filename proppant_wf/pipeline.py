"""One run of a case, top to bottom: pack, then one DEM step per closure pressure, then the results."""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import pack as packing
from .case import Case
from .stages import dem
from .units import format_quantity
from .workspace import StageRecord, Workspace, atomic_save_npz


class Progress:
    """One line per stage on stderr: which stage, which pressure, cached or how long it took."""

    def __init__(self, quiet: bool = False, stream=sys.stderr) -> None:
        self.quiet = quiet
        self.stream = stream
        self.started = time.perf_counter()

    def start(self, label: str) -> None:
        if not self.quiet:
            print(f"[pwf {self._clock()}] {label} ...", file=self.stream, flush=True)

    def done(self, label: str, record: StageRecord, detail: str = "") -> None:
        if self.quiet:
            return
        how = "cached" if record.cached else f"{record.seconds:.1f} s"
        print(f"[pwf {self._clock()}] {label}: {how}{'  ' + detail if detail else ''}", file=self.stream, flush=True)

    def _clock(self) -> str:
        return f"{time.perf_counter() - self.started:6.1f}s"


@dataclass
class RunResult:
    """The records of a finished run, in pipeline order."""

    case: Case
    workspace: Workspace
    pack: StageRecord
    seating: StageRecord
    steps: list[StageRecord]


def run(case: Case, out: Path, progress: Progress | None = None) -> RunResult:
    """Run the case in the run directory ``out`` (reusing every stage already done there)."""
    progress = progress or Progress()
    ws = Workspace(out)

    progress.start("pack")
    pack_record = ws.stage(
        "pack",
        inputs={k: case.section(k) for k in ("proppant", "size_distribution", "concentration", "plates")}
        | {"seed": case.dem.seed},
        upstream=[],
        run=lambda d: _pack_stage(d, case),
        outputs=["pack.npz"],
    )
    progress.done("pack", pack_record, f"{pack_record.info['grains']} grains")
    pack = load_pack(pack_record)

    dem_inputs = {k: case.section(k) for k in ("proppant", "rock", "plates", "dem")}
    pressures = [("seating", case.dem.seating_pressure)] + [
        (f"p{i + 1}", p) for i, p in enumerate(case.closure_pressures)
    ]
    records: list[StageRecord] = []
    previous: StageRecord | None = None
    for index, (tag, pressure) in enumerate(pressures):
        label = f"dem {index}/{len(pressures) - 1} {format_quantity(pressure, 'MPa', 'pressure')} " \
                f"({format_quantity(pressure, 'psi', 'pressure')})"
        progress.start(label)
        prev_dir = previous.directory if previous else None
        record = ws.stage(
            f"dem-{tag}",
            inputs=dem_inputs | {"closure_pressure": pressure, "step": index},
            upstream=[previous or pack_record],
            run=lambda d, p=pressure, t=tag, prev=prev_dir: dem.run_step(d, case, pack, p, t, prev),
            outputs=list(dem.OUTPUTS),
        )
        held = "held" if record.info["held"] else "NOT quasi-static within dem.max_steps"
        progress.done(label, record, f"width {record.info['width'] * 1e3:.4f} mm, {held}")
        records.append(record)
        previous = record

    result = RunResult(case, ws, pack_record, records[0], records[1:])
    from . import results

    progress.start("results")
    results.write(result)
    progress.done("results", StageRecord("results", ws.root, {}, seconds=0.0), str(ws.root))
    return result


def _pack_stage(directory: Path, case: Case) -> dict[str, object]:
    pack = packing.build(case)
    atomic_save_npz(directory / "pack.npz", centers=pack.centers, radii=pack.radii,
                    box=np.array([pack.length_x, pack.length_y]), top=np.float64(pack.top))
    return {"grains": pack.count, "max_overlap": pack.max_overlap()}


def load_pack(record: StageRecord) -> packing.Pack:
    """The pack written by the pack stage."""
    with np.load(record.path("pack.npz")) as data:
        return packing.Pack(data["centers"], data["radii"], float(data["box"][0]), float(data["box"][1]),
                            float(data["top"]))
