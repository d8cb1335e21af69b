"""OpenFOAM permeability stage: simpleFoam (SIMPLEC) on one hex per fluid voxel.

The second, independent flow backend beside :mod:`proppant_wf.chain.flow.lbm`; both read the same mask
and report the same permeability definition, so they are interchangeable in the pipeline.

Physics and conventions (identical to the lattice-Boltzmann backend):

* The grid is the mask ``(nx, ny, nz)``, ``True`` = solid, one cube per voxel. x and y are periodic
  (cyclic patches). With ``z_boundary="walls"`` (the default) the plates are no-slip walls on the z ends of
  the grid, i.e. half a voxel beyond the centres of the first and last layer -- exactly where the LB
  backend's halfway bounce-back puts them -- so a channel of ``nz`` fluid layers has aperture ``h = nz``.
  Plate material inside the mask is ordinary solid voxels. ``z_boundary="periodic"`` makes z cyclic too.
* The mesh is blockMesh's one hex per voxel (cell label ``i + nx*(j + ny*k)``), cut down to the fluid voxels
  with ``subsetMesh fluid -patch grains``: every face between a fluid and a solid voxel (also across a
  periodic side) becomes the no-slip wall patch ``grains``. Fluid pockets that cannot carry flux along the
  drive (they do not reach every layer along it) are left out: they carry no flow and would leave the
  pressure undetermined in a region without a reference cell.
* Steady incompressible Navier-Stokes (simpleFoam, SIMPLEC, laminar) at pore Reynolds number ~0.01, driven by
  a uniform body force ``g`` (``vectorSemiImplicitSource``) along the drive, the periodic equivalent of a
  mean pressure gradient ``-dp/dx = rho g``. The case is non-dimensional: lengths in voxels, ``nu = 1``.
* Darcy (paper Eq. 7): the superficial velocity is the total flux through the periodic face normal to the
  drive divided by the WHOLE cross-section (``ny * nz`` voxel faces for x, solid ones included), which for
  a steady periodic flow equals the velocity averaged over the whole grid; ``k = nu <u> / g`` voxel^2, times
  ``voxel**2`` for m^2. As with LB the permeability refers to the full grid height ``nz * voxel``.
* Second-order finite volumes: plane Poiseuille between the plates gives exactly
  ``k = h^2/12 (1 + 2/N^2)`` (N cells across the gap), i.e. +0.5 % at N = 20; LB TRT gives ``1/(2h^2)``.
* Gray voxels (optional ``solid_fraction.npy``, :mod:`gray`): the Brinkman equation's Darcy term as porosity
  sources per cellZone (``explicitPorositySource``, DarcyForchheimer), ``1/k_s`` with ``k_s`` from the LB's
  relation for the fraction, plus face corrections that give cell-centred volumes the Brinkman interface
  (:func:`gray.resistance`).
* The run stops on the flux, not on residuals: when the relative change of the flux from one iteration to
  the next stays below ``tolerance`` for ``consecutive`` iterations, the file ``STOP`` is created in the
  case, which OpenFOAM's ``abort`` function object turns into "write now and end" (parallel-safe).

File contract of ``python -m proppant_wf.chain.flow.openfoam STAGE_DIR`` (the LB stage's, see there):

* reads ``STAGE_DIR/mask.npy`` (bool ``(nx, ny, nz)``, ``True`` = solid) and ``STAGE_DIR/flow_input.json``
  (``voxel`` m, ``directions``, ``tolerance``, ``threads`` (= MPI processes), ``viscosity``, ``density``,
  ``z_boundary``, ``reynolds_target``, and OpenFOAM keys, see :func:`read_flow_input`); keys that only the
  LB backend knows (``tau``, ``dtype``, ...) are ignored;
* writes ``STAGE_DIR/flow_output.json`` atomically (``kx_m2``, ``kx_voxel2``, ``ky_m2``, ... , ``porosity``,
  ``Re``, ``steps`` (SIMPLE iterations), ``converged``, ``wall_s``, ``mlups``, ``directions`` ...);
* keeps one OpenFOAM case per direction, ``STAGE_DIR/openfoam/<direction>/``, with the tools' logs
  (``log.blockMesh``, ``log.subsetMesh``, ``log.decomposePar``, ``log.simpleFoam``) and the converged
  fields; the stage log is ``STAGE_DIR/flow_openfoam.log``.

OpenFOAM is found on ``PATH`` (Debian's ``openfoam`` package puts it in ``/usr/bin``) or in
``$PWF_OPENFOAM_BIN``; ``WM_PROJECT_DIR`` defaults to ``/usr/share/openfoam``.
"""

from __future__ import annotations

import logging
import math
import os
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import jinja2
import numpy as np

from proppant_wf.chain.flow import gray
from proppant_wf.chain.flow.backend import (
    DIRECTIONS,
    OUTPUT_FILE,
    DirectionResult,
    FlowInputError,
    FlowStageError,
    load_mask,
    parse_directions,
    pore_geometry,
    read_input_json,
    run_subprocess,
    si_value,
    stage_main,
    write_json_atomic,
)
from proppant_wf.chain.solver_process import kill_group, log_tail
from proppant_wf.errors import OpenFOAMNotFoundError  # defined in the one error tree, exported here

__all__ = [
    "OpenFOAMSettings",
    "PermeabilityResult",
    "FlowStageError",
    "FlowInputError",
    "OpenFOAMNotFoundError",
    "OpenFOAMFlowSolver",
    "permeability",
    "read_flow_input",
    "run_flow_stage",
    "run_stage",
    "openfoam_environment",
    "flow_cells",
    "main",
]

log = logging.getLogger("proppant_wf.flow_openfoam")

TEMPLATES = Path(__file__).resolve().parents[2] / "templates" / "openfoam"
LOG_FILE = "flow_openfoam.log"
CASES_DIR = "openfoam"
STOP_FILE = "STOP"
TOOLS = ("blockMesh", "subsetMesh", "simpleFoam")
PARALLEL_TOOLS = ("decomposePar", "mpirun")
DEFAULT_PROJECT_DIR = "/usr/share/openfoam"


# --------------------------------------------------------------------------------------------- settings


