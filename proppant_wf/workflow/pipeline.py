"""One run of a case, top to bottom: pack, then one closure step per pressure (the DEM coupled to the FE rock
plates, docs/coupling.md; or the DEM alone with ``coupling.enabled: false``), the rigid-plate reference of a
multilayer pack, then the results."""

from __future__ import annotations

import dataclasses
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from proppant_wf.case import Case, materials
from proppant_wf.case.units import format_quantity
from proppant_wf.chain import coupling, dem
from proppant_wf.chain import pack as packing
from proppant_wf.chain.flow import stage as permeability
from proppant_wf.workflow.workspace import StageRecord, Workspace, atomic_save_npz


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

    def note(self, message: str) -> None:
        """A detail line inside a stage (e.g. one coupling iteration)."""
        if not self.quiet:
            print(f"[pwf {self._clock()}]   {message}", file=self.stream, flush=True)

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
    reference: list[StageRecord] = field(default_factory=list)  # seating + steps between rigid plates, or []
    flow: list[StageRecord] = field(default_factory=list)  # one permeability stage per closure pressure, or []

    @property
    def coupled(self) -> bool:
        return self.case.coupling.enabled


def run(case: Case, out: Path, progress: Progress | None = None, pack: packing.Pack | None = None) -> RunResult:
    """Run the case in the run directory ``out`` (reusing every stage already done there).

    ``pack`` replaces the case's own packing (e.g. a regular array for a verification); it is part of the
    pack stage's inputs, so a different pack gets different stages.
    """
    progress = progress or Progress()
    ws = Workspace(out)

    progress.start("pack")
    given = None if pack is None else {"centers": pack.centers, "radii": pack.radii, "top": pack.top}
    pack_record = ws.stage(
        "pack",
        inputs={k: case.section(k) for k in ("proppant", "size_distribution", "concentration", "plates")}
        | {"seed": case.dem.seed} | ({} if given is None else {"given": given}),
        upstream=[],
        run=lambda d: _pack_stage(d, case, pack),
        outputs=["pack.npz"],
    )
    progress.done("pack", pack_record, f"{pack_record.info['grains']} grains")
    pack = load_pack(pack_record)

    pressures = [("seating", case.dem.seating_pressure)] + [
        (f"p{i + 1}", p) for i, p in enumerate(case.closure_pressures)
    ]
    records = _closure_steps(ws, case, pack, pack_record, pressures, progress, case.coupling.enabled, "")
    reference: list[StageRecord] = []
    if needs_rigid_reference(case, pack):
        steel = dataclasses.replace(case, rock=materials.ROCKS["steel"])
        reference = _closure_steps(ws, steel, pack, pack_record, pressures, progress, False, "reference-")

    flow_records = _flow_steps(ws, case, records[1:], progress)
    result = RunResult(case, ws, pack_record, records[0], records[1:], reference, flow_records)
    from proppant_wf import results

    progress.start("results")
    results.write(result)
    progress.done("results", StageRecord("results", ws.root, {}, seconds=0.0), str(ws.root))
    return result


def needs_rigid_reference(case: Case, pack: packing.Pack) -> bool:
    """Whether the run needs the same pack between rigid (steel) plates: the embedment of a multilayer is its
    width reduction minus the rigid-plate one (paper, "Effect of Proppant Layer Number")."""
    if not case.coupling.enabled or case.coupling.rigid_reference == "no":
        return False
    return case.coupling.rigid_reference == "yes" or not is_monolayer(pack)


def is_monolayer(pack: packing.Pack) -> bool:
    """All grains rest on the bottom face (pack.build places a monolayer so)."""
    return bool(np.allclose(pack.centers[:, 2], pack.radii, rtol=0.0, atol=1e-12))


