"""The DEM stage: LIGGGHTS compresses the pack between two plates to one closure pressure.

File contract of one closure-pressure step (its stage directory):

inputs   ``deck.in`` (rendered from ``templates/liggghts/closure.in.j2``), ``top.stl``, ``bottom.stl``,
         and either ``grains.data`` (first pressure) or the previous step's ``restart.bin``
outputs  ``dem.npz`` (parsed results, below), ``restart.bin`` (state for the next pressure),
         ``liggghts.log`` and ``liggghts.out`` (the solver's own log and screen output)

``dem.npz`` holds: ``grain_id, grain_type, radius, position (N,3), velocity (N,3), force (N,3)``;
``wall_contact_point, wall_contact_center, wall_contact_force`` (M,3) with ``wall_contact_mesh``
(0 top, 1 bottom), ``wall_contact_triangle``, ``wall_contact_grain``; ``pair_*`` likewise for
grain-grain contacts; ``servo`` (K, 6: step, force N, plate z m, kinetic J, force error, kinetic
ratio); scalars ``closure_pressure, target_force, plate_force, top_z, bottom_z, width, held, steps`` and
``width_at_target`` (the width moved along the last two hold checks' slope to exactly the target force, see
:func:`width_at_target`). With deformed plates (the coupling, docs/coupling.md) it also holds the plate meshes
the step used, as flat patches (the periodic Voronoi cells of points near each plate): ``plate_bottom_points
(N, 2)`` with ``plate_bottom_heights (N,)`` (z of each bottom patch), ``plate_top_points (M, 2)`` with
``plate_top_offsets (M,)`` (z of each top patch above the servo's plate z), and ``plate_shift_bottom,
plate_shift_top`` (the constants the coupling took off each face, so that the DEM's plate z is the aperture;
docs/coupling.md).

Contact law (``dem.contact_model``, docs/dem.md "Contact laws"): ``hertz`` (``pair_style gran model hertz``)
between grains and between grains and plates, with the grains' and the plate's Young's moduli and Poisson's
ratios (atom type 1 = grains, type 2 = plate material); the Hertz overlap at a grain-plate contact *is* the local
indentation of the plate (embedment at the scale of one contact). ``paper_linear``: the paper's linear springs
k_n = A E_a / D (Eq. 2, physics/contact.py; ``model hooke/stiffness``) with one atom type per grain size class
(:class:`SizeClasses`) and the plate type after them; the plate is rigid, the whole spring is the grain's.
"""

from __future__ import annotations

import contextlib
import math
import os
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import jinja2
import numpy as np

from proppant_wf.case import Case
from proppant_wf.case.units import exact, format_quantity
from proppant_wf.chain.pack import Pack
from proppant_wf.chain.solver_process import run_solver
from proppant_wf.chain.watch import LogWatch
from proppant_wf.errors import DemError, SolverError  # SolverError: its old home was here
from proppant_wf.physics import contact
from proppant_wf.physics.fragments import FRAGMENT_RADII, FRAGMENT_SCALE
from proppant_wf.workflow.workspace import atomic_save_npz, atomic_write_text

TEMPLATES = Path(__file__).resolve().parents[1] / "templates" / "liggghts"
GRAIN_TYPE, PLATE_TYPE = 1, 2  # the Hertz law's atom types (paper_linear: SizeClasses)
MAX_SIZE_CLASSES = 8  # grain atom types of the paper_linear law (k_n per type pair: n^2 numbers)
CLASS_RATIO = 1.02  # r_hi / r_lo of one class that needs no more classes: wall stiffness within 1 %


@dataclass(frozen=True)
class SizeClasses:
    """Grain atom types by radius: class ``i`` holds the radii in [edges[i], edges[i+1]) and its springs use
    ``radii[i]``.

    ``hertz``: one class (type 1; Hertz takes each grain's own radius), plate type 2. ``paper_linear``: the plate is
    type 1 and class ``i`` type ``i + 2`` (LIGGGHTS refuses a run whose smallest type in use is not 1, and a
    size class may be empty; the plates are always there); geometric classes over the case's radii, each spring
    radius the harmonic mean ``2 a b / (a + b)`` of its bounds, so that a wall stiffness ``pi R E_a`` is off by at
    most ``(q - 1)/(q + 1)`` for a class ratio ``q = b/a``; radii outside the bounds take the end class
    (:meth:`stiffness_error` reports what that costs).
    """

    edges: np.ndarray
    radii: np.ndarray
    plate_first: bool = False

    @property
    def count(self) -> int:
        return int(self.radii.size)

    @property
    def plate_type(self) -> int:
        return 1 if self.plate_first else self.count + 1

    @property
    def types(self) -> int:
        """Atom types in all: the classes and the plate."""
        return self.count + 1

    def class_of(self, radius) -> np.ndarray:
        """The class index (0-based) of each radius."""
        return np.clip(np.searchsorted(self.edges[1:-1], np.asarray(radius, float), side="right"), 0, self.count - 1)

    def type_of(self, radius) -> np.ndarray:
        """The atom type of each radius."""
        return self.class_of(radius) + (2 if self.plate_first else 1)

    def spring_radius(self, radius) -> np.ndarray:
        """The radius the springs of a grain of ``radius`` use (its class's)."""
        return self.radii[self.class_of(radius)]

    def stiffness_error(self, radius) -> float:
        """Largest relative error of a grain's wall stiffness ``pi R E_a`` from its class (0 for no grains)."""
        radius = np.asarray(radius, float)
        return float(np.max(np.abs(self.spring_radius(radius) / radius - 1.0))) if radius.size else 0.0


