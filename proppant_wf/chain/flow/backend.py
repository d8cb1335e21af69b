"""The file contract both flow backends share (chain/flow/lbm.py, chain/flow/openfoam.py).

A backend runs as ``python -m proppant_wf.chain.flow.<backend> STAGE_DIR``: it reads ``mask.npy`` and
``flow_input.json`` from the stage directory, writes ``flow_output.json`` atomically and logs to its own log
file there. This module holds what is the same for both: the errors, reading and checking the inputs,
the atomic JSON writer, the command-line entry and the parent's side of the subprocess.
"""

from __future__ import annotations

import contextlib
import functools
import json
import logging
import os
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from proppant_wf.chain.solver_process import package_env, run_solver
from proppant_wf.chain.watch import LogWatch
from proppant_wf.errors import FlowError, FlowInputError, FlowStageError  # the stage's errors (old names too)
from proppant_wf.workflow.workspace import atomic_write_text

__all__ = ["FlowInputError", "FlowStageError", "MASK_FILE", "INPUT_FILE", "OUTPUT_FILE", "DIRECTIONS",
           "DirectionResult", "PoreGeometry", "pore_geometry", "hydraulic_diameter", "read_input_json",
           "parse_directions", "si_value", "load_mask", "write_json_atomic", "stage_main", "run_in_process",
           "run_subprocess"]

MASK_FILE = "mask.npy"
INPUT_FILE = "flow_input.json"
OUTPUT_FILE = "flow_output.json"
DIRECTIONS = {"x": 0, "y": 1, "z": 2}


def read_input_json(stage_dir: Path) -> tuple[dict[str, Any], Path]:
    """``flow_input.json`` of a stage as a dict (with the required ``voxel``), and its path."""
    path = Path(stage_dir) / INPUT_FILE
    try:
        raw = json.loads(path.read_text())
    except FileNotFoundError:
        raise FlowInputError(f"{path} is missing") from None
    except json.JSONDecodeError as exc:
        raise FlowInputError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(raw, dict):
        raise FlowInputError(f"{path}: expected a JSON object")
    if "voxel" not in raw:
        raise FlowInputError(f"{path}: 'voxel' (voxel edge length, m) is required")
    return raw, path


def parse_directions(raw: Mapping[str, Any], path: Path) -> list[str]:
    """The flow directions of an input (default x and y), checked."""
    directions = raw.get("directions", ["x", "y"])
    if isinstance(directions, str):
        directions = [directions]
    bad = [d for d in directions if d not in DIRECTIONS]
    if bad or not directions:
        raise FlowInputError(f"{path}: directions must be a list of 'x', 'y', 'z', got {directions!r}")
    return list(directions)


def si_value(raw: Mapping[str, Any], key: str, dimension: str, default: float | None = None) -> float | None:
    """A number (SI) or a string with a unit (``"0.02 mm"``) of an input, in SI."""
    from proppant_wf.case import units

    value = raw.get(key, default)
    if isinstance(value, str):
        return units.parse(value, dimension, key)
    return None if value is None else float(value)


def load_mask(stage_dir: Path) -> np.ndarray:
    """``mask.npy`` of a stage: a 3-D bool array (``True`` = solid) with at least one fluid voxel."""
    mask_path = Path(stage_dir) / MASK_FILE
    if not mask_path.exists():
        raise FlowInputError(f"{mask_path} is missing")
    try:
        mask = np.load(mask_path, allow_pickle=False)
    except ValueError as exc:
        raise FlowInputError(f"{mask_path}: not a numpy array file ({exc})") from None
    if mask.ndim != 3:
        raise FlowInputError(f"{mask_path}: expected a 3-D mask (nx, ny, nz), got shape {mask.shape}")
    if mask.dtype != bool:
        if not np.isin(mask, (0, 1)).all():
            raise FlowInputError(f"{mask_path}: expected a bool mask (solid=True), got dtype {mask.dtype}")
        mask = mask.astype(bool)
    if mask.all():
        raise FlowInputError(f"{mask_path}: the mask has no fluid voxel")
    return mask


