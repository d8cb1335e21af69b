"""The SI summary of a run: one entry per closure pressure, the one table that the result files, the plots and
``--fidelity full`` read (units are converted only where a file or a plot is written).

Widths (docs/coupling.md): ``aperture`` is the fracture width that flow sees, the mean gap between the deformed
contact faces; ``transducer_width`` is the distance between the plates' far faces as a conductivity cell's
transducers measure it (it includes the elastic compression of the plate bodies). Without the coupling (rigid
plates with Hertz contacts) the two are the same. ``embedment_depth`` is the paper's: the width reduction,
less the reduction of the same pack between rigid plates for a multilayer.
"""

from __future__ import annotations

import csv
import dataclasses
import io
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from proppant_wf.case import Case
from proppant_wf.chain import coupling as coupling_stage
from proppant_wf.physics import fracture, surfaces
from proppant_wf.workflow.workspace import StageRecord, Workspace


class RunResult(Protocol):
    """What a summary reads of a finished run: :class:`proppant_wf.workflow.record.RunResult` (named here by its
    shape, so that the record can offer its own ``summary`` without an import circle)."""

    case: Case
    workspace: Workspace
    pack: StageRecord
    seating: StageRecord
    steps: list[StageRecord]
    reference: list[StageRecord]
    flow: list[StageRecord]

    @property
    def coupled(self) -> bool: ...


NAN = float("nan")
RUN_FIELDS = ("case_name", "coupled", "has_flow")  # of the whole run; every other field has one entry per pressure
# the SI unit of each per-pressure field that has one (the rest are ratios, counts and flags)
SI_UNITS = {"closure_pressure": "Pa", "aperture": "m", "initial_aperture": "m", "plate_force": "N",
            "transducer_width": "m", "initial_transducer_width": "m", "embedment_depth": "m",
            "rigid_width_reduction": "m", "rp_top": "m", "rv_top": "m", "ra_top": "m", "rp_bottom": "m",
            "rv_bottom": "m", "ra_bottom": "m", "max_von_mises_top": "Pa", "max_von_mises_bottom": "Pa",
            "coupling_residual": "m", "rock_seconds": "s", "kx": "m2", "ky": "m2", "permeability": "m2",
            "conductivity": "m3",
            "conductivity_without_fines": "m3", "hold_time": "s",
            "plastic_volume": "m3"}

#: The run directory's file of the faces before any load (workflow/pipeline.py writes it; flat: zeros).
INITIAL_FACES_OUTPUT = coupling_stage.INITIAL_FACES_OUTPUT
INITIAL_ROUGHNESS = tuple(f"initial_{key}_{plate}" for plate in coupling_stage.PLATES for key in ("rp", "rv", "ra"))
SI_UNITS |= dict.fromkeys(INITIAL_ROUGHNESS, "m")


