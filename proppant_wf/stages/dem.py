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
ratio); scalars ``closure_pressure, target_force, plate_force, top_z, bottom_z, width, held, steps``.

Contact law: Hertz (``pair_style gran model hertz``) between grains and between grains and plates,
with the grains' and the plate's Young's moduli and Poisson's ratios (atom type 1 = grains, type 2 =
plate material). The Hertz overlap at a grain-plate contact *is* the local indentation of the plate
(embedment at the scale of one contact); see docs/dem.md.
"""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

import jinja2
import numpy as np

from ..case import Case
from ..pack import Pack
from ..units import exact
from ..workspace import atomic_save_npz, atomic_write_text

TEMPLATES = Path(__file__).resolve().parent.parent / "templates" / "liggghts"
GRAIN_TYPE, PLATE_TYPE = 1, 2


class SolverError(RuntimeError):
    """A solver run that failed; the message names its log."""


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


def step_settings(case: Case, radii: np.ndarray, closure_pressure: float) -> StepSettings:
    """Time step, skin, servo speed and hold scales for one closure pressure."""
    dem, grain = case.dem, case.proppant
    density = grain.density * dem.density_scale
    r_min = float(radii.min())
    dt = dem.timestep_fraction * rayleigh_time(r_min, density, grain.youngs_modulus, grain.poisson_ratio)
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

def write_grains(path: Path, pack: Pack, density: float) -> None:
    """LIGGGHTS data file of the grains (atom style granular: id type diameter density x y z)."""
    z_lo, z_hi = box_z(pack)
    lines = [
        "proppant_wf grains", "", f"{pack.count} atoms", "2 atom types", "",
        f"0 {exact(pack.length_x)} xlo xhi", f"0 {exact(pack.length_y)} ylo yhi",
        f"{exact(z_lo)} {exact(z_hi)} zlo zhi", "",
        "Atoms", "",
    ]
    for k, ((x, y, z), r) in enumerate(zip(pack.centers, pack.radii, strict=True), start=1):
        lines.append(f"{k} {GRAIN_TYPE} {exact(2 * r)} {exact(density)} {exact(x)} {exact(y)} {exact(z)}")
    atomic_write_text(path, "\n".join(lines) + "\n")


def box_z(pack: Pack) -> tuple[float, float]:
    """The simulation box in z: room below the bottom plate and above the pack's start height."""
    margin = 2.0 * float(pack.radii.max())
    return -margin, pack.top + margin


def write_plate_stl(path: Path, length_x: float, length_y: float, heights: np.ndarray) -> None:
    """A plate face as an ASCII STL with full double precision (LIGGGHTS' own STL dumps keep 6 digits).

    ``heights`` is (ny+1, nx+1): the face's z at the nodes of a regular grid over [0, Lx] x [0, Ly].
    """
    ny, nx = heights.shape[0] - 1, heights.shape[1] - 1
    xs = np.linspace(0.0, length_x, nx + 1)
    ys = np.linspace(0.0, length_y, ny + 1)
    out = ["solid plate"]
    for j in range(ny):
        for i in range(nx):
            a = (xs[i], ys[j], heights[j, i])
            b = (xs[i + 1], ys[j], heights[j, i + 1])
            c = (xs[i + 1], ys[j + 1], heights[j + 1, i + 1])
            d = (xs[i], ys[j + 1], heights[j + 1, i])
            for tri in ((a, b, c), (a, c, d)):
                out.append(" facet normal 0 0 1\n  outer loop")
                out.extend(f"   vertex {exact(p[0])} {exact(p[1])} {exact(p[2])}" for p in tri)
                out.append("  endloop\n endfacet")
    out.append("endsolid plate")
    atomic_write_text(path, "\n".join(out) + "\n")