def _closure_steps(ws: Workspace, case: Case, pack: packing.Pack, pack_record: StageRecord,
                   pressures: list[tuple[str, float]], progress: Progress, coupled: bool,
                   prefix: str) -> list[StageRecord]:
    """One stage per closure pressure, each starting from the state of the one before."""
    dem_inputs = {k: case.section(k) for k in ("proppant", "rock", "plates", "dem")}
    inner = coupling.inner_workspace(ws) if coupled else None
    records: list[StageRecord] = []
    previous: StageRecord | None = None
    for index, (tag, pressure) in enumerate(pressures):
        label = f"{prefix.replace('-', ' ')}dem {index}/{len(pressures) - 1} " \
                f"{format_quantity(pressure, 'MPa', 'pressure')} ({format_quantity(pressure, 'psi', 'pressure')})"
        progress.start(label)
        upstream = previous or pack_record
        if coupled:
            assert inner is not None
            record = ws.stage(
                f"{prefix}dem-{tag}",
                inputs=dem_inputs | coupling.hashed_inputs(case) | {"closure_pressure": pressure, "step": index},
                upstream=[upstream],
                run=lambda d, p=pressure, t=tag, prev=previous, up=upstream: coupling.pressure_stage(
                    d, inner, case, pack, t, p, prev, up, log=progress.note),
                outputs=list(coupling.OUTPUTS),
            )
        else:
            prev_dir = previous.directory if previous else None
            record = ws.stage(
                f"{prefix}dem-{tag}",
                inputs=dem_inputs | {"closure_pressure": pressure, "step": index},
                upstream=[upstream],
                run=lambda d, p=pressure, t=tag, prev=prev_dir: dem.run_step(d, case, pack, p, t, prev),
                outputs=list(dem.OUTPUTS),
            )
        progress.done(label, record, _detail(record, coupled))
        records.append(record)
        previous = record
    return records


def _flow_steps(ws: Workspace, case: Case, steps: list[StageRecord], progress: Progress) -> list[StageRecord]:
    """The permeability of each compressed pack between its deformed faces (warm-started from the pressure
    before)."""
    flow = permeability.controls(case)
    if not flow.enabled:
        return []
    # the thread count does not change k: it is not part of the stage's identity
    inputs = {"flow": dataclasses.asdict(flow) | {"threads": None}, "plates": case.section("plates"),
              "faces": "deformed" if case.coupling.enabled else "flat"}
    upstream_kernel: list[StageRecord] = []
    kernel_npz: Path | None = None
    if case.coupling.enabled:
        kernel = coupling.kernel_record(coupling.inner_workspace(ws), case)
        upstream_kernel, kernel_npz = [kernel], kernel.path(coupling.KERNEL_OUTPUT)
    records: list[StageRecord] = []
    for step in steps:
        tag = step.name.removeprefix("dem-")
        label = f"flow {tag} ({'+'.join(flow.backends)}, {flow.voxel * 1e3:g} mm voxels)"
        progress.start(label)
        previous = records[-1].directory if records else None
        faces = None if kernel_npz is None else (step.path(coupling.ROCK_OUTPUT), kernel_npz)
        record = ws.stage(
            f"flow-{tag}", inputs=inputs, upstream=[step, *upstream_kernel],
            run=lambda d, st=step, prev=previous, f=faces: permeability.run_flow(d, case, st.path("dem.npz"), f,
                                                                                 prev),
            outputs=[permeability.OUTPUT, "mask.npy"],
        )
        info = record.info
        progress.done(label, record,
                      f"k {info['k'] * 1e12:.4g} um2, conductivity {info['conductivity_mD_ft']:.4g} mD*ft")
        records.append(record)
    return records


def _detail(record: StageRecord, coupled: bool) -> str:
    info = record.info
    held = "held" if info["held"] else "NOT quasi-static within dem.max_steps"
    if not coupled:
        return f"width {info['width'] * 1e3:.4f} mm, {held}"
    state = "converged" if info["coupling_converged"] else f"NOT converged ({info['coupling_stop']})"
    return (f"aperture {info['aperture'] * 1e3:.4f} mm, transducer width {info['transducer_width'] * 1e3:.4f} mm, "
            f"{held}, coupling {state} after {info['coupling_iterations']} iterations")


def _pack_stage(directory: Path, case: Case, given: packing.Pack | None = None) -> dict[str, object]:
    pack = packing.build(case) if given is None else given
    atomic_save_npz(directory / "pack.npz", centers=pack.centers, radii=pack.radii,
                    box=np.array([pack.length_x, pack.length_y]), top=np.float64(pack.top))
    return {"grains": pack.count, "max_overlap": pack.max_overlap()}


def load_pack(record: StageRecord) -> packing.Pack:
    """The pack written by the pack stage."""
    with np.load(record.path("pack.npz")) as data:
        return packing.Pack(data["centers"], data["radii"], float(data["box"][0]), float(data["box"][1]),
                            float(data["top"]))