@dataclass(frozen=True)
class RunSummary:
    """A run, one array entry per closure pressure, SI (NaN where the run has no such stage)."""

    case_name: str
    coupled: bool  # the DEM coupled to the FE rock plates (else rigid plates, Hertz contacts)
    has_flow: bool  # a flow stage ran at each closure pressure
    closure_pressure: np.ndarray  # Pa
    aperture: np.ndarray  # m, the width that flow sees
    initial_aperture: np.ndarray  # m, after the seating step (the same at every pressure)
    width_reduction: np.ndarray  # 1, (initial aperture - aperture) / initial aperture
    quasi_static: np.ndarray  # bool: the DEM step held within dem.max_steps
    plate_force: np.ndarray  # N, on the top plate
    top_plate_contacts: np.ndarray  # int, grains touching the top plate
    dem_steps: np.ndarray  # int
    transducer_width: np.ndarray  # m, far face to far face
    initial_transducer_width: np.ndarray  # m
    transducer_width_reduction: np.ndarray  # 1
    embedment_depth: np.ndarray  # m, the paper's (module docstring)
    embedment_ratio: np.ndarray  # 1, embedment depth / initial aperture
    rigid_width_reduction: np.ndarray  # m, of the rigid-plate reference; NaN without one
    rp_top: np.ndarray  # m, peak height of the deformed top contact face
    rv_top: np.ndarray  # m, valley depth
    ra_top: np.ndarray  # m, mean roughness
    rp_bottom: np.ndarray  # m
    rv_bottom: np.ndarray  # m
    ra_bottom: np.ndarray  # m
    max_von_mises_top: np.ndarray  # Pa
    max_von_mises_bottom: np.ndarray  # Pa
    coupling_iterations: np.ndarray  # int, 0 without the coupling
    coupling_converged: np.ndarray  # bool, False without the coupling
    coupling_residual: np.ndarray  # m, the last width change between iterations
    rock_seconds: np.ndarray  # s, in the FE rock solver
    kx: np.ndarray  # m^2, mean of the flow backends, over the pore domain between the faces (paper Eq. 7)
    ky: np.ndarray  # m^2
    permeability: np.ndarray  # m^2, the flow stage's k (mean of the backends and directions)
    porosity: np.ndarray  # 1, of the pack between the faces
    conductivity: np.ndarray  # m^3, k w (paper Eq. 1)
    flow_backend_difference: np.ndarray  # 1, (k_second - k_first) / k_first of two backends; NaN with one
    grains: np.ndarray  # int, grains in the pack after this pressure (fragments of crushed grains included)
    crushed_grains: np.ndarray  # int, grains that broke at this pressure (all cascade rounds; fragments too)
    fragment_volume_fraction: np.ndarray  # 1, of the grain volume in fragments (crushing keeps the volume)
    grains_through_plates: np.ndarray  # int, so far: pressed through a plate (embedded beyond their radius), dropped
    anisotropy: np.ndarray  # 1, kx / ky when flow.directions asks for both; NaN with one direction
    conductivity_without_fines: np.ndarray  # m^3, the same grains and faces with the fines cleared; NaN: no fines
    hold_time: np.ndarray  # s at this closure pressure (creep with ``hold:``: one entry per time; else 0)
    # Rp, Rv, Ra (paper Eqs. 8-10, 3 x 3 blocks) of the faces before any load (surface:, roughness), per run
    initial_rp_top: np.ndarray  # m
    initial_rv_top: np.ndarray  # m
    initial_ra_top: np.ndarray  # m
    initial_rp_bottom: np.ndarray  # m
    initial_rv_bottom: np.ndarray  # m
    initial_ra_bottom: np.ndarray  # m
    plastic_volume: np.ndarray  # m^3, rock of both plates yielded so far (mechanisms.plasticity); 0 elastic, NaN rigid

    def __len__(self) -> int:
        return int(np.asarray(self.closure_pressure).size)

    @classmethod
    def columns(cls) -> list[str]:
        """The per-pressure fields, in order (every field but :data:`RUN_FIELDS`)."""
        return [f.name for f in dataclasses.fields(cls) if f.name not in RUN_FIELDS]

    def records(self) -> list[dict[str, Any]]:
        """One dict per closure pressure, the SI values as Python floats, ints and bools (no pandas needed;
        ``pandas.DataFrame(summary.records())`` makes a table of it); units in :data:`SI_UNITS`."""
        values = {name: np.asarray(getattr(self, name)).tolist() for name in self.columns()}
        return [{name: column[i] for name, column in values.items()} for i in range(len(self))]

    def to_csv(self, path: str | Path | None = None) -> str:
        """The records as CSV, SI, the unit in each header (``closure_pressure_Pa``, ``aperture_m``); written to
        ``path`` when given. Returns the text."""
        names = self.columns()
        buf = io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")
        writer.writerow([f"{n}_{SI_UNITS[n]}" if n in SI_UNITS else n for n in names])
        for record in self.records():
            writer.writerow([repr(v) if isinstance(v, float) else v for v in record.values()])
        if path is not None:
            Path(path).write_text(buf.getvalue())
        return buf.getvalue()

    @classmethod
    def filled(cls, case_name: str, closure_pressure: Any, coupled: bool = False, has_flow: bool = False,
               **columns: Any) -> RunSummary:
        """A summary that knows only ``columns`` (e.g. a stand-in for the chain): the other per-pressure fields
        are NaN, ``False`` (flags) or 0 (counts)."""
        p = np.asarray(closure_pressure, dtype=float)
        blank: dict[str, np.ndarray] = {}
        for f in dataclasses.fields(cls):
            if f.name in RUN_FIELDS or f.name == "closure_pressure":
                continue
            default = _BLANK.get(f.name, NAN)
            blank[f.name] = np.asarray(columns.pop(f.name)) if f.name in columns else np.full(p.size, default)
        if columns:
            raise TypeError(f"RunSummary has no field {sorted(columns)[0]!r}")
        return cls(case_name=case_name, coupled=coupled, has_flow=has_flow, closure_pressure=p, **blank)


