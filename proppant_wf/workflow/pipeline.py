"""One run of a case, top to bottom: pack, then one closure step per pressure (the DEM coupled to the FE rock
plates, docs/coupling.md; or the DEM alone with ``coupling.enabled: false``), the rigid-plate reference of a
multilayer pack, then the results."""

from __future__ import annotations

import dataclasses
import json
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from proppant_wf import mechanisms as mech_mod
from proppant_wf import results
from proppant_wf.case import Case, CaseError, materials
from proppant_wf.case.units import format_quantity
from proppant_wf.chain import coupling, dem, grains
from proppant_wf.chain import pack as packing
from proppant_wf.chain.flow import stage as permeability
from proppant_wf.mechanisms import hooks
from proppant_wf.physics import surfaces
from proppant_wf.results.summary import INITIAL_FACES_OUTPUT
from proppant_wf.results.vtk import pressure_tag
from proppant_wf.workflow.record import RunResult
from proppant_wf.workflow.workspace import StageRecord, Workspace, atomic_save_npz, atomic_write_text, data_hash

MECHANISMS_OUTPUT = "mechanisms.json"  # what the run applied through the chain hooks and what it left out


class Progress:
    """One line per stage on stderr: which stage, which pressure, cached or how long it took; inside a long
    solve its live state (:meth:`live`), redrawn in place on a terminal, one line each in a log file."""

    def __init__(self, quiet: bool = False, stream=sys.stderr) -> None:
        self.quiet = quiet
        self.stream = stream
        self.started = time.perf_counter()
        self._live = False  # a live line is on the terminal, to be cleared before the next line

    def start(self, label: str) -> None:
        self._line(f"{label} ...")

    def done(self, label: str, record: StageRecord, detail: str = "") -> None:
        how = "cached" if record.cached else f"{record.seconds:.1f} s"
        self._line(f"{label}: {how}{'  ' + detail if detail else ''}")

    def note(self, message: str) -> None:
        """A detail line inside a stage (e.g. one coupling iteration)."""
        self._line(f"  {message}")

    def live(self, message: str) -> None:
        """The running solver's state (every few seconds): on a terminal one line redrawn in place."""
        if self.quiet:
            return
        if not _is_terminal(self.stream):
            self.note(message)
            return
        width = shutil.get_terminal_size((120, 20)).columns - 1
        self.stream.write(f"\r\033[K[pwf {self._clock()}]   {message}"[: width + 4])
        self.stream.flush()
        self._live = True

    def _line(self, text: str) -> None:
        if self.quiet:
            return
        if self._live:
            self.stream.write("\r\033[K")
            self._live = False
        print(f"[pwf {self._clock()}] {text}", file=self.stream, flush=True)

    def _clock(self) -> str:
        return f"{time.perf_counter() - self.started:6.1f}s"


