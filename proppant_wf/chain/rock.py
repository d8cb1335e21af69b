"""Rock-plate stage: linear-elastic FEniCSx/dolfinx model of one fracture-face plate under proppant contacts.

The stage works through files in a stage directory (see ``docs/rock.md``)::

    python -m proppant_wf.chain.rock STAGE_DIR

reads ``STAGE_DIR/rock_input.npz``, solves linear elasticity on a Q1 hexahedral plate loaded by the contact
forces of the proppant pack, and writes ``STAGE_DIR/rock_output.npz`` (atomically), ``STAGE_DIR/rock.log`` and
``STAGE_DIR/plate.xdmf`` (+ ``plate.h5``) with the displacement field for ParaView.

Plate-local frame: the body is ``0 <= x <= Lx, 0 <= y <= Ly, -h <= z <= 0``; the contact face (facing the
proppant) is ``z = 0`` and the far face ``z = -h``. Forces are those acting ON the plate; compression is -z.
A rough contact face (input ``face_height``, the heights above z = 0 at the face nodes) moves each column of
nodes by its height, tapered linearly to nothing at the far face (:func:`rough_node_z`); the faces' nodes are
found by index (:func:`column_ends`), never by z.

The Python-side helpers (:func:`write_rock_input`, :func:`read_rock_output`, :func:`run_rock_stage`) do not
import dolfinx, so the workflow's main process stays light; everything that needs dolfinx is imported lazily
inside :func:`solve` and its steps, which run in the subprocess. Besides numpy and dolfinx the subprocess
imports only package modules that need nothing more (``physics.interpolation``, ``physics.surfaces``,
``physics.mohr_coulomb``, ``workflow.workspace``, ``errors``, ``chain.solver_process``, ``chain.rock_plastic``:
the plastic plate, when the input names a cohesion).
"""

from __future__ import annotations

import math
import os
import sys
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from proppant_wf.chain import rock_plastic
from proppant_wf.chain.solver_process import package_env, run_solver
from proppant_wf.errors import RockError, RockInputError, RockStageError  # the stage's errors (old names too)
from proppant_wf.physics.interpolation import at_points, node_weights
from proppant_wf.physics.surfaces import face_mean
from proppant_wf.workflow.workspace import atomic_save_npz

INPUT_NAME = "rock_input.npz"
OUTPUT_NAME = "rock_output.npz"
LOG_NAME = "rock.log"
FIELD_NAME = "plate.xdmf"
#: The plate's supports (docs/rock.md); the first is the default, here and in the case's ``coupling.support``.
SUPPORTS = ("confined", "free_sides")
DEFAULT_SUPPORT = SUPPORTS[0]
DEFAULT_CELLS = (30, 30, 15)
PYTHON_ENV = "PWF_DOLFINX_PYTHON"

# key -> required?  (optional keys have the defaults given in _read_input)
INPUT_KEYS: dict[str, bool] = {
    "length_x": True,
    "length_y": True,
    "thickness": True,
    "cells": False,
    "grading": False,
    "youngs_modulus": True,
    "poisson_ratio": True,
    "support": False,
    "contact_points": True,
    "contact_forces": True,
    "patch_radius": True,
    # a rough contact face: its height above z = 0 at the face nodes (ny+1, nx+1) [j, i], m (default: flat)
    "face_height": False,
    # a plastic plate (chain/rock_plastic.py): cohesion (Pa), friction_angle (deg), tensile_strength (Pa) and the
    # plastic state the step starts from (initial_plastic_strain, initial_equivalent_plastic_strain)
    **{key: False for key in rock_plastic.INPUT_KEYS},
}

# Ring count of a patch's quadrature: about this many rings per face-element width across the patch radius,
# so a patch spanning several elements is resolved while a sub-element patch costs a handful of points.
_RINGS_PER_ELEMENT = 2.0
_MAX_RINGS = 24
# Tolerance for contact points lying slightly outside the face (round-off of the caller's mapping).
_FACE_TOL = 1e-9


# ----------------------------------------------------------------------------------------------------------
# Python-side API (no dolfinx)
# ----------------------------------------------------------------------------------------------------------


def write_rock_input(stage_dir: str | os.PathLike[str], **arrays: Any) -> Path:
    """Write ``STAGE_DIR/rock_input.npz`` from keyword arrays (SI units) and return its path.

    Keys are those of :data:`INPUT_KEYS` (``length_x, length_y, thickness, cells, grading, youngs_modulus,
    poisson_ratio, support, contact_points, contact_forces, patch_radius``); an unknown or missing required
    key raises :class:`RockInputError` here rather than in the subprocess.
    """
    unknown = sorted(set(arrays) - set(INPUT_KEYS))
    if unknown:
        raise RockInputError(f"unknown rock input key(s) {unknown}; known keys are {sorted(INPUT_KEYS)}")
    missing = sorted(k for k, required in INPUT_KEYS.items() if required and k not in arrays)
    if missing:
        raise RockInputError(f"missing rock input key(s) {missing}")
    path = Path(stage_dir) / INPUT_NAME
    atomic_save_npz(path, **{k: np.asarray(v) for k, v in arrays.items()})
    return path


def read_rock_output(stage_dir: str | os.PathLike[str]) -> dict[str, Any]:
    """Read ``STAGE_DIR/rock_output.npz`` into a dict; 0-d arrays become Python floats/ints."""
    path = Path(stage_dir) / OUTPUT_NAME
    if not path.is_file():
        raise RockStageError(f"{path} does not exist; the rock stage has not run or failed "
                             f"(see {Path(stage_dir) / LOG_NAME})")
    with np.load(path, allow_pickle=False) as data:
        return {k: (data[k].item() if data[k].ndim == 0 else data[k]) for k in data.files}