_BLANK: dict[str, object] = {"quasi_static": False, "coupling_converged": False, "top_plate_contacts": 0,
                             "dem_steps": 0, "coupling_iterations": 0, "grains": 0, "crushed_grains": 0,
                             "hold_time": 0.0}


def summarize(result: RunResult) -> RunSummary:
    """The SI summary of a finished run, from its stage records (``dem.npz``, ``coupling.npz``, the stages'
    info)."""
    initial, initial_t = _widths(result.seating)
    faces = initial_roughness(result.workspace.root / INITIAL_FACES_OUTPUT)
    steps = [_dem_step(result, n, initial, initial_t) | _rock_step(result, record) | _flow_step(result, n) | faces
             for n, record in enumerate(result.steps)]
    columns = {f.name: np.array([step[f.name] for step in steps])
               for f in dataclasses.fields(RunSummary) if f.name not in RUN_FIELDS}
    return RunSummary(case_name=result.case.name, coupled=result.coupled, has_flow=bool(result.flow), **columns)


def initial_roughness(path: Path) -> dict[str, float]:
    """Rp, Rv, Ra of the initial faces (``initial_faces.npz``; NaN without the file: a run of before). Heights
    from each face's mean plane, positive into the fracture: the bottom face's as they are, the top face's
    mirrored (its plate frame, as the deformed faces' columns have it)."""
    if not path.exists():
        return dict.fromkeys(INITIAL_ROUGHNESS, NAN)
    with np.load(path) as f:
        x, y, faces = f["x"], f["y"], {"bottom": f["bottom"], "top": -f["top"]}
    out: dict[str, float] = {}
    for plate in coupling_stage.PLATES:
        rough = surfaces.roughness(x, y, np.asarray(faces[plate]).T)
        out |= {f"initial_rp_{plate}": rough.rp, f"initial_rv_{plate}": rough.rv, f"initial_ra_{plate}": rough.ra}
    return out


def _widths(record: StageRecord) -> tuple[float, float]:
    """(aperture, transducer width) of a closure step (the same for a step without rock plates)."""
    info = record.info
    if "aperture" in info:
        return float(info["aperture"]), float(info["transducer_width"])
    return float(info["width"]), float(info["width"])


def _dem_step(result: RunResult, n: int, initial: float, initial_t: float) -> dict[str, Any]:
    """Pressure, widths and embedment of the n-th closure step (and its rigid-plate reference)."""
    record = result.steps[n]
    width, transducer = _widths(record)
    with np.load(record.path("dem.npz")) as d:
        out: dict[str, Any] = {
            "closure_pressure": float(d["closure_pressure"]),
            "aperture": width,
            "initial_aperture": initial,
            "width_reduction": fracture.width_reduction_ratio(initial, width),
            "quasi_static": bool(d["held"]),
            "plate_force": float(d["plate_force"]),
            "top_plate_contacts": int(np.sum(d["wall_contact_mesh"] == 0)),
            "dem_steps": int(d["steps"]),
            "grains": int(d["radius"].size),
            "crushed_grains": int(record.info.get("grains_deleted", 0)),
            # the pack's grains have the ids 1..N; a fragment gets an id above them
            "fragment_volume_fraction": float(np.sum(d["radius"][d["grain_id"] > result.pack.info["grains"]] ** 3)
                                              / np.sum(d["radius"] ** 3)),
            "hold_time": float(record.info.get("hold_time", 0.0)),
            "grains_through_plates": _through_plates(result, n, int(d["radius"].size)),
        }
    rigid = None
    if result.reference:  # the same closure pressure between rigid plates (a held step names its pressure)
        at = int(record.info.get("pressure_index", n + 1))
        rigid = float(result.reference[0].info["width"]) - float(result.reference[at].info["width"])
    depth = fracture.embedment_depth(initial, width, rigid)
    return out | {
        "transducer_width": transducer,
        "initial_transducer_width": initial_t,
        "transducer_width_reduction": fracture.width_reduction_ratio(initial_t, transducer),
        "embedment_depth": depth,
        "embedment_ratio": fracture.embedment_ratio(depth, initial),
        "rigid_width_reduction": NAN if rigid is None else rigid,
    }