def size_classes(case: Case) -> SizeClasses:
    """The case's grain size classes: fixed by the case (not the pack), because LIGGGHTS keeps the number of atom
    types through every restart; with ``crushing`` they reach down to the first fragments of the smallest grain."""
    dist = case.size_distribution
    lo, hi = dist.d_min / 2.0, dist.d_max / 2.0
    if case.dem.contact_model == contact.HERTZ:
        return SizeClasses(np.array([lo, hi]), np.array([0.5 * (lo + hi)]))
    if case.mechanisms.get("crushing") not in (None, False):
        lo *= FRAGMENT_SCALE * min(FRAGMENT_RADII)  # fragments of fragments take the smallest class
    n = int(min(MAX_SIZE_CLASSES, max(1, math.ceil(math.log(hi / lo) / math.log(CLASS_RATIO) - 1e-9))))
    edges = np.geomspace(lo, hi, n + 1)
    return SizeClasses(edges, 2.0 * edges[:-1] * edges[1:] / (edges[:-1] + edges[1:]), plate_first=True)


@dataclass(frozen=True)
class StepSettings:
    """Numbers of one closure step derived from the case (SI)."""

    closure_pressure: float
    target_force: float
    timestep: float
    skin: float
    servo_velocity: float
    energy_scale: float
    max_chunks: int
    check_interval: int


def liggghts_command() -> list[str]:
    """The LIGGGHTS executable (``PWF_LIGGGHTS`` overrides the one on PATH)."""
    exe = os.environ.get("PWF_LIGGGHTS") or shutil.which("liggghts")
    if not exe:
        raise SolverError("LIGGGHTS not found: install it with 'apt-get install liggghts' "
                          "(scripts/install.sh does) or set PWF_LIGGGHTS=/path/to/liggghts")
    return [exe]


def rayleigh_time(radius: float, density: float, youngs_modulus: float, poisson_ratio: float) -> float:
    """Rayleigh wave time of a grain, the usual bound on the DEM time step of Hertz contacts."""
    shear = youngs_modulus / (2.0 * (1.0 + poisson_ratio))
    return math.pi * radius * math.sqrt(density / shear) / (0.1631 * poisson_ratio + 0.8766)


def linear_critical_step(mass: float, stiffness: float) -> float:
    """Stability bound ``2 sqrt(m / k)`` of the explicit time step for a mass on a linear spring (s)."""
    return 2.0 * math.sqrt(mass / stiffness)


def critical_step(case: Case, radii: np.ndarray) -> float:
    """The law's time scale of the smallest grain (scaled density): the Rayleigh time (Hertz), or the linear bound
    on its stiffest spring, the wall's ``pi R E_a`` with its class's radius (paper_linear)."""
    grain = case.proppant
    density = grain.density * case.dem.density_scale
    r_min = float(radii.min())
    if case.dem.contact_model == contact.HERTZ:
        return rayleigh_time(r_min, density, grain.youngs_modulus, grain.poisson_ratio)
    stiffness = contact.wall_stiffness(size_classes(case).spring_radius(r_min), grain.apparent_modulus)
    return linear_critical_step(density * 4.0 / 3.0 * math.pi * r_min**3, float(stiffness))