@dataclass
class OpenFOAMSettings:
    """Numerical settings of one permeability computation (voxel units, ``nu = 1``, unless stated)."""

    tolerance: float = 1e-5
    """Stop when the relative change of the flux still to come, estimated from the change per SIMPLE
    iteration and its geometric decay, is below this ..."""
    consecutive: int = 3
    """... in this many consecutive iterations."""
    min_iterations: int = 5
    max_iterations: int = 5000
    z_boundary: str = "walls"
    """``"walls"``: no-slip plates on the z ends of the grid; ``"periodic"``: z cyclic."""
    force: float | None = None
    """Body force per unit mass (voxel units); ``None`` picks one giving a pore Reynolds number near
    ``reynolds_target`` (the permeability does not depend on it in the Darcy regime)."""
    reynolds_target: float = 0.01
    processes: int | None = None
    """MPI processes; ``None``: the idle cores (those this process may use less the 1-minute load average
    of others), but at most one per ``cells_per_process`` mesh cells. 1 runs serially (no decomposePar, no
    mpirun). On a loaded machine MPI ranks wait for each other: 2 ranks on 2 busy cores ran 2.6x slower
    than 1."""
    cells_per_process: int = 50_000
    relax_u: float = 0.95
    """SIMPLEC velocity under-relaxation (pressure unrelaxed)."""
    p_tolerance: float = 1e-12
    p_rel_tol: float = 0.05
    u_tolerance: float = 1e-12
    u_rel_tol: float = 0.1
    u_solver: str = "GAMG"
    """Linear solver of the velocity equations: ``"GAMG"`` (Stokes flow: the U equations are diffusion
    equations, multigrid halves the time) or ``"smoothSolver"`` (symmetric Gauss-Seidel)."""
    write_format: str = "binary"
    """``"binary"`` or ``"ascii"`` fields and mesh."""
    reconstruct: bool = False
    """After a parallel run, reconstruct the converged fields into the case (``reconstructPar``)."""
    keep_filtered_pockets: bool = False
    """Keep fluid pockets that cannot carry flux along the drive in the mesh (see :func:`flow_cells`)."""
    timeout: float | None = None
    """Seconds one simpleFoam run may take before it is killed (``None``: no limit)."""
    viscosity: float = 1.0e-3
    """Dynamic viscosity of the fluid, Pa s (only for the SI velocity and pressure scales)."""
    density: float = 1000.0
    """Fluid density, kg/m^3 (only for the SI scales)."""
    tau: float = gray.DEFAULT_TAU
    """The LB relaxation time that gives a gray fraction B its meaning, the permeability k_s
    (:func:`gray.brinkman_permeability`); the finite-volume solve itself does not depend on it."""
    gray_zones: int = 48
    """At most this many cellZones of equal Darcy coefficient (:func:`gray.sink_zones`): each costs a few
    passes over the mesh per iteration."""
    gray_tolerance: float = 0.01
    """Relative width of a coefficient bin when the cells hold more distinct values than ``gray_zones``."""

    def __post_init__(self) -> None:
        if self.gray_zones < 1 or not self.gray_tolerance > 0:
            raise ValueError("gray_zones must be >= 1 and gray_tolerance > 0")
        if self.z_boundary not in ("walls", "periodic"):
            raise ValueError(f"z_boundary must be 'walls' or 'periodic', got {self.z_boundary!r}")
        if self.u_solver not in ("GAMG", "smoothSolver"):
            raise ValueError(f"u_solver must be 'GAMG' or 'smoothSolver', got {self.u_solver!r}")
        if self.write_format not in ("binary", "ascii"):
            raise ValueError(f"write_format must be 'binary' or 'ascii', got {self.write_format!r}")
        if not self.tolerance > 0:
            raise ValueError("tolerance must be positive")
        if self.consecutive < 1 or self.min_iterations < 1 or self.max_iterations < 2:
            raise ValueError("consecutive and min_iterations must be >= 1, max_iterations >= 2")
        if not 0 < self.relax_u <= 1:
            raise ValueError(f"relax_u must be in (0, 1], got {self.relax_u!r}")
        if self.processes is not None and self.processes < 1:
            raise ValueError(f"processes must be >= 1, got {self.processes!r}")
        if self.force is not None and not self.force > 0:
            raise ValueError(f"force must be positive, got {self.force!r}")


@dataclass
class PermeabilityResult(DirectionResult):
    """Permeability along one direction by simpleFoam: the shared fields and the SIMPLE diagnostics."""

    remaining_change: float
    """Estimated relative change of the flux still to come at that point (compared with ``tolerance``)."""
    mean_velocity_cells: float
    """The same from the cell velocities: ``sum(U V) / (nx ny nz)`` (differs at the solver tolerance)."""
    processes: int
    n_cells: int
    """Cells of the simpleFoam mesh (fluid voxels that can carry flux)."""
    n_fluid: int
    """Fluid voxels of the mask."""
    case_dir: str
    openfoam_version: str

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["shape"] = list(self.shape)
        return out


# --------------------------------------------------------------------------------------------- platform


def openfoam_environment(tools: Sequence[str] = TOOLS) -> tuple[dict[str, str], dict[str, str]]:
    """The environment to run OpenFOAM in and the full paths of ``tools``.

    ``$PWF_OPENFOAM_BIN`` (a directory) is searched before ``PATH``. ``WM_PROJECT_DIR`` defaults to
    ``/usr/share/openfoam`` (Debian); without it the tools stop with "Could not find mandatory etc entry".

    Raises:
        OpenFOAMNotFoundError: a tool is missing, with the install command.
    """
    env = dict(os.environ)
    extra = env.get("PWF_OPENFOAM_BIN")
    search = os.pathsep.join(p for p in (extra, env.get("PATH", "")) if p)
    paths: dict[str, str] = {}
    missing = []
    for tool in tools:
        found = shutil.which(tool, path=search)
        if found:
            paths[tool] = found
        else:
            missing.append(tool)
    if missing:
        raise OpenFOAMNotFoundError(
            f"OpenFOAM not found: {', '.join(missing)} not on PATH"
            + (f" or in PWF_OPENFOAM_BIN={extra}" if extra else "")
            + ". Install it with 'apt-get install -y --no-install-recommends openfoam' (scripts/install.sh does;"
            " Debian/Ubuntu's OpenFOAM v1912 is what this backend is validated with), or set PWF_OPENFOAM_BIN"
            " to the directory holding simpleFoam, or select the lattice-Boltzmann backend.")
    if not env.get("WM_PROJECT_DIR"):
        if Path(DEFAULT_PROJECT_DIR, "etc", "controlDict").exists():
            env["WM_PROJECT_DIR"] = DEFAULT_PROJECT_DIR
        else:
            root = Path(paths[tools[0]]).resolve().parent.parent
            for cand in (root / "share" / "openfoam", root):
                if (cand / "etc" / "controlDict").exists():
                    env["WM_PROJECT_DIR"] = str(cand)
                    break
    # one thread per MPI rank; the OpenFOAM tools are not threaded
    env.setdefault("OMP_NUM_THREADS", "1")
    # waiting MPI ranks yield the core instead of spinning: the machine is often shared
    env.setdefault("OMPI_MCA_mpi_yield_when_idle", "1")
    return env, paths