def render_deck(case: Case, settings: StepSettings, tag: str, top_z: float, restart: str | None) -> str:
    """The LIGGGHTS input deck of one closure step."""
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(TEMPLATES), undefined=jinja2.StrictUndefined,
                             keep_trailing_newline=True)
    grain, rock, dem = case.proppant, case.rock, case.dem
    pair = [dem.restitution] * 4
    friction = [grain.friction] * 4
    return env.get_template("closure.in.j2").render(
        restart=restart,
        data_file="grains.data",
        skin=exact(settings.skin),
        youngs_modulus=[exact(grain.youngs_modulus), exact(rock.youngs_modulus)],
        poisson_ratio=[exact(grain.poisson_ratio), exact(rock.poisson_ratio)],
        restitution=[exact(v) for v in pair],
        friction=[exact(v) for v in friction],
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
    )


# --- running ------------------------------------------------------------------------------------------

def run_liggghts(stage_dir: Path, mpi_ranks: int = 1, timeout: float | None = None) -> float:
    """Run ``deck.in`` in ``stage_dir``; return the wall time. Raises :class:`SolverError` on failure."""
    cmd = liggghts_command() + ["-in", "deck.in", "-log", "liggghts.log"]
    if mpi_ranks > 1:
        cmd = ["mpirun", "--allow-run-as-root", "--oversubscribe", "-np", str(mpi_ranks)] + cmd
    start = time.perf_counter()
    with open(stage_dir / "liggghts.out", "w") as screen:
        try:
            proc = subprocess.run(cmd, cwd=stage_dir, stdout=screen, stderr=subprocess.STDOUT, timeout=timeout,
                                  check=False)
        except subprocess.TimeoutExpired:
            raise SolverError(f"LIGGGHTS ran past {timeout} s; see {stage_dir / 'liggghts.out'}") from None
    text = (stage_dir / "liggghts.out").read_text(errors="replace")
    if proc.returncode != 0 or "ERROR" in text:
        first = next((ln for ln in text.splitlines() if "ERROR" in ln), f"exit code {proc.returncode}")
        raise SolverError(f"LIGGGHTS failed: {first.strip()} (log: {stage_dir / 'liggghts.out'})")
    return time.perf_counter() - start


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
        "steps": np.int64(last[0] - servo[0, 0] + settings.check_interval),
        "force_error": np.float64(last[4]),
        "kinetic_ratio": np.float64(last[5]),
    }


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


def run_step(directory: Path, case: Case, pack: Pack, closure_pressure: float, tag: str,
             previous: Path | None) -> dict[str, object]:
    """One closure step in ``directory``: render, run LIGGGHTS, parse into ``dem.npz``.

    ``previous`` is the directory of the step before (its ``restart.bin`` and plate position are
    the start of this one); ``None`` starts from the pack.
    """
    settings = step_settings(case, pack.radii, closure_pressure)
    cells = case.dem.plate_cells
    if previous is None:
        write_grains(directory / "grains.data", pack, case.proppant.density * case.dem.density_scale)
        top_z = pack.top + case.dem.clearance
        restart = None
    else:
        shutil.copyfile(previous / "restart.bin", directory / "restart.in.bin")
        with np.load(previous / "dem.npz") as prev:
            top_z = float(prev["top_z"])
        restart = "restart.in.bin"
    lx, ly = case.plates.length_x, case.plates.length_y
    write_plate_stl(directory / "bottom.stl", lx, ly, np.zeros((cells + 1, cells + 1)))
    write_plate_stl(directory / "top.stl", lx, ly, np.full((cells + 1, cells + 1), top_z))
    atomic_write_text(directory / "deck.in", render_deck(case, settings, tag, top_z, restart))
    seconds = run_liggghts(directory, case.dem.mpi_ranks)
    result = parse_step(directory, settings, bottom_z=0.0)
    atomic_save_npz(directory / "dem.npz", **result)
    return {
        "closure_pressure": closure_pressure,
        "width": float(result["width"]),
        "held": bool(result["held"]),
        "steps": int(result["steps"]),
        "force_error": float(result["force_error"]),
        "kinetic_ratio": float(result["kinetic_ratio"]),
        "liggghts_seconds": seconds,
        "grains": int(result["radius"].size),
        "wall_contacts": int(result["wall_contact_force"].shape[0]),
    }