def step_settings(case: Case, radii: np.ndarray, closure_pressure: float) -> StepSettings:
    """Time step, skin, servo speed and hold scales for one closure pressure."""
    dem = case.dem
    r_min = float(radii.min())
    dt = dem.timestep_fraction * critical_step(case, radii)
    skin = 0.5 * r_min
    # LIGGGHTS requires vel_max < skin / (2 dt) for its neighbour lists to stay valid
    velocity = min(dem.servo_velocity, 0.5 * skin / (2.0 * dt))
    area = case.plates.length_x * case.plates.length_y
    force = closure_pressure * area
    return StepSettings(
        closure_pressure=closure_pressure,
        target_force=force,
        timestep=dt,
        skin=skin,
        servo_velocity=velocity,
        energy_scale=force * float(np.mean(2.0 * radii)),
        max_chunks=max(1, dem.max_steps // dem.check_interval),
        check_interval=dem.check_interval,
    )


# --- inputs ---------------------------------------------------------------------------------------------

def write_grains(path: Path, pack: Pack, density: float, classes: SizeClasses | None = None) -> None:
    """LIGGGHTS data file of the grains (atom style granular: id type diameter density x y z); ``classes``: the
    atom type of each grain by its radius (None: all type 1, plate type 2)."""
    z_lo, z_hi = box_z(pack)
    types = np.full(pack.count, GRAIN_TYPE) if classes is None else classes.type_of(pack.radii)
    n_types = PLATE_TYPE if classes is None else classes.types
    lines = [
        "proppant_wf grains", "", f"{pack.count} atoms", f"{n_types} atom types", "",
        f"0 {exact(pack.length_x)} xlo xhi", f"0 {exact(pack.length_y)} ylo yhi",
        f"{exact(z_lo)} {exact(z_hi)} zlo zhi", "",
        "Atoms", "",
    ]
    for k, ((x, y, z), r, kind) in enumerate(zip(pack.centers, pack.radii, types, strict=True), start=1):
        lines.append(f"{k} {int(kind)} {exact(2 * r)} {exact(density)} {exact(x)} {exact(y)} {exact(z)}")
    atomic_write_text(path, "\n".join(lines) + "\n")


def box_z(pack: Pack) -> tuple[float, float]:
    """The simulation box in z: room below the bottom plate and above the pack's start height."""
    margin = 2.0 * float(pack.radii.max())
    return -margin, pack.top + margin


def write_plate_stl(path: Path, length_x: float, length_y: float, heights: np.ndarray) -> None:
    """A plate face as an ASCII STL with full double precision (LIGGGHTS' own STL dumps keep 6 digits).

    ``heights`` is (ny+1, nx+1): the face's z at the nodes of a regular grid over [0, Lx] x [0, Ly].
    """
    heights = np.asarray(heights, dtype=float)
    ny, nx = heights.shape[0] - 1, heights.shape[1] - 1
    X, Y = np.meshgrid(np.linspace(0.0, length_x, nx + 1), np.linspace(0.0, length_y, ny + 1))
    nodes = np.stack((X, Y, heights), axis=-1)  # (ny+1, nx+1, 3)
    # cell (j, i) with corners a (i, j), b (i+1, j), c (i+1, j+1), d (i, j+1): triangles abc and acd, which are
    # counter-clockwise seen from +z
    a, b, c, d = nodes[:-1, :-1], nodes[:-1, 1:], nodes[1:, 1:], nodes[1:, :-1]
    triangles = np.stack((np.stack((a, b, c), axis=2), np.stack((a, c, d), axis=2)), axis=2)  # (ny, nx, 2, 3, 3)
    write_triangle_stl(path, triangles.reshape(-1, 3, 3))


def render_deck(case: Case, settings: StepSettings, tag: str, top_z: float, restart: str | None,
                damping: float | None = None, settle: bool = False, edits_file: str | None = None) -> str:
    """The LIGGGHTS input deck of one closure step (``damping``: viscous drag coefficient, kg/s, or None;
    ``settle``: one check interval before the hold loop, recorded as ``PWF_SETTLE``; ``edits_file``: grain
    edits included right after the restart, chain/grains.py)."""
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(TEMPLATES), undefined=jinja2.StrictUndefined,
                             keep_trailing_newline=True)
    dem = case.dem
    classes = size_classes(case)
    return env.get_template("closure.in.j2").render(
        restart=restart,
        data_file="grains.data",
        skin=exact(settings.skin),
        contact_model=dem.contact_model,
        contact_style="hertz" if dem.contact_model == contact.HERTZ else "hooke/stiffness",
        contact_law=contact_law_lines(case, classes),
        plate_type=classes.plate_type,
        timestep=exact(settings.timestep),
        tag=tag,
        bottom_stl="bottom.stl",
        top_stl="top.stl",
        com=[exact(case.plates.length_x / 2), exact(case.plates.length_y / 2), exact(top_z)],
        target_force=exact(settings.target_force),
        target_val=exact(-settings.target_force),
        servo_velocity=exact(settings.servo_velocity),
        servo_gain="1.0",
        check_interval=dem.check_interval,
        energy_scale=exact(settings.energy_scale),
        servo_file="servo.txt",
        max_chunks=settings.max_chunks,
        force_tolerance=exact(dem.force_tolerance),
        kinetic_energy_tolerance=exact(dem.kinetic_energy_tolerance),
        particles_file="grains.dump",
        wall_contacts_file="wall_contacts.dump",
        grain_contacts_file="pair_contacts.dump",
        restart_out="restart.bin",
        damping=exact(damping) if damping else None,
        damping_time=exact(settings.check_interval * settings.timestep),
        settle=settle,
        curvature="1e-4" if settle else None,
        edits_file=edits_file,
    )