def _available_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def _idle_cores() -> int:
    """Cores this process may use, less the load of other processes (1-minute load average, ours excluded)."""
    cores = _available_cores()
    try:
        busy = max(0.0, os.getloadavg()[0] - 1.0)
    except (AttributeError, OSError):  # pragma: no cover - no load average
        busy = 0.0
    return max(1, min(cores, cores - int(busy + 0.5)))


def _openfoam_version(log_text: str) -> str:
    m = re.search(r"^Build\s*:\s*(.*)$", log_text, re.M)
    v = re.search(r"^Using\s*:\s*OpenFOAM-?\S*\s*\((\w+)\)", log_text, re.M)
    parts = [f"v{v.group(1)}" if v else "", m.group(1).strip() if m else ""]
    return " ".join(p for p in parts if p) or "unknown"


# --------------------------------------------------------------------------------------------- geometry


def flow_cells(mask: np.ndarray, axis: int, periodic_z: bool = False) -> tuple[np.ndarray, int]:
    """Fluid voxels of the connected pore regions that can carry flux along ``axis``.

    Fluid voxels are face-connected (x and y periodic, z too when ``periodic_z``). A region that does not
    occupy every layer along ``axis`` cannot have a net flux along it and, at steady state, has zero mean
    velocity: leaving it out changes neither the flux nor the Darcy average, and keeps the pressure of
    simpleFoam determined (one reference cell serves one connected region only).

    Returns:
        ``(keep, n_regions)``: a bool array like ``mask`` (True = mesh cell) and the number of kept regions.
    """
    from scipy import ndimage, sparse
    from scipy.sparse.csgraph import connected_components

    fluid = ~np.asarray(mask, dtype=bool)
    labels, n = ndimage.label(fluid)  # 6-connectivity (face neighbours), not periodic
    if n == 0:
        return np.zeros_like(fluid), 0
    # join the labels across the periodic sides
    pairs = []
    periodic_axes = (0, 1, 2) if periodic_z else (0, 1)
    for ax in periodic_axes:
        a = np.take(labels, 0, axis=ax)
        b = np.take(labels, -1, axis=ax)
        both = (a > 0) & (b > 0)
        pairs.append(np.stack([a[both], b[both]]))
    edges = np.concatenate(pairs, axis=1) if pairs else np.zeros((2, 0), dtype=labels.dtype)
    graph = sparse.coo_matrix((np.ones(edges.shape[1]), (edges[0] - 1, edges[1] - 1)), shape=(n, n))
    _, region_of_label = connected_components(graph, directed=False)
    region = np.zeros(labels.shape, dtype=np.int64)
    region[fluid] = region_of_label[labels[fluid] - 1] + 1
    n_regions = int(region.max())
    # layers along the axis that each region occupies
    layer = np.broadcast_to(np.arange(mask.shape[axis]).reshape([-1 if a == axis else 1 for a in range(3)]),
                            mask.shape)
    occupied = np.zeros((n_regions + 1, mask.shape[axis]), dtype=bool)
    occupied[region[fluid], layer[fluid]] = True
    spanning = occupied[1:].all(axis=1)
    keep_regions = np.concatenate([[False], spanning])
    return keep_regions[region], int(np.count_nonzero(spanning))


# --------------------------------------------------------------------------------------------- case files


def _jinja_env() -> jinja2.Environment:
    return jinja2.Environment(loader=jinja2.FileSystemLoader(TEMPLATES), undefined=jinja2.StrictUndefined,
                              keep_trailing_newline=True, trim_blocks=True, lstrip_blocks=True)