def _dolfinx_python(python: str | os.PathLike[str] | None) -> str:
    """The interpreter that runs the stage: argument, else $PWF_DOLFINX_PYTHON, else this interpreter."""
    if python:
        return str(python)
    return os.environ.get(PYTHON_ENV) or sys.executable


def run_rock_stage(stage_dir: str | os.PathLike[str], python: str | os.PathLike[str] | None = None,
                   timeout: float | None = None) -> dict[str, Any]:
    """Run ``python -m proppant_wf.chain.rock STAGE_DIR`` in a subprocess and return its output dict: on a rock
    server that keeps the plates factorised (:mod:`proppant_wf.chain.solver_server`) unless ``PWF_SOLVER_SERVERS=0``.

    ``python`` names the interpreter with dolfinx (default ``$PWF_DOLFINX_PYTHON``, else
    ``sys.executable``). This package's parent folder is put on the child's PYTHONPATH, so the interpreter
    only needs dolfinx, not proppant_wf. Raises :class:`RockError` (``RockStageError``) naming ``rock.log``,
    with its last lines, when the stage exits non-zero, times out after ``timeout`` seconds, or leaves no
    output.
    """
    from proppant_wf.chain import solver_server

    stage_dir = Path(stage_dir)
    py = _dolfinx_python(python)
    env = package_env()
    if solver_server.enabled() and solver_server.run_stage(stage_dir, [py, "-m", "proppant_wf.chain.rock"], env,
                                                           timeout, LOG_NAME, OUTPUT_NAME, RockError):
        return read_rock_output(stage_dir)
    run_solver([py, "-m", "proppant_wf.chain.rock", str(stage_dir)], error=RockError, log=stage_dir / LOG_NAME,
               env=env, timeout=timeout, outputs=[stage_dir / OUTPUT_NAME],
               hint=f"is {py!r} a Python with numpy and dolfinx 0.11 (pip install dolfinx-solver-real)? "
                    f"set {PYTHON_ENV} or pass python=")
    return read_rock_output(stage_dir)


# ----------------------------------------------------------------------------------------------------------
# Pure-numpy helpers: input checks, grading, patch quadrature, force spreading (face interpolation and
# face means: proppant_wf.physics.interpolation and .surfaces)
# ----------------------------------------------------------------------------------------------------------


def _read_input(path: Path) -> dict[str, Any]:
    """Load and check ``rock_input.npz``; return SI values with defaults filled in."""
    if not path.is_file():
        raise RockInputError(f"{path} does not exist")
    with np.load(path, allow_pickle=False) as data:
        raw = {k: data[k] for k in data.files}
    missing = sorted(k for k, required in INPUT_KEYS.items() if required and k not in raw)
    if missing:
        raise RockInputError(f"{path.name}: missing key(s) {missing}")

    def positive(key: str) -> float:
        value = float(raw[key])
        if not (math.isfinite(value) and value > 0):
            raise RockInputError(f"{key} must be a positive finite number, got {value!r}")
        return value

    inp: dict[str, Any] = {k: positive(k) for k in ("length_x", "length_y", "thickness", "youngs_modulus")}
    nu = float(raw["poisson_ratio"])
    if not -1.0 < nu < 0.5:
        raise RockInputError(f"poisson_ratio must lie in (-1, 0.5), got {nu!r}")
    inp["poisson_ratio"] = nu
    cells = np.asarray(raw.get("cells", DEFAULT_CELLS)).astype(float).ravel()
    if cells.shape != (3,) or np.any(cells < 1) or np.any(cells != np.round(cells)):
        raise RockInputError(f"cells must be three positive integers (nx, ny, nz), got {cells.tolist()}")
    inp["cells"] = tuple(int(c) for c in cells)
    grading = float(raw.get("grading", 1.0))
    if not (math.isfinite(grading) and grading >= 1.0):
        raise RockInputError(f"grading must be >= 1 (1 = uniform), got {grading!r}")
    inp["grading"] = grading
    support = str(raw.get("support", DEFAULT_SUPPORT))
    if support not in SUPPORTS:
        raise RockInputError(f"support must be one of {SUPPORTS}, got {support!r}")
    inp["support"] = support

    try:
        points = np.asarray(raw["contact_points"], dtype=float).reshape(-1, 2)
        forces = np.asarray(raw["contact_forces"], dtype=float).reshape(-1, 3)
    except ValueError as exc:
        raise RockInputError("contact_points must be (N, 2) and contact_forces (N, 3)") from exc
    radius = np.asarray(raw["patch_radius"], dtype=float).ravel()
    n = len(points)
    if len(forces) != n or len(radius) != n:
        raise RockInputError(f"contact_points ({n}), contact_forces ({len(forces)}) and patch_radius "
                             f"({len(radius)}) must have the same number of contacts")
    for key, arr in (("contact_points", points), ("contact_forces", forces), ("patch_radius", radius)):
        if not np.all(np.isfinite(arr)):
            raise RockInputError(f"{key} holds non-finite values")
    if np.any(radius < 0):
        raise RockInputError("patch_radius must be >= 0")
    lx, ly = inp["length_x"], inp["length_y"]
    tol = _FACE_TOL * max(lx, ly)
    outside = ((points[:, 0] < -tol) | (points[:, 0] > lx + tol)
               | (points[:, 1] < -tol) | (points[:, 1] > ly + tol))
    if np.any(outside):
        k = int(np.argmax(outside))
        raise RockInputError(f"{int(outside.sum())} contact point(s) lie outside the contact face "
                             f"[0, {lx}] x [0, {ly}] m, e.g. #{k} at {points[k].tolist()}")
    inp["contact_points"] = np.clip(points, 0.0, [lx, ly])
    inp["contact_forces"] = forces
    inp["patch_radius"] = radius
    if "face_height" in raw:
        inp["face_height"] = _face_height(raw["face_height"], inp["cells"], inp["thickness"])
    return inp | rock_plastic.read_input(raw)