def contact_law_lines(case: Case, classes: SizeClasses) -> list[str]:
    """The deck's material lines of the case's contact law (``fix property/global``, every atom type pair).

    ``hertz``: Young's moduli and Poisson's ratios of grain (type 1) and plate (type 2), restitution and friction.
    ``paper_linear``: k_n and k_t = k_n / (k_n/k_s) of paper Eq. 2 for each pair of size classes and each class on
    the plate (physics/contact.py), and the normal and tangential damping rates (1/s; LIGGGHTS multiplies them by
    the pair's effective mass) that give each pair of class grains the case's ``dem.restitution``."""
    grain, rock, dem = case.proppant, case.rock, case.dem
    n = classes.types

    def matrix(name: str, values: np.ndarray) -> str:
        return f"fix {name} all property/global {name} peratomtypepair {n} " + " ".join(map(exact, values.ravel()))

    friction = f"fix m4 all property/global coefficientFriction peratomtypepair {n} " + " ".join(
        [exact(grain.friction)] * n * n)
    if dem.contact_model == contact.HERTZ:
        return [f"fix m1 all property/global youngsModulus peratomtype {exact(grain.youngs_modulus)} "
                f"{exact(rock.youngs_modulus)}",
                f"fix m2 all property/global poissonsRatio peratomtype {exact(grain.poisson_ratio)} "
                f"{exact(rock.poisson_ratio)}",
                "fix m3 all property/global coefficientRestitution peratomtypepair 2 "
                + " ".join([exact(dem.restitution)] * 4), friction]
    r = np.insert(classes.radii, 0, np.inf)  # type 1, the plate: a grain of infinite radius and mass
    mass = grain.density * dem.density_scale * 4.0 / 3.0 * math.pi * classes.radii**3
    m = np.insert(mass, 0, np.inf)
    ri, rj = np.meshgrid(r, r, indexing="ij")
    mi, mj = np.meshgrid(m, m, indexing="ij")
    with np.errstate(invalid="ignore", divide="ignore"):  # the plate's inf: the wall branch is taken there
        kn = np.where(np.isinf(ri) | np.isinf(rj), contact.wall_stiffness(np.minimum(ri, rj), grain.apparent_modulus),
                      contact.pair_stiffness(ri, rj, grain.apparent_modulus))
        meff = np.where(np.isinf(mi), mj, np.where(np.isinf(mj), mi, mi * mj / (mi + mj)))
    kn[0, 0] = kn[0, -1]  # plate on plate: never in contact, any positive value
    meff[0, 0] = mass[-1]
    kt = kn / grain.stiffness_ratio
    zeta = damping_ratio(dem.restitution)
    return [friction, matrix("kn", kn), matrix("kt", kt), matrix("gamman", 2.0 * zeta * np.sqrt(kn / meff)),
            matrix("gammat", 2.0 * zeta * np.sqrt(kt / meff))]


def damping_ratio(restitution: float) -> float:
    """Damping ratio of a linear spring-dashpot whose normal restitution is ``restitution``:
    ``-ln e / sqrt(pi^2 + ln^2 e)``."""
    log_e = math.log(restitution)
    return -log_e / math.sqrt(math.pi**2 + log_e**2)


# --- running ------------------------------------------------------------------------------------------

def hold_progress(force_tolerance: float) -> Callable[[str], str | None]:
    """The progress message of a hold check in ``servo.txt`` (step, force, plate z, kinetic energy, force error,
    kinetic ratio), or None for its header."""
    def pick(line: str) -> str | None:
        fields = line.split()
        if line.startswith("#") or len(fields) < 6:
            return None
        step, _force, plate_z, _kinetic, error, ratio = (float(v) for v in fields[:6])
        return (f"dem: step {step:.0f}, force error {error:.2e} (tolerance {force_tolerance:.0e}), kinetic ratio "
                f"{ratio:.2e}, plate at {plate_z * 1e3:.4f} mm")
    return pick


def run_liggghts(stage_dir: Path, mpi_ranks: int = 1, timeout: float | None = None,
                 watch: Callable[[str], None] | None = None, force_tolerance: float = 0.01) -> float:
    """Run ``deck.in`` in ``stage_dir``; return the wall time. Raises :class:`DemError` (a :class:`SolverError`)
    naming ``liggghts.out`` with its last lines when LIGGGHTS fails, reports an ERROR, runs past ``timeout``
    or leaves out the dumps, servo history and restart file that the deck writes."""
    cmd = liggghts_command() + ["-in", "deck.in", "-log", "liggghts.log"]
    if mpi_ranks > 1:
        cmd = ["mpirun", "--allow-run-as-root", "--oversubscribe", "-np", str(mpi_ranks)] + cmd
    screen = stage_dir / "liggghts.out"
    outputs = [stage_dir / name for name in ("grains.dump", "wall_contacts.dump", "pair_contacts.dump", "servo.txt",
                                             "restart.bin")]
    with LogWatch(stage_dir / "servo.txt", watch, hold_progress(force_tolerance)) if watch \
            else contextlib.nullcontext():
        run = run_solver(cmd, error=DemError, log=screen, cwd=stage_dir, timeout=timeout, screen=screen,
                         outputs=outputs, failure=_liggghts_error_line)
    return run.seconds


def _liggghts_error_line(text: str) -> str | None:
    """LIGGGHTS' first ERROR line: it reports some errors (a bad deck line) and may still exit 0."""
    return next((ln.strip() for ln in text.splitlines() if "ERROR" in ln), None)