def _through_plates(result: RunResult, n: int, grains_now: int) -> int:
    """Grains lost through the plates up to the n-th closure step: the pack's, plus those the crushing cascades
    created, less those they deleted, less those left (chain/dem.py drops a grain pressed through a plate)."""
    tallies = [step.info for step in [result.seating, *result.steps[: n + 1]]]
    created = sum(int(info.get("grains_created", 0)) for info in tallies)
    deleted = sum(int(info.get("grains_deleted", 0)) for info in tallies)
    return int(result.pack.info["grains"]) + created - deleted - grains_now


def _rock_step(result: RunResult, record: StageRecord) -> dict[str, Any]:
    """The deformed faces' roughness, the plates' stress and the coupling's convergence of a closure step."""
    if not result.coupled:
        out: dict[str, Any] = {f"{key}_{plate}": NAN for plate in coupling_stage.PLATES
                               for key in ("rp", "rv", "ra", "max_von_mises")}
        return out | {"coupling_iterations": 0, "coupling_converged": False, "coupling_residual": NAN,
                      "rock_seconds": 0.0, "plastic_volume": NAN}
    out = {"plastic_volume": 0.0}
    with np.load(record.path(coupling_stage.ROCK_OUTPUT)) as c:
        for plate in coupling_stage.PLATES:
            for key in ("rp", "rv", "ra"):
                out[f"{key}_{plate}"] = float(c[f"{plate}_{key}"])
            out[f"max_von_mises_{plate}"] = float(np.max(c[f"{plate}_von_mises"]))
            if f"{plate}_plastic_volume" in c.files:
                out["plastic_volume"] += float(c[f"{plate}_plastic_volume"])
    info = record.info
    return out | {"coupling_iterations": int(info["coupling_iterations"]),
                  "coupling_converged": bool(info["coupling_converged"]),
                  "coupling_residual": float(info["coupling_residual"]),
                  "rock_seconds": float(info["rock_seconds"])}


def _flow_step(result: RunResult, n: int) -> dict[str, float]:
    """Permeability and conductivity of the n-th closure pressure (NaN without a flow stage)."""
    if not result.flow:
        return {k: NAN for k in ("kx", "ky", "permeability", "porosity", "conductivity", "flow_backend_difference",
                                 "anisotropy", "conductivity_without_fines")}
    info = result.flow[n].info
    backends = info["backends"].values()
    # a mechanism's permeability hook leaves its kx, ky at the top (the solvers' own stay per backend)
    kx = float(info.get("kx", np.mean([b.get("kx", NAN) for b in backends])))
    ky = float(info.get("ky", np.mean([b.get("ky", NAN) for b in backends])))
    return {
        "kx": kx,
        "ky": ky,
        "anisotropy": kx / ky if ky > 0 else NAN,
        "conductivity_without_fines": float(info.get("without_fines", {}).get("conductivity", NAN)),
        "permeability": float(info["k"]),
        "porosity": float(info["porosity"]),
        "conductivity": float(info["conductivity"]),
        "flow_backend_difference": float(info.get("backend_difference", NAN)),
    }