def _face_height(raw: np.ndarray, cells: tuple[int, int, int], thickness: float) -> np.ndarray:
    """The checked rough-face heights (ny+1, nx+1): finite and well inside the plate (the taper through the
    thickness keeps every element's height positive while the heights stay above -thickness; half of it is
    the limit taken, far above any fracture face)."""
    heights = np.asarray(raw, dtype=float)
    shape = (cells[1] + 1, cells[0] + 1)
    if heights.shape != shape:
        raise RockInputError(f"face_height has shape {heights.shape}; the face nodes are {shape} (ny+1, nx+1)")
    if not np.all(np.isfinite(heights)):
        raise RockInputError("face_height holds non-finite values")
    if np.abs(heights).max() >= 0.5 * thickness:
        raise RockInputError(f"face_height reaches {np.abs(heights).max():.3e} m; allowed below half the "
                             f"thickness ({0.5 * thickness:.3e} m)")
    return heights


def graded_depths(nz: int, thickness: float, grading: float) -> np.ndarray:
    """Depths below the contact face of the nz+1 node planes, geometrically graded.

    ``grading`` is the ratio of the thickest cell (at the far face) to the thinnest (at the contact face);
    successive cells grow by ``grading**(1/(nz-1))``. ``grading = 1`` gives uniform cells.
    """
    k = np.arange(nz + 1, dtype=float)
    return _grade(k / nz, nz, thickness, grading)


def _grade(s: np.ndarray, nz: int, thickness: float, grading: float) -> np.ndarray:
    """Map uniform depth fractions s in [0, 1] to graded depths (continuous, exact at the node planes)."""
    if grading == 1.0 or nz < 2:
        return s * thickness
    log_r = math.log(grading) / (nz - 1)
    return thickness * np.expm1(s * nz * log_r) / math.expm1(nz * log_r)


def hertz_patch_quadrature(radius: float, element_size: float) -> tuple[np.ndarray, np.ndarray]:
    """Points (M, 2) relative to the contact point and weights (M,) summing to 1 over a Hertz patch.

    The patch is a disc of the given radius carrying the Hertz pressure ``p ~ sqrt(1 - r^2/a^2)``. It is
    cut into rings; each ring gets the exact integral of the Hertz pressure over it, shared equally by
    points evenly spaced on the ring's mid-radius. Rings are symmetric about the centre, so the load's
    resultant acts at the contact point. ``radius = 0`` gives the point load itself.
    """
    if radius <= 0.0:
        return np.zeros((1, 2)), np.ones(1)
    rings = int(min(_MAX_RINGS, max(1, math.ceil(_RINGS_PER_ELEMENT * radius / element_size))))
    edges = np.linspace(0.0, radius, rings + 1)
    # integral of sqrt(1 - r^2/a^2) 2 pi r dr between ring edges (common factor 2 pi a^2 / 3 dropped)
    cap = (1.0 - (edges / radius) ** 2).clip(0.0) ** 1.5
    ring_load = cap[:-1] - cap[1:]
    pts, wts = [], []
    for k in range(rings):
        n_k = 6 * (2 * k + 1)  # about equal arc spacing: ring k's circumference grows like 2k+1
        theta = 2.0 * math.pi * (np.arange(n_k) + 0.5 * (k % 2)) / n_k
        r_mid = 0.5 * (edges[k] + edges[k + 1])
        pts.append(np.column_stack((r_mid * np.cos(theta), r_mid * np.sin(theta))))
        wts.append(np.full(n_k, ring_load[k] / n_k))
    w = np.concatenate(wts)
    return np.concatenate(pts), w / w.sum()


def _reflect_into(v: np.ndarray, length: float) -> np.ndarray:
    """Mirror coordinates that fall outside [0, length] back inside (keeps a clipped patch's force)."""
    v = np.where(v < 0.0, -v, v)
    v = np.where(v > length, 2.0 * length - v, v)
    return np.clip(v, 0.0, length)


def spread_contact_forces(face_x: np.ndarray, face_y: np.ndarray, points: np.ndarray, forces: np.ndarray,
                          radius: np.ndarray) -> np.ndarray:
    """Consistent nodal forces (ny+1, nx+1, 3) on the face grid for contact forces spread on Hertz patches.

    Each contact's force is split over its patch quadrature (weights sum to 1) and each quadrature point's
    share is distributed to the four face nodes of its element with the Q1 shape functions (partition of
    unity), so the nodal forces sum to the contact forces to round-off for any patch size, including patches
    much smaller than an element. Patch points beyond the face edge are mirrored back onto the face.
    """
    lx, ly = face_x[-1], face_y[-1]
    h_el = min(np.diff(face_x).min(), np.diff(face_y).min())
    nodal = np.zeros((len(face_y), len(face_x), 3))
    cache: dict[float, tuple[np.ndarray, np.ndarray]] = {}
    for p, f, a in zip(points, forces, radius, strict=True):
        if float(a) not in cache:
            cache[float(a)] = hertz_patch_quadrature(float(a), h_el)
        offsets, weights = cache[float(a)]
        x = _reflect_into(p[0] + offsets[:, 0], lx)
        y = _reflect_into(p[1] + offsets[:, 1], ly)
        i, j, w = node_weights(face_x, face_y, x, y)
        share = weights[:, None] * w  # (M, 4), sums to 1
        for c in range(3):
            if f[c] != 0.0:
                np.add.at(nodal[:, :, c], (j, i), share * f[c])
    return nodal


# ----------------------------------------------------------------------------------------------------------
# The dolfinx solve (imports dolfinx lazily)
# ----------------------------------------------------------------------------------------------------------