def parse_step(stage_dir: Path, settings: StepSettings, bottom_z: float) -> dict[str, np.ndarray]:
    """Read the step's dumps and servo history into arrays (see the module docstring)."""
    grains = _read_dump(stage_dir / "grains.dump")
    order = np.argsort(grains[:, 0])
    grains = grains[order]
    walls = _read_dump(stage_dir / "wall_contacts.dump", columns=12)
    pairs = _read_dump(stage_dir / "pair_contacts.dump", columns=12)
    servo = np.loadtxt(stage_dir / "servo.txt", comments="#", ndmin=2)
    text = (stage_dir / "liggghts.out").read_text(errors="replace")
    held_line = next((ln for ln in text.splitlines() if ln.startswith("PWF_HELD")), None)
    settle_line = next((ln for ln in text.splitlines() if ln.startswith("PWF_SETTLE")), None)
    history = servo
    if settle_line is not None:  # the state one interval before the hold loop's first check
        step, force, plate_z = (float(v) for v in settle_line.split()[1:4])
        history = np.vstack([[step, force, plate_z, 0.0, 0.0, 0.0], servo])
    # The servo's force right after a `run` is about doubled in this build; the hold loop's last
    # check (servo.txt) is the trustworthy one.
    last = servo[-1]
    top_z = float(last[2])
    return {
        "grain_id": grains[:, 0].astype(np.int64),
        "grain_type": grains[:, 1].astype(np.int64),
        "radius": grains[:, 2],
        "position": grains[:, 3:6],
        "velocity": grains[:, 6:9],
        "force": grains[:, 9:12],
        # wall/gran/local pos id force: contact point (3), grain centre (3), mesh, triangle, grain, force (3)
        "wall_contact_point": walls[:, 0:3],
        "wall_contact_center": walls[:, 3:6],
        "wall_contact_mesh": walls[:, 6].astype(np.int64),
        "wall_contact_triangle": walls[:, 7].astype(np.int64),
        "wall_contact_grain": walls[:, 8].astype(np.int64),
        "wall_contact_force": walls[:, 9:12],
        "pair_contact_point": pairs[:, 0:3],
        "pair_contact_center": pairs[:, 3:6],
        "pair_contact_ids": pairs[:, 6:9].astype(np.int64),
        "pair_contact_force": pairs[:, 9:12],
        "servo": servo,
        "closure_pressure": np.float64(settings.closure_pressure),
        "target_force": np.float64(settings.target_force),
        "plate_force": np.float64(last[1]),
        "top_z": np.float64(top_z),
        "bottom_z": np.float64(bottom_z),
        "width": np.float64(top_z - bottom_z),
        "held": np.bool_(held_line is not None),
        # LIGGGHTS' step counter continues across restarts: count this step's own
        "steps": np.int64(last[0] - history[0, 0] + settings.check_interval),
        "force_error": np.float64(last[4]),
        "kinetic_ratio": np.float64(last[5]),
        "width_at_target": np.float64(width_at_target(history, settings.target_force) - bottom_z),
    }


def width_at_target(servo: np.ndarray, target_force: float) -> float:
    """The servo's plate z at exactly the target force, from the hold history (``servo.txt`` rows).

    The hold stops at the first check within ``force_tolerance`` of the target; the plate z then still
    differs from the quasi-static z at the target by (dz/dF) * (F_target - F). The slope is taken from the
    last two checks (the servo closes in on the target monotonically there). The correction is skipped when the
    slope has the wrong sign (z must fall as the force grows) or is undefined, and it is limited to twice the
    last check's own change of z, so that it never extrapolates far.
    """
    z_last = float(servo[-1, 2])
    if len(servo) < 2:
        return z_last
    f1, z1 = float(servo[-2, 1]), float(servo[-2, 2])
    f2 = float(servo[-1, 1])
    df, dz = f2 - f1, z_last - z1
    if abs(df) <= 1e-9 * abs(target_force) or dz / df > 0.0:
        return z_last
    correction = dz / df * (target_force - f2)
    limit = 2.0 * abs(dz)
    return z_last + max(-limit, min(limit, correction))


def _read_dump(path: Path, columns: int | None = None) -> np.ndarray:
    """The data rows of a LIGGGHTS text dump (custom or local) of one snapshot."""
    lines = path.read_text().splitlines()
    try:
        start = next(i for i, ln in enumerate(lines) if ln.startswith(("ITEM: ATOMS", "ITEM: ENTRIES"))) + 1
    except StopIteration:
        raise SolverError(f"{path}: not a LIGGGHTS dump") from None
    rows = [ln.split() for ln in lines[start:] if ln.strip()]
    width = columns if columns is not None else len(lines[start - 1].split()) - 2
    if not rows:
        return np.zeros((0, width))
    return np.array(rows, dtype=float)


# --- the stage ------------------------------------------------------------------------------------------

