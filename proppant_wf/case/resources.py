"""Resource sanity before anything runs: what a case will ask of the machine, estimated from the case alone.

:func:`estimate` sizes a case from its plates, grain sizes, concentration, flow voxel and plate mesh (a
:class:`Demand`, which :func:`proppant_wf.case.from_dict` makes from the validated case):

* the grain count, as the pack builder (``chain/pack.py``) counts it: a full monolayer covers ``coverage`` of
  the face per layer, a mass per area gives mass / grain mass;
* the DEM's wall triangles: two flat plates of ``dem.plate_cells`` squared cells, two triangles a cell; a
  coupled run replaces them by the deformed faces, a fan of about :data:`TRIANGLES_PER_FACE_GRAIN` triangles
  around the contact of each grain on a face (``chain/dem.py::patch_triangles``);
* the rock plate's finite-element mesh of a coupled run (``coupling.cells``, by default the paper's 1/3 mm
  hexahedra) and the memory of its direct solver (MUMPS LU of the P1 elasticity matrix, ``chain/rock.py``):
  nested-dissection fill grows as dofs^(4/3), :data:`ROCK_LU_BYTES_COEFFICIENT` times that;
* the flow grid, one cell per voxel: the plates' area by the pack's height (the tallest grain, or the grains'
  volume at :data:`PACKED_SOLID_FRACTION`, whichever is more) plus a voxel, and its memory: the
  lattice-Boltzmann backend keeps one D3Q19 PDF array (AA streaming: 19 values a cell in ``flow.dtype``) and
  about :data:`LB_EXTRA_BYTES_PER_CELL` of masks, boundary links and velocity (``chain/flow/lbm.py``);
  OpenFOAM about :data:`OPENFOAM_BYTES_PER_CELL` on the full grid (blockMesh meshes every voxel before
  subsetMesh cuts the solids away).

:func:`refusal` compares each solver's memory (they run one at a time) with the machine's (``MemTotal`` of
``/proc/meminfo``, else :data:`MEMORY_FALLBACK`; the environment variable :data:`MEMORY_ENV` sets it instead, in
GiB, e.g. to check a sweep on a login node for larger compute nodes) and the counts with the stated limits
:data:`MAX_GRAINS` and :data:`MAX_WALL_TRIANGLES` (which :data:`MAX_GRAINS_ENV` and :data:`MAX_WALL_TRIANGLES_ENV`
raise for a user who means it), and returns the one line that refuses the case, or ``None``. ``PWF_MEMORY_GB``
raises the memory limit the same way: every limit is stated in the refusal, with the variable that raises it.
The estimates are orders of magnitude that err high; they catch a case that cannot run, not one that runs
slowly.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

from proppant_wf.case import units
from proppant_wf.case.materials import SizeDistribution

#: Grains a case may have: the pack builder removes overlaps in numpy sweeps over every grain pair of a k-d
#: tree, and LIGGGHTS keeps contact histories per pair; beyond this a run takes days, not hours.
MAX_GRAINS = 1_000_000
#: Wall triangles of the two plate meshes together: LIGGGHTS builds neighbour lists over every triangle of a
#: mesh wall and the chain writes each step's plates as ASCII STL (about 250 bytes a triangle).
MAX_WALL_TRIANGLES = 1_000_000
#: Environment variables that raise (or lower) :data:`MAX_GRAINS` and :data:`MAX_WALL_TRIANGLES` for a user
#: who means it (a run of days on a large node): the limits are stated, not hidden.
MAX_GRAINS_ENV = "PWF_MAX_GRAINS"
MAX_WALL_TRIANGLES_ENV = "PWF_MAX_WALL_TRIANGLES"
#: The machine's memory when ``/proc/meminfo`` cannot be read (bytes).
MEMORY_FALLBACK = 24 * 2**30
#: Environment variable that states the memory to check against, in GiB (instead of this machine's).
MEMORY_ENV = "PWF_MEMORY_GB"
MEMINFO = Path("/proc/meminfo")

LB_DIRECTIONS = 19  # D3Q19
#: Lattice-Boltzmann bytes a cell besides the PDFs: solid mask and its padded copy, boundary flags and links,
#: a float64 moment and the float32 velocity field.
LB_EXTRA_BYTES_PER_CELL = 64
#: OpenFOAM bytes a cell (mesh, fields, matrices of simpleFoam; blockMesh's full hex grid).
OPENFOAM_BYTES_PER_CELL = 1500
#: Solid fraction of a compressed pack (random close packing is ~0.64; lower: the estimate errs high).
PACKED_SOLID_FRACTION = 0.55
#: Triangles of a coupled run's deformed face per grain on it: a Voronoi fan (six sides on average) plus the
#: pieces cut at the periodic box's sides.
TRIANGLES_PER_FACE_GRAIN = 7
#: Peak memory of the rock stage's MUMPS LU per dofs^(4/3) (bytes): measured 0.83 GB at 46 k dofs (the paper's
#: 30 x 30 x 15 mesh) and 5.0 GB at 203 k dofs (50 x 50 x 25): dolfinx 0.11, PETSc 3.25 MUMPS, one process.
ROCK_LU_BYTES_COEFFICIENT = 450.0
_DTYPE_BYTES = {"float32": 4, "float64": 8}


@dataclass(frozen=True)
class Demand:
    """What the estimates read from a validated case (SI): its sizes, counts and solver settings."""

    length_x: float  # m, the plates
    length_y: float
    size_distribution: SizeDistribution
    layers: int | None  # concentration: full monolayers, or None with
    areal_density: float | None  # kg/m^2
    coverage: float  # projected-area fraction of a full monolayer
    grain_density: float  # kg/m^3
    plate_cells: int  # dem.plate_cells
    rock_cells: tuple[int, int, int] | None  # each FE rock plate's hexahedra; None: not coupled
    flow_enabled: bool
    flow_backends: tuple[str, ...]
    voxel: float  # m
    dtype: str  # the LB PDFs' float type


@dataclass(frozen=True)
class Estimate:
    """What a case will need (counts, and bytes of the flow grid)."""

    grains: int
    face_grains: int  # grains in one layer on a face
    wall_triangles: int  # both plate meshes, the largest step's
    rock_cells: tuple[int, int, int] | None  # hexahedra of each FE rock plate (None: not coupled)
    rock_bytes: float  # the rock stage's direct solver (0 when not coupled)
    grid: tuple[int, int, int]  # flow cells nx, ny, nz
    lattice_boltzmann_bytes: float
    openfoam_bytes: float

    @property
    def cells(self) -> int:
        return math.prod(self.grid)


def estimate(case: Demand) -> Estimate:
    """The case's grain count, wall triangles, rock mesh and flow grid, with each solver's memory."""
    dist = case.size_distribution
    area = case.length_x * case.length_y
    disc = mean_disc_area(dist)
    if case.areal_density is not None:
        grains = max(1, round(case.areal_density * area / (case.grain_density * dist.mean_grain_volume())))
    else:
        grains = max(1, round((case.layers or 1) * case.coverage * area / disc))
    face_grains = min(grains, max(1, round(case.coverage * area / disc)))
    triangles = 2 * 2 * case.plate_cells**2
    rock_bytes = 0.0
    if case.rock_cells is not None:
        triangles = max(triangles, 2 * TRIANGLES_PER_FACE_GRAIN * face_grains)
        rock_bytes = ROCK_LU_BYTES_COEFFICIENT * rock_dofs(case.rock_cells) ** (4.0 / 3.0)
    height = max(dist.d_max, grains * dist.mean_grain_volume() / (PACKED_SOLID_FRACTION * area))
    grid = (max(1, round(case.length_x / case.voxel)), max(1, round(case.length_y / case.voxel)),
            math.ceil(height / case.voxel) + 1)
    cells = math.prod(grid)
    lb = cells * (LB_DIRECTIONS * _DTYPE_BYTES[case.dtype] + LB_EXTRA_BYTES_PER_CELL)
    return Estimate(grains, face_grains, triangles, case.rock_cells, rock_bytes, grid, float(lb),
                    float(cells * OPENFOAM_BYTES_PER_CELL))


def rock_dofs(cells: tuple[int, int, int]) -> int:
    """Degrees of freedom of the rock plate: three displacements at each node of the hexahedral mesh."""
    nx, ny, nz = cells
    return 3 * (nx + 1) * (ny + 1) * (nz + 1)


def mean_disc_area(dist: SizeDistribution) -> float:
    """Mean projected area pi d^2 / 4 of one grain (m^2) over the number distribution that
    :meth:`SizeDistribution.sample` draws (number density ~ d^-3 in a bin of uniform mass density)."""
    weights, squares = [], []
    for b in dist.bins:
        if b.d_max - b.d_min < 1e-15:
            per_mass, mean_square = b.d_min**-3, b.d_min**2
        else:
            inverse = b.d_min**-2 - b.d_max**-2
            per_mass = inverse / (2.0 * (b.d_max - b.d_min))
            mean_square = math.log(b.d_max / b.d_min) / (inverse / 2.0)
        weights.append(b.mass_fraction * per_mass)
        squares.append(mean_square)
    return math.pi / 4.0 * sum(w * s for w, s in zip(weights, squares, strict=True)) / sum(weights)


def machine_memory() -> tuple[float, str]:
    """The memory to check against (bytes) and the words that say where it comes from.

    Raises :class:`ValueError` (one line) for an unreadable :data:`MEMORY_ENV`.
    """
    stated = os.environ.get(MEMORY_ENV)
    if stated:
        try:
            gib = float(stated)
        except ValueError:
            gib = float("nan")
        if not gib > 0 or math.isinf(gib):
            raise ValueError(f"{MEMORY_ENV}: {stated!r} is not a memory in GiB; give a positive number, e.g. 64")
        return gib * 2**30, f"{MEMORY_ENV} allows {format_bytes(gib * 2**30)}"
    try:
        for line in MEMINFO.read_text().splitlines():
            if line.startswith("MemTotal:"):
                total = float(line.split()[1]) * 1024  # the file's "kB" are KiB
                return total, f"this machine has {format_bytes(total)}"
    except (OSError, ValueError, IndexError):
        pass
    return float(MEMORY_FALLBACK), f"this machine has {format_bytes(MEMORY_FALLBACK)} (assumed: {MEMINFO} unread)"


def refusal(case: Demand) -> str | None:
    """The one line that refuses the case for its resources (field, estimate, limit), or ``None``."""
    est = estimate(case)
    return _count_refusal(case, est) or _memory_refusal(case, est)


def _plates(case: Demand) -> str:
    return f"{case.length_x * 1e3:g} mm x {case.length_y * 1e3:g} mm plates"


def _count_refusal(case: Demand, est: Estimate) -> str | None:
    """Grain count and wall triangles against their stated limits (:func:`stated_limit`)."""
    try:
        max_grains = stated_limit(MAX_GRAINS_ENV, MAX_GRAINS)
        max_triangles = stated_limit(MAX_WALL_TRIANGLES_ENV, MAX_WALL_TRIANGLES)
    except ValueError as exc:
        return str(exc)
    if est.grains > max_grains:
        dist = case.size_distribution
        if case.areal_density is not None:
            field = "concentration.areal_density"
            given = units.format_quantity(case.areal_density, "lb/ft2", "areal_density")
        else:
            field, given = "concentration.layers", f"{case.layers} layer(s)"
        return (f"{field}: {given} of {dist.d_min * 1e3:.3g}-{dist.d_max * 1e3:.3g} mm grains on {_plates(case)} "
                f"is ~{est.grains:,} grains; the limit is {max_grains:,} ({MAX_GRAINS_ENV} raises it)")
    if est.wall_triangles > max_triangles:
        flat = est.wall_triangles == 4 * case.plate_cells**2
        field = "dem.plate_cells" if flat else "coupling.enabled"
        what = f"{case.plate_cells} x {case.plate_cells} cells a plate" if flat else \
            f"the deformed faces of ~{est.face_grains:,} grains a face on {_plates(case)}"
        return (f"{field}: {what} need ~{est.wall_triangles:,} wall triangles; the limit is "
                f"{max_triangles:,} ({MAX_WALL_TRIANGLES_ENV} raises it)")
    return None


def stated_limit(env: str, default: int) -> int:
    """The count limit the environment variable ``env`` states (a positive integer, ``1e7`` allowed), else
    ``default``; :class:`ValueError` (one line naming the variable) for one that is not a count."""
    stated = os.environ.get(env)
    if not stated:
        return default
    try:
        value = float(stated)
    except ValueError:
        value = float("nan")
    if not 1 <= value < 1e15 or value != int(value):
        raise ValueError(f"{env}: {stated[:40]!r} is not a count; give a positive integer, e.g. 5000000")
    return int(value)


def _memory_refusal(case: Demand, est: Estimate) -> str | None:
    """Each solver's memory (the rock plate's direct solver, each flow backend) against the machine's."""
    needs: list[tuple[str, float, str]] = []
    if est.rock_cells is not None:
        cells = " x ".join(str(n) for n in est.rock_cells)
        needs.append(("coupling.cells", est.rock_bytes,
                      f"{cells} rock cells ({rock_dofs(est.rock_cells):,} dofs) need ~{format_bytes(est.rock_bytes)} "
                      f"for the rock plate's direct solver (MUMPS LU)"))
    if case.flow_enabled:
        voxel = units.format_quantity(case.voxel, "mm", "length")
        grid = f"{' x '.join(str(n) for n in est.grid)} cells on {_plates(case)}"
        what = {"lbm": (est.lattice_boltzmann_bytes, f"the {case.dtype} lattice-Boltzmann grid"),
                "openfoam": (est.openfoam_bytes, "the OpenFOAM mesh")}
        for backend in case.flow_backends:
            need, name = what[backend]
            needs.append(("flow.voxel", need, f"{voxel} needs ~{format_bytes(need)} for {name} ({grid})"))
    if not needs:
        return None
    try:
        memory, where = machine_memory()
    except ValueError as exc:
        return str(exc)
    for field, need, text in needs:
        if need > memory:
            return f"{field}: {text}; {where}"
    return None


def format_bytes(n: float) -> str:
    """``23.5 GiB``, ``412 TiB``, ``800 MiB`` (three significant digits)."""
    for unit, size in (("PiB", 2**50), ("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{n / 2**10:.3g} KiB"