def _ensure_jit_cache() -> None:
    """Point the FFCx/dolfinx JIT cache at a persistent folder before dolfinx is imported."""
    if not os.environ.get("XDG_CACHE_HOME"):
        cache = Path.home() / ".cache" / "proppant_wf"
        cache.mkdir(parents=True, exist_ok=True)
        os.environ["XDG_CACHE_HOME"] = str(cache)


def _grid_index(coords: np.ndarray, face_x: np.ndarray, face_y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Grid indices (i, j) of nodes on a face from their x, y coordinates (uniform spacing in x and y)."""
    nx, ny = len(face_x) - 1, len(face_y) - 1
    i = np.rint(coords[:, 0] / face_x[-1] * nx).astype(np.int64)
    j = np.rint(coords[:, 1] / face_y[-1] * ny).astype(np.int64)
    return i, j


@dataclass
class _Prepared:
    """A plate's mesh, space, supports, form and factorised stiffness: all a load case needs."""

    comm: Any
    domain: Any
    space: PlateSpace
    form: ElasticityForm
    solver: PlateSolver


class PlateCache:
    """The factorised plates of a rock server (:func:`serve`), by everything in the input except the loads.

    A coupling solves the same plates at every iteration and pressure with new contact loads: the mesh, the
    supports and the material stay, so the stiffness matrix and its MUMPS factorisation do too. Plastic plates
    are not kept (their modified Newton belongs to one step). At most ``size`` plates, least recent out.
    """

    def __init__(self, size: int = 2) -> None:
        self.size = size
        self._plates: dict[str, _Prepared] = {}

    @staticmethod
    def key(inp: dict[str, Any]) -> str | None:
        """The plate's identity without its loads; ``None`` for a plastic plate (never kept)."""
        import hashlib

        if "plasticity" in inp:
            return None
        digest = hashlib.sha256()
        for name in sorted(set(inp) - _LOADS):
            value = inp[name]
            text = np.ascontiguousarray(value).tobytes() if isinstance(value, np.ndarray) else repr(value).encode()
            digest.update(name.encode() + b"=" + text)
        return digest.hexdigest()

    def get(self, key: str | None) -> _Prepared | None:
        plate = self._plates.pop(key, None) if key else None
        if plate is not None:
            self._plates[key] = plate  # most recent last
        return plate

    def put(self, key: str, plate: _Prepared) -> None:
        self._plates[key] = plate
        while len(self._plates) > self.size:
            oldest = next(iter(self._plates))
            self._plates.pop(oldest).solver.destroy()


_LOADS = {"contact_points", "contact_forces", "patch_radius"}


def _prepare(inp: dict[str, Any]) -> _Prepared:
    """Mesh, function space, supports, the (B-bar for a plastic plate) form and the factorised stiffness."""
    comm = _import_fenicsx()
    domain = plate_mesh(comm, inp)
    space = function_space(domain, inp)
    bcs = boundary_conditions(domain, space.V, inp)
    elastic = rock_plastic.Elastic(inp["youngs_modulus"], inp["poisson_ratio"])
    form = (ElasticityForm(*rock_plastic.bbar_form(domain, space.V, elastic)) if "plasticity" in inp
            else elasticity_form(domain, space.V, inp["youngs_modulus"], inp["poisson_ratio"]))
    return _Prepared(comm, domain, space, form, PlateSolver(form, bcs, space, inp["support"], comm))


def solve(inp: dict[str, Any], stage_dir: Path, log: Callable[[str], None] = print,
          cache: PlateCache | None = None) -> dict[str, Any]:
    """Solve the plate for the checked input ``inp`` (see :func:`_read_input`); return the output arrays.

    ``cache`` (a rock server's): reuse the plate's factorisation from an earlier input that differs only in its
    loads, and keep this one's. The solution is the same to the last bit: the same matrix, factors and loads.

    Linear elasticity on Q1 hexahedra (2x2x2 Gauss points), direct MUMPS LU factorisation reused for the
    unit-load self-compliance solve; an input with a ``cohesion`` makes the plate plastic (Drucker–Prager,
    B-bar, modified Newton on the same factorisation: :mod:`proppant_wf.chain.rock_plastic`). Writes
    ``plate.xdmf`` into ``stage_dir``. The steps, each a function
    below: mesh, function space (with the face node grids), boundary conditions, variational form, solve
    (the contact loads, then the unit load), post-processing (face fields, von Mises, ParaView file).
    """
    t_start = time.perf_counter()
    plastic = "plasticity" in inp  # a plastic plate: elastic B-bar stiffness as the modified Newton's (rock_plastic)
    key = cache.key(inp) if cache is not None else None
    prepared = cache.get(key) if cache is not None else None
    reused = prepared is not None
    t0 = time.perf_counter()
    if prepared is None:
        prepared = _prepare(inp)  # solve_seconds below: with the assembly and the MUMPS factorisation
        if cache is not None and key is not None:
            cache.put(key, prepared)
    comm, domain, space, form, solver = (prepared.comm, prepared.domain, prepared.space, prepared.form,
                                         prepared.solver)
    points, forces, radius = inp["contact_points"], inp["contact_forces"], inp["patch_radius"]
    if plastic:
        uh, assembled, plastic_out = rock_plastic.solve_contacts(solver, domain, inp, log)
        solver.report_frame(uh)
    else:
        uh, assembled = solver.solve_contacts(points, forces, radius)
        plastic_out = {}
    t_solve = time.perf_counter() - t0
    _check_assembled_force(assembled, forces, log)

    out = face_results(space, uh, points)
    self_compliance, a_med = _self_compliance(solver, inp)
    von_mises = plastic_out.pop("von_mises_face", None)  # a plastic plate's: of its actual stresses
    von_mises = von_mises_face(domain, form, uh, space) if von_mises is None else von_mises
    write_field(comm, stage_dir / FIELD_NAME, domain, uh)
    wall = time.perf_counter() - t_start
    dofs = space.V.dofmap.index_map.size_global * space.V.dofmap.index_map_bs
    nx, ny, nz = inp["cells"]
    face_u = out["face_u"]
    how = ("the factorisation of an earlier load case reused, solve" if reused
           else "imports+mesh+forms(JIT)+assembly+MUMPS LU+solve")
    log(f"mesh {nx}x{ny}x{nz} Q1 hexes, grading {inp['grading']}, support {inp['support']}, {dofs} dofs; "
        f"{how} {t_solve:.2f} s, stage total {wall:.2f} s")
    log(f"mean contact-face uz {face_mean(space.face_x, space.face_y, face_u[:, :, 2]):.6e} m, "
        f"min uz {face_u[:, :, 2].min():.6e} m, self-compliance {self_compliance:.6e} m/N "
        f"(patch radius {a_med:.3e} m), max face von Mises {von_mises.max():.4e} Pa")
    if cache is None or key is None:
        solver.destroy()
    return out | plastic_out | {"assembled_force": assembled, "self_compliance": self_compliance,
                                "solve_seconds": t_solve, "wall_seconds": wall, "dofs": dofs,
                                "von_mises_face": von_mises}


def _import_fenicsx() -> Any:
    """Import the FEniCSx stack in the order it needs; return the (one-process) MPI communicator."""
    from mpi4py import MPI  # first: it loads libmpi, which dolfinx's extension modules need

    _ensure_jit_cache()  # before dolfinx.jit reads XDG_CACHE_HOME at import
    import dolfinx.fem.petsc  # noqa: F401 - dolfinx with its PETSc assemblers (PlateSolver)

    comm = MPI.COMM_WORLD
    if comm.size != 1:
        raise RockStageError("the rock stage runs on one MPI process (face indexing is serial); "
                             f"got {comm.size}")
    return comm


# --- mesh ---------------------------------------------------------------------------------------------------


def plate_mesh(comm: Any, inp: dict[str, Any]) -> Any:
    """The plate ``[0, Lx] x [0, Ly] x [-h, 0]`` as a uniform box of hexahedra, then graded in z toward the
    contact face (:func:`graded_depths`) and, with a ``face_height``, roughened (:func:`rough_node_z`)."""
    from dolfinx import mesh

    lx, ly, h = inp["length_x"], inp["length_y"], inp["thickness"]
    nx, ny, nz = inp["cells"]
    domain = mesh.create_box(comm, [np.array([0.0, 0.0, -h]), np.array([lx, ly, 0.0])], [nx, ny, nz],
                             cell_type=mesh.CellType.hexahedron)
    xg = domain.geometry.x
    xg[:, 2] = -_grade(np.clip(-xg[:, 2] / h, 0.0, 1.0), nz, h, inp["grading"])
    if "face_height" in inp:
        face_x, face_y = np.linspace(0.0, lx, nx + 1), np.linspace(0.0, ly, ny + 1)
        xg[:, 2] = rough_node_z(xg, face_x, face_y, inp["face_height"], h)
    return domain


def rough_node_z(xyz: np.ndarray, face_x: np.ndarray, face_y: np.ndarray, face_height: np.ndarray,
                 thickness: float) -> np.ndarray:
    """Node z of the roughened plate: each node of the structured box moved by its column's face height
    (column (i, j) by index from x, y) times ``1 + z / h``, all of it on the contact face z = 0, none on the far
    face z = -h. The linear taper scales every element's height by ``1 + height / h`` (near 1), so no element
    of the graded mesh degenerates, however thin its layer; a face-layer-only shift would squeeze the first
    layer by the whole height."""
    i, j = _grid_index(xyz, face_x, face_y)
    return xyz[:, 2] + face_height[j, i] * (1.0 + xyz[:, 2] / thickness)


# --- function space -----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PlateSpace:
    """The displacement space and the node grids of the plate's two faces.

    ``top`` and ``bottom`` are node numbers (ny+1, nx+1) of the contact face (z = 0, or the rough face's
    heights) and the far face z = -h, indexed ``[j, i]``; ``face_x``, ``face_y`` the contact face's exact node
    coordinates (uniform to round-off).
    """

    V: Any
    node_xyz: np.ndarray  # (nodes, 3), one row per node (a block of 3 dofs)
    face_x: np.ndarray
    face_y: np.ndarray
    top: np.ndarray
    bottom: np.ndarray
    ztol: float


def function_space(domain: Any, inp: dict[str, Any]) -> PlateSpace:
    """Vector Q1 Lagrange space and the node numbers of both faces (by index: :func:`column_ends`)."""
    from dolfinx import fem

    lx, ly, h = inp["length_x"], inp["length_y"], inp["thickness"]
    nx, ny, nz = inp["cells"]
    V = fem.functionspace(domain, ("Lagrange", 1, (3,)))
    node_xyz = V.tabulate_dof_coordinates()  # one row per node (block of 3 dofs), serial: all owned
    face_x = np.linspace(0.0, lx, nx + 1)
    face_y = np.linspace(0.0, ly, ny + 1)
    top, bottom = column_ends(node_xyz, face_x, face_y, nz + 1)
    # exact node coordinates of the face (the uniform x, y spacing of create_box, to round-off)
    return PlateSpace(V, node_xyz, node_xyz[top[0, :], 0].copy(), node_xyz[top[:, 0], 1].copy(), top, bottom,
                      1e-9 * h)


def column_ends(xyz: np.ndarray, face_x: np.ndarray, face_y: np.ndarray, per_column: int
                ) -> tuple[np.ndarray, np.ndarray]:
    """Node numbers (ny+1, nx+1) [j, i] of the contact face and the far face of the structured plate: each
    node's column (i, j) by index from its x, y, and in each column the highest node (the contact face, flat
    or rough) and the lowest (the far face). Neither grading nor a rough face reorders a column's nodes."""
    nx, ny = len(face_x) - 1, len(face_y) - 1
    i, j = _grid_index(xyz, face_x, face_y)
    column = np.where((i < 0) | (i > nx) | (j < 0) | (j > ny), (nx + 1) * (ny + 1), j * (nx + 1) + i)
    counts = np.bincount(column, minlength=(nx + 1) * (ny + 1))
    if counts.size != (nx + 1) * (ny + 1) or np.any(counts != per_column):
        raise RockStageError(f"the plate's nodes do not form {(nx + 1) * (ny + 1)} columns of {per_column} "
                             f"(found {counts.size} columns of {counts.min()} to {counts.max()})")
    order = np.lexsort((xyz[:, 2], column))  # by column, then upward
    lowest = order[::per_column].reshape(ny + 1, nx + 1)
    highest = order[per_column - 1::per_column].reshape(ny + 1, nx + 1)
    return highest, lowest


# --- boundary conditions ------------------------------------------------------------------------------------


def boundary_conditions(domain: Any, V: Any, inp: dict[str, Any]) -> list[Any]:
    """Homogeneous Dirichlet supports: the far face held in z; the sides on rollers (``confined``) or, with
    ``free_sides``, the in-plane rigid motions removed by three pinned far-face corner dofs."""
    from dolfinx import fem, mesh
    from petsc4py import PETSc

    lx, ly, h = inp["length_x"], inp["length_y"], inp["thickness"]
    tdim = domain.topology.dim
    domain.topology.create_connectivity(tdim - 1, tdim)
    domain.topology.create_connectivity(0, tdim)

    def facets(marker: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
        return mesh.locate_entities_boundary(domain, tdim - 1, marker)

    def dofs_on(comp: int, dim: int, entities: np.ndarray) -> np.ndarray:
        return fem.locate_dofs_topological(V.sub(comp), dim, entities)

    gtol = 1e-9 * max(lx, ly, h)

    def near(coord: np.ndarray, value: float) -> np.ndarray:
        return np.abs(coord - value) < gtol

    zero = PETSc.ScalarType(0.0)
    bcs = [fem.dirichletbc(zero, dofs_on(2, tdim - 1, facets(lambda x: near(x[2], -h))), V.sub(2))]
    if inp["support"] == "confined":
        # rollers on the sides: zero normal displacement, tangential sliding free
        bcs.append(fem.dirichletbc(zero, dofs_on(0, tdim - 1, facets(
            lambda x: near(x[0], 0.0) | near(x[0], lx))), V.sub(0)))
        bcs.append(fem.dirichletbc(zero, dofs_on(1, tdim - 1, facets(
            lambda x: near(x[1], 0.0) | near(x[1], ly))), V.sub(1)))
    else:
        # minimal removal of the in-plane rigid motions (x, y translation, rotation about z): pin ux, uy at
        # one far-face corner and uy at the next corner along x. They take no reaction unless the contacts
        # carry a net tangential force or twist, which then has to go somewhere.
        def corner(cx: float) -> np.ndarray:
            return mesh.locate_entities_boundary(
                domain, 0, lambda x: near(x[0], cx) & near(x[1], 0.0) & near(x[2], -h))
        c0, c1 = corner(0.0), corner(lx)
        bcs.append(fem.dirichletbc(zero, dofs_on(0, 0, c0), V.sub(0)))
        bcs.append(fem.dirichletbc(zero, dofs_on(1, 0, c0), V.sub(1)))
        bcs.append(fem.dirichletbc(zero, dofs_on(1, 0, c1), V.sub(1)))
    return bcs


# --- variational form ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ElasticityForm:
    """The bilinear form ``a(u, v) = int sigma(u) : eps(v) dx`` and the stress of a displacement."""

    a: Any
    sigma: Callable[[Any], Any]


def elasticity_form(domain: Any, V: Any, E: float, nu: float) -> ElasticityForm:
    """Isotropic linear elasticity, 2x2x2 Gauss points (exact for Q1 on box cells)."""
    import ufl
    from dolfinx import fem

    mu = E / (2.0 * (1.0 + nu))
    lam = E * nu / ((1.0 + nu) * (1.0 - 2.0 * nu))

    def eps(w: Any) -> Any:
        return ufl.sym(ufl.grad(w))

    def sigma(w: Any) -> Any:
        return 2.0 * mu * eps(w) + lam * ufl.tr(eps(w)) * ufl.Identity(3)

    u_t, v_t = ufl.TrialFunction(V), ufl.TestFunction(V)
    dx = ufl.Measure("dx", domain=domain, metadata={"quadrature_degree": 2})
    return ElasticityForm(fem.form(ufl.inner(sigma(u_t), eps(v_t)) * dx), sigma)


# --- solve --------------------------------------------------------------------------------------------------


class PlateSolver:
    """The assembled stiffness matrix with its MUMPS LU factorisation, solved for any set of contact loads."""

    def __init__(self, form: ElasticityForm, bcs: list[Any], space: PlateSpace, support: str, comm: Any) -> None:
        import dolfinx.fem.petsc
        from petsc4py import PETSc

        self.bcs, self.space, self.support = bcs, space, support
        self.A = dolfinx.fem.petsc.assemble_matrix(form.a, bcs=bcs)
        self.A.assemble()
        ksp = PETSc.KSP().create(comm)
        ksp.setOptionsPrefix("pwf_rock_")
        ksp.setOperators(self.A)
        ksp.setType("preonly")
        pc = ksp.getPC()
        pc.setType("lu")
        pc.setFactorSolverType("mumps")
        ksp.setFromOptions()
        self.ksp = ksp

    def load(self, points: np.ndarray, forces: np.ndarray, radius: np.ndarray) -> tuple[Any, np.ndarray]:
        """The nodal load vector (a Function, 0 on the supports' rows) of contact loads and its total force (3,)."""
        from dolfinx import fem

        sp = self.space
        nodal = spread_contact_forces(sp.face_x, sp.face_y, points, forces, radius)
        b = fem.Function(sp.V)
        arr = b.x.array.reshape(-1, 3)
        arr[sp.top.ravel()] = nodal.reshape(-1, 3)
        assembled = arr.sum(axis=0)  # before the supports zero their rows: the load as put on the plate
        for bc in self.bcs:  # homogeneous Dirichlet rows (A has 1 on their diagonal): b = 0 there
            bc.set(b.x.array)
        return b, assembled

    def solve_contacts(self, points: np.ndarray, forces: np.ndarray, radius: np.ndarray) -> tuple[Any, np.ndarray]:
        """Solve for contact loads; return the displacement Function and the assembled total force (3,)."""
        from dolfinx import fem

        sp = self.space
        b, assembled = self.load(points, forces, radius)
        uh = fem.Function(sp.V, name="displacement")
        self.ksp.solve(b.x.petsc_vec, uh.x.petsc_vec)
        reason = self.ksp.getConvergedReason()
        if reason < 0:
            raise RockStageError(f"MUMPS solve failed (KSP converged reason {reason})")
        uh.x.scatter_forward()
        self.report_frame(uh)
        return uh, assembled

    def report_frame(self, uh: Any) -> None:
        """With free sides, take the pinned corners' arbitrary in-plane rigid motion off ``uh`` (in place)."""
        sp = self.space
        if self.support == "free_sides":
            _remove_in_plane_rigid_motion(uh.x.array.reshape(-1, 3), sp.node_xyz, sp.bottom, sp.face_x, sp.face_y)

    def destroy(self) -> None:
        self.ksp.destroy()
        self.A.destroy()


def _check_assembled_force(assembled: np.ndarray, forces: np.ndarray, log: Callable[[str], None]) -> None:
    """The nodal loads must sum to the contact forces (the patch quadrature and Q1 spreading conserve them)."""
    total = forces.sum(axis=0) if len(forces) else np.zeros(3)
    scale = max(np.abs(forces).sum(), 1e-300)
    force_error = np.abs(assembled - total).max() / scale
    log(f"contacts: {len(forces)}, sum of contact forces {total.tolist()} N, "
        f"assembled {assembled.tolist()} N, relative difference {force_error:.2e}")
    if force_error > 1e-10:
        raise RockStageError(f"assembled force {assembled.tolist()} differs from the sum of contact forces "
                             f"{total.tolist()} (relative {force_error:.2e})")


def _self_compliance(solver: PlateSolver, inp: dict[str, Any]) -> tuple[float, float]:
    """Self-compliance (m/N): a unit compressive load at the face centre on the median patch, same
    factorisation; returns it and the patch radius used."""
    radius = inp["patch_radius"]
    a_med = float(np.median(radius)) if len(radius) else 0.0
    centre = np.array([[0.5 * inp["length_x"], 0.5 * inp["length_y"]]])
    u1, _ = solver.solve_contacts(centre, np.array([[0.0, 0.0, -1.0]]), np.array([a_med]))
    sp = solver.space
    u1_face = u1.x.array.reshape(-1, 3)[sp.top][:, :, 2]
    return -float(at_points(sp.face_x, sp.face_y, u1_face, centre)[0]), a_med


# --- post-processing ----------------------------------------------------------------------------------------


def face_results(space: PlateSpace, uh: Any, points: np.ndarray) -> dict[str, Any]:
    """The contact face's displacement on its node grid, the far face's mean u_z and the displacement at the
    contact points (Q1 on the face)."""
    u_nodes = uh.x.array.reshape(-1, 3)
    face_u = u_nodes[space.top].copy()  # (ny+1, nx+1, 3)
    contact_u = at_points(space.face_x, space.face_y, face_u, points)
    return {
        "face_x": space.face_x,
        "face_y": space.face_y,
        "face_z": space.node_xyz[space.top][:, :, 2].copy(),  # the contact face's nodes before the load
        "face_u": face_u,
        "far_face_uz_mean": face_mean(space.face_x, space.face_y, u_nodes[space.bottom][:, :, 2]),
        "contact_uz": contact_u[:, 2] if len(points) else np.zeros(0),
        "contact_u": contact_u if len(points) else np.zeros((0, 3)),
    }


def von_mises_face(domain: Any, form: ElasticityForm, uh: Any, space: PlateSpace) -> np.ndarray:
    """Von Mises stress (ny+1, nx+1) on the contact face: evaluated per cell at its vertices (discontinuous
    Q1), then averaged over the cells that share each face node."""
    import ufl
    from dolfinx import fem

    ny, nx = space.top.shape[0] - 1, space.top.shape[1] - 1
    Q = fem.functionspace(domain, ("DG", 1))
    s_dev = ufl.dev(form.sigma(uh))
    vm = fem.Function(Q, name="von_mises")
    vm.interpolate(fem.Expression(ufl.sqrt(1.5 * ufl.inner(s_dev, s_dev)), Q.element.interpolation_points))
    q_xyz = Q.tabulate_dof_coordinates()
    # the dofs at the contact-face node of their column (by index; the face need not be flat)
    qi, qj = _grid_index(q_xyz, space.face_x, space.face_y)
    face_z = space.node_xyz[space.top][:, :, 2]
    on = np.flatnonzero(np.abs(q_xyz[:, 2] - face_z[qj, qi]) < space.ztol)
    qi, qj = qi[on], qj[on]
    vm_sum = np.zeros((ny + 1, nx + 1))
    vm_cnt = np.zeros((ny + 1, nx + 1))
    np.add.at(vm_sum, (qj, qi), vm.x.array[on])
    np.add.at(vm_cnt, (qj, qi), 1.0)
    return vm_sum / np.maximum(vm_cnt, 1.0)


def write_field(comm: Any, path: Path, domain: Any, uh: Any) -> None:
    """The displacement field for ParaView (XDMF + HDF5)."""
    from dolfinx import io

    with io.XDMFFile(comm, str(path), "w") as xdmf:
        xdmf.write_mesh(domain)
        xdmf.write_function(uh)


def _remove_in_plane_rigid_motion(u: np.ndarray, xyz: np.ndarray, bottom: np.ndarray, face_x: np.ndarray,
                                  face_y: np.ndarray) -> None:
    """Subtract (in place) the far face's mean in-plane translation and rotation about z from all nodes.

    The pinned corners fix the rigid motion arbitrarily; this makes the reported in-plane displacements
    independent of which corners were pinned (strains and u_z are unchanged).
    """
    ub = u[bottom]  # (ny+1, nx+1, 3)
    xb = xyz[bottom]
    cx, cy = 0.5 * face_x[-1], 0.5 * face_y[-1]
    tx = face_mean(face_x, face_y, ub[:, :, 0])
    ty = face_mean(face_x, face_y, ub[:, :, 1])
    dx_, dy_ = xb[:, :, 0] - cx, xb[:, :, 1] - cy
    theta = (face_mean(face_x, face_y, dx_ * ub[:, :, 1] - dy_ * ub[:, :, 0])
             / face_mean(face_x, face_y, dx_**2 + dy_**2))
    u[:, 0] -= tx - theta * (xyz[:, 1] - cy)
    u[:, 1] -= ty + theta * (xyz[:, 0] - cx)


def run_stage_main(argv: list[str], label: str, files: tuple[str, str], stale: tuple[str, ...],
                   body: Callable[[Path, Callable[[str], None]], dict[str, Any]]) -> int:
    """A rock stage's command line: ``STAGE_DIR``; ``body(stage_dir, log)`` returns the arrays written to the
    output of ``files`` = (output, log). Exit 0, 2 (bad input, one line) or 1 (a failure: one line naming the
    log, whose traceback is there); see :func:`run_in_process`."""
    if len(argv) != 1 or not Path(argv[0]).is_dir():
        print(f"usage: python -m proppant_wf.chain.{label.replace(' ', '_')} STAGE_DIR (an existing folder)",
              file=sys.stderr)
        return 2
    code, line = run_in_process(Path(argv[0]), label, files, stale, body)
    if line:
        print(line, file=sys.stderr)
    return code


def run_in_process(stage_dir: Path, label: str, files: tuple[str, str], stale: tuple[str, ...],
                   body: Callable[[Path, Callable[[str], None]], dict[str, Any]]) -> tuple[int, str]:
    """Run one rock stage in this process: ``(exit code, the one line for a failure)``. The output and the
    ``stale`` files are removed first, so that a failed run leaves none looking current."""
    output, log_name = files
    for name in (output, *stale):
        (stage_dir / name).unlink(missing_ok=True)
    with open(stage_dir / log_name, "w", encoding="utf-8") as log_file:

        def log(msg: str) -> None:
            log_file.write(f"[{time.strftime('%H:%M:%S')}] {msg}\n")
            log_file.flush()

        log(f"{label} stage in {stage_dir.resolve()} (python {sys.executable})")
        try:
            atomic_save_npz(stage_dir / output, **body(stage_dir, log))
            log(f"wrote {output}")
            return 0, ""
        except ImportError as exc:
            log(f"ERROR: {exc}\n{traceback.format_exc()}")
            return 1, (f"{label} stage: cannot import the FEniCSx stack in {sys.executable} ({exc}); install "
                       f"dolfinx-solver-real there or point {PYTHON_ENV} at a Python that has it")
        except RockInputError as exc:
            log(f"ERROR: bad input: {exc}")
            return 2, f"{label} stage: bad input in {stage_dir / INPUT_NAME}: {exc}"
        except Exception as exc:  # report anything else, with its traceback, in the log
            log(f"ERROR: {type(exc).__name__}: {exc}\n{traceback.format_exc()}")
            return 1, f"{label} stage failed: {type(exc).__name__}: {exc} (see {stage_dir / log_name})"


_STALE = (FIELD_NAME, Path(FIELD_NAME).with_suffix(".h5").name)


def serve(requests: Any, replies: Any) -> int:
    """A rock server (``python -m proppant_wf.chain.rock --serve FD``, :func:`proppant_wf.chain.solver_server.serve`)
    whose plates are factorised once (:class:`PlateCache`)."""
    from proppant_wf.chain import solver_server

    cache = PlateCache()
    return solver_server.serve(requests, replies, lambda stage_dir: run_in_process(
        stage_dir, "rock", (OUTPUT_NAME, LOG_NAME), _STALE,
        lambda d, log: solve(_read_input(d / INPUT_NAME), d, log, cache)))


def main(argv: list[str] | None = None) -> int:
    """Entry point: ``python -m proppant_wf.chain.rock STAGE_DIR`` (or ``--serve FD``: :func:`serve`, replies
    on file descriptor FD, so that what the solvers print cannot mix with them); returns the exit code."""
    args = sys.argv[1:] if argv is None else argv
    if len(args) == 2 and args[0] == "--serve" and args[1].isdigit():
        with os.fdopen(int(args[1]), "w") as replies:
            return serve(sys.stdin, replies)
    return run_stage_main(args, "rock", (OUTPUT_NAME, LOG_NAME), _STALE,
                          lambda d, log: solve(_read_input(d / INPUT_NAME), d, log))


if __name__ == "__main__":
    sys.exit(main())