OUTPUTS = ("dem.npz", "restart.bin")


@dataclass(frozen=True)
class PlateMeshes:
    """Deformed plate faces for one DEM run, as flat patches: the periodic Voronoi cell of each point (a grain
    near the plate) is a horizontal facet at that point's height (docs/coupling.md, "The DEM plate surface").

    ``bottom_heights`` are the z of the bottom patches; ``top_offsets`` the z of the top patches above the servo's
    plate z (the top mesh moves as a rigid body with the servo, so its plate z stays the rigid offset).
    ``shift_bottom`` and ``shift_top`` are recorded only (the constants the coupling took off the faces).
    """

    bottom_points: np.ndarray
    bottom_heights: np.ndarray
    top_points: np.ndarray
    top_offsets: np.ndarray
    shift_bottom: float = 0.0
    shift_top: float = 0.0


def _clip_to_box(poly: np.ndarray, lx: float, ly: float) -> np.ndarray:
    """Sutherland-Hodgman clip of a convex polygon (m, 2) to [0, lx] x [0, ly]."""
    for axis, bound, keep_below in ((0, 0.0, False), (0, lx, True), (1, 0.0, False), (1, ly, True)):
        if len(poly) == 0:
            return poly
        out = []
        for k in range(len(poly)):
            a, b = poly[k - 1], poly[k]
            ina = a[axis] <= bound if keep_below else a[axis] >= bound
            inb = b[axis] <= bound if keep_below else b[axis] >= bound
            if ina != inb:
                t = (bound - a[axis]) / (b[axis] - a[axis])
                cut = a + t * (b - a)
                cut[axis] = bound
                out.append(cut)
            if inb:
                out.append(b)
        poly = np.array(out).reshape(-1, 2)
    return poly


def voronoi_patches(points: np.ndarray, lx: float, ly: float) -> list[tuple[int, np.ndarray, np.ndarray]]:
    """The periodic Voronoi tiling of [0, lx] x [0, ly] by ``points`` (N, 2): (owner, convex polygon, the
    owner's periodic copy that made the piece) pieces.

    A cell that crosses a side of the box comes back in pieces on the opposite side (periodic box), so the
    tiling covers the box exactly once and matches itself across the seams. Vertices closer than 1 % of the
    mean cell size are merged, so that no triangle of the fan has a needle angle.
    """
    from scipy.spatial import Voronoi

    points = np.mod(np.asarray(points, float).reshape(-1, 2), [lx, ly])
    n = len(points)
    if n == 0:
        return []
    if n == 1:  # one cell covers the box
        return [(0, np.array([[0.0, 0.0], [lx, 0.0], [lx, ly], [0.0, ly]]), points[0])]
    shifts = np.array([(i * lx, j * ly) for i in (-1, 0, 1) for j in (-1, 0, 1)])
    tiled = (points[None, :, :] + shifts[:, None, :]).reshape(-1, 2)
    vor = Voronoi(tiled)
    merge = 0.01 * np.sqrt(lx * ly / n)
    pieces = []
    for k in range(len(tiled)):
        region = vor.regions[vor.point_region[k]]
        if not region or -1 in region:
            continue
        poly = vor.vertices[region]
        if (poly[:, 0].max() < 0.0 or poly[:, 0].min() > lx or poly[:, 1].max() < 0.0 or poly[:, 1].min() > ly):
            continue
        poly = _clip_to_box(poly, lx, ly)
        if len(poly) < 3:
            continue
        keep = [poly[0]]
        for v in poly[1:]:
            if np.linalg.norm(v - keep[-1]) > merge:
                keep.append(v)
        if len(keep) > 3 and np.linalg.norm(keep[0] - keep[-1]) <= merge:
            keep.pop()
        poly = np.array(keep)
        if len(poly) < 3:
            continue
        area = 0.5 * abs(np.dot(poly[:, 0], np.roll(poly[:, 1], -1)) - np.dot(poly[:, 1], np.roll(poly[:, 0], -1)))
        if area <= merge**2:
            continue
        pieces.append((k % n, poly, tiled[k]))
    return pieces


NEEDLE_ANGLE = math.radians(0.1)  # a fan triangle this sharp made LIGGGHTS abort silently (crushed fragments)


def _min_fan_angle(centre: np.ndarray, poly: np.ndarray) -> float:
    """The smallest angle (rad) of the fan triangles (centre, poly[k], poly[k+1])."""
    a, b = poly, np.roll(poly, -1, axis=0)
    c = np.broadcast_to(centre, a.shape)

    def angle(p, q, r):  # at p, between p->q and p->r
        u, v = q - p, r - p
        cos = np.einsum("ij,ij->i", u, v) / (np.linalg.norm(u, axis=1) * np.linalg.norm(v, axis=1))
        return np.arccos(np.clip(cos, -1.0, 1.0))

    return float(min(angle(c, a, b).min(), angle(a, b, c).min(), angle(b, c, a).min()))