def hydraulic_diameter(mask: np.ndarray, z_boundary: str = "walls") -> float:
    """``4 V_pore / S_wet`` in voxels, counting voxel faces between fluid and solid (and the z walls); both
    backends use it, so that they report the same Reynolds number for the same flow."""
    fluid = ~np.asarray(mask, dtype=bool)
    n_fluid = int(np.count_nonzero(fluid))
    if n_fluid == 0:
        return 0.0
    faces = 0
    for axis in (0, 1):
        faces += int(np.count_nonzero(fluid != np.roll(fluid, 1, axis=axis)))
    if z_boundary == "periodic":
        faces += int(np.count_nonzero(fluid != np.roll(fluid, 1, axis=2)))
    else:
        faces += int(np.count_nonzero(fluid[:, :, 1:] != fluid[:, :, :-1]))
        faces += int(np.count_nonzero(fluid[:, :, 0])) + int(np.count_nonzero(fluid[:, :, -1]))
    if faces == 0:  # fully periodic empty box: no walls at all
        return float("inf")
    return 4.0 * n_fluid / faces


@dataclass(frozen=True)
class PoreGeometry:
    """A checked solid mask (``True`` = solid) and what both solvers derive from it."""

    mask: np.ndarray
    voxel: float
    shape: tuple[int, int, int]
    n_cells: int
    n_fluid: int
    porosity: float
    d_h: float
    """Hydraulic diameter, voxels (:func:`hydraulic_diameter`)."""


def pore_geometry(mask: np.ndarray, voxel: float, z_boundary: str = "walls") -> PoreGeometry:
    """Check a mask and a voxel size (``ValueError`` naming what is wrong) and derive the pore geometry."""
    mask = np.asarray(mask)
    if mask.ndim != 3:
        raise ValueError(f"mask must be 3-D (nx, ny, nz), got shape {mask.shape}")
    mask = mask.astype(bool, copy=False)
    voxel = float(voxel)
    if not voxel > 0:
        raise ValueError(f"voxel must be positive, got {voxel!r}")
    shape = (int(mask.shape[0]), int(mask.shape[1]), int(mask.shape[2]))
    n_cells = int(np.prod(shape))
    n_fluid = n_cells - int(np.count_nonzero(mask))
    if n_fluid == 0:
        raise ValueError("the mask has no fluid voxel")
    return PoreGeometry(mask, voxel, shape, n_cells, n_fluid, n_fluid / n_cells, hydraulic_diameter(mask, z_boundary))


@dataclass
class DirectionResult:
    """What both backends report for the permeability along one direction (each adds its own fields)."""

    direction: str
    permeability_m2: float
    permeability_voxel2: float
    porosity: float
    reynolds: float
    """Pore Reynolds number ``U_pore d_h / nu`` (``U_pore = <u> / porosity``, ``d_h = 4 V_pore / S_wet``)."""
    reynolds_k: float
    """Permeability Reynolds number ``<u> sqrt(k) / nu``."""
    steps: int
    """LB time steps, or SIMPLE iterations."""
    converged: bool
    relative_change: float
    """Relative change of the mean velocity (LB, over the last check interval) or of the flux (SIMPLE, in the
    iteration where the stop criterion was met)."""
    wall_s: float
    """Seconds of the solve (LB: time stepping with the warm-start set-up; OpenFOAM: simpleFoam with the
    decomposition); set-up and meshing are in ``setup_s``."""
    setup_s: float
    mlups: float
    """Million cell updates (LB: all cells; OpenFOAM: mesh cells, SIMPLE iterations) per second."""
    force_lattice: float
    """Body force per fluid volume (LB) or unit mass (OpenFOAM, ``nu = 1``), voxel units."""
    mean_velocity_lattice: float
    """Darcy velocity over the whole grid, voxel units."""
    hydraulic_diameter_voxel: float
    threads: int
    """LB OpenMP threads, OpenFOAM MPI processes."""
    voxel_m: float
    shape: tuple[int, int, int]
    z_boundary: str
    warm_start: bool
    pressure_gradient_pa_per_m: float
    """The mean pressure gradient the body force stands for, in SI with the viscosity and density."""
    mean_velocity_m_per_s: float


def write_json_atomic(path: Path, data: Mapping[str, Any]) -> None:
    """Write ``data`` as JSON to ``path`` so that a reader never sees half of it."""
    atomic_write_text(Path(path), json.dumps(data, indent=2, allow_nan=True) + "\n")


