"""The Case: one laboratory configuration, read from YAML, validated, in SI units.

Every quantity in a case file carries its unit (``41.4 MPa``, ``6000 psi``, ``2 lb/ft2``). Every
invalid value is refused before any solver starts, with one line that names the field, the value and
the allowed range (:class:`CaseError`, through :func:`check_range`). :func:`from_dict` validates every
section (``flow:`` included; ``mechanisms:`` by the plugins that own its parameters) and then the case's
resources (:mod:`proppant_wf.case.resources`: grain count, wall triangles, flow-grid memory), so that
``pwf check``, ``pwf run``, sweeps and studies, which all build their cases through it, refuse the same
cases up front.
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from proppant_wf.case import loading, materials, resources, units
from proppant_wf.case.loading import key_text, show
from proppant_wf.chain.rock import DEFAULT_SUPPORT, SUPPORTS  # the FE plate's supports: one definition
from proppant_wf.chain.rock import PYTHON_ENV as ROCK_PYTHON_ENV
from proppant_wf.chain.rock_plastic import DruckerPrager
from proppant_wf.errors import CaseError  # defined in the one error tree (proppant_wf/errors.py), exported here
from proppant_wf.physics.contact import CONTACT_MODELS


@dataclass(frozen=True)
class Concentration:
    """How much proppant: a number of layers (1 = full monolayer) or a mass per fracture-face area."""

    layers: int | None = 1
    areal_density: float | None = None  # kg/m^2
    coverage: float = 0.75  # projected-area fraction of a full monolayer (random discs jam at ~0.82)


@dataclass(frozen=True)
class Plates:
    length_x: float = 10e-3
    length_y: float = 10e-3
    thickness: float = 5e-3


@dataclass(frozen=True)
class DemControls:
    """LIGGGHTS controls. Defaults are chosen for quasi-static closure; see docs/dem.md."""

    contact_model: str = "hertz"  # or "paper_linear": the paper's springs k_n = A E_a / D (docs/dem.md)
    restitution: float = 0.3  # numerical damping of the contacts; the result is quasi-static
    density_scale: float = 100.0  # mass scaling for quasi-static runs (larger stable time step)
    timestep_fraction: float = 0.15  # of the smallest grain's Rayleigh time (hertz) or 2 sqrt(m/k) (paper_linear)
    force_tolerance: float = 0.01  # |F/F_target - 1| for "reached"
    # kinetic energy / (F_target * mean diameter); rattlers in multilayers keep ~1e-8
    kinetic_energy_tolerance: float = 1e-6
    check_interval: int = 2000  # steps between checks of the hold criteria
    max_steps: int = 400_000  # per closure pressure
    servo_velocity: float = 0.05  # m/s, the top plate's top speed
    plate_cells: int = 8  # each plate is plate_cells^2 * 2 triangles
    clearance: float = 2e-6  # m, initial gap above the tallest grain
    seating_pressure: float = 0.1e6  # Pa, light load that seats the pack: its width is the initial width
    mpi_ranks: int = 1
    seed: int = 1


# the paper's rock mesh: 30 x 30 x 15 hexahedra on a 10 x 10 x 5 mm plate, i.e. cells of 1/3 mm
PAPER_CELL = 10e-3 / 30


@dataclass(frozen=True)
class Coupling:
    """FE rock plates coupled to the DEM at each closure pressure (docs/coupling.md)."""

    enabled: bool = True
    tolerance: float = 0.1e-6  # m: stop when the fracture width changes by less than this between iterations
    max_iterations: int = 12  # per closure pressure; reaching it is reported, never hidden
    cells: tuple[int, int, int] | None = None  # None: the paper's cell size (30 x 30 x 15 on 10 x 10 x 5 mm)
    grading: float = 1.0  # rock mesh z-grading toward the contact face (1 = uniform)
    support: str = DEFAULT_SUPPORT  # far face held; sides on rollers ("confined") or traction free ("free_sides")
    patch_cells: float = 2.0  # radius of the FE load patch of each contact, in face cells
    relaxation: float = 1.0  # relaxation factor of the first update at each pressure
    acceleration: bool = True  # Aitken's dynamic relaxation of the later updates (docs/coupling.md)
    rigid_reference: str = "auto"  # "auto" (multilayer packs), "yes", "no": same pack between steel plates
    # plastic FE plates (chain/rock_plastic.py), set by the plasticity mechanism's apply_to_case, never by the file
    plasticity: DruckerPrager | None = None
    # no interpreter here: the rock stage's Python comes from $PWF_DOLFINX_PYTHON or is this one (chain/rock.py)

    def rock_cells(self, plates: Plates) -> tuple[int, int, int]:
        """The rock mesh: given, or the paper's 1/3 mm cells (exactly 30 x 30 x 15 on the paper's plate)."""
        if self.cells is not None:
            return self.cells
        return tuple(max(4, int(round(length / PAPER_CELL)))  # type: ignore[return-value]
                     for length in (plates.length_x, plates.length_y, plates.thickness))


FLOW_BACKENDS = ("lbm", "openfoam")
FLOW_DIRECTIONS = ("x", "y")
# API RP 19D measures conductivity along the fracture in one direction: solve y too only when asked (flow.directions)
DEFAULT_FLOW_DIRECTIONS = ("x",)


@dataclass(frozen=True)
class Flow:
    """The permeability stage's controls: the case's ``flow:`` section, validated (SI).

    In the file: ``backend`` (lbm | openfoam | both), ``voxel`` (a length; the paper's is 0.02 mm),
    ``directions`` (a list of x, y; default x only, both report the anisotropy kx/ky), ``dtype`` (LB: float32 |
    float64), ``tolerance``, ``error_tolerance`` (LB: the estimated remaining error of k to stop at), ``max_steps``,
    ``warm_start``, ``enabled``, ``viscosity``, ``fit_voxel``, ``threads`` (LB OpenMP threads, OpenFOAM MPI
    processes; not part of the stage's hash: k does not depend on it), ``target`` (LB: auto, cpu, gpu),
    ``bounce_back`` (LB: fused | links), ``relaxation_time`` (LB: tau; null: chosen per pore space).
    The flow stage hashes ``dataclasses.asdict`` of this (``threads`` blanked), so its fields and defaults are
    part of every flow stage's identity.
    """

    enabled: bool = True
    backends: tuple[str, ...] = ("lbm",)
    voxel: float = 0.04e-3  # m; the paper's 0.02 mm quadruples the cost of every voxel count in 2-D
    directions: tuple[str, ...] = DEFAULT_FLOW_DIRECTIONS
    dtype: str = "float64"
    tolerance: float = 1e-5
    # LB also stops once the estimated remaining error of k is below this (chain/flow/lbm.remaining_error): k to
    # 0.1 % in ~40 % fewer steps than the change criterion alone (docs/flow.md); None: the change criterion alone
    error_tolerance: float | None = 1e-3
    max_steps: int = 200_000
    warm_start: bool = True
    viscosity: float = 1e-3  # Pa s (water); k does not depend on it in the Darcy regime
    fit_voxel: bool = True  # adjust the voxel (<= 5 %) so that both faces lie on voxel boundaries
    threads: int | None = None  # None: every core this process may use
    target: str = "auto"  # LB: cpu, gpu or auto (the GPU when cupy sees one)
    # LB walls: full-way bounce-back inside the stream-collide kernels (fused) or lbmpy's halfway links, a pass
    # of their own (links, the former path); the same steady k (chain/flow/lbm.FlowSettings.bounce_back)
    bounce_back: str = "fused"
    # LB relaxation time tau of a pore space without gray cells: None chooses it from the pore space (just above
    # critical damping of its slowest mode, 0.8-1.5; chain/flow/lbm.clean_relaxation_time); TRT's k does not
    # depend on it, the steps do. Gray pore spaces always run at 1.5 (their fractions mean a k_s at that tau)
    relaxation_time: float | None = None
    extra: dict[str, Any] = field(default_factory=dict)  # always empty; kept because it is in the stage hash


SURFACE_TYPES = ("smooth", "self_affine", "file")
SURFACE_FACES = ("independent", "matched")
SURFACE_FORMATS = ("grid", "points")  # surface.format of a file surface: a gridded height map or a point cloud


@dataclass(frozen=True)
class Surface:
    """The fracture faces before any load: the case's ``surface:`` section, validated (SI; docs/inputs.md).

    ``smooth`` (flat faces, the default); ``self_affine``: a seeded periodic self-affine face per plate
    (:mod:`proppant_wf.physics.surfaces`) of RMS height ``rms`` (or the paper's Ra ``ra``), Hurst exponent,
    cutoff wavelengths, ``faces`` independent (mismatched) or matched (the top face the bottom one moved up by
    the aperture); ``file``: a measured height map (``.npy``/``.csv``, rows along y) in ``unit``, spanning the
    plate or tiled at ``spacing``, for the bottom face and, with ``top_file``, the top one (else matched); with
    ``format: points`` a point cloud instead (x, y, z lines, x and y in ``xy_unit``), detrended and gridded over
    its scan, which it tiles the plate with (``physics.surfaces.point_cloud_heights``).
    """

    type: str = "smooth"
    rms: float | None = None  # m
    ra: float | None = None  # m, the paper's Ra (Eqs. 8-10, 3 x 3 blocks) of each face on the plate grid
    hurst: float = 0.8
    short_cutoff: float = 0.5e-3  # m, shortest wavelength
    long_cutoff: float = 5e-3  # m, roll-off wavelength
    seed: int = 1
    faces: str = "independent"
    file: str | None = None  # absolute path, inside the case's folder
    top_file: str | None = None
    unit: float = 1e-6  # m per height unit of the map files
    spacing: float | None = None  # m between map samples; None: the map spans the plate
    format: str = "grid"  # file surfaces: grid (a gridded height map) or points (a scattered x, y, z cloud)
    xy_unit: float | None = None  # m per x, y unit of a point cloud's files (None: a gridded map)


@dataclass(frozen=True)
class Case:
    """A validated case (SI inside)."""

    name: str
    proppant: materials.Proppant
    size_distribution: materials.SizeDistribution
    size_label: str
    concentration: Concentration
    rock: materials.Rock
    plates: Plates
    closure_pressures: tuple[float, ...]
    dem: DemControls
    coupling: Coupling = field(default_factory=Coupling)
    mechanisms: dict[str, Any] = field(default_factory=dict)  # as written; mechanisms.resolve reads it
    flow: Flow = field(default_factory=Flow)
    # s, the times at each closure pressure after its loading (API RP 19D steps; ascending, > 0): with creep the
    # chain re-holds the DEM at each; () none. The loading itself (time 0) is always a step.
    hold: tuple[float, ...] = ()
    surface: Surface = field(default_factory=Surface)  # rough fracture faces (smooth: flat)
    source: dict[str, Any] = field(default_factory=dict)  # the YAML as read, for provenance

    def section(self, name: str) -> Any:
        """A section as plain data (for stage hashing).

        ``flow`` is the section as the file wrote it, what it has always been here (the flow stage hashes
        ``dataclasses.asdict(case.flow)`` itself); it comes from :attr:`source`, so a Case changed with
        ``dataclasses.replace(case, flow=...)`` keeps the section of the file it was read from.
        """
        if name == "flow":
            return _plain(self.source.get("flow") or {})
        return _plain(getattr(self, name))


DEFAULT_PRESSURES = ("6.9 MPa", "13.8 MPa", "27.6 MPa", "41.4 MPa")
#: Longest case name: it names the run folder (at most 255 bytes), and a sweep's point names are cut to it.
MAX_NAME_CHARS = 200
_TOP_KEYS = {"name", "proppant", "concentration", "rock", "plates", "closure_pressures", "hold", "dem",
             "coupling", "mechanisms", "flow", "surface"}


def load(path: str | Path) -> Case:
    """Read and validate a case file."""
    path = Path(path)
    data = loading.load_yaml(path, f"case file {show(str(path), 200)}")  # UTF-8, bounded depth and aliases
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise CaseError(f"case file {str(path)!r}: must be a mapping of sections, got {type(data).__name__}")
    data.setdefault("name", path.stem)
    return from_dict(data, folder=path.parent)


def from_dict(data: dict[str, Any], folder: str | Path | None = None) -> Case:
    """Validate a case given as a mapping (the parsed YAML); ``folder``: the case file's folder, where the files
    it names (``surface.file``) must lie."""
    if not isinstance(data, dict):
        raise CaseError(f"case: must be a mapping of sections, got {show(data)}")
    key = loading.unknown_key(data, _TOP_KEYS)
    if key is not None:
        raise CaseError(f"{key}: unknown section; allowed sections are {', '.join(sorted(_TOP_KEYS))}")
    source = copy.deepcopy(data)
    given = data.get("name", "case")
    name = str(given) if isinstance(given, (str, int, float)) else ""
    # the name becomes a folder (runs/<name>): one path component of letters, digits and _ - . ('.' alone and
    # '..' have none of the letters or digits, so no name leaves the runs folder)
    if not name.replace("_", "").replace("-", "").replace(".", "").isalnum() or len(name) > MAX_NAME_CHARS:
        raise CaseError(f"name: {show(given)} may contain only letters, digits, '_', '-' and '.' "
                        f"(at most {MAX_NAME_CHARS} characters)")
    proppant, distribution, size_label = _proppant(data.get("proppant", "ceramic"))
    pressures = _pressures(data.get("closure_pressures", list(DEFAULT_PRESSURES)))
    dem = _dem(data.get("dem", {}))
    if dem.seating_pressure >= pressures[0]:
        raise CaseError(f"dem.seating_pressure: {dem.seating_pressure / 1e6:g} MPa must be below the first "
                        f"closure pressure ({pressures[0] / 1e6:g} MPa)")
    case = Case(
        name=name,
        proppant=proppant,
        size_distribution=distribution,
        size_label=size_label,
        concentration=_concentration(data.get("concentration", {"layers": 1})),
        rock=_rock(data.get("rock", "sandstone_2h")),
        plates=_plates(data.get("plates", {})),
        closure_pressures=pressures,
        dem=dem,
        coupling=_coupling(data.get("coupling", {})),
        mechanisms=_mapping(data.get("mechanisms", {}), "mechanisms"),
        flow=_flow(data.get("flow", {})),
        hold=_hold(data.get("hold", [])),
        source=source,
    )
    case = _with_surface(case, data.get("surface", "smooth"), folder)
    _check_mechanisms(case)
    refusal = resources.refusal(demand(case))
    if refusal is not None:
        raise CaseError(refusal)
    return case


def demand(case: Case) -> resources.Demand:
    """What the resource estimates read from the case (:func:`resources.estimate`, :func:`resources.refusal`)."""
    conc = case.concentration
    return resources.Demand(
        length_x=case.plates.length_x, length_y=case.plates.length_y, size_distribution=case.size_distribution,
        layers=conc.layers, areal_density=conc.areal_density, coverage=conc.coverage,
        grain_density=case.proppant.density, plate_cells=case.dem.plate_cells,
        rock_cells=case.coupling.rock_cells(case.plates) if case.coupling.enabled else None,
        flow_enabled=case.flow.enabled, flow_backends=case.flow.backends, voxel=case.flow.voxel,
        dtype=case.flow.dtype)


def _check_mechanisms(case: Case) -> None:
    """The ``mechanisms:`` section, validated by the plugins that own its parameters (names, units, ranges)."""
    from proppant_wf import mechanisms  # imported here: importing the plugins imports this package (units)

    check_mechanism_shapes(case.mechanisms, "mechanisms")
    mechanisms.resolve(case)


def check_mechanism_shapes(section: dict[str, Any], prefix: str, error: type[CaseError] = CaseError) -> None:
    """The shape of a ``mechanisms:`` mapping, before the plugins read it: names that are plain names, each
    switch ``true``/``false``/empty or a mapping of parameters, each parameter a number or a short quantity.

    The plugins echo what they refuse in full; checked here, what reaches them is short and of a plain type, so
    every refusal stays one short line (``prefix`` names the section: ``mechanisms``, ``model.mechanisms``).
    """
    from proppant_wf import mechanisms  # see _check_mechanisms

    for name, raw in section.items():
        if key_text(name) != name:
            raise error(f"{prefix}.{key_text(name)}: unknown mechanism; allowed: "
                        f"{', '.join(sorted(mechanisms.registry()))}")
        if raw is None or isinstance(raw, bool):
            continue
        if not isinstance(raw, dict):
            raise error(f"{prefix}.{name}: must be a mapping of parameters, got {show(raw)}")
        for key, value in raw.items():
            if key_text(key) != key:
                raise error(f"{prefix}.{name}.{key_text(key)}: unknown parameter")
            short = isinstance(value, str) and len(value) <= units.MAX_QUANTITY_CHARS
            if not (short or isinstance(value, (int, float))):
                raise error(f"{prefix}.{name}.{key}: {show(value)} is not a number or a quantity with a unit")


# --- sections ---------------------------------------------------------------------------------------

def _proppant(value: Any) -> tuple[materials.Proppant, materials.SizeDistribution, str]:
    if isinstance(value, str):
        value = {"type": value}
    section = _mapping(value, "proppant")
    _only(section, "proppant", {"type", "sieve", "diameter", "size_distribution", "youngs_modulus",
                                 "poisson_ratio", "apparent_modulus", "stiffness_ratio", "friction",
                                 "density", "crushing_strength"})
    kind = section.get("type", "ceramic")
    if not isinstance(kind, str) or kind not in (*materials.PROPPANTS, "custom"):
        raise CaseError(f"proppant.type: {show(kind)} is not known; allowed: "
                        f"{', '.join([*materials.PROPPANTS, 'custom'])}")
    base = materials.PROPPANTS.get(kind, materials.PROPPANTS["ceramic"])
    if kind == "custom":
        for key in ("youngs_modulus", "density"):
            if key not in section:
                raise CaseError(f"proppant.{key}: required for a custom proppant")
    changes: dict[str, Any] = {"name": kind}
    ranges = {
        "youngs_modulus": ("pressure", 1e8, 1e12, "GPa"),
        "apparent_modulus": ("pressure", 1e6, 1e12, "GPa"),
        "density": ("density", 100.0, 2e4, "kg/m3"),
        "crushing_strength": ("pressure", 1e5, 1e10, "MPa"),
    }
    for key, (dim, lo, hi, unit) in ranges.items():
        if key in section:
            changes[key] = _quantity(section[key], dim, f"proppant.{key}", lo, hi, unit)
    for key, lo, hi in (("poisson_ratio", 0.0, 0.49), ("stiffness_ratio", 0.1, 10.0), ("friction", 0.0, 2.0)):
        if key in section:
            changes[key] = _number(section[key], f"proppant.{key}", lo, hi)
    proppant = dataclasses.replace(base, **changes)

    given = [k for k in ("sieve", "diameter", "size_distribution") if k in section]
    if len(given) > 1:
        raise CaseError(f"proppant.{given[1]}: give only one of sieve, diameter, size_distribution")
    if "diameter" in section:
        d = _quantity(section["diameter"], "length", "proppant.diameter", 20e-6, 5e-3, "mm")
        return proppant, materials.single_size(d), f"{d * 1e3:.3g} mm"
    if "size_distribution" in section:
        return proppant, _size_distribution(section["size_distribution"]), "custom"
    sieve = section.get("sieve", "20/40")
    sieve = str(sieve) if isinstance(sieve, (str, int)) and not isinstance(sieve, bool) else sieve  # `sieve: 100`
    if not isinstance(sieve, str) or sieve not in materials.SIEVES:
        raise CaseError(f"proppant.sieve: {show(sieve)} is not known; allowed: {', '.join(materials.SIEVES)}")
    return proppant, materials.sieve_distribution(sieve, kind), sieve


def _size_distribution(value: Any) -> materials.SizeDistribution:
    field_name = "proppant.size_distribution"
    if not isinstance(value, list) or not value:
        raise CaseError(f"{field_name}: must be a list of {{d_min, d_max, mass_fraction}} bins")
    bins = []
    for i, item in enumerate(value):
        f = f"{field_name}[{i}]"
        item = _mapping(item, f)
        _only(item, f, {"d_min", "d_max", "mass_fraction"})
        lo = _quantity(item.get("d_min"), "length", f"{f}.d_min", 20e-6, 5e-3, "mm")
        hi = _quantity(item.get("d_max"), "length", f"{f}.d_max", lo, 5e-3, "mm")
        bins.append(materials.SizeBin(lo, hi, _number(item.get("mass_fraction"), f"{f}.mass_fraction", 0, 1)))
    total = sum(b.mass_fraction for b in bins)
    if abs(total - 1.0) > 1e-6:
        raise CaseError(f"{field_name}: mass fractions sum to {total:.6g}; they must sum to 1")
    return materials.SizeDistribution(tuple(bins))


def _concentration(value: Any) -> Concentration:
    section = _mapping(value, "concentration")
    _only(section, "concentration", {"layers", "areal_density", "coverage"})
    if "layers" in section and "areal_density" in section:
        raise CaseError("concentration.areal_density: give either layers or areal_density, not both")
    coverage = _number(section.get("coverage", 0.75), "concentration.coverage", 0.3, 0.8)
    if "areal_density" in section:
        rho = _quantity(section["areal_density"], "areal_density", "concentration.areal_density",
                        0.01 * units.UNITS["areal_density"]["lb/ft2"], 4 * units.UNITS["areal_density"]["lb/ft2"],
                        "lb/ft2")
        return Concentration(layers=None, areal_density=rho, coverage=coverage)
    layers = section.get("layers", 1)
    if isinstance(layers, bool) or not isinstance(layers, int) or not 1 <= layers <= 3:
        raise CaseError(f"concentration.layers: {show(layers)} is out of range; allowed integers 1 to 3 "
                        "(narrow fractures: one- to three-layer packs)")
    return Concentration(layers=layers, coverage=coverage)


def _rock(value: Any) -> materials.Rock:
    if isinstance(value, str):
        value = {"preset": value}
    section = _mapping(value, "rock")
    _only(section, "rock", {"preset", "youngs_modulus", "poisson_ratio", "cohesion", "friction_angle",
                             "tensile_strength"})
    preset = section.get("preset")
    if preset is None:
        if "youngs_modulus" not in section:
            raise CaseError("rock: name a preset (" + ", ".join(materials.ROCKS) + ") or give youngs_modulus")
        base = dataclasses.replace(materials.ROCKS["sandstone_2h"], name="custom")
    elif not isinstance(preset, str) or preset not in materials.ROCKS:
        raise CaseError(f"rock.preset: {show(preset)} is not known; allowed: {', '.join(materials.ROCKS)}")
    else:
        base = materials.ROCKS[preset]
    changes: dict[str, Any] = {}
    for key, lo, hi, unit in (("youngs_modulus", 0.1e9, 400e9, "GPa"), ("cohesion", 0.0, 1e9, "MPa"),
                              ("tensile_strength", 0.0, 1e9, "MPa")):
        if key in section:
            changes[key] = _quantity(section[key], "pressure", f"rock.{key}", lo, hi, unit)
    if "poisson_ratio" in section:
        changes["poisson_ratio"] = _number(section["poisson_ratio"], "rock.poisson_ratio", 0.0, 0.49)
    if "friction_angle" in section:
        angle = _quantity(section["friction_angle"], "angle", "rock.friction_angle", 0.0, 1.2217, "deg")
        changes["friction_angle"] = angle * 180.0 / 3.141592653589793
    return dataclasses.replace(base, **changes)


def _plates(value: Any) -> Plates:
    section = _mapping(value, "plates")
    _only(section, "plates", {"length_x", "length_y", "thickness"})
    kw = {}
    for key, lo, hi in (("length_x", 1e-3, 0.2), ("length_y", 1e-3, 0.2), ("thickness", 0.5e-3, 0.1)):
        if key in section:
            kw[key] = _quantity(section[key], "length", f"plates.{key}", lo, hi, "mm")
    return Plates(**kw)


MAX_HOLD = 2000 * 3600.0  # s: twelve weeks, far beyond API RP 19D's 50 h per stress
MAX_HOLD_TIMES = 12  # each one more DEM (and flow) stage per closure pressure


def _hold(value: Any) -> tuple[float, ...]:
    """``hold:``: one duration (``50 h``) or a list of ascending times at each closure pressure (``[0 h, 5 h,
    50 h]``); the times after the loading, in s (a leading 0 is the loading step, which every case has)."""
    items = value if isinstance(value, list) else [value]
    out: list[float] = []
    for i, item in enumerate(items):
        where = f"hold[{i}]" if isinstance(value, list) else "hold"
        t = _quantity(item, "time", where, 0.0, MAX_HOLD, "h")
        if t == 0.0 and i == 0:
            continue
        if t <= (out[-1] if out else 0.0):
            raise CaseError(f"{where}: {show(item)} must be larger than the time before (hold times ascend; "
                            "0 h only first)")
        out.append(t)
    if len(out) > MAX_HOLD_TIMES:
        raise CaseError(f"hold: {len(out)} times after loading is out of range; allowed 1 to {MAX_HOLD_TIMES}")
    return tuple(out)


def _pressures(value: Any) -> tuple[float, ...]:
    if not isinstance(value, list) or not value:
        raise CaseError("closure_pressures: must be a non-empty list of pressures with units, e.g. [6.9 MPa, 6000 psi]")
    out = []
    for i, item in enumerate(value):
        p = _quantity(item, "pressure", f"closure_pressures[{i}]", 0.1e6, 200e6, "MPa")
        if out and p <= out[-1]:
            raise CaseError(f"closure_pressures[{i}]: {show(item)} must be larger than the one before "
                            "(pressures are applied in ascending order)")
        out.append(p)
    return tuple(out)


def _dem(value: Any) -> DemControls:
    section = _mapping(value, "dem")
    defaults = DemControls()
    allowed = {f.name for f in dataclasses.fields(DemControls)}
    _only(section, "dem", allowed)
    kw: dict[str, Any] = {}
    if "contact_model" in section:
        kw["contact_model"] = _choice(section["contact_model"], "dem.contact_model", CONTACT_MODELS)
    for key, lo, hi in (("restitution", 0.05, 0.95), ("density_scale", 1.0, 1e4), ("timestep_fraction", 0.01, 0.3),
                        ("force_tolerance", 1e-4, 0.05), ("kinetic_energy_tolerance", 1e-14, 1e-4)):
        if key in section:
            kw[key] = _number(section[key], f"dem.{key}", lo, hi)
    for key, lo, hi in (("check_interval", 100, 100_000), ("max_steps", 1000, 50_000_000), ("plate_cells", 1, 200),
                        ("mpi_ranks", 1, 256), ("seed", 0, 2**31 - 1)):
        if key in section:
            kw[key] = _integer(section[key], f"dem.{key}", lo, hi)
    if "servo_velocity" in section:
        kw["servo_velocity"] = _quantity(section["servo_velocity"], "velocity", "dem.servo_velocity", 1e-5, 10.0, "m/s")
    if "seating_pressure" in section:
        kw["seating_pressure"] = _quantity(section["seating_pressure"], "pressure", "dem.seating_pressure",
                                           1e3, 5e6, "MPa")
    if "clearance" in section:
        kw["clearance"] = _quantity(section["clearance"], "length", "dem.clearance", 0.0, 1e-3, "mm")
    controls = dataclasses.replace(defaults, **kw)
    if controls.max_steps < controls.check_interval:
        raise CaseError(f"dem.max_steps: {controls.max_steps} must be at least dem.check_interval "
                        f"({controls.check_interval})")
    return controls


def _coupling(value: Any) -> Coupling:
    if isinstance(value, bool):
        value = {"enabled": value}
    section = _mapping(value, "coupling")
    if "python" in section:  # it named the rock stage's interpreter: a shared case file must not choose a program
        raise CaseError(f"coupling.python: {show(section['python'])} is not allowed: a case file cannot choose a "
                        f"program to run; set {ROCK_PYTHON_ENV} to the Python with dolfinx instead")
    allowed = {f.name for f in dataclasses.fields(Coupling)} - {"plasticity"}  # that one: mechanisms.plasticity
    _only(section, "coupling", allowed)
    kw: dict[str, Any] = {}
    for key in ("enabled", "acceleration"):
        if key in section:
            if not isinstance(section[key], bool):
                raise CaseError(f"coupling.{key}: {show(section[key])} must be true or false")
            kw[key] = section[key]
    if "tolerance" in section:
        kw["tolerance"] = _quantity(section["tolerance"], "length", "coupling.tolerance", 1e-9, 1e-5, "um")
    if "max_iterations" in section:
        kw["max_iterations"] = _integer(section["max_iterations"], "coupling.max_iterations", 1, 50)
    if "cells" in section and section["cells"] not in (None, "auto"):
        cells = section["cells"]
        if (not isinstance(cells, list) or len(cells) != 3
                or any(isinstance(c, bool) or not isinstance(c, int) or not 2 <= c <= 200 for c in cells)):
            raise CaseError(f"coupling.cells: {show(cells)} must be three integers nx, ny, nz from 2 to 200 "
                            "(or 'auto': the paper's 1/3 mm cells)")
        kw["cells"] = tuple(cells)
    for key, lo, hi in (("grading", 1.0, 20.0), ("patch_cells", 0.5, 6.0), ("relaxation", 0.1, 1.0)):
        if key in section:
            kw[key] = _number(section[key], f"coupling.{key}", lo, hi)
    if "support" in section:
        if not isinstance(section["support"], str) or section["support"] not in SUPPORTS:
            raise CaseError(f"coupling.support: {show(section['support'])} is not known; "
                            f"allowed: {', '.join(SUPPORTS)}")
        kw["support"] = section["support"]
    if "rigid_reference" in section:
        ref = section["rigid_reference"]
        ref = {True: "yes", False: "no"}.get(ref, ref) if isinstance(ref, bool) else ref
        if not isinstance(ref, str) or ref not in ("auto", "yes", "no"):
            raise CaseError(f"coupling.rigid_reference: {show(section['rigid_reference'])} must be auto, true or false")
        kw["rigid_reference"] = ref
    return dataclasses.replace(Coupling(), **kw)


_FLOW_FIELDS = {"enabled", "backend", "voxel", "directions", "dtype", "tolerance", "error_tolerance", "max_steps",
                "warm_start", "viscosity", "fit_voxel", "threads", "target", "bounce_back", "relaxation_time"}


def _flow(value: Any) -> Flow:
    """The ``flow:`` section (its fields: :class:`Flow`)."""
    section = _mapping(value, "flow")
    _only(section, "flow", _FLOW_FIELDS)
    kw: dict[str, Any] = {}
    if "backend" in section:
        backend = _choice(section["backend"], "flow.backend", (*FLOW_BACKENDS, "both"))
        kw["backends"] = FLOW_BACKENDS if backend == "both" else (backend,)
    if "voxel" in section:
        kw["voxel"] = _quantity(section["voxel"], "length", "flow.voxel", 5e-6, 0.2e-3, "mm")
    if "directions" in section:
        dirs = section["directions"]
        if (not isinstance(dirs, list) or not dirs or len(set(map(repr, dirs))) != len(dirs)
                or any(not isinstance(d, str) or d not in FLOW_DIRECTIONS for d in dirs)):
            raise CaseError(f"flow.directions: {show(dirs)} must be a list of 'x' and/or 'y' (along the fracture), "
                            "each once")
        kw["directions"] = tuple(dirs)
    if "dtype" in section:
        kw["dtype"] = _choice(section["dtype"], "flow.dtype", ("float32", "float64"))
    if "target" in section:
        kw["target"] = _choice(section["target"], "flow.target", ("auto", "cpu", "gpu"))
    if "bounce_back" in section:
        kw["bounce_back"] = _choice(section["bounce_back"], "flow.bounce_back", ("fused", "links"))
    if "tolerance" in section:
        kw["tolerance"] = _number(section["tolerance"], "flow.tolerance", 1e-9, 1e-2)
    if section.get("relaxation_time") is not None:
        kw["relaxation_time"] = _number(section["relaxation_time"], "flow.relaxation_time", 0.51, 3.0)
    if "error_tolerance" in section:
        value = section["error_tolerance"]
        kw["error_tolerance"] = None if value is None else _number(value, "flow.error_tolerance", 1e-6, 0.05)
    if "max_steps" in section:
        kw["max_steps"] = _integer(section["max_steps"], "flow.max_steps", 100, 10_000_000)
    if "threads" in section:
        kw["threads"] = _integer(section["threads"], "flow.threads", 1, 1024)
    for key in ("enabled", "warm_start", "fit_voxel"):
        if key in section:
            kw[key] = _flag(section[key], f"flow.{key}")
    if "viscosity" in section:
        kw["viscosity"] = _quantity(section["viscosity"], "viscosity", "flow.viscosity", 1e-5, 10.0, "cP")
    return Flow(**kw)


def _with_surface(case: Case, value: Any, folder: str | Path | None) -> Case:
    """The case with its ``surface:`` section, on a plate grid (``dem.plate_cells``) that resolves the short
    cutoff: raised to it when the case left the grid at its default, refused when the case set a coarser one."""
    surface = _surface(value, folder, case.plates)
    if surface.type != "self_affine":
        return dataclasses.replace(case, surface=surface)
    from proppant_wf.physics.surfaces import required_cells

    need = max(required_cells(case.plates.length_x, surface.short_cutoff),
               required_cells(case.plates.length_y, surface.short_cutoff))
    dem = case.dem
    if dem.plate_cells < need:
        if "plate_cells" in (case.source.get("dem") or {}):
            raise CaseError(f"dem.plate_cells: {dem.plate_cells} cannot resolve surface.short_cutoff "
                            f"({surface.short_cutoff * 1e3:g} mm); allowed {need} to 200")
        if need > 200:
            raise CaseError(f"surface.short_cutoff: {surface.short_cutoff * 1e3:g} mm needs {need} plate cells "
                            "per side; allowed up to 200 (a longer short cutoff)")
        dem = dataclasses.replace(dem, plate_cells=need)
    return dataclasses.replace(case, surface=surface, dem=dem)


_SURFACE_FIELDS = {"self_affine": {"type", "rms", "ra", "hurst", "short_cutoff", "long_cutoff", "seed", "faces"},
                   "file": {"type", "file", "top_file", "unit", "spacing", "format", "xy_unit"}, "smooth": {"type"}}


def _surface(value: Any, folder: str | Path | None, plates: Plates) -> Surface:
    """The ``surface:`` section (its fields: :class:`Surface`)."""
    if isinstance(value, str):
        value = {"type": value}
    section = _mapping(value, "surface")
    kind = _choice(section.get("type", "smooth"), "surface.type", SURFACE_TYPES)
    _only(section, "surface", _SURFACE_FIELDS[kind])
    if kind == "smooth":
        return Surface()
    if kind == "file":
        return _surface_file(section, folder, plates)
    if ("rms" in section) == ("ra" in section):
        raise CaseError("surface.rms: give exactly one of surface.rms (RMS height) or surface.ra (the paper's Ra)")
    size = min(plates.length_x, plates.length_y)
    kw: dict[str, Any] = {"type": kind}
    for key in ("rms", "ra"):
        if key in section:
            kw[key] = _quantity(section[key], "length", f"surface.{key}", 0.01e-6, 1e-3, "um")
    if "hurst" in section:
        kw["hurst"] = _number(section["hurst"], "surface.hurst", 0.05, 1.0)
    short = section.get("short_cutoff", f"{Surface.short_cutoff * 1e3:g} mm")
    kw["short_cutoff"] = _quantity(short, "length", "surface.short_cutoff", 10e-6, size, "mm")
    long = section.get("long_cutoff", f"{Surface.long_cutoff * 1e3:g} mm")
    kw["long_cutoff"] = _quantity(long, "length", "surface.long_cutoff", kw["short_cutoff"], 1.0, "mm")
    if "seed" in section:
        kw["seed"] = _integer(section["seed"], "surface.seed", 0, 2**31 - 1)
    if "faces" in section:
        kw["faces"] = _choice(section["faces"], "surface.faces", SURFACE_FACES)
    return Surface(**kw)


def _surface_file(section: dict[str, Any], folder: str | Path | None, plates: Plates) -> Surface:
    """``surface: {type: file, ...}``: the measured faces' files, inside the case's folder, read once here to
    check them: gridded height maps (``format: grid``, the default) or point clouds (``format: points``)."""
    if "file" not in section:
        raise CaseError("surface.file: missing; name the height map (.npy or .csv) or the point cloud "
                        "(format: points) relative to the case's folder")
    kind = _choice(section.get("format", "grid"), "surface.format", SURFACE_FORMATS)
    heights = "of the map's heights" if kind == "grid" else "of the cloud's heights (z)"
    unit = _length_unit(section.get("unit"), "surface.unit", heights)
    kw: dict[str, Any] = {"type": "file", "format": kind, "unit": unit}
    if kind == "grid" and "xy_unit" in section:
        raise CaseError(f"surface.xy_unit: {show(section['xy_unit'])} is for a point cloud's x, y "
                        "(surface.format: points); a gridded map's samples are surface.spacing apart")
    if kind == "points":
        if "spacing" in section:
            raise CaseError(f"surface.spacing: {show(section['spacing'])} is for a gridded map; a point cloud's "
                            "x, y place its points (surface.xy_unit, default surface.unit)")
        kw["xy_unit"] = (kw["unit"] if "xy_unit" not in section else
                         _length_unit(section["xy_unit"], "surface.xy_unit", "of the cloud's x, y"))
    for key in ("file", "top_file"):
        if key not in section:
            continue
        path = _inside_folder(section[key], folder, f"surface.{key}")
        try:
            _check_measured(path, kw, plates)
        except (OSError, ValueError) as exc:
            reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
            limit = 100 if kind == "grid" else 120  # a cloud's reasons quote its line and point
            raise CaseError(f"surface.{key}: {show(section[key])} {loading.one_line(reason, limit)}") from None
        kw[key] = str(path)
    if "spacing" in section:
        kw["spacing"] = _quantity(section["spacing"], "length", "surface.spacing", 0.01e-6,
                                  max(plates.length_x, plates.length_y), "um")
    return Surface(**kw)


def _length_unit(value: Any, field_name: str, what: str) -> float:
    """Metres per ``value``, a length unit's name (``um``), else the one-line refusal naming the allowed ones."""
    lengths = units.UNITS["length"]
    if not isinstance(value, str) or value not in lengths:
        raise CaseError(f"{field_name}: {show(value)} is not a length unit {what}; allowed: {', '.join(lengths)}")
    return lengths[value]


def _check_measured(path: Path, kw: dict[str, Any], plates: Plates) -> None:
    """Read one measured face's file as the chain will (ValueError or OSError: why not). A point cloud is
    gridded too, and its grid's spacing must lie in the range of ``surface.spacing`` (a wrong ``xy_unit``
    shows there: a scan in mm read as m samples 1000 times too far apart)."""
    from proppant_wf.physics import surfaces

    if kw["format"] == "grid":
        if path.suffix.lower() in (".txt", ".xyz"):  # read_height_map refuses them: say what would read them
            raise ValueError("must be a .npy or .csv height map; a .txt or .xyz point cloud needs "
                             "surface.format: points")
        surfaces.read_height_map(path)
        return
    grid = surfaces.load_point_cloud(path, kw["unit"], kw["xy_unit"])
    rows, cols = grid.heights.shape
    lo, hi = 0.01e-6, max(plates.length_x, plates.length_y)
    for axis, step in (("x", grid.period_x / cols), ("y", grid.period_y / rows)):
        if not lo <= step <= hi:
            raise ValueError(f"samples {_bound(step, 'um', 'length')} apart in {axis}; allowed "
                             f"{_bound(lo, 'um', 'length')} to {_bound(hi, 'um', 'length')} (check surface.xy_unit)")


def _inside_folder(value: Any, folder: str | Path | None, field_name: str) -> Path:
    """A file named relative to the case's folder that stays inside it (as a study's ledger does)."""
    if not isinstance(value, str) or not value or Path(value).is_absolute():
        raise CaseError(f"{field_name}: {show(value)} must be a file named relative to the case's folder")
    if folder is None:
        raise CaseError(f"{field_name}: {show(value)} needs the case's folder; load the case from its file")
    root = Path(folder)
    path = root / value
    try:
        inside = path.resolve().is_relative_to(root.resolve())
    except (OSError, ValueError, RuntimeError):  # a NUL in the name, a symlink loop
        inside = False
    if not inside:
        raise CaseError(f"{field_name}: {show(value)} leaves the case's folder; put the file beside the case")
    return path.resolve()


# --- field checks --------------------------------------------------------------------------------------

def _mapping(value: Any, field_name: str) -> dict[str, Any]:
    return loading.mapping(value, field_name)


def _only(section: dict[str, Any], field_name: str, allowed: set[str]) -> None:
    key = loading.unknown_key(section, allowed)
    if key is not None:
        raise CaseError(f"{field_name}.{key}: unknown field; allowed: {loading.allowed_text(allowed, key)}")


def check_range(value_si: float, field: str, lo: float, hi: float, unit: str | None = None,
                dimension: str | None = None, given: Any = None) -> float:
    """``value_si`` if ``lo <= value_si <= hi`` (all SI; NaN never is), else the standard one-line
    :class:`CaseError`: ``<field>: <given> is out of range; allowed <lo> to <hi>``.

    ``unit`` and ``dimension`` (a display unit and its :data:`units.UNITS` dimension, e.g. ``"mm"``,
    ``"length"``) show the bounds in that unit; without them the bounds are plain numbers (integers as
    integers). ``given`` is the value as the file wrote it (``'-3 mm'``), shown with ``repr``; without it,
    ``value_si`` in ``unit``.
    """
    if lo <= value_si <= hi:
        return value_si
    if given is None:
        given = units.format_quantity(value_si, unit, dimension) if unit and dimension else value_si
    raise CaseError(f"{field}: {show(given)} is out of range; allowed {_bound(lo, unit, dimension)} to "
                    f"{_bound(hi, unit, dimension)}")


def _bound(value: float, unit: str | None = None, dimension: str | None = None) -> str:
    if unit and dimension:
        return units.format_quantity(value, unit, dimension)
    return str(value) if isinstance(value, int) else f"{value:g}"


def _quantity(value: Any, dimension: str, field_name: str, lo: float, hi: float, unit: str) -> float:
    try:
        si = units.parse(value, dimension, field_name)
    except units.UnitError as exc:
        raise CaseError(str(exc)) from None
    return check_range(si, field_name, lo, hi, unit, dimension, given=value)


def _number(value: Any, field_name: str, lo: float, hi: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise CaseError(f"{field_name}: {show(value)} is not a number; allowed {_bound(lo)} to {_bound(hi)}")
    return float(check_range(value, field_name, lo, hi))


def _integer(value: Any, field_name: str, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise CaseError(f"{field_name}: {show(value)} is not an integer; allowed integers {lo} to {hi}")
    return int(check_range(value, field_name, lo, hi))


def _flag(value: Any, field_name: str) -> bool:
    if not isinstance(value, bool):
        raise CaseError(f"{field_name}: {show(value)} must be true or false")
    return value


def _choice(value: Any, field_name: str, allowed: tuple[str, ...]) -> str:
    if not isinstance(value, str) or value not in allowed:
        raise CaseError(f"{field_name}: {show(value)} is not known; allowed: {', '.join(allowed)}")
    return value


def _plain(value: Any) -> Any:
    if dataclasses.is_dataclass(value):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value