def patch_triangles(points: np.ndarray, heights: np.ndarray, lx: float, ly: float, z0: float = 0.0
                    ) -> np.ndarray:
    """Triangles (T, 3, 3) of the patch surface: each Voronoi piece as a fan at z0 + its owner's height.

    The fan's centre is moved off the owner point (by 30 % of the point's distance to the piece's boundary,
    in a fixed odd direction), so that the grain above the point touches the inside of one triangle, never a
    vertex or an edge of the fan (LIGGGHTS counts such a contact once per triangle).
    """
    direction = np.array([math.cos(0.6459), math.sin(0.6459)])
    tris = []
    for owner, poly, seed in voronoi_patches(points, lx, ly):
        z = z0 + float(heights[owner])
        edges = np.roll(poly, -1, axis=0) - poly
        area2 = float(np.sum(poly[:, 0] * np.roll(poly[:, 1], -1) - poly[:, 1] * np.roll(poly[:, 0], -1)))
        inward = np.sign(area2) * np.column_stack([-edges[:, 1], edges[:, 0]])
        inward /= np.linalg.norm(inward, axis=1)[:, None]
        depth = float(np.min(np.einsum("ij,ij->i", seed - poly, inward)))  # > 0: the seed is inside the piece
        centre = seed + 0.3 * depth * direction if depth > 0 else poly.mean(axis=0)
        if _min_fan_angle(centre, poly) < NEEDLE_ANGLE:  # a seed all but on an edge: LIGGGHTS aborts on needles
            centre = poly.mean(axis=0)
        for k in range(len(poly)):
            a, b = poly[k], poly[(k + 1) % len(poly)]
            tri = np.array([[centre[0], centre[1], z], [a[0], a[1], z], [b[0], b[1], z]])
            u, v = tri[1, :2] - tri[0, :2], tri[2, :2] - tri[0, :2]
            if u[0] * v[1] - u[1] * v[0] < 0:  # counter-clockwise seen from +z, like write_plate_stl
                tri = tri[[0, 2, 1]]
            tris.append(tri)
    return np.array(tris).reshape(-1, 3, 3)


def patch_height_at(points: np.ndarray, heights: np.ndarray, lx: float, ly: float, xy: np.ndarray) -> np.ndarray:
    """Height of the patch surface at ``xy`` (M, 2): the height of the nearest point (periodic)."""
    from scipy.spatial import cKDTree

    if len(points) == 0:
        return np.zeros(len(xy))
    tree = cKDTree(np.mod(points, [lx, ly]), boxsize=[lx, ly])
    _, idx = tree.query(np.mod(xy, [lx, ly]))
    return np.asarray(heights, float)[idx]


def write_triangle_stl(path: Path, triangles: np.ndarray) -> None:
    """Triangles (T, 3, 3) as an ASCII STL with full double precision."""
    out = ["solid plate"]
    for tri in triangles:
        out.append(" facet normal 0 0 1\n  outer loop")
        out.extend(f"   vertex {exact(p[0])} {exact(p[1])} {exact(p[2])}" for p in tri)
        out.append("  endloop\n endfacet")
    out.append("endsolid plate")
    atomic_write_text(path, "\n".join(out) + "\n")