def _render(env: jinja2.Environment, template: str, path: Path, **context: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(env.get_template(template).render(**context))


def _split(processes: int, shape: tuple[int, int, int]) -> tuple[int, int, int]:
    """Processor counts along x, y, z (their product is ``processes``): as square as the grid allows in x-y,
    never along z (a fracture is thin)."""
    best = (processes, 1, 1)
    best_score = float("inf")
    for px in range(1, processes + 1):
        if processes % px:
            continue
        py = processes // px
        # aspect mismatch of the sub-domains
        score = abs(math.log((shape[0] / px) / (shape[1] / py)))
        if score < best_score:
            best, best_score = (px, py, 1), score
    return best


class _Monitor:
    """Follows the flux from iteration to iteration and decides when it has converged.

    SIMPLE converges geometrically: with the per-iteration change ``d_n`` and the contraction rate ``r``
    (from the last changes), the flux still lacks about ``d_n r / (1 - r)``. The run has converged when this
    estimate of the remaining relative change (the change itself while ``r`` is not yet known or >= 1 is
    not used: then it is infinite) stays below the tolerance for ``consecutive`` iterations.
    """

    def __init__(self, settings: OpenFOAMSettings) -> None:
        self.settings = settings
        self.iteration = 0
        self.flux: float | None = None
        self.velocity_integral: tuple[float, float, float] | None = None
        self.rel = float("inf")
        """Relative change of the flux in the last iteration."""
        self.remaining = float("inf")
        """Estimated relative change still to come (``rel * r / (1 - r)``)."""
        self.below = 0
        self.changes: list[float] = []
        self.converged = False
        """Set once the criterion was met (the stop was requested)."""
        self.converged_at: tuple[int, float, float, float] | None = None
        """``(iteration, flux, change, still to come)`` when the criterion was met."""

    def add_flux(self, value: float) -> bool:
        """Record a flux; True when converged."""
        if not math.isfinite(value):
            raise FloatingPointError(f"simpleFoam diverged: flux {value} at iteration {self.iteration}")
        if self.flux is not None:
            self.rel = abs(value - self.flux) / max(abs(value), 1e-300)
            self.changes.append(self.rel)
            lag = min(3, len(self.changes) - 1)
            if self.rel == 0.0:
                self.remaining = 0.0
            elif lag >= 1 and self.changes[-1 - lag] > 0:
                r = (self.rel / self.changes[-1 - lag]) ** (1.0 / lag)
                self.remaining = self.rel * r / (1.0 - r) if r < 1.0 else float("inf")
            self.below = self.below + 1 if self.remaining < self.settings.tolerance else 0
        self.flux = value
        if not self.converged and self.below >= self.settings.consecutive \
                and self.iteration >= self.settings.min_iterations:
            self.converged = True
            self.converged_at = (self.iteration, value, self.rel, self.remaining)
            return True
        return False


_TIME_RE = re.compile(r"^Time = (\S+)")
_FLUX_RE = re.compile(r"^\s*sum\((\S+)\) of phi = (\S+)")
_VEL_RE = re.compile(r"^\s*volIntegrate\((?:\S*)\) of U = \((\S+) (\S+) (\S+)\)")


class OpenFOAMFlowSolver:
    """One geometry; :meth:`run` writes a case under ``work_dir/<direction>`` and computes the permeability.

    The mesh is built once (blockMesh + subsetMesh) and copied into the case of another direction when that
    direction keeps the same cells.
    """

    def __init__(self, mask: np.ndarray, voxel: float, settings: OpenFOAMSettings | None = None,
                 work_dir: str | Path | None = None, fraction: np.ndarray | None = None) -> None:
        self.settings = settings = settings or OpenFOAMSettings()
        # gray voxels (B in (0, 1)) are fluid cells with a Darcy sink; B = 1 voxels are solid
        mask, self.fraction = gray.split(mask, fraction)
        geometry = pore_geometry(mask, voxel, settings.z_boundary)
        self.mask, self.voxel, self.shape = geometry.mask, geometry.voxel, geometry.shape
        self.n_voxels, self.n_fluid, self.porosity = geometry.n_cells, geometry.n_fluid, geometry.porosity
        self.d_h = geometry.d_h
        self.env, self.tools = openfoam_environment()
        self._tmp: tempfile.TemporaryDirectory | None = None
        if work_dir is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="pwf_openfoam_")
            work_dir = self._tmp.name
        self.work_dir = Path(work_dir)
        self.work_dir.mkdir(parents=True, exist_ok=True)
        self.jinja = _jinja_env()
        self._meshes: list[tuple[np.ndarray, Path]] = []  # (cells, case dir holding that mesh)
        self.version = "unknown"
        self.gray_info: dict[str, Any] | None = None  # gray cells, zones, sink deviation (set per run)

    def close(self) -> None:
        """Remove the temporary work directory (only when none was given)."""
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None

    def __enter__(self) -> OpenFOAMFlowSolver:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- helpers ----------------------------------------------------------------------------------------

    def auto_force(self) -> float:
        """Body force giving a pore Reynolds number near ``reynolds_target`` for a Poiseuille-like pore of
        hydraulic diameter ``d_h`` (``nu = 1``): ``U ~ g d_h^2 / 32``, ``Re = U d_h`` -- as the LB backend."""
        d_h = min(self.d_h, 2.0 * max(self.shape))
        return self.settings.reynolds_target * 32.0 / d_h**3

    def _tool(self, case: Path, name: str, args: Sequence[str] = (), parallel: int = 0) -> str:
        """Run one OpenFOAM tool in ``case``, its output to ``case/log.<name>``; returns the output."""
        cmd = [self.tools.get(name) or name, "-case", str(case), *args]
        if parallel > 1:
            cmd = [self.tools["mpirun"], *_mpirun_flags(), "-np", str(parallel), *cmd, "-parallel"]
        log_path = case / f"log.{name}"
        with open(log_path, "w") as fh:
            proc = subprocess.run(cmd, env=self.env, stdout=fh, stderr=subprocess.STDOUT, cwd=case)
        text = log_path.read_text(errors="replace")
        if proc.returncode != 0:
            raise FlowStageError(f"{name} failed in {case} (exit status {proc.returncode}); see {log_path}\n"
                                 + log_tail(log_path))
        return text

    def _processes(self, n_cells: int) -> int:
        s = self.settings
        if s.processes is not None:
            n = s.processes
        else:
            n = min(_idle_cores(), max(1, n_cells // max(s.cells_per_process, 1)))
        n = max(1, min(n, n_cells))
        if n > 1:
            try:
                _, paths = openfoam_environment(PARALLEL_TOOLS)
            except OpenFOAMNotFoundError as exc:
                if s.processes is not None:
                    raise
                log.warning("running serially: %s", exc)
                return 1
            self.tools.update(paths)
        return n

    def _patches(self) -> tuple[list[str], list[str]]:
        periodic_z = self.settings.z_boundary == "periodic"
        cyclic = ["x0", "x1", "y0", "y1"] + (["z0", "z1"] if periodic_z else [])
        walls = ([] if periodic_z else ["z0", "z1"]) + ["grains"]
        return cyclic, walls

    # -- mesh -------------------------------------------------------------------------------------------

    def _build_mesh(self, case: Path, cells: np.ndarray) -> float:
        """blockMesh (one hex per voxel) and subsetMesh to ``cells``; returns the seconds taken."""
        t0 = time.perf_counter()
        nx, ny, nz = self.shape
        system = case / "system"
        system.mkdir(parents=True, exist_ok=True)
        _render(self.jinja, "blockMeshDict.j2", system / "blockMeshDict", nx=nx, ny=ny, nz=nz,
                periodic_z=self.settings.z_boundary == "periodic")
        text = self._tool(case, "blockMesh")
        self.version = _openfoam_version(text)
        # the cellSet of the fluid cells, label i + nx*(j + ny*k): Fortran order of the (nx, ny, nz) array
        labels = np.flatnonzero(cells.ravel(order="F"))
        sets = case / "constant" / "polyMesh" / "sets"
        sets.mkdir(parents=True, exist_ok=True)
        with open(sets / "fluid", "w") as fh:
            fh.write(self.jinja.get_template("cellSet.j2").render())
            fh.write(f"\n{labels.size}\n(\n")
            for start in range(0, labels.size, 1 << 20):  # 4x faster than np.savetxt
                fh.write("\n".join(map(str, labels[start:start + (1 << 20)].tolist())))
                fh.write("\n")
            fh.write(")\n")
        if labels.size < self.n_voxels:
            self._tool(case, "subsetMesh", ["fluid", "-patch", "grains", "-overwrite"])
        n_mesh = _mesh_cells(case)
        if n_mesh is not None and n_mesh != labels.size:
            raise FlowStageError(f"subsetMesh left {n_mesh} cells, expected {labels.size} fluid cells; "
                                 f"see {case / 'log.subsetMesh'}")
        shutil.rmtree(sets, ignore_errors=True)
        zones, _ = self._gray_zones(cells)
        if zones:
            self._write_cell_zones(case, zones)
        return time.perf_counter() - t0

    def _write_cell_zones(self, case: Path, zones: list[np.ndarray]) -> None:
        """``constant/polyMesh/cellZones``: the gray zones ``gray0``, ``gray1``, ... (subset-mesh labels, which
        subsetMesh numbers in the order of the kept voxels). Zones are part of the mesh, so decomposePar
        splits them with it and a copied mesh keeps them."""
        with open(case / "constant" / "polyMesh" / "cellZones", "w") as fh:
            fh.write(self.jinja.get_template("cellZones.j2").render())
            fh.write(f"\n{len(zones)}\n(\n")
            for z, labels in enumerate(zones):
                fh.write(f"gray{z}\n{{\n    type cellZone;\n    cellLabels List<label> {labels.size}\n(\n")
                fh.write("\n".join(map(str, labels.tolist())))
                fh.write("\n);\n}\n")
            fh.write(")\n")

    def _mesh_for(self, case: Path, cells: np.ndarray) -> float:
        """Put the mesh of ``cells`` into ``case``: copied from an earlier case, or built."""
        for other_cells, other_case in self._meshes:
            if other_case != case and np.array_equal(other_cells, cells):
                dst = case / "constant" / "polyMesh"
                shutil.rmtree(dst, ignore_errors=True)
                shutil.copytree(other_case / "constant" / "polyMesh", dst)
                log.info("mesh of %s reused from %s", case.name, other_case)
                return 0.0
        secs = self._build_mesh(case, cells)
        self._meshes = [m for m in self._meshes if m[1] != case] + [(cells, case)]
        return secs

    # -- run --------------------------------------------------------------------------------------------

    def _write_case(self, case: Path, direction: str, axis: int, force: float, cells: np.ndarray) -> float:
        """The case's dictionaries, mesh and initial fields (drive along ``axis``, the gray cells' sinks);
        returns the seconds spent meshing."""
        s = self.settings
        cyclic, walls = self._patches()
        fvec = ["0", "0", "0"]
        fvec[axis] = repr(force)
        system, constant, zero = case / "system", case / "constant", case / "0"
        common = {"direction": direction}
        _render(self.jinja, "controlDict.j2", system / "controlDict", max_iterations=s.max_iterations,
                write_format=s.write_format, flux_patch=f"{direction}1", stop_file=STOP_FILE, **common)
        _render(self.jinja, "fvSchemes.j2", system / "fvSchemes", **common)
        _render(self.jinja, "fvSolution.j2", system / "fvSolution", p_tolerance=s.p_tolerance,
                p_rel_tol=s.p_rel_tol, u_tolerance=s.u_tolerance, u_rel_tol=s.u_rel_tol, relax_u=s.relax_u,
                u_solver=s.u_solver,
                **common)
        _, sinks = self._gray_zones(cells)
        _render(self.jinja, "fvOptions.j2", system / "fvOptions", force_vector=" ".join(fvec),
                gray_sinks=[repr(float(v)) for v in sinks], **common)
        _render(self.jinja, "transportProperties.j2", constant / "transportProperties", nu=1, **common)
        _render(self.jinja, "turbulenceProperties.j2", constant / "turbulenceProperties", **common)
        setup_s = self._mesh_for(case, cells)  # needs system/controlDict; 0/ comes after subsetMesh
        _render(self.jinja, "U.j2", zero / "U", cyclic_patches=cyclic, wall_patches=walls, **common)
        _render(self.jinja, "p.j2", zero / "p", cyclic_patches=cyclic, wall_patches=walls, **common)
        return setup_s

    def _gray_zones(self, cells: np.ndarray) -> tuple[list[np.ndarray], np.ndarray]:
        """The mesh cells with a Darcy coefficient (:func:`gray.resistance`: the gray cells, with their wall
        corrections, and the clear cells beside them), grouped by coefficient (:func:`gray.sink_zones`): per
        zone the labels of its cells in the subset mesh, and the coefficients (voxel units, ``nu = 1``)."""
        if self.fraction is None:
            return [], np.zeros(0)
        s = self.settings
        coeff = gray.resistance(self.fraction, cells, s.tau, s.z_boundary == "periodic")
        kept = coeff.ravel(order="F")[np.flatnonzero(cells.ravel(order="F"))]  # mesh cell n: n-th kept voxel
        labels = np.flatnonzero(kept > 0.0)
        if labels.size == 0:
            return [], np.zeros(0)
        zone, values = gray.sink_zones(kept[labels], s.gray_tolerance, s.gray_zones)
        deviation = float(np.max(np.abs(values[zone] / kept[labels] - 1.0)))
        self.gray_info = {"cells": int(labels.size), "zones": int(values.size), "max_sink_deviation": deviation,
                          "tau": s.tau}
        return [labels[zone == z] for z in range(values.size)], values

    def run(self, direction: str = "x") -> PermeabilityResult:
        """Steady flow under a body force along ``direction``; returns the permeability.

        The case is ``work_dir/<direction>`` (rewritten from scratch).
        """
        s = self.settings
        if direction not in DIRECTIONS:
            raise ValueError(f"direction must be one of x, y, z, got {direction!r}")
        axis = DIRECTIONS[direction]
        if axis == 2 and s.z_boundary == "walls":
            raise ValueError("no flow along z between no-slip plates: use z_boundary='periodic'")
        case = self.work_dir / direction
        if case.exists():
            shutil.rmtree(case)
        case.mkdir(parents=True)
        force = float(s.force) if s.force is not None else self.auto_force()

        if s.keep_filtered_pockets:
            cells, n_regions = ~self.mask, -1
        else:
            cells, n_regions = flow_cells(self.mask, axis, s.z_boundary == "periodic")
        n_cells = int(np.count_nonzero(cells))
        if n_regions > 1:
            log.warning("%s: %d separate pore regions carry flux; the pressure is pinned in one of them only",
                        direction, n_regions)
        if n_cells < self.n_fluid:
            log.info("%s: %d of %d fluid voxels are in pockets that cannot carry flux along %s; left out",
                     direction, self.n_fluid - n_cells, self.n_fluid, direction)
        if n_cells == 0:
            log.warning("%s: no pore region spans the grid along %s: k = 0", direction, direction)
            return self._result(direction, case, force, 0.0, 0.0, 0, True, 0.0, 0.0, 0.0, 0.0, 0, 1)

        cyclic, walls = self._patches()
        common = {"direction": direction}
        processes = self._processes(n_cells)
        setup_s = self._write_case(case, direction, axis, force, cells)

        t0 = time.perf_counter()
        if processes > 1:
            system = case / "system"
            split = _split(processes, self.shape)
            # Every cyclic pair is kept whole on one processor per face pair: a face pair split between two
            # processors becomes a processorCyclic face and drops out of the patch, so the flux summed over
            # the patch would miss it (hierarchical splits by cell counts, not exactly on a voxel plane).
            preserve = cyclic
            _render(self.jinja, "decomposeParDict.j2", system / "decomposeParDict", processes=processes,
                    split=split, preserve_patches=preserve, **common)
            self._tool(case, "decomposePar", ["-force"])
        monitor, version, rc = self._simple_foam(case, processes)
        wall_s = time.perf_counter() - t0
        if version != "unknown":
            self.version = version
        if processes > 1 and s.reconstruct:
            self._tool(case, "reconstructPar", ["-latestTime"])
        if monitor.flux is None:
            raise FlowStageError(f"simpleFoam printed no flux in {case}; see {case / 'log.simpleFoam'}")
        converged = monitor.converged
        area = self.n_voxels / self.shape[axis]  # whole cross-section normal to the drive, voxel faces
        u_darcy = monitor.flux / area
        u_cells = (monitor.velocity_integral[axis] / self.n_voxels) if monitor.velocity_integral else float("nan")
        rel, remaining = monitor.converged_at[2:] if monitor.converged_at else (monitor.rel, monitor.remaining)
        return self._result(direction, case, force, u_darcy, u_cells, monitor.iteration, converged, rel,
                            remaining, wall_s, setup_s, n_cells, processes)

    def _simple_foam(self, case: Path, processes: int) -> tuple[_Monitor, str, int]:
        """Run simpleFoam, following its output; create the stop file when the flux has converged."""
        s = self.settings
        cmd = [self.tools["simpleFoam"], "-case", str(case)]
        if processes > 1:
            cmd = [self.tools["mpirun"], *_mpirun_flags(), "-np", str(processes), *cmd, "-parallel"]
        log_path = case / "log.simpleFoam"
        monitor = _Monitor(s)
        stop = case / STOP_FILE
        stop.unlink(missing_ok=True)
        head: list[str] = []
        with open(log_path, "w") as fh:
            # own process group: a kill reaches mpirun's ranks too (SIGKILL to mpirun alone orphans them)
            proc = subprocess.Popen(cmd, env=self.env, cwd=case, stdout=subprocess.PIPE,
                                    stderr=subprocess.STDOUT, text=True, bufsize=1, start_new_session=True)
            timed_out = threading.Event()

            def _kill() -> None:
                timed_out.set()
                _kill_group(proc)

            watchdog = threading.Timer(s.timeout, _kill) if s.timeout is not None else None
            if watchdog is not None:
                watchdog.daemon = True
                watchdog.start()
            try:
                assert proc.stdout is not None
                for line in proc.stdout:
                    fh.write(line)
                    if len(head) < 40:
                        head.append(line)
                    m = _TIME_RE.match(line)
                    if m:
                        monitor.iteration = int(float(m.group(1)))
                        continue
                    m = _FLUX_RE.match(line)
                    if m:
                        value = float(m.group(2))
                        if monitor.add_flux(value):
                            stop.touch()
                            log.info("%s: flux converged at iteration %d (change %.2e, still to come %.2e); "
                                     "stopping", case.name, monitor.iteration, monitor.rel, monitor.remaining)
                        if monitor.iteration % 10 == 0:
                            log.info("%s iteration %5d  flux %.10e  rel. change %.3e", case.name,
                                     monitor.iteration, value, monitor.rel)
                        continue
                    m = _VEL_RE.match(line)
                    if m:
                        monitor.velocity_integral = tuple(float(g) for g in m.groups())  # type: ignore
            except BaseException:
                _kill_group(proc)
                proc.wait()
                raise
            finally:
                if watchdog is not None:
                    watchdog.cancel()
            rc = proc.wait()
        stop.unlink(missing_ok=True)
        if timed_out.is_set():
            raise FlowStageError(f"simpleFoam in {case} was killed after {s.timeout} s (iteration "
                                 f"{monitor.iteration}); see {log_path}")
        if rc != 0:
            raise FlowStageError(f"simpleFoam failed in {case} (exit status {rc}); see {log_path}\n"
                                 + log_tail(log_path))
        return monitor, _openfoam_version("".join(head)), rc

    def _result(self, direction: str, case: Path, force: float, u_darcy: float, u_cells: float, steps: int,
                converged: bool, rel: float, remaining: float, wall_s: float, setup_s: float, n_cells: int,
                processes: int) -> PermeabilityResult:
        s = self.settings
        k_vox = u_darcy / force  # nu = 1
        u_pore = u_darcy / self.porosity
        d_h = self.d_h if math.isfinite(self.d_h) else float(min(self.shape))
        nu_si = s.viscosity / s.density
        t_unit = self.voxel**2 / nu_si  # the case's time unit in s (nu = 1 voxel^2 per unit)
        result = PermeabilityResult(
            direction=direction,
            permeability_m2=k_vox * self.voxel**2,
            permeability_voxel2=k_vox,
            porosity=self.porosity,
            reynolds=abs(u_pore) * d_h,
            reynolds_k=abs(u_darcy) * math.sqrt(max(k_vox, 0.0)),
            steps=int(steps),
            converged=bool(converged),
            relative_change=float(rel),
            remaining_change=float(remaining),
            wall_s=wall_s,
            setup_s=setup_s,
            mlups=n_cells * steps / max(wall_s, 1e-12) / 1e6,
            force_lattice=force,
            mean_velocity_lattice=u_darcy,
            mean_velocity_cells=u_cells,
            hydraulic_diameter_voxel=d_h,
            processes=processes,
            threads=processes,
            n_cells=n_cells,
            n_fluid=self.n_fluid,
            voxel_m=self.voxel,
            shape=self.shape,
            z_boundary=s.z_boundary,
            warm_start=False,
            pressure_gradient_pa_per_m=force * s.density * self.voxel / t_unit**2,
            mean_velocity_m_per_s=u_darcy * self.voxel / t_unit,
            case_dir=str(case),
            openfoam_version=self.version,
        )
        level = logging.INFO if converged else logging.WARNING
        log.log(level, "%s: k = %.6e m^2 (%.6g voxel^2), porosity %.4f, Re %.2e, %d iterations, converged %s, "
                "%.1f s on %d processes, %.2f M cell-iterations/s", direction, result.permeability_m2, k_vox,
                self.porosity, result.reynolds, steps, converged, wall_s, processes, result.mlups)
        if result.reynolds > 0.1:
            log.warning("pore Reynolds number %.3g is not << 1: lower the force", result.reynolds)
        return result


_kill_group = kill_group  # one implementation, shared with the stage runner (chain/solver_process.py)


def _mpirun_flags() -> list[str]:
    flags = ["--oversubscribe"]
    if hasattr(os, "geteuid") and os.geteuid() == 0:
        flags.insert(0, "--allow-run-as-root")
    return flags


def _mesh_cells(case: Path) -> int | None:
    """nCells from the header note of ``constant/polyMesh/owner``."""
    owner = case / "constant" / "polyMesh" / "owner"
    try:
        with open(owner, "rb") as fh:
            head = fh.read(2000).decode("ascii", errors="replace")
    except OSError:
        return None
    m = re.search(r"nCells:\s*(\d+)", head)
    return int(m.group(1)) if m else None


def permeability(mask: np.ndarray, voxel: float, direction: str = "x", *, case_dir: str | Path | None = None,
                 settings: OpenFOAMSettings | None = None, fraction: np.ndarray | None = None,
                 **options: Any) -> PermeabilityResult:
    """Permeability (m^2) of a voxel mask along one direction with simpleFoam, run in-process.

    Args:
        mask: ``bool`` ``(nx, ny, nz)``, ``True`` = solid.
        voxel: voxel edge, m.
        direction: ``"x"`` or ``"y"`` (``"z"`` only with ``z_boundary="periodic"``).
        case_dir: where the case goes (``case_dir/<direction>``, kept); default a temporary directory that
            is removed afterwards.
        settings: an :class:`OpenFOAMSettings`; or give its fields as keyword ``options``
            (``z_boundary="periodic"``, ``processes=2``, ...).
        fraction: optional gray fractions ``B`` (:mod:`gray`): partial voxels get the Darcy sink of their
            permeability, ``B = 1`` voxels are solid.
    """
    if settings is None:
        settings = OpenFOAMSettings(**options)
    elif options:
        raise TypeError("give either settings or keyword options, not both")
    with OpenFOAMFlowSolver(mask, voxel, settings, work_dir=case_dir, fraction=fraction) as solver:
        return solver.run(direction)


# --------------------------------------------------------------------------------------------- stage

# keys of flow_input.json that belong to the lattice-Boltzmann backend only
_LB_ONLY = {"magic", "check_interval", "max_steps", "dtype", "target", "warm_start", "pin_steps"}


def read_flow_input(stage_dir: str | Path) -> dict[str, Any]:
    """Read ``flow_input.json`` and return it normalised (SI floats, defaults filled in).

    Shared keys (as the LB backend): ``voxel`` (m; a number or a string with a unit such as ``"0.02 mm"``),
    ``directions`` (default ``["x", "y"]``), ``tolerance`` (1e-5, here the relative change of the flux per
    SIMPLE iteration), ``viscosity`` (Pa s), ``density`` (kg/m^3), ``z_boundary`` (``"walls"``), ``force``
    (body force per unit mass in voxel units with ``nu = 1``; default automatic), ``reynolds_target``,
    ``threads`` (taken as the number of MPI processes). OpenFOAM keys, at the top level or in an
    ``"openfoam"`` mapping that overrides the top level: ``processes``, ``max_iterations`` (5000),
    ``min_iterations``, ``consecutive`` (3), ``relax_u`` (0.95), ``p_rel_tol``, ``u_rel_tol``,
    ``p_tolerance``, ``u_tolerance``, ``write_format`` (``"binary"``), ``reconstruct``, ``timeout`` (s),
    ``cells_per_process``, ``keep_filtered_pockets``, ``gray_zones`` (48), ``gray_tolerance`` (0.01).
    ``tau`` (the LB's) gives a gray fraction its permeability (``solid_fraction.npy``, see :mod:`gray`).
    Other LB-only keys are ignored.
    """
    stage_dir = Path(stage_dir)
    raw, path = read_input_json(stage_dir)
    try:
        return _parse_flow_input(raw, path)
    except FlowInputError:
        raise
    except (ValueError, TypeError) as exc:
        raise FlowInputError(f"{path}: {exc}") from None


def _parse_flow_input(raw: dict[str, Any], path: Path) -> dict[str, Any]:
    """The body of :func:`read_flow_input`; ``ValueError`` / ``TypeError`` become :class:`FlowInputError`."""
    of = raw.get("openfoam") or {}
    if not isinstance(of, Mapping):
        raise FlowInputError(f"{path}: 'openfoam' must be a mapping of OpenFOAM settings")
    merged = {k: v for k, v in raw.items() if k != "openfoam"}
    merged.update(of)

    def si(key: str, dimension: str, default: float | None = None) -> float | None:
        return si_value(merged, key, dimension, default)

    directions = parse_directions(merged, path)
    fields = {"tolerance": float, "consecutive": int, "min_iterations": int, "max_iterations": int,
              "z_boundary": str, "reynolds_target": float, "cells_per_process": int, "relax_u": float,
              "p_tolerance": float, "p_rel_tol": float, "u_tolerance": float, "u_rel_tol": float,
              "write_format": str, "u_solver": str, "reconstruct": bool, "keep_filtered_pockets": bool,
              "tau": float, "gray_zones": int, "gray_tolerance": float}
    known = set(fields) | {"voxel", "directions", "viscosity", "density", "force", "threads", "processes",
                           "timeout", "backend"}
    unknown = sorted(set(merged) - known - _LB_ONLY)
    if unknown:
        log.warning("%s: ignoring unknown keys %s", path, unknown)
    kwargs: dict[str, Any] = {k: conv(merged[k]) for k, conv in fields.items() if merged.get(k) is not None}
    processes = merged.get("processes", merged.get("threads"))
    settings = OpenFOAMSettings(
        **kwargs,
        force=None if merged.get("force") is None else float(merged["force"]),
        processes=None if processes is None else int(processes),
        timeout=None if merged.get("timeout") is None else float(merged["timeout"]),
        viscosity=si("viscosity", "viscosity", 1e-3),
        density=si("density", "density", 1000.0),
    )
    if "z" in directions and settings.z_boundary == "walls":
        raise FlowInputError(f"{path}: no flow along z between no-slip plates; use z_boundary 'periodic'")
    voxel = si("voxel", "length")
    if voxel is None or not voxel > 0:
        raise FlowInputError(f"{path}: voxel must be a positive length, got {merged.get('voxel')!r}")
    return {"voxel": voxel, "directions": list(directions), "settings": settings}


def run_stage(stage_dir: str | Path) -> dict[str, Any]:
    """Run the flow stage in this process: read the inputs of ``stage_dir``, write its outputs."""
    stage_dir = Path(stage_dir)
    (stage_dir / OUTPUT_FILE).unlink(missing_ok=True)  # a failed rerun must not leave a stale result
    cfg = read_flow_input(stage_dir)
    mask = load_mask(stage_dir)
    fraction = gray.load_fraction(stage_dir, mask)
    settings: OpenFOAMSettings = cfg["settings"]
    env_processes = os.environ.get("PWF_OPENFOAM_PROCESSES", "").strip()
    if env_processes:
        settings.processes = int(env_processes)
    voxel = float(cfg["voxel"])
    t0 = time.perf_counter()
    solver = OpenFOAMFlowSolver(mask, voxel, settings, work_dir=stage_dir / CASES_DIR, fraction=fraction)
    results = {d: solver.run(d) for d in cfg["directions"]}
    out: dict[str, Any] = {}
    for d in ("x", "y", "z"):
        r = results.get(d)
        out[f"k{d}_m2"] = r.permeability_m2 if r else None
        out[f"k{d}_voxel2"] = r.permeability_voxel2 if r else None
    total_steps = sum(r.steps for r in results.values())
    loop_s = sum(r.wall_s for r in results.values())
    cell_iterations = sum(r.n_cells * r.steps for r in results.values())
    out.update({
        "backend": "openfoam",
        "porosity": solver.porosity,
        "Re": max(r.reynolds for r in results.values()),
        "steps": total_steps,
        "iterations": total_steps,
        "converged": all(r.converged for r in results.values()),
        "wall_s": time.perf_counter() - t0,
        "mlups": cell_iterations / max(loop_s, 1e-12) / 1e6,
        "voxel_m": voxel,
        "shape": list(solver.shape),
        "height_m": solver.shape[2] * voxel,
        "z_boundary": settings.z_boundary,
        "dtype": "float64",
        "processes": max(r.processes for r in results.values()),
        "threads": max(r.processes for r in results.values()),
        "openfoam_version": solver.version,
        "cases": {d: str(Path(r.case_dir).relative_to(stage_dir)) for d, r in results.items()},
        "directions": {d: r.to_dict() for d, r in results.items()},
    })
    if fraction is not None:
        out["gray"] = {**gray.summary(fraction, voxel), "model": "Darcy sink -(nu/k_s) U per cellZone",
                       **(solver.gray_info or {})}
    write_json_atomic(stage_dir / OUTPUT_FILE, out)
    return out


def run_flow_stage(stage_dir: str | Path, python: str | None = None, threads: int | None = None,
                   timeout: float | None = None, watch: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Run ``python -m proppant_wf.chain.flow.openfoam STAGE_DIR`` as a subprocess; return its output JSON.

    ``threads`` sets the number of MPI processes (``PWF_OPENFOAM_PROCESSES``, overriding flow_input.json).
    Raises :class:`FlowStageError` naming ``STAGE_DIR/flow_openfoam.log`` (with its last lines) on failure,
    or :class:`OpenFOAMNotFoundError` before starting when simpleFoam is not installed.
    """
    stage_dir = Path(stage_dir).resolve()
    openfoam_environment()  # fail early, with the install hint, when OpenFOAM is missing
    env = dict(os.environ)
    if threads:
        env["PWF_OPENFOAM_PROCESSES"] = str(int(threads))
    return run_subprocess("openfoam", stage_dir, LOG_FILE, env, python, timeout, watch)


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: ``python -m proppant_wf.chain.flow.openfoam STAGE_DIR``."""
    return stage_main("openfoam", argv, run_stage, LOG_FILE)


if __name__ == "__main__":
    sys.exit(main())