def stage_main(prog: str, argv: Sequence[str] | None, run_stage: Callable[[Path], dict[str, Any]],
               log_file: str) -> int:
    """Command line ``python -m proppant_wf.chain.flow.<prog> STAGE_DIR``: 0 done, 2 bad input, 1 failure; or
    ``--serve FD``: a server that runs stage folders one after another in this process
    (:func:`proppant_wf.chain.solver_server.serve`, replies on file descriptor FD)."""
    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) == 2 and args[0] == "--serve" and args[1].isdigit():
        from proppant_wf.chain import solver_server

        with os.fdopen(int(args[1]), "w") as replies:
            return solver_server.serve(sys.stdin, replies,
                                       lambda stage_dir: run_in_process(prog, stage_dir, run_stage, log_file))
    if len(args) != 1 or args[0] in ("-h", "--help"):
        print(f"usage: python -m proppant_wf.chain.flow.{prog} STAGE_DIR", file=sys.stderr)
        return 2
    code, line = run_in_process(prog, Path(args[0]), run_stage, log_file)
    if line:
        print(line, file=sys.stderr)
    return code


def run_in_process(prog: str, stage_dir: Path, run_stage: Callable[[Path], dict[str, Any]],
                   log_file: str) -> tuple[int, str]:
    """Run one flow stage in this process, logging to its log file: ``(exit code, the one line for a failure)``
    with 0 done, 2 bad input, 1 failure (its traceback in the log)."""
    if not stage_dir.is_dir():
        return 2, f"{prog}: {stage_dir} is not a directory"
    log = logging.getLogger(f"proppant_wf.{prog}")
    handler = logging.FileHandler(stage_dir / log_file, mode="a")
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
    root = logging.getLogger("proppant_wf")
    root.addHandler(handler)
    root.setLevel(logging.INFO)
    try:
        out = run_stage(stage_dir)
        log.info("wrote %s", stage_dir / OUTPUT_FILE)
        print(json.dumps({k: out[k] for k in ("kx_m2", "ky_m2", "porosity", "Re", "converged")}), flush=True)
        return 0, ""
    except FlowInputError as exc:
        log.error("bad input: %s", exc)
        return 2, f"{prog}: {exc} (see {stage_dir / log_file})"
    except Exception as exc:
        log.exception("flow stage failed: %s", exc)
        return 1, f"{prog}: {exc} (see {stage_dir / log_file})"
    finally:  # a server's next stage logs to its own folder
        root.removeHandler(handler)
        handler.close()


def flow_progress(prog: str) -> Callable[[str], str | None]:
    """The progress message of a flow backend's log line (the LB's ``step ... k ... rel. change``, OpenFOAM's
    ``iteration ... rel. change``), or None for any other line."""
    def pick(line: str) -> str | None:
        return f"{prog}: " + line.split(" INFO ", 1)[-1].strip() if "rel. change" in line else None
    return pick


def run_subprocess(prog: str, stage_dir: str | Path, log_file: str, env: Mapping[str, str],
                   python: str | None = None, timeout: float | None = None,
                   watch: Callable[[str], None] | None = None, serve: bool = False) -> dict[str, Any]:
    """Run ``python -m proppant_wf.chain.flow.<prog> STAGE_DIR`` and return its ``flow_output.json``; with
    ``serve``, on a kept-alive server of that command (:mod:`proppant_wf.chain.solver_server`) unless
    ``PWF_SOLVER_SERVERS=0``.

    Raises :class:`FlowError` (``FlowStageError``) naming the stage's log file, with its last lines, when the
    process fails, times out or writes no output; the subprocess's output is appended to that log.
    """
    from proppant_wf.chain import solver_server

    stage_dir = Path(stage_dir).resolve()
    out_path = stage_dir / OUTPUT_FILE
    cmd = [python or sys.executable, "-m", f"proppant_wf.chain.flow.{prog}"]
    env = package_env(env)  # the child runs this checkout's code, whatever its interpreter has installed
    with LogWatch(stage_dir / log_file, watch, flow_progress(prog)) if watch else contextlib.nullcontext():
        out_path.unlink(missing_ok=True)  # an old result must not pass for this run's
        name = f"{prog} flow backend"
        if not (serve and solver_server.enabled() and solver_server.run_stage(
                stage_dir, cmd, env, timeout, log_file, OUTPUT_FILE, functools.partial(FlowError, solver=name))):
            run_solver([*cmd, str(stage_dir)], error=FlowError, solver=name, log=stage_dir / log_file, env=env,
                       timeout=timeout, outputs=[out_path])
    return json.loads(out_path.read_text())