def run_step(directory: Path, case: Case, pack: Pack, closure_pressure: float, tag: str,
             previous: Path | None, plates: PlateMeshes | None = None, edits: str | None = None,
             faces: tuple[np.ndarray, np.ndarray] | None = None, watch: Callable[[str], None] | None = None
             ) -> dict[str, object]:
    """One closure step in ``directory``: render, run LIGGGHTS, parse into ``dem.npz``.

    ``previous`` is the directory of the step before (its ``restart.bin`` and plate position are
    the start of this one); ``None`` starts from the pack. ``plates`` gives deformed plate faces (full
    precision STL); ``None`` gives flat plates of ``dem.plate_cells`` squared cells. ``tag`` names the mesh
    fixes, so it must differ from the tag of the step restarted from (new fix IDs make LIGGGHTS read the new
    STL files instead of the meshes stored in the restart file). ``edits``: LIGGGHTS commands that change the
    restarted grain set (chain/grains.py, from a mechanism between increments). ``faces``: heights of the
    bottom and top faces above their planes, (cells + 1, cells + 1) indexed as :func:`write_plate_stl` takes
    them (a mechanism's plate faces, mechanisms/hooks.py); ``None``: flat. ``watch``: shown the hold's progress
    every few seconds while LIGGGHTS runs.
    """
    if edits is not None and previous is None:
        raise ValueError("grain edits need a restarted step (they act between increments)")
    settings = step_settings(case, pack.radii, closure_pressure)
    cells = case.dem.plate_cells
    if previous is None:
        write_grains(directory / "grains.data", pack, case.proppant.density * case.dem.density_scale,
                     size_classes(case))
        top_z = pack.top + case.dem.clearance
        restart = None
    else:
        shutil.copyfile(previous / "restart.bin", directory / "restart.in.bin")
        with np.load(previous / "dem.npz") as prev:
            top_z = float(prev["top_z"])
        restart = "restart.in.bin"
    lx, ly = case.plates.length_x, case.plates.length_y
    if plates is None:
        bottom, top = faces if faces is not None else (np.zeros((cells + 1, cells + 1)),) * 2
        write_plate_stl(directory / "bottom.stl", lx, ly, bottom)
        write_plate_stl(directory / "top.stl", lx, ly, top_z + top)
    else:
        write_triangle_stl(directory / "bottom.stl",
                           patch_triangles(plates.bottom_points, plates.bottom_heights, lx, ly))
        write_triangle_stl(directory / "top.stl", patch_triangles(plates.top_points, plates.top_offsets, lx, ly, top_z))
    damping = None
    if plates is not None or faces is not None:
        # drag time scale of one hold check on a grain of mean mass (see the deck); shaped faces (surface:,
        # plate_faces hooks) kick unloaded grains off their slopes just as deformed plates do
        mass = case.proppant.density * case.dem.density_scale * 4.0 / 3.0 * math.pi * float(np.mean(pack.radii**3))
        damping = mass / (settings.check_interval * settings.timestep)
    if edits is not None:
        atomic_write_text(directory / "edits.in", edits)
    atomic_write_text(directory / "deck.in", render_deck(case, settings, tag, top_z, restart, damping,
                                                         settle=plates is not None,
                                                         edits_file="edits.in" if edits else None))
    seconds = run_liggghts(directory, case.dem.mpi_ranks, watch=watch, force_tolerance=case.dem.force_tolerance)
    result = parse_step(directory, settings, bottom_z=0.0)
    result |= grains_through_plates(directory, closure_pressure, result["radius"],
                                    _radii_at_start(pack, previous, edits is not None))
    # paper_linear: how far the size classes put the grains' wall springs off pi R E_a (Hertz: exact radii)
    linear = case.dem.contact_model != contact.HERTZ
    result["stiffness_class_error"] = np.float64(size_classes(case).stiffness_error(result["radius"]) if linear
                                                 else 0.0)
    if plates is not None:
        result |= {"plate_bottom_points": np.asarray(plates.bottom_points, float).reshape(-1, 2),
                   "plate_bottom_heights": np.asarray(plates.bottom_heights, float),
                   "plate_top_points": np.asarray(plates.top_points, float).reshape(-1, 2),
                   "plate_top_offsets": np.asarray(plates.top_offsets, float),
                   "plate_shift_bottom": np.float64(plates.shift_bottom),
                   "plate_shift_top": np.float64(plates.shift_top)}
    atomic_save_npz(directory / "dem.npz", **result)
    return {
        "closure_pressure": closure_pressure,
        "width": float(result["width"]),
        "held": bool(result["held"]),
        "steps": int(result["steps"]),
        "force_error": float(result["force_error"]),
        "kinetic_ratio": float(result["kinetic_ratio"]),
        "width_at_target": float(result["width_at_target"]),
        "liggghts_seconds": seconds,
        "grains": int(result["radius"].size),
        "wall_contacts": int(result["wall_contact_force"].shape[0]),
        "grains_through_plates": int(result["grains_through_plates"]),
    }


LOST_LIMIT = 0.05  # of the grain volume: beyond it a step's grains pressed through the plates end the run


def _radii_at_start(pack: Pack, previous: Path | None, edited: bool) -> np.ndarray:
    """The radii of the grains a step starts with: the (edited) pack's, or those the step before ended with."""
    if previous is None or edited:
        return pack.radii
    with np.load(previous / "dem.npz") as prev:
        return np.asarray(prev["radius"])


def grains_through_plates(directory: Path, closure_pressure: float, radii_end: np.ndarray,
                          radii_start: np.ndarray) -> dict[str, np.ndarray]:
    """The grains the step lost through the plates (count and volume fraction); a loss beyond ``LOST_LIMIT`` of
    the grain volume is a :class:`DemError`.

    LIGGGHTS drops a grain that leaves the box (``thermo_modify lost ignore``). Between plates it can leave only
    through a plate: pressed into a soft plate beyond its own radius (the Hertz contact far outside its range,
    mostly small fragments on soft rock at high pressure), its centre crosses the mesh and the wall expels it on
    the far side. Such a grain is embedded in the face; it is counted, not kept.
    """
    lost = int(radii_start.size - radii_end.size)
    volume = float(1.0 - np.sum(radii_end**3) / np.sum(radii_start**3)) if lost > 0 else 0.0
    if volume > LOST_LIMIT:
        mpa = format_quantity(closure_pressure, "MPa", "pressure")
        raise DemError(f"{lost} grains ({volume:.1%} of the grain volume) were pressed through the plates at {mpa}:"
                       f" the grain-plate contact is far beyond its range on this rock (overlap > radius); more "
                       f"than {LOST_LIMIT:.0%} ends the run", directory / "liggghts.out")
    return {"grains_through_plates": np.int64(max(lost, 0)), "volume_through_plates": np.float64(volume)}