def _is_terminal(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


def pack_inputs(case: Case) -> dict[str, Any]:
    """What the case's own pack is drawn from (the pack stage's inputs): grains, concentration, plates, seed."""
    return {k: case.section(k) for k in ("proppant", "size_distribution", "concentration", "plates")} | \
        {"seed": case.dem.seed}


def _refuse_a_device_this_machine_lacks(case: Case) -> None:
    """``flow.target: gpu`` where cupy sees no CUDA device: refused before anything runs, not after the DEM."""
    if case.flow.enabled and case.flow.target == "gpu" and "lbm" in case.flow.backends:
        from proppant_wf.chain.flow import lbm

        if not lbm.gpu_available():
            raise CaseError("flow.target: 'gpu', but cupy finds no CUDA device on this machine; allowed here: "
                            "auto or cpu (auto takes the GPU where there is one)")


def run(case: Case, out: Path, progress: Progress | None = None, pack: packing.Pack | None = None,
        stage_store: Path | None = None, *, fast_only_mechanisms: str = "refuse",
        mechanisms: list[tuple[mech_mod.Mechanism, dict[str, float]]] | None = None,
        case_hooks_applied: bool = False, views: bool = True) -> RunResult:
    """Run the case in the run directory ``out`` (reusing every stage already done there).

    ``pack`` replaces the case's own packing (e.g. a regular array for a verification); it is part of the
    pack stage's inputs, so a different pack gets different stages. ``stage_store`` is a stage store shared
    with other runs (a sweep's ``<sweep>/stages``; default: ``out/stages``), see workflow/workspace.py.

    The case's mechanisms act through their chain hooks (mechanisms/hooks.py); one the chain does not
    represent refuses the case before anything runs (CaseError), unless ``fast_only_mechanisms="ignore"``,
    which runs without it and records it in ``mechanisms.json``. ``mechanisms`` replaces the case's own
    ``[(mechanism, params_SI), ...]`` (the evidence loop's fitted models); with ``case_hooks_applied`` their
    case and material hooks are already in ``case`` (evidence/full.py builds the chain's case itself).
    ``views=False``: no VTK files and 3-D pictures (results.write).
    """
    plan = mech_mod.chain_plan(case, fast_only_mechanisms, mechanisms)
    _refuse_a_device_this_machine_lacks(case)
    if not case_hooks_applied:
        case = plan.apply_to_case(case)
    faces = plate_faces(case, plan)
    progress = progress or Progress()
    ws = Workspace(out, store=stage_store)

    progress.start("pack")
    given = None if pack is None else {"centers": pack.centers, "radii": pack.radii, "top": pack.top}
    pack_record = ws.stage(
        "pack",
        inputs=pack_inputs(case) | ({} if given is None else {"given": given}),
        upstream=[],
        run=lambda d: _pack_stage(d, case, pack),
        outputs=["pack.npz"],
    )
    progress.done("pack", pack_record, f"{pack_record.info['grains']} grains")
    pack = load_pack(pack_record)
    save_initial_faces(ws.root / INITIAL_FACES_OUTPUT, case, faces)
    dem_pack = seated_pack(pack, faces)

    pressures = [("seating", case.dem.seating_pressure)] + [
        (f"p{i + 1}", p) for i, p in enumerate(case.closure_pressures)
    ]
    chain = ChainSteps(ws, pack_record, progress, plan, faces)
    records = _closure_steps(chain, case, dem_pack, pressures, case.coupling.enabled, "")
    reference: list[StageRecord] = []
    if needs_rigid_reference(case, pack):
        steel = dataclasses.replace(case, rock=materials.ROCKS["steel"])
        reference = _closure_steps(chain, steel, dem_pack, pressures, False, "reference-")

    flow_records = _flow_steps(chain, case, records[1:])
    atomic_write_text(ws.root / MECHANISMS_OUTPUT, json.dumps(plan.record(), indent=1) + "\n")
    if plan.left_out:
        progress.note(f"left out (fast model only, --fast-only-mechanisms ignore): {', '.join(plan.left_out)}")
    result = RunResult(case, ws, pack_record, records[0], records[1:], reference, flow_records, plan.record())

    progress.start("results")
    started = time.perf_counter()
    results.write(result, views)
    progress.done("results", StageRecord("results", ws.root, {}, seconds=time.perf_counter() - started),
                  str(ws.root))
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


@dataclass(frozen=True)
class ChainSteps:
    """What every step of one run shares: the stage store, the pack, progress, the mechanisms' plan and the
    plate faces they made (None: flat)."""

    ws: Workspace
    pack_record: StageRecord
    progress: Progress
    plan: mech_mod.ChainPlan
    faces: hooks.PlateFaces | None


def plate_faces(case: Case, plan: mech_mod.ChainPlan) -> hooks.PlateFaces | None:
    """The contact faces on the DEM plate grid: the case's ``surface:`` (:func:`surface_faces`), then the
    mechanisms' ``plate_faces`` hooks in order (None: smooth and no hook, the flat plates of before)."""
    acting = plan.at(hooks.PLATE_FACES)
    if not acting and case.surface.type == "smooth":
        return None
    n = case.dem.plate_cells + 1
    x, y = np.linspace(0.0, case.plates.length_x, n), np.linspace(0.0, case.plates.length_y, n)
    faces = hooks.PlateFaces(x, y, *surface_faces(case))
    for mech, params in acting:
        faces = mech.plate_faces(faces, params)
        for name in ("bottom", "top"):
            shape = np.shape(getattr(faces, name))
            if shape != (n, n) or not np.all(np.isfinite(getattr(faces, name))):
                raise CaseError(f"mechanisms.{mech.name}: plate_faces returned a {name} face of shape {shape}; "
                                f"the DEM plate grid is {n} x {n} finite heights (dem.plate_cells + 1)")
    return faces


def surface_faces(case: Case) -> tuple[np.ndarray, np.ndarray]:
    """Bottom and top heights (m, along +z) of the case's ``surface:`` on the plate grid's nodes, (n, n) [x, y]:
    zeros when smooth; seeded self-affine faces (the top one from the seed sequence [seed, 1] when independent);
    or the measured maps (the top one the bottom one when there is no ``top_file``). Matched: top = bottom."""
    s, lx, ly, cells = case.surface, case.plates.length_x, case.plates.length_y, case.dem.plate_cells
    if s.type == "smooth":
        return np.zeros((cells + 1, cells + 1)), np.zeros((cells + 1, cells + 1))
    if s.type == "self_affine":
        spec = surfaces.SelfAffine(s.rms or 1e-6, s.hurst, s.short_cutoff, s.long_cutoff)  # ra: rescaled
        bottom = surfaces.self_affine_face(spec, lx, ly, cells, s.seed, ra=s.ra)
        top = bottom if s.faces == "matched" else surfaces.self_affine_face(spec, lx, ly, cells, (s.seed, 1), ra=s.ra)
        return bottom, top.copy()
    x, y = np.linspace(0.0, lx, cells + 1), np.linspace(0.0, ly, cells + 1)

    def measured(path: str) -> np.ndarray:
        if s.format == "points":  # a scan's scattered points: detrended, gridded, then resampled like a map
            return surfaces.point_cloud_heights(path, s.unit, s.xy_unit, x, y)
        grid = surfaces.read_height_map(path) * s.unit
        rows, cols = grid.shape
        span = (lx, ly) if s.spacing is None else (cols * s.spacing, rows * s.spacing)
        return surfaces.resample_periodic(grid, *span, x, y)

    bottom = measured(str(s.file))
    return bottom, (bottom.copy() if s.top_file is None else measured(s.top_file))


def seated_pack(pack: packing.Pack, faces: hooks.PlateFaces | None) -> packing.Pack:
    """The pack (built on flat faces) on the rough faces (``physics.surfaces.seating_heights``): a monolayer's
    grains each resting on the bottom face (then lifted apart where a small grain's new height overlaps a large
    neighbour), a multilayer lifted rigidly until it clears the bottom face (no new overlaps); the top plate's
    start above the top face. The pack itself on flat faces."""
    if faces is None:
        return pack
    touch, reach = surfaces.seating_heights(faces.x, faces.y, faces.bottom, faces.top, pack.centers, pack.radii)
    z = pack.centers[:, 2]
    if is_monolayer(pack):
        z = surfaces.lift_apart(np.column_stack([pack.centers[:, :2], touch]), pack.radii, pack.length_x,
                                pack.length_y)
    else:
        z = z + max(0.0, float(np.max(touch - z)))
    centers = np.column_stack([pack.centers[:, :2], z])
    return dataclasses.replace(pack, centers=centers, top=float(np.max(z + reach)))


def save_initial_faces(path: Path, case: Case, faces: hooks.PlateFaces | None) -> None:
    """The faces before any load (flat: zeros on the plate grid), for their Rp/Rv/Ra in the results."""
    if faces is None:
        n = case.dem.plate_cells + 1
        x, y = np.linspace(0.0, case.plates.length_x, n), np.linspace(0.0, case.plates.length_y, n)
        faces = hooks.PlateFaces(x, y, np.zeros((n, n)), np.zeros((n, n)))
    arrays = {"x": faces.x, "y": faces.y, "bottom": faces.bottom, "top": faces.top}
    if path.exists():  # an unchanged rerun leaves the run folder as it was
        with np.load(path) as old:
            if set(old.files) == set(arrays) and all(np.array_equal(old[k], v) for k, v in arrays.items()):
                return
    atomic_save_npz(path, **arrays)


def _dem_key(chain: ChainSteps) -> dict[str, Any]:
    """What the mechanisms add to every DEM step's key: the plate faces they made. (Grain edits join the key
    of the step they act on; both are the hooks' effect itself, so a mechanism that changes nothing, or
    changes only later steps, reruns nothing before them. Without DEM hooks the keys stay as they were.)"""
    key: dict[str, Any] = {}
    if chain.faces is not None:
        key["plate_faces"] = data_hash({"bottom": chain.faces.bottom, "top": chain.faces.top})
    return key


MAX_CASCADE_ROUNDS = 12  # holds again at one closure pressure while between_increments hooks change the grains


def _closure_steps(chain: ChainSteps, case: Case, pack: packing.Pack, pressures: list[tuple[str, float]],
                   coupled: bool, prefix: str) -> list[StageRecord]:
    """One stage per closure pressure, each starting from the state of the one before. After each hold the
    mechanisms' ``between_increments`` hooks see the grains; while they change them (crushing) the DEM holds
    again at the same pressure with the edited grains (a cascade of rounds, each a stage of its own). With a
    mechanism on time at pressure (creep) and the case's ``hold:``, each pressure is held again at every time
    (``dem-<p>-t<k>``), each step with the materials of its load history (``hold_material``)."""
    records: list[StageRecord] = []
    previous: StageRecord | None = None
    holds = _hold_times(chain, case, prefix)
    for index, (tag, pressure) in enumerate(pressures):
        for k, held in enumerate(holds if index else (0.0,)):
            step = DemStep(prefix, tag, pressure, index, len(pressures), hold_index=k, hold_time=held,
                           hold=len(holds) > 1)
            step_case = _held_case(chain, case, pressures, step, holds[-1])
            record, pack = _hold_step(chain, step_case, pack, step, previous, coupled)
            records.append(record)
            previous = record
    return records


def _hold_step(chain: ChainSteps, case: Case, pack: packing.Pack, step: DemStep, previous: StageRecord | None,
               coupled: bool) -> tuple[StageRecord, packing.Pack]:
    """One DEM hold at a closure pressure and time, then the cascade of rounds while the mechanisms'
    ``between_increments`` hooks change the grains; the last round's record and the pack after it."""
    record = _dem_stage(chain, case, pack, step, previous, coupled)
    tally = {"grains_created": 0, "grains_deleted": 0, "grains_changed": 0}
    for round_ in range(1, MAX_CASCADE_ROUNDS + 1):
        pack, edits = _between_increments(chain, case, pack, record)
        if edits is None:
            break
        tally = {"grains_created": tally["grains_created"] + len(edits.created),
                 "grains_deleted": tally["grains_deleted"] + len(edits.deleted),
                 "grains_changed": tally["grains_changed"] + len(edits.changed)}
        record = _dem_stage(chain, case, pack, dataclasses.replace(step, round_=round_, edits=edits, tally=tally),
                            record, coupled)
    else:
        chain.progress.note(f"{step.tag}: the grains still changed after {MAX_CASCADE_ROUNDS} rounds at "
                            f"{format_quantity(step.pressure, 'MPa', 'pressure')}; going on with the last hold")
    return record, pack


def _hold_times(chain: ChainSteps, case: Case, prefix: str) -> tuple[float, ...]:
    """The times (s) of the DEM holds at each closure pressure: the loading (0) and, where a mechanism acts on
    time at pressure (``hold_material``: creep), the case's ``hold:`` times; the rigid reference has none."""
    if prefix or not case.hold or not chain.plan.at(hooks.HOLD):
        return (0.0,)
    return (0.0, *case.hold)


def _held_case(chain: ChainSteps, case: Case, pressures: list[tuple[str, float]], step: DemStep,
               full_hold: float) -> Case:
    """The case of one DEM step with the materials of its time at pressure (``hold_material`` hooks): every
    closure pressure before was held ``full_hold`` (the last ``hold:`` time), the seating not at all."""
    if not step.hold:
        return case
    index = step.index
    starts = [0.0] + [max(i - 1, 0) * full_hold for i in range(1, index + 1)]
    history = hooks.LoadHistory(tuple(p for _, p in pressures[: index + 1]), tuple(starts),
                                starts[-1] + step.hold_time, step.hold_time)
    props = mech_mod.material_props(case)
    for mech, params in chain.plan.at(hooks.HOLD):
        props = mech.hold_material(props, params, history)
    return mech_mod.case_with_material(case, props)


@dataclass(frozen=True)
class DemStep:
    """One DEM stage: a closure pressure's first hold (``round_`` 0) or a cascade round after grain edits."""

    prefix: str
    tag: str
    pressure: float
    index: int
    count: int
    round_: int = 0
    edits: grains.GrainEdits | None = None
    tally: dict[str, int] | None = None  # grain edits at this pressure so far (rounds 1, 2, ...)
    hold_index: int = 0  # 0: the loading; k: the k-th time of the case's ``hold:``
    hold_time: float = 0.0  # s at this closure pressure
    hold: bool = False  # the run holds each pressure in time (creep with ``hold:``)

    @property
    def name(self) -> str:
        return (f"{self.prefix}dem-{self.tag}" + (f"-t{self.hold_index}" if self.hold_index else "")
                + (f"-round{self.round_}" if self.round_ else ""))

    @property
    def lig_tag(self) -> str:
        """The LIGGGHTS fix-id tag, new for every step restarted from another (fresh mesh fixes)."""
        return (self.tag + (f"t{self.hold_index}" if self.hold_index else "")
                + (f"r{self.round_}" if self.round_ else ""))

    @property
    def label(self) -> str:
        mpa, psi = (format_quantity(self.pressure, unit, "pressure") for unit in ("MPa", "psi"))
        where = f"{mpa} ({psi})"
        again = f", round {self.round_} after grain edits" if self.round_ else ""
        held = f", {format_quantity(self.hold_time, 'h', 'time')} at pressure" if self.hold_index else ""
        return f"{self.prefix.replace('-', ' ')}dem {self.index}/{self.count - 1} {where}{held}{again}"


def _dem_stage(chain: ChainSteps, case: Case, pack: packing.Pack, step: DemStep, previous: StageRecord | None,
               coupled: bool) -> StageRecord:
    """The stage of one DEM step (coupled to the FE plates or not), from ``previous`` (None: the pack)."""
    ws, progress = chain.ws, chain.progress
    progress.start(step.label)
    inputs = {k: case.section(k) for k in ("proppant", "rock", "plates", "dem")} | _dem_key(chain) | {
        "closure_pressure": step.pressure, "step": step.index}
    text, extra = None, {}
    if step.edits is not None:
        inputs |= {"grain_edits": step.edits.key(), "round": step.round_}
        text = grains.edits_deck(step.edits, case.proppant.density * case.dem.density_scale, dem.size_classes(case))
        extra = dict(step.tally or {}) | {"round": step.round_}
    if step.hold_index:
        inputs["hold_time"] = step.hold_time
    if step.hold:  # what the summary and the flow stages read of a held step
        extra |= {"hold_time": step.hold_time, "pressure_index": step.index,
                  "rock_youngs_modulus": case.rock.youngs_modulus}
    lig_tag = step.lig_tag  # LIGGGHTS needs new fix ids after a restart
    upstream = previous or chain.pack_record
    if coupled:
        inner = coupling.inner_workspace(ws)
        record = ws.stage(step.name, inputs=inputs | coupling.hashed_inputs(case), upstream=[upstream],
                          run=lambda d: coupling.pressure_stage(d, inner, case, pack, lig_tag, step.pressure, previous,
                                                                upstream, log=progress.note, edits=text) | extra,
                          outputs=list(coupling.OUTPUTS))
    else:
        stl_faces = None if chain.faces is None else (chain.faces.bottom.T, chain.faces.top.T)
        prev_dir = previous.directory if previous else None
        record = ws.stage(step.name, inputs=inputs, upstream=[upstream],
                          run=lambda d: dem.run_step(d, case, pack, step.pressure, lig_tag, prev_dir, edits=text,
                                                     faces=stl_faces, watch=progress.live) | extra,
                          outputs=list(dem.OUTPUTS))
    progress.done(step.label, record, _detail(record, coupled))
    return record


def _between_increments(chain: ChainSteps, case: Case, pack: packing.Pack, record: StageRecord
                        ) -> tuple[packing.Pack, grains.GrainEdits | None]:
    """The mechanisms' ``between_increments`` hooks on the grain set of a finished step: the pack the next
    step starts from and the edits it applies (None: no change)."""
    acting = chain.plan.at(hooks.BETWEEN_INCREMENTS)
    if not acting:
        return pack, None
    before = grains.grain_set(record.path("dem.npz"), case)
    after = before
    for mech, params in acting:
        after = mech.between_increments(after, params)
    try:
        edits = grains.grain_edits(before, after)
    except ValueError as exc:
        raise CaseError(f"mechanisms.{acting[-1][0].name}: {exc}") from None
    if edits is not None:
        chain.progress.note(f"grain edits for the next step: {len(edits.created)} created, {len(edits.changed)} "
                            f"changed, {len(edits.deleted)} deleted")
    return (pack if edits is None else grains.edited_pack(pack, after)), edits


def _flow_steps(chain: ChainSteps, case: Case, steps: list[StageRecord]) -> list[StageRecord]:
    """The permeability of each compressed pack between its deformed faces (warm-started from the pressure
    before); the mechanisms' ``pore_space`` and ``permeability`` hooks act inside each stage."""
    ws, progress = chain.ws, chain.progress
    flow = permeability.controls(case)
    if not flow.enabled:
        return []
    # the thread count does not change k: it is not part of the stage's identity
    inputs = {"flow": dataclasses.asdict(flow) | {"threads": None}, "plates": case.section("plates"),
              "faces": "deformed" if case.coupling.enabled else "flat"}
    if acting := chain.plan.acting_on(hooks.FLOW_HOOKS):
        inputs["mechanisms"] = acting
    hooked = permeability.FlowHooks(chain.plan.at(hooks.PORE_SPACE), chain.plan.at(hooks.PERMEABILITY), chain.faces,
                                    int(chain.pack_record.info["grains"]), progress.live)
    records: list[StageRecord] = []
    for step in steps:
        tag = pressure_tag(step)  # the pressure's (and hold time's) tag: "p1", "p1-t2"
        label = f"flow {tag} ({'+'.join(flow.backends)}, {flow.voxel * 1e3:g} mm voxels)"
        progress.start(label)
        previous = records[-1].directory if records else None
        held, upstream_kernel, faces = _step_rock(ws, case, step)
        record = ws.stage(
            f"flow-{tag}", inputs=inputs, upstream=[step, *upstream_kernel],
            run=lambda d, st=step, prev=previous, f=faces, c=held: permeability.run_flow(d, c, st.path("dem.npz"), f,
                                                                                         prev, hooked),
            outputs=[permeability.OUTPUT, "mask.npy"],
        )
        info = record.info
        progress.done(label, record,
                      f"k {info['k'] * 1e12:.4g} um2, conductivity {info['conductivity_mD_ft']:.4g} mD*ft")
        records.append(record)
    return records


def _step_rock(ws: Workspace, case: Case, step: StageRecord) -> tuple[Case, list[StageRecord], Any]:
    """The case at the rock modulus a DEM step ran with (a held step's creep modulus), and for a coupled step the
    FE plates' kernel at it (the flow stage's upstream) and the faces the flow reads (rigid plates: ``[], None``)."""
    youngs = float(step.info.get("rock_youngs_modulus", case.rock.youngs_modulus))
    held = case if youngs == case.rock.youngs_modulus else coupling.with_rock(case, youngs)
    if not case.coupling.enabled:
        return held, [], None
    kernel = coupling.kernel_record(coupling.inner_workspace(ws), held)
    return held, [kernel], (step.path(coupling.ROCK_OUTPUT), kernel.path(coupling.KERNEL_OUTPUT))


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
