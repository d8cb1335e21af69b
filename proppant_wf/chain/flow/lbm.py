"""Lattice-Boltzmann permeability stage (D3Q19 TRT with lbmpy/pystencils).

Physics and conventions (paper "LB Method", Eqs. 6-7):

* D3Q19, two-relaxation-time (TRT) collision with a fixed magic parameter ``Lambda``, so the computed
  permeability does not depend on ``tau`` (the viscosity); incompressible, zero-centred PDFs.
* Flow is driven by a uniform body force ``F`` (Guo forcing) acting on the fluid along x, y (or z when z is
  periodic). A body force on the fluid is equivalent to a mean pressure gradient ``-dp/dx = F``.
* Solid voxels and the plates are no-slip walls with halfway bounce-back. x and y are periodic. With
  ``z_boundary="walls"`` (the default) the plates are the z *ghost layers*: every one of the ``nz`` mask
  layers is part of the domain and the walls sit half a voxel outside the first and last layer, so a channel
  of ``nz`` fluid layers has aperture ``h = nz`` voxels exactly. Plate material inside the mask (deformed,
  embedded plates from :func:`proppant_wf.chain.pore_space.voxelize.solid_mask`) is ordinary solid voxels.
  ``z_boundary="periodic"`` makes z periodic too (validation against periodic sphere arrays).
* Darcy (Eq. 7): ``v = <u>`` averaged over the WHOLE grid (solid voxels count with zero velocity), and
  ``k = mu <u> / F`` in lattice units (``rho = 1``), times ``voxel**2`` for m^2. The permeability therefore
  refers to the full grid height ``nz * voxel``; conductivity is ``k * nz * voxel``.
* One PDF array, lbmpy's in-place AA streaming (even/odd kernels, AA-aware bounce-back and periodic sync).
  Velocity, density, convergence checks and warm-start initialisation only touch the PDFs after an even
  step (the end of every step pair), when each cell holds its own post-collision PDFs (in the slots of the
  opposite directions). With Guo forcing their first moment exceeds the physical velocity by ``F/2``
  (lbmpy's own getter adds another ``F/2``): the velocity used here is ``j - F/2``.

* Gray voxels (sub-voxel fines, optional ``solid_fraction.npy``): lbmpy's partially saturated cells with
  the viscosity and drive corrected so that they solve the Brinkman equation (:mod:`gray`,
  :func:`_build_gray_kernel`); without partial voxels the plain kernels run, bit for bit as before.

File contract of ``python -m proppant_wf.chain.flow.lbm STAGE_DIR``:

* reads ``STAGE_DIR/mask.npy`` (bool ``(nx, ny, nz)``, ``True`` = solid), the optional
  ``STAGE_DIR/solid_fraction.npy`` (:func:`gray.load_fraction`) and ``STAGE_DIR/flow_input.json``
  (``voxel`` m, ``directions``, ``tau``, ``tolerance``, ``check_interval``, ``max_steps``, ``dtype``,
  ``viscosity`` Pa s, optional ``warm_start``; see :func:`read_flow_input`);
* writes ``STAGE_DIR/flow_output.json`` and ``STAGE_DIR/velocity_<dir>.npz`` atomically, logs to
  ``STAGE_DIR/flow_lbm.log``.

Kernels are compiled once per (dtype, target, threads) and cached on disk under ``$XDG_CACHE_HOME``
(defaulted to ``~/.cache/proppant_wf``) by pystencils.
"""

from __future__ import annotations

import os
from pathlib import Path

# pystencils reads its cache directory when it is imported: set the default before any import of it.
os.environ.setdefault("XDG_CACHE_HOME", str(Path.home() / ".cache" / "proppant_wf"))

import dataclasses  # noqa: E402
import logging  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402
from collections.abc import Callable, Mapping, Sequence  # noqa: E402
from dataclasses import asdict, dataclass, field  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

from proppant_wf.chain.flow import gray  # noqa: E402
from proppant_wf.chain.flow.backend import (
    DIRECTIONS,
    OUTPUT_FILE,
    DirectionResult,
    FlowInputError,
    FlowStageError,
    PoreGeometry,
    hydraulic_diameter,
    load_mask,
    parse_directions,
    pore_geometry,
    read_input_json,
    run_subprocess,
    si_value,
    stage_main,
    write_json_atomic,
)
from proppant_wf.workflow.workspace import atomic_save_npz_compressed  # noqa: E402

__all__ = [
    "FlowSettings",
    "PermeabilityResult",
    "FlowStageError",
    "FlowInputError",
    "LBMFlowSolver",
    "permeability",
    "read_flow_input",
    "run_flow_stage",
    "run_stage",
    "cpu_vector_target",
    "cpu_kernel_config",
    "gpu_available",
    "hydraulic_diameter",
    "main",
]

log = logging.getLogger("proppant_wf.flow_lbm")

LOG_FILE = "flow_lbm.log"
_PDFS = "pdfs"
_FRACTION = "fraction"
_SOLID = "solid"


# --------------------------------------------------------------------------------------------- settings


@dataclass
class FlowSettings:
    """Numerical settings of one permeability computation (lattice units unless stated)."""

    tau: float | None = None
    """Relaxation time of the even (viscous) moments; ``nu = (tau - 1/2) / 3``. ``None``: on a pure pore space
    the one that damps its slowest mode fastest (:func:`clean_relaxation_time`, 0.8 to 1.5: the same TRT
    permeability in a third of the steps on a paper-scale plate), and :data:`gray.DEFAULT_TAU` (1.5) where
    the solver has gray cells, whose fractions mean a permeability at that tau (:meth:`for_pore_space`)."""
    magic: float = gray.DEFAULT_MAGIC
    """TRT magic parameter ``Lambda = (tau_e - 1/2)(tau_o - 1/2)``; a fixed Lambda makes k independent of
    tau. With 3/16 (default) plane Poiseuille gives ``k = h^2/12 (1 + 1/(2 h^2))``; 1/8 makes it exact with
    this (Guo) forcing but lowers sphere-array k by ~1.5 % at 20 voxels per diameter."""
    tolerance: float = 1e-5
    """Stop when the relative change of the mean velocity over one check interval is below this, twice."""
    error_tolerance: float | None = None
    """Also stop when the estimated remaining relative error of k (:func:`remaining_error`: the last changes
    extrapolated as a geometric series) is below this, twice; ``None``: the change criterion alone."""
    check_interval: int = 100
    """Steps between convergence checks (rounded up to an even number)."""
    max_steps: int = 200_000
    dtype: str = "float64"
    """``"float64"`` or ``"float32"`` PDFs and arithmetic."""
    z_boundary: str = "walls"
    """``"walls"``: no-slip plates in the z ghost layers; ``"periodic"``: z periodic."""
    force: float | None = None
    """Body force per fluid volume (lattice units); ``None`` picks one giving a pore Reynolds number
    near ``reynolds_target`` (results do not depend on it in the Darcy regime)."""
    reynolds_target: float = 0.01
    bounce_back: str = "fused"
    """``"fused"``: full-way bounce-back in solid voxels, inside the stream-collide kernels (one sweep per
    step; the plates' halfway links only); ``"links"``: lbmpy's halfway bounce-back over an index list of
    every fluid-solid link, a pass of its own (the former path). Both give the same steady state. Gray
    pore spaces always use ``"links"``."""
    pin_steps: int = 20
    """Warm starts only: steps with the velocity held at the initial field, so that pressure and stresses
    settle before the free run (counted in ``steps``)."""
    threads: int | None = None
    """OpenMP threads on CPU; ``None``: ``$OMP_NUM_THREADS`` or the cores this process may use."""
    target: str = "auto"
    """``"cpu"``, ``"gpu"`` (lbmpy CUDA target through cupy) or ``"auto"`` (GPU if usable, else CPU)."""
    viscosity: float = 1.0e-3
    """Dynamic viscosity of the fluid, Pa s (only for the SI velocity scale; k does not depend on it)."""
    density: float = 1000.0
    """Fluid density, kg/m^3 (only for the SI velocity scale)."""

    def __post_init__(self) -> None:
        if self.dtype not in ("float32", "float64"):
            raise ValueError(f"dtype must be 'float32' or 'float64', got {self.dtype!r}")
        if self.z_boundary not in ("walls", "periodic"):
            raise ValueError(f"z_boundary must be 'walls' or 'periodic', got {self.z_boundary!r}")
        if self.bounce_back not in ("fused", "links"):
            raise ValueError(f"bounce_back must be 'fused' or 'links', got {self.bounce_back!r}")
        if self.target not in ("auto", "cpu", "gpu"):
            raise ValueError(f"target must be 'auto', 'cpu' or 'gpu', got {self.target!r}")
        if self.tau is not None and not self.tau > 0.5:
            raise ValueError(f"tau must exceed 0.5, got {self.tau!r}")
        if not self.magic > 0:
            raise ValueError(f"magic parameter must be positive, got {self.magic!r}")
        if self.check_interval < 2 or self.max_steps < 2:
            raise ValueError("check_interval and max_steps must be at least 2")
        if self.tolerance <= 0:
            raise ValueError("tolerance must be positive")
        if self.error_tolerance is not None and not 0 < self.error_tolerance < 1:
            raise ValueError(f"error_tolerance must lie between 0 and 1, got {self.error_tolerance!r}")
        self.check_interval += self.check_interval % 2  # the AA loop runs in even/odd step pairs

    def for_pore_space(self, geometry: PoreGeometry, gray_cells: bool) -> FlowSettings:
        """These settings with the relaxation time the pore space ``geometry`` runs at."""
        if self.tau is not None:
            return self
        tau = gray.DEFAULT_TAU if gray_cells else clean_relaxation_time(geometry)
        return dataclasses.replace(self, tau=tau)

    @property
    def relaxation_time(self) -> float:
        """``tau``; ``ValueError`` while it is left to the pore space: the solver's ``settings`` have it."""
        if self.tau is None:
            raise ValueError("tau is chosen per pore space: use the solver's settings (FlowSettings.for_pore_space)")
        return self.tau

    @property
    def nu(self) -> float:
        """Lattice kinematic viscosity ``(tau - 1/2) / 3``."""
        return (self.relaxation_time - 0.5) / 3.0

    @property
    def omega_even(self) -> float:
        return 1.0 / self.relaxation_time

    @property
    def omega_odd(self) -> float:
        # Lambda = (1/w_e - 1/2)(1/w_o - 1/2)
        return 1.0 / (self.magic / (self.relaxation_time - 0.5) + 0.5)


def clean_relaxation_time(geometry: PoreGeometry) -> float:
    """The relaxation time at which a pure pore space's slowest mode decays fastest without oscillating.

    The slowest mode of a plate-wide pack is its pressure across the plate. Averaged over the pores, the
    lattice's compressible flow obeys a telegraph equation, ``p_tt + (nu phi / k) p_t = c_s^2 lap p``: a mode
    of wavelength L (the plate) is overdamped when ``nu > nu_c = 4 pi c_s k / (phi L)`` and decays at about
    ``c_s^2 q^2 k / (phi nu)`` above it, so the fastest monotone approach is just above critical damping. An
    oscillating approach would also fool the remaining-error estimate (:func:`remaining_error`). With the pore
    permeability ``k / phi`` estimated as a tube's, ``d_h^2 / 32``, ``nu = 1.5 nu_c``, held between 0.1
    (tau 0.8: lower gained little, 1,000 against 1,200 steps at 0.7 on a paper-scale plate) and 1/3 (tau 1.5,
    the former fixed value). Measured on 256 x 256 x 22 voxels (docs/flow.md): 3,700 steps at 1.5, 1,200 at
    0.8, k 5e-7 apart converged; a 64-voxel plate oscillates at 0.8 and approaches monotonically at 1.5.
    """
    c_s = 1.0 / math.sqrt(3.0)
    length = max(geometry.shape[0], geometry.shape[1])
    pore_k = geometry.d_h**2 / 32.0 if math.isfinite(geometry.d_h) else float(length) ** 2
    nu = 1.5 * 4.0 * math.pi * c_s * pore_k / length
    nu = min(max(nu, (gray.CLEAN_TAU - 0.5) / 3.0), (gray.DEFAULT_TAU - 0.5) / 3.0)
    return round(3.0 * nu + 0.5, 3)


@dataclass
class PermeabilityResult(DirectionResult):
    """Permeability along one direction, with the diagnostics of the run."""

    mach: float
    """Largest local velocity over the lattice speed of sound."""
    tau: float
    magic: float
    dtype: str
    target: str
    velocity: np.ndarray | None = field(default=None, repr=False)
    """Converged velocity ``(nx, ny, nz, 3)`` float32, lattice units, zero in solids (for warm starts)."""
    density_deviation: np.ndarray | None = field(default=None, repr=False)
    """Converged ``rho - 1`` ``(nx, ny, nz)`` float32 (the pressure field; for warm starts)."""
    estimated_error: float = float("inf")
    """Estimated remaining relative error of k when the run stopped (:func:`remaining_error`; inf: none yet)."""

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (without the fields)."""
        out = asdict(self)
        out.pop("velocity")
        out.pop("density_deviation")
        out["shape"] = list(self.shape)
        return out


# --------------------------------------------------------------------------------------------- platform


def cpu_vector_target() -> str | None:
    """Name of the widest x86 SIMD pystencils target this CPU supports, from ``/proc/cpuinfo`` flags.

    pystencils' ``CurrentCPU`` is not a vector target, and OpenMP without vectorization is slower on two
    threads than one, so the target is named explicitly. Returns ``None`` when nothing suitable is found.
    """
    flags: set[str] = set()
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as fh:
            for line in fh:
                if line.startswith("flags"):
                    flags.update(line.split(":", 1)[1].split())
                    break
    except OSError:
        pass
    if flags:
        if "avx512f" in flags:
            return "X86_AVX512"
        if "avx2" in flags or "avx" in flags:
            return "X86_AVX"
        if "sse4_1" in flags:
            return "X86_SSE"
        return None
    try:  # not Linux: ask pystencils
        from pystencils import Target

        vec = Target.available_vector_cpu_targets()
        return vec[-1].name if vec else None
    except Exception:  # pragma: no cover - platform dependent
        return None


def gpu_available() -> bool:
    """True when cupy imports and sees at least one CUDA device."""
    try:
        import cupy

        return cupy.cuda.runtime.getDeviceCount() > 0
    except Exception:
        return False


def _default_threads() -> int:
    env = os.environ.get("OMP_NUM_THREADS", "").split(",")[0].strip()
    if env.isdigit() and int(env) > 0:
        return int(env)
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


# --------------------------------------------------------------------------------------------- kernels


def _import_lbmpy() -> None:
    """Import lbmpy and pystencils' boundary module without their side effect on logging: pyximport's
    distutils run resets the *root* logger to WARNING, which would silence the application's INFO logs."""
    root = logging.getLogger()
    level = root.level
    try:
        import lbmpy  # noqa: F401
        import pystencils.boundaries.createindexlist  # noqa: F401
    finally:
        root.setLevel(level)


_KERNEL_CACHE: dict[tuple, Any] = {}


def cpu_kernel_config(dtype: str, threads: int, vector: str | None) -> Any:
    """pystencils CPU configuration of the LB kernels: OpenMP on ``threads`` > 1, SIMD on ``vector``
    (:func:`cpu_vector_target`) with unit stride along x (fzyx layout: x is the unit-stride axis of every
    array the data handling allocates)."""
    from pystencils import CreateKernelConfig, Target

    config = CreateKernelConfig(target=getattr(Target, vector) if vector else Target.GenericCPU,
                                default_dtype=dtype)
    if threads > 1:
        config.cpu.openmp.enable = True
        config.cpu.openmp.num_threads = threads
    if vector:
        config.cpu.vectorize.enable = True
        config.cpu.vectorize.assume_inner_stride_one = True
    return config


def _build_lb_kernel(dtype: str, target_name: str, threads: int, vector: str | None,
                     fused: bool = False) -> tuple[Any, Any]:
    """D3Q19 TRT + Guo stream-collide kernels of lbmpy's in-place AA pattern, ``(even, odd)``, with symbolic
    ``omega_e, omega_o, F_x, F_y, F_z`` on one PDF array.

    AA (Bailey et al. 2009) keeps one array: the even step reads a cell's own 19 PDFs and writes the
    post-collision ``f*_i`` to the cell's slot of the opposite direction ``inv(i)``; the odd step pulls
    ``f_i(x)`` from slot ``inv(i)`` of ``x - c_i`` and pushes ``f*_i`` to slot ``i`` of ``x + c_i``. Each cell
    reads and writes the same 19 locations, so the sweeps are race-free and every written cache line was
    just read (no write-allocate traffic, 2/3 of the two-array kernel's). After an even step the PDFs of
    every cell are its post-collision ones, local, in swapped slots: :meth:`LBMFlowSolver._pdfs` says
    where. The field is generic-sized, so one compiled pair (cached in memory and on disk) serves
    every grid.

    ``fused``: the kernels also take a per-cell field ``solid`` (1 in solid voxels, 0 in fluid), and a
    solid cell's "collision" reverses its PDFs, ``f*_i = f_-i``: full-way bounce-back inside the
    stream-collide sweep (:func:`_fused_bounce_back`), so no separate pass over an index list is needed.
    """
    key = (dtype, target_name, threads, vector, fused)
    if key in _KERNEL_CACHE:
        return _KERNEL_CACHE[key]
    _import_lbmpy()
    import sympy as sp
    from lbmpy import (
        ForceModel,
        LBMConfig,
        LBMOptimisation,
        LBStencil,
        Method,
        Stencil,
        create_lb_collision_rule,
        create_lb_function,
    )
    from lbmpy.advanced_streaming import Timestep
    from pystencils import Field

    omega_e, omega_o = sp.symbols("omega_e omega_o")
    force = sp.symbols("F_x F_y F_z")
    pdfs = Field.create_generic(_PDFS, 3, index_shape=(19,), layout="fzyx", dtype=dtype)
    kernels = []
    for timestep in (Timestep.EVEN, Timestep.ODD):
        lbm_config = LBMConfig(stencil=LBStencil(Stencil.D3Q19), method=Method.TRT,
                               relaxation_rates=[omega_e, omega_o], force_model=ForceModel.GUO, force=force,
                               compressible=False, zero_centered=True, field_name=_PDFS,
                               streaming_pattern="aa", timestep=timestep)
        lbm_opt = LBMOptimisation(symbolic_field=pdfs)
        config = _kernel_config(dtype, target_name, threads, vector)
        if fused:
            rule = create_lb_collision_rule(lbm_config=lbm_config, lbm_optimisation=lbm_opt, config=config)
            solid = Field.create_generic(_SOLID, 3, layout="fzyx", dtype=dtype)
            lbm_config.collision_rule = _fused_bounce_back(rule, solid.center)
        kernels.append(create_lb_function(lbm_config=lbm_config, lbm_optimisation=lbm_opt, config=config))
    _KERNEL_CACHE[key] = (kernels[0], kernels[1])
    return _KERNEL_CACHE[key]


def _fused_bounce_back(rule: Any, solid: Any) -> Any:
    """The collision rule ``rule`` with full-way bounce-back in cells where ``solid`` is 1.

    Each post-collision PDF becomes ``c_i + solid (f_-i - c_i)``, ``c_i`` the fluid collision (kept as a
    subexpression so that the blend is not expanded into it): exactly ``c_i`` in fluid (``solid = 0``) and
    exactly the reversed PDFs in solids. A population that a fluid cell sends into a solid one comes back
    along the same link one step later than with halfway bounce-back; the steady state, and so k, is the
    same, with the wall half-way between the cells as before. Solid cells get no force.
    """
    import sympy as sp
    from pystencils import Assignment

    method = rule.method
    pre, post = method.pre_collision_pdf_symbols, method.post_collision_pdf_symbols
    stencil = method.stencil
    fluid = [Assignment(sp.Symbol(f"fluid_{i}"), a.rhs) for i, a in enumerate(rule.main_assignments)]
    main = []
    for i, a in enumerate(rule.main_assignments):
        assert a.lhs == post[i], "lbmpy collision rule in an unexpected order"
        reverse = pre[stencil.inverse_index(stencil[i])]
        main.append(Assignment(a.lhs, fluid[i].lhs + solid * (reverse - fluid[i].lhs)))
    return rule.copy(main, list(rule.subexpressions) + fluid)


# lbmpy's Guo force model names its own subexpressions F_x, F_y, F_z: with PSM (which rescales the force)
# symbols of that name would be defined by themselves, a cycle; the gray kernels take the drive as these.
_GRAY_FORCE = ("drive_x", "drive_y", "drive_z")


def _kernel_config(dtype: str, target_name: str, threads: int, vector: str | None) -> Any:
    """pystencils configuration of the LB kernels: CUDA on the GPU, else :func:`cpu_kernel_config`."""
    from pystencils import CreateKernelConfig, Target

    if target_name == "gpu":
        return CreateKernelConfig(target=Target.CUDA, default_dtype=dtype)
    return cpu_kernel_config(dtype, threads, vector)


def _build_gray_kernel(dtype: str, target_name: str, threads: int, vector: str | None,
                       streaming: str = "aa") -> tuple[Any, Any]:
    """The kernels of :func:`_build_lb_kernel` with lbmpy's partially saturated cells (PSM) on a second
    field, the fraction ``B`` per cell (0 in clear fluid and in solids; :mod:`gray`): ``(even, odd)`` AA
    kernels, or with ``streaming="pull"`` the two-array pull kernel (source ``pdfs``, destination
    ``pdfs_tmp``) twice, the reference the AA kernels were checked against (tests/test_gray_flow.py).

    ``PSMConfig(fraction_field, object_velocity_field, solid_collision=1)``: Noble & Torczynski's solid
    collision ``B [(f_-i - f_-i^eq(rho, u)) - (f_i - f_i^eq(rho, u_s))]`` is added to the fluid collision,
    whose relaxation rates and body force lbmpy scale by ``1 - B`` (its Guo term keeps the unscaled odd rate).
    Two inputs undo what would make the cell solve another problem than the Brinkman equation
    ``0 = G - grad p + mu lap u - (mu / k_s) u`` that OpenFOAM solves (docs/flow.md, "Gray voxels"):

    * the even rate is ``omega_e / (1 - B)``, so that the stress relaxes at ``omega_e``: the fluid viscosity
      in gray cells too (with lbmpy's ``(1 - B) omega_e`` it grows like ``1/(1 - B)``, and a 4-voxel plug of
      dense fines between two grains carried 2 % of its Darcy flux);
    * the drive is ``F (1 - B/2) / ((1 - B)(1 + B (1 - omega_o)/2))``, so that the collision adds
      ``F (1 - B/2) - B j`` (``j`` the pre-collision momentum): with ``u = (j + j*)/2`` that is
      ``(F - (B / (1 - B/2)) u) / (1 - B/2)``, the full drive against a Darcy drag, ``k_s = nu (1 - B/2)/B``.
      lbmpy's own ``(1 - B)``-scaled force would leave the gray cells part of the pressure gradient that
      drives the flow through them: 15 times the Darcy flux through a slab of k_s = 0.01 voxel^2 in series.

    The object velocity ``u_s`` is zero: its field accesses are replaced by 0 before code generation, so no
    velocity field is allocated or read. The bare PSM symbol ``B`` is replaced by the fraction field (lbmpy
    leaves it unbound in some paths); the field is not named ``B``, which would clash with that symbol.
    """
    key = ("gray", streaming, dtype, target_name, threads, vector)
    if key in _KERNEL_CACHE:
        return _KERNEL_CACHE[key]
    _import_lbmpy()
    import sympy as sp
    from lbmpy import (
        ForceModel,
        LBMConfig,
        LBMOptimisation,
        LBStencil,
        Method,
        Stencil,
        create_lb_collision_rule,
        create_lb_function,
    )
    from lbmpy.advanced_streaming import Timestep
    from lbmpy.partially_saturated_cells import PSMConfig
    from pystencils import Field

    omega_e, omega_o = sp.symbols("omega_e omega_o")
    pdfs = Field.create_generic(_PDFS, 3, index_shape=(19,), layout="fzyx", dtype=dtype)
    fraction = Field.create_generic(_FRACTION, 3, layout="fzyx", dtype=dtype)
    obstacle = Field.create_generic("object_velocity", 3, index_shape=(3,), layout="fzyx", dtype=dtype)
    pull = streaming == "pull"
    kernels = []
    for timestep in (Timestep.BOTH,) if pull else (Timestep.EVEN, Timestep.ODD):
        psm = PSMConfig(fraction_field=fraction, object_velocity_field=obstacle, solid_collision=1)
        b = psm.fraction_field_symbol
        drive = [f * (1 - b / 2) / ((1 - b) * (1 + b * (1 - omega_o) / 2)) for f in sp.symbols(_GRAY_FORCE)]
        lbm_config = LBMConfig(stencil=LBStencil(Stencil.D3Q19), method=Method.TRT,
                               relaxation_rates=[omega_e / (1 - b), omega_o], force_model=ForceModel.GUO,
                               force=drive, compressible=False, zero_centered=True, field_name=_PDFS,
                               streaming_pattern=streaming, timestep=timestep, psm_config=psm)
        lbm_opt = LBMOptimisation(symbolic_field=pdfs, symbolic_temporary_field=(
            pdfs.new_field_with_different_name(_PDFS + "_tmp") if pull else None))
        config = _kernel_config(dtype, target_name, threads, vector)
        rule = create_lb_collision_rule(lbm_config=lbm_config, lbm_optimisation=lbm_opt, config=config)
        subs = {**{obstacle.center(i): 0 for i in range(3)}, b: fraction.center}
        lbm_config.collision_rule = rule.new_with_substitutions(subs)
        kernels.append(create_lb_function(lbm_config=lbm_config, lbm_optimisation=lbm_opt, config=config))
    _KERNEL_CACHE[key] = (kernels[0], kernels[-1])
    return _KERNEL_CACHE[key]


# --------------------------------------------------------------------------------------------- geometry


# --------------------------------------------------------------------------------------------- solver


@dataclass(frozen=True)
class _SteadyRun:
    """How :meth:`LBMFlowSolver.run` reached steady state: steps in all (pinned ones included), the last mean
    velocity and its relative change, whether it converged, and the wall time of the free run."""

    steps: int
    u_mean: float
    relative_change: float
    converged: bool
    t_loop: float
    estimated_error: float = float("inf")


def remaining_error(history: list[float]) -> float:
    """The estimated relative distance of the last mean velocity from its steady value.

    The slowest mode of a converging LB run decays geometrically from check to check, so successive changes
    give its ratio r and the rest of the series is ``d r / (1 - r)`` (Aitken). The larger of the last two
    ratios is taken (a transient just after a warm start decays faster than the slow mode and would promise too
    much); ``inf`` while either ratio is not in (0, 1) (no geometric decay yet: early transients, sound waves).
    """
    if len(history) < 4:
        return float("inf")
    u0, u1, u2, u3 = history[-4:]
    d1, d2, d3 = u1 - u0, u2 - u1, u3 - u2
    if d3 == 0.0:
        return 0.0
    ratios = [b / a if a != 0.0 else float("inf") for a, b in ((d1, d2), (d2, d3))]
    if not all(0.0 < r < 1.0 for r in ratios):
        return float("inf")
    ratio = max(ratios)
    return abs(d3 * ratio / (1.0 - ratio)) / max(abs(u3), 1e-300)


class LBMFlowSolver:
    """One geometry on one lattice; :meth:`run` computes the permeability along a direction.

    Building the solver allocates the PDFs, compiles (or loads) the kernels and sets up the bounce-back
    index lists once, so both directions of a stage share them. ``fraction`` (optional, :mod:`gray`): the
    solid fraction per voxel; ``B = 1`` voxels are solid, partial ones partially saturated cells.
    """

    def __init__(self, mask: np.ndarray, voxel: float, settings: FlowSettings | None = None,
                 fraction: np.ndarray | None = None) -> None:
        t0 = time.perf_counter()
        # gray (partially saturated) cells: B in (0, 1) per cell, 0 elsewhere; B = 1 is a bounce-back solid
        mask, self.fraction = gray.split(mask, fraction)
        settings = settings or FlowSettings()
        geometry = pore_geometry(mask, voxel, settings.z_boundary)
        self.settings = settings = settings.for_pore_space(geometry, self.fraction is not None)
        self.mask, self.voxel, self.shape = geometry.mask, geometry.voxel, geometry.shape
        self.n_cells, self.n_fluid, self.porosity = geometry.n_cells, geometry.n_fluid, geometry.porosity
        self.d_h = geometry.d_h

        use_gpu = settings.target == "gpu" or (settings.target == "auto" and gpu_available())
        if settings.target == "gpu" and not gpu_available():
            raise RuntimeError("target 'gpu' requested but cupy finds no CUDA device")
        self.target_name = "gpu" if use_gpu else "cpu"
        self.threads = 1 if use_gpu else int(settings.threads or _default_threads())
        self.vector = None if use_gpu else cpu_vector_target()

        _import_lbmpy()
        import pystencils as ps

        self._ps_target = ps.Target.CUDA if use_gpu else ps.Target.CPU
        if use_gpu:
            import cupy

            self.xp = cupy
        else:
            self.xp = np
        with warnings.catch_warnings():
            # lbmpy 2.0 passes deprecated pystencils options internally; the warnings are not ours to fix
            warnings.simplefilter("ignore", FutureWarning)
            warnings.simplefilter("ignore", UserWarning)
            warnings.simplefilter("ignore", DeprecationWarning)
            self.fused = self.fraction is None and settings.bounce_back == "fused"
            if self.fraction is None:
                self.kernels = _build_lb_kernel(settings.dtype, self.target_name, self.threads, self.vector,
                                                fused=self.fused)
            else:
                self.kernels = _build_gray_kernel(settings.dtype, self.target_name, self.threads, self.vector)
            self.method = self.kernels[0].method
            periodic_z = settings.z_boundary == "periodic"
            dh = ps.create_data_handling(self.shape, periodicity=(True, True, periodic_z),
                                         default_ghost_layers=1, default_target=self._ps_target)
            align = 64 if self.vector else False
            q = self.method.stencil.Q
            dh.add_array(_PDFS, values_per_cell=q, dtype=settings.dtype, layout="fzyx", alignment=align,
                         cpu=True, gpu=use_gpu)
            self.dh = dh
            if self.fraction is not None:
                self._set_up_fraction(align)
            if self.fused:
                self._set_up_solid(align)
            self._set_up_walls(periodic_z)
        self.stencil = np.array(self.method.stencil, dtype=np.int64)
        # slot of direction i's post-collision PDF in a cell after an even AA step: that of -c_i
        self._slot = [self.method.stencil.inverse_index(tuple(int(v) for v in c)) for c in self.stencil]
        from lbmpy.advanced_streaming import Timestep

        self._syncs = {t: self._periodic_sync(t) for t in (Timestep.EVEN, Timestep.ODD)}
        # the per-cell arrays of the solver are in the PDF slices' memory order, x fastest (see _momentum)
        self._solid_dev = self.xp.asfortranarray(self.xp.asarray(self.mask))
        self._force_names = ("F_x", "F_y", "F_z") if self.fraction is None else _GRAY_FORCE
        self.setup_s = time.perf_counter() - t0
        log.info("LB setup %s on %s: %d threads, vector %s, dtype %s, porosity %.4f, d_h %.2f voxels, %.1f s",
                 self.shape, self.target_name, self.threads, self.vector, settings.dtype, self.porosity,
                 self.d_h, self.setup_s)
        if self.fraction is not None:
            partial = self.fraction[self.fraction > 0]
            log.info("gray cells: %d voxels, B %.4g to %.4g: lbmpy partially saturated cells (solid collision 1) "
                     "in the AA kernels", partial.size, partial.min(), partial.max())

    def _set_up_walls(self, periodic_z: bool) -> None:
        """Halfway bounce-back on every solid voxel and the z plates, with a boundary handler of our own; with
        the fused kernels on the z plates alone (none when z is periodic)."""
        from lbmpy.boundaries import NoSlip
        from lbmpy.boundaries.boundaryhandling import LatticeBoltzmannBoundaryHandling

        self.boundary = None
        if self.fused and periodic_z:
            return

        # A boundary handler of our own with OpenMP on: LatticeBoltzmannStep never threads it. For AA it
        # holds an even and an odd kernel per boundary (which slots the bounce-back reads and writes).
        self.boundary = LatticeBoltzmannBoundaryHandling(
            self.method, self.dh, _PDFS, name="noslip", streaming_pattern="aa", target=self._ps_target,
            openmp=(self.threads if self.threads > 1 else False), default_dtype=self.settings.dtype)
        # Flags for the whole array including ghost layers: solids wrap around periodically in x, y
        # (and z when periodic); with plates the z ghost layers are solid.
        z_pad = "wrap" if periodic_z else "constant"
        # the fused kernels bounce back inside the solid voxels themselves: only the plates are links
        inner = np.zeros_like(self.mask) if self.fused else self.mask
        padded = np.pad(inner, ((1, 1), (1, 1), (0, 0)), mode="wrap")
        padded = np.pad(padded, ((0, 0), (0, 0), (1, 1)), mode=z_pad,
                        **({} if periodic_z else {"constant_values": True}))

        def solid_at(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
            # the one block spans the whole array, ghost layers included: the padded mask as it is
            if np.broadcast_shapes(x.shape, y.shape, z.shape) == padded.shape and \
                    x.flat[0] == y.flat[0] == z.flat[0] == -0.5:
                return padded
            # midpoints of cell i are i + 0.5 (ghost cell -1 at -0.5): padded index = floor(x + 0.5)
            ix = np.floor(x + 0.5).astype(np.intp)
            iy = np.floor(y + 0.5).astype(np.intp)
            iz = np.floor(z + 0.5).astype(np.intp)
            return padded[ix, iy, iz]

        self.boundary.set_boundary(NoSlip(), mask_callback=solid_at)
        self.boundary.prepare()

    def _set_up_solid(self, align: int | bool) -> None:
        """The fused kernels' ``solid`` field: 1 in solid voxels, 0 in fluid (ghost layers periodic in x, y;
        the z ghost layers, never swept, 0)."""
        self.dh.add_array(_SOLID, values_per_cell=1, dtype=self.settings.dtype, layout="fzyx",
                          alignment=align, cpu=True, gpu=self.target_name == "gpu")
        arr = self.dh.cpu_arrays[_SOLID]
        padded = np.pad(self.mask, ((1, 1), (1, 1), (0, 0)), mode="wrap")
        arr[...] = np.pad(padded, ((0, 0), (0, 0), (1, 1))).reshape(arr.shape)
        if self.target_name == "gpu":
            self.dh.to_gpu(_SOLID)

    def _set_up_fraction(self, align: int | bool) -> None:
        """The PSM fraction field B (one value per cell, its ghost layers periodic like the PDFs')."""
        assert self.fraction is not None
        self.dh.add_array(_FRACTION, values_per_cell=1, dtype=self.settings.dtype, layout="fzyx",
                          alignment=align, cpu=True, gpu=self.target_name == "gpu")
        arr = self.dh.cpu_arrays[_FRACTION]
        arr[...] = np.pad(self.fraction, 1, mode="wrap").reshape(arr.shape)
        if self.target_name == "gpu":
            self.dh.to_gpu(_FRACTION)
        self._fraction_dev = self.xp.asfortranarray(self.xp.asarray(self.fraction))

    def _periodic_sync(self, timestep: Any) -> Any:
        """Periodic ghost-layer copy after an AA step of parity ``timestep`` (lbmpy's communication slices).

        After an even step it copies the inner boundary layers' PDFs that the odd step pulls from the
        opposite ghost layer; after an odd step the PDFs the odd step pushed into a ghost layer back into the
        inner cells on the other side. Only the directions that cross each face (5 of 19) or edge (1) are
        copied. Plain slice assignment: numpy on CPU, cupy on GPU.
        """
        import itertools

        from lbmpy.advanced_streaming import get_communication_slices

        periodic = (True, True, self.settings.z_boundary == "periodic")
        comm = [o for o in itertools.product((-1, 0, 1), repeat=3)
                if any(o) and not any(od and not per for od, per in zip(o, periodic, strict=True))]
        slices = get_communication_slices(self.method.stencil, comm_stencil=comm, streaming_pattern="aa",
                                          prev_timestep=timestep, ghost_layers=1)
        copies = [(src, dst) for pairs in slices.values() for src, dst in pairs]
        arrays = self.dh.gpu_arrays if self.target_name == "gpu" else self.dh.cpu_arrays

        def sync() -> None:
            arr = arrays[_PDFS]
            for src, dst in copies:
                arr[dst] = arr[src]

        return sync

    # -- arrays -----------------------------------------------------------------------------------------

    def _pdfs(self) -> Any:
        """The PDF array, with ghost layers. After an even number of AA steps (the only time it is read or
        set here) cell ``x`` holds its own post-collision PDFs, that of direction ``i`` in slot
        ``self._slot[i]`` (the opposite direction's): ``f[..., self._slot[i]]``."""
        arrays = self.dh.gpu_arrays if self.target_name == "gpu" else self.dh.cpu_arrays
        return arrays[_PDFS]

    def _inner(self, arr: Any) -> Any:
        return arr[1:-1, 1:-1, 1:-1, :]

    def _momentum(self, component: int) -> Any:
        """First moment ``sum_i c_i f*_i`` of the post-collision PDFs along one axis in every inner cell
        (float64), after an even number of steps."""
        xp = self.xp
        f = self._inner(self._pdfs())
        # in the PDF slices' own memory order (x fastest): numpy then streams through both, not across
        j = xp.zeros(self.shape, dtype=np.float64, order="F")
        for i, c in enumerate(self.stencil[:, component]):
            if c > 0:
                j += f[..., self._slot[i]]
            elif c < 0:
                j -= f[..., self._slot[i]]
        return j

    def _velocity(self, component: int, force: float) -> Any:
        """The physical velocity along one axis in every inner cell (float64), zero in solids: the mean of
        the momentum before and after the collision, ``(j + j*)/2``. In clear fluid the collision adds the
        force, ``j* = j + F``, so ``u = j* - F/2``. In a gray cell lbmpy's PSM collision adds
        ``a F - B j`` with ``a = 1 - B/2`` (:func:`gray.force_factor`), so ``j = (j* - a F)/(1 - B)``."""
        j = self._momentum(component)
        if self.fraction is None or not force:
            j -= 0.5 * force
        else:
            b = self._fraction_dev
            pre = j - force * gray.force_factor(b)
            pre /= 1.0 - b
            j += pre
            j *= 0.5
        j[self._solid_dev] = 0.0
        return j

    def _gray_stored_momentum(self, u: Any, force: float) -> Any:
        """The post-collision momentum ``j*`` that a steady state of velocity ``u`` (one axis, zero in solids)
        leaves in the cells of a gray run: ``u = (j + j*)/2`` with ``j* = (1 - B) j + a F``
        (:meth:`_velocity`) gives ``j* = (2 (1 - B) u + a F)/(2 - B)`` (``u + F/2`` where B = 0)."""
        b = self._fraction_dev
        j = 2.0 * (1.0 - b) * u
        if force:
            j += force * gray.force_factor(b)
        j /= 2.0 - b
        j[self._solid_dev] = 0.0
        return j

    def _mean_velocity(self, component: int, force: float) -> float:
        """Whole-grid mean of the physical velocity (:meth:`_velocity`; 0 in solid)."""
        return float(self._velocity(component, force).sum()) / self.n_cells

    def velocity_field(self, force: Sequence[float]) -> np.ndarray:
        """Physical velocity ``(nx, ny, nz, 3)`` float32 in lattice units, zero in solids."""
        out = np.zeros(self.shape + (3,), dtype=np.float32)
        for d in range(3):
            j = self._velocity(d, force[d])
            out[..., d] = j.get() if hasattr(j, "get") else j
        return out

    def density_deviation(self) -> np.ndarray:
        """``rho - 1`` (lattice pressure ``c_s^2 (rho - 1)``) ``(nx, ny, nz)`` float32, zero in solids."""
        f = self._inner(self._pdfs())
        drho = self.xp.zeros(self.shape, dtype=np.float64, order="F")
        for i in range(f.shape[-1]):
            drho += f[..., i]
        drho[self._solid_dev] = 0.0
        out = drho.get() if hasattr(drho, "get") else drho
        return out.astype(np.float32)

    def set_equilibrium(self, velocity: np.ndarray | None, force: Sequence[float] = (0.0, 0.0, 0.0),
                        density_deviation: np.ndarray | None = None, nonequilibrium: bool = True) -> None:
        """Initialise the PDFs from a velocity field (lattice units), or at rest when it is ``None``.

        The PDFs are set to lbmpy's equilibrium at ``(1 + density_deviation, u)``; the pressure field of a
        previous solution (``density_deviation``, default 0) avoids the slow pressure transient a uniform
        density starts. With ``nonequilibrium`` the viscous-stress part of the PDFs is added from the strain
        rate (Chapman-Enskog, ``f_neq = -3 tau w_i Q_i : grad u``, one-sided towards walls that sit half a
        voxel away). The stored PDFs are post-collision, whose momentum is ``u + F/2``, in the layout after an
        even AA step (see :meth:`_pdfs`). Solid cells get zero.
        """
        xp = self.xp
        arr = self._pdfs()
        arr[...] = 0.0  # zero-centred storage: 0 is the rest state
        if velocity is None:
            return
        u = xp.array(velocity, dtype=np.float64, order="F")  # a copy, each component x-fastest
        if u.shape != self.shape + (3,):
            raise ValueError(f"initial velocity has shape {u.shape}, expected {self.shape + (3,)}")
        u[self._solid_dev] = 0.0
        fl = ~self._solid_dev
        drho: Any = 0.0
        if density_deviation is not None:
            drho = xp.array(density_deviation, dtype=np.float64, order="F")
            if drho.shape != self.shape:
                raise ValueError(f"initial density has shape {drho.shape}, expected {self.shape}")
            drho[self._solid_dev] = 0.0
        f = self._inner(arr)
        if self.fraction is None:
            j = [u[..., d] + 0.5 * force[d] * fl if force[d] else u[..., d] for d in range(3)]
        else:
            j = [self._gray_stored_momentum(u[..., d], force[d]) for d in range(3)]
        for i, term in enumerate(self._equilibrium_terms()):
            f[..., self._slot[i]] = term(drho, *j)
        del j
        if nonequilibrium:
            self._add_nonequilibrium(f, u)
        if self.fused:
            self._fill_solid_links(f)

    def _fill_solid_links(self, f: Any) -> None:
        """Give each solid cell of the fused kernels, along every link from a fluid neighbour, the PDF that the
        neighbour sends in: what its full-way bounce-back returns next. Without it a warm start's walls
        return nothing for one step, a jolt at every wall that cost 60 % more steps to settle."""
        xp = self.xp
        solid = self._solid_dev
        fluid = ~solid
        for j, c in enumerate(self.stencil):
            if not c.any():
                continue
            # the neighbour x + c_j sends f*_{-j} towards x: in its cell, slot j (that of -(-j))
            sent = f[..., j] * fluid
            for axis in range(3):
                if c[axis]:
                    sent = self._shift(sent, axis, int(c[axis]), 0.0)
            f[..., self._slot[j]] += xp.where(solid, sent, 0.0)

    def _shift(self, a: Any, axis: int, step: int, fill: Any) -> Any:
        """``a`` at the neighbour ``+step`` along ``axis``: periodic, or ``fill`` beyond the z plates."""
        xp = self.xp
        if axis < 2 or self.settings.z_boundary == "periodic":
            return xp.roll(a, -step, axis=axis)
        out = xp.empty_like(a)
        if step > 0:
            out[:, :, :-1] = a[:, :, 1:]
            out[:, :, -1] = fill
        else:
            out[:, :, 1:] = a[:, :, :-1]
            out[:, :, 0] = fill
        return out

    def _add_nonequilibrium(self, f: Any, u: Any) -> None:
        """Add the post-collision viscous non-equilibrium ``(1 - omega_e) f_neq`` of the velocity ``u``."""
        xp = self.xp
        s = self.settings
        fluid = ~self._solid_dev
        weights = [float(w) for w in self.method.weights]
        coeff = -3.0 * s.tau * (1.0 - s.omega_even)
        for alpha in range(3):
            fp = self._shift(fluid, alpha, 1, False)
            fm = self._shift(fluid, alpha, -1, False)
            for beta in range(3):
                ub = u[..., beta]
                # one-sided differences towards a wall half a voxel away (u = 0 there)
                d_plus = xp.where(fp, self._shift(ub, alpha, 1, 0.0) - ub, -2.0 * ub)
                d_minus = xp.where(fm, ub - self._shift(ub, alpha, -1, 0.0), 2.0 * ub)
                grad = 0.5 * (d_plus + d_minus)
                grad[self._solid_dev] = 0.0
                del d_plus, d_minus
                for i, c in enumerate(self.stencil):
                    q = c[alpha] * c[beta] - (1.0 / 3.0 if alpha == beta else 0.0)
                    if q:
                        f[..., self._slot[i]] += (coeff * weights[i] * q) * grad

    def _pin_velocity(self, calls: list[tuple[str, Any, dict]], target: Any, pairs: int) -> None:
        """Mei et al. (2006)-style consistent initialisation: step while resetting the momentum of fluid
        cells to ``target`` after each step pair, so pressure and stresses adapt to the given velocity
        without the slow mean-flow mode being excited. ``target`` is the post-collision momentum."""
        xp = self.xp
        weights = [3.0 * float(w) for w in self.method.weights]
        # every array in the PDF slices' memory order (x fastest; see _momentum), the fluid as a factor
        fluid = xp.asfortranarray((~self._solid_dev).astype(np.float64))
        goal = [xp.asfortranarray(target[..., d]) for d in range(3)]
        for _ in range(pairs):
            self._advance(calls, 2)
            f = self._inner(self._pdfs())
            dj = [goal[d] - self._momentum(d) for d in range(3)]
            for d in range(3):
                dj[d] *= fluid
            # f_i += 3 w_i c_i . dj changes the first moment by dj and leaves density and stresses alone
            for i, c in enumerate(self.stencil):
                slot = f[..., self._slot[i]]
                for d in np.flatnonzero(c):
                    slot += (weights[i] * float(c[d])) * dj[d]

    def _equilibrium_terms(self) -> list[Any]:
        """lbmpy's own (zero-centred, incompressible) equilibrium per direction as numpy callables
        ``f_i(delta_rho, u_x, u_y, u_z)``: its D3Q19 moment-based equilibrium is not the textbook one."""
        import sympy as sp

        rho = self.method.zeroth_order_equilibrium_moment_symbol
        u = self.method.first_order_equilibrium_moment_symbols
        terms = self.method.get_equilibrium_terms()
        return [sp.lambdify((rho, *u), terms[i], modules="numpy") for i in range(len(terms))]

    # -- time stepping ----------------------------------------------------------------------------------

    def _build_calls(self, params: dict[str, float]) -> list[tuple[str, Any, dict]]:
        """The calls of one AA step pair with bound arrays, as ``(part, function, kwargs)``, part one of
        ``"sync"``, ``"bounce-back"``, ``"stream-collide"``.

        A pair starts and ends in the layout after an even step (local post-collision PDFs, see
        :meth:`_pdfs`): periodic sync and bounce-back for the odd step's reads, the odd step, sync and
        bounce-back for the even step's reads, the even step.
        """
        from lbmpy.advanced_streaming import Timestep
        from pystencils.boundaries import BoundaryHandling

        class _Collect:
            def __init__(self) -> None:
                self.calls: list[tuple[str, Any, dict]] = []

            def add_call(self, func: Any, kwargs: dict) -> None:
                self.calls.append(("bounce-back", func, kwargs))

        col = _Collect()
        for prev, kernel in ((Timestep.EVEN, self.kernels[1]), (Timestep.ODD, self.kernels[0])):
            col.calls.append(("sync", self._syncs[prev], {}))
            if self.boundary is not None:
                # lbmpy's in-place boundary handling refuses fixed call lists; its __call__ picks the kernel
                # of the previous step's parity through prev_timestep, which is set the same way here
                self.boundary._prev_timestep = prev
                try:
                    BoundaryHandling.add_fixed_steps(self.boundary, col)
                finally:
                    self.boundary._prev_timestep = None
            col.calls.append(("stream-collide", kernel, self.dh.get_kernel_kwargs(kernel, **params)[0]))
        return col.calls

    def _advance(self, calls: list[tuple[str, Any, dict]], steps: int) -> None:
        for _ in range(steps // 2):
            for _part, func, kwargs in calls:
                func(**kwargs)

    def _sync_device(self) -> None:
        if self.target_name == "gpu":
            import cupy

            cupy.cuda.runtime.deviceSynchronize()

    def auto_force(self) -> float:
        """Body force giving a pore Reynolds number near ``reynolds_target`` for a Poiseuille-like pore of
        hydraulic diameter ``d_h``: ``U ~ F d_h^2 / (32 nu)`` (tube), ``Re = U d_h / nu``."""
        s = self.settings
        d_h = min(self.d_h, 2.0 * max(self.shape))  # an empty periodic box has d_h = inf
        return s.reynolds_target * 32.0 * s.nu**2 / d_h**3

    def run(self, direction: str = "x", initial_velocity: np.ndarray | None = None,
            keep_velocity: bool = True, initial_density: np.ndarray | None = None) -> PermeabilityResult:
        """Time-step to steady state under a body force along ``direction`` and return the permeability.

        Args:
            direction: ``"x"``, ``"y"`` (or ``"z"`` with periodic z).
            initial_velocity: warm start, ``(nx, ny, nz, 3)`` lattice velocity obtained under the same force,
                tau and magic parameter (see :func:`load_warm_start`, which rescales it).
            keep_velocity: attach the converged velocity (and density) fields to the result.
            initial_density: optional warm-start ``rho - 1`` ``(nx, ny, nz)`` under the same force.
        """
        axis, force, fvec = self._body_force(direction)
        s = self.settings
        params = {"omega_e": s.omega_even, "omega_o": s.omega_odd,
                  **dict(zip(self._force_names, fvec, strict=True))}
        self.set_equilibrium(initial_velocity, fvec, initial_density)
        calls = self._build_calls(params)
        pin_steps, t_pin = self._warm_start_pin(calls, initial_velocity, axis, force)
        run = self._steady_state(calls, direction, axis, force, pin_steps, warm=initial_velocity is not None)
        run, velocity = self._two_pair_field(calls, axis, force, fvec, run)
        result = self._result(direction, force, fvec, run, t_pin, pin_steps, initial_velocity is not None,
                              keep_velocity, velocity)
        level = logging.INFO if run.converged else logging.WARNING
        log.log(level, "%s: k = %.6e m^2 (%.6g voxel^2), porosity %.4f, Re %.2e, %d steps, converged %s, "
                "%.1f s, %.1f MLUPS", direction, result.permeability_m2, result.permeability_voxel2, self.porosity,
                result.reynolds, run.steps, run.converged, run.t_loop, result.mlups)
        if result.reynolds > 0.1:
            log.warning("pore Reynolds number %.3g is not << 1: lower the force", result.reynolds)
        return result

    def _body_force(self, direction: str) -> tuple[int, float, list[float]]:
        """The flow axis, the body force (lattice units; ``settings.force`` or :meth:`auto_force`) and its
        vector."""
        s = self.settings
        if direction not in DIRECTIONS:
            raise ValueError(f"direction must be one of x, y, z, got {direction!r}")
        axis = DIRECTIONS[direction]
        if axis == 2 and s.z_boundary == "walls":
            raise ValueError("no flow along z between no-slip plates: use z_boundary='periodic'")
        force = float(s.force) if s.force is not None else self.auto_force()
        fvec = [0.0, 0.0, 0.0]
        fvec[axis] = force
        return axis, force, fvec

    def _warm_start_pin(self, calls: list[tuple[str, Any, dict]], initial_velocity: np.ndarray | None, axis: int,
                        force: float) -> tuple[int, float]:
        """With a warm start, the pinned steps of :meth:`_pin_velocity` (``settings.pin_steps``); returns the
        steps taken and their wall time."""
        s = self.settings
        steps = 0
        t_pin = time.perf_counter()
        if initial_velocity is not None and s.pin_steps > 0:
            target = self.xp.asarray(initial_velocity, dtype=np.float64).copy()
            target[self._solid_dev] = 0.0
            if self.fraction is None:
                target[..., axis] += 0.5 * force * (~self._solid_dev)
            else:
                for d in range(3):
                    target[..., d] = self._gray_stored_momentum(target[..., d], force if d == axis else 0.0)
            pairs = (s.pin_steps + 1) // 2
            self._pin_velocity(calls, target, pairs)
            steps = 2 * pairs
            del target
        self._sync_device()
        return steps, time.perf_counter() - t_pin

    def _steady_state(self, calls: list[tuple[str, Any, dict]], direction: str, axis: int, force: float,
                      steps: int, warm: bool) -> _SteadyRun:
        """Step in blocks of ``check_interval`` until the mean velocity changes by less than ``tolerance``
        (relative) over two blocks in a row, or its estimated remaining error is below ``error_tolerance`` twice,
        or ``max_steps``."""
        s = self.settings
        pin_steps = steps
        below, below_estimate, prev = 0, 0, None
        rel = estimate = float("inf")
        converged = False
        u_mean = 0.0
        t_loop = 0.0
        history: list[float] = []
        if warm:
            prev = self._mean_velocity(axis, force)
            history.append(prev)
        while steps < s.max_steps:
            n = min(s.check_interval, s.max_steps - steps)
            n += n % 2
            t0 = time.perf_counter()
            u_mean = self._advance_and_measure(calls, n, axis, force)
            t_loop += time.perf_counter() - t0
            steps += n
            if not math.isfinite(u_mean):
                raise FloatingPointError(f"LB run along {direction} diverged at step {steps} "
                                         f"(tau {s.tau}, force {force:.3e})")
            if prev is not None:
                rel = abs(u_mean - prev) / max(abs(u_mean), 1e-300)
                below = below + 1 if rel < s.tolerance else 0
            prev = u_mean
            history = [*history[-3:], u_mean]
            estimate = remaining_error(history)
            if s.error_tolerance is not None:
                below_estimate = below_estimate + 1 if estimate < s.error_tolerance else 0
            # the line the parent shows as live progress (backend.ProgressWatch): step, k, convergence
            log.info("%s step %7d  <u> %.8e  k %.5e m2  rel. change %.3e (tolerance %.1e)  est. error %.1e  "
                     "%.1f MLUPS", direction, steps, u_mean, s.nu * u_mean / force * self.voxel**2, rel, s.tolerance,
                     estimate, self.n_cells * (steps - pin_steps) / max(t_loop, 1e-12) / 1e6)
            if below >= 2 or below_estimate >= 2:
                converged = True
                break
        return _SteadyRun(steps, u_mean, rel, converged, t_loop, estimate)

    def _advance_and_measure(self, calls: list[tuple[str, Any, dict]], steps: int, axis: int, force: float
                             ) -> float:
        """Advance ``steps`` (even) and return the mean velocity; with the fused kernels, the mean over the last
        two step pairs. Momentum trapped in a pore with no way through (a crevice closed off by grains)
        never decays; full-way bounce-back returns it after two steps, not one, so it flips every step pair
        (halfway: every step, which the pair-by-pair reading never sees). The two-pair mean cancels it: a
        ±1e-5 swing of <u> on a random sphere pack."""
        if not self.fused or steps < 4:
            self._advance(calls, steps)
            self._sync_device()
            return self._mean_velocity(axis, force)
        self._advance(calls, steps - 2)
        self._sync_device()
        before = self._mean_velocity(axis, force)
        self._advance(calls, 2)
        self._sync_device()
        return 0.5 * (before + self._mean_velocity(axis, force))

    def _two_pair_field(self, calls: list[tuple[str, Any, dict]], axis: int, force: float, fvec: list[float],
                        run: _SteadyRun) -> tuple[_SteadyRun, np.ndarray]:
        """The converged velocity field; with the fused kernels the mean over this step pair and the next, and
        ``<u>`` over the same two, so that the field written and the k reported agree (the flip-flop of
        :meth:`_advance_and_measure` moved one pair's field mean 8.5e-5 off on a small pack)."""
        velocity = self.velocity_field(fvec)
        if not self.fused:
            return run, velocity
        before = self._mean_velocity(axis, force)
        t0 = time.perf_counter()
        self._advance(calls, 2)
        self._sync_device()
        t_loop = run.t_loop + time.perf_counter() - t0
        velocity += self.velocity_field(fvec)
        velocity *= 0.5
        u_mean = 0.5 * (before + self._mean_velocity(axis, force))
        return dataclasses.replace(run, steps=run.steps + 2, u_mean=u_mean, t_loop=t_loop), velocity

    def _result(self, direction: str, force: float, fvec: list[float], run: _SteadyRun, t_pin: float,
                pin_steps: int, warm: bool, keep_velocity: bool, vel: np.ndarray) -> PermeabilityResult:
        """Darcy's law on the converged mean velocity, with the run's diagnostics and (optionally) its fields
        (``vel``: the converged velocity field, :meth:`_two_pair_field`)."""
        s = self.settings
        u_mean, steps, t_loop = run.u_mean, run.steps, run.t_loop
        k_lu = s.nu * u_mean / force  # Darcy with rho = 1: mu = nu
        umax = float(np.sqrt(np.einsum("...i,...i->...", vel, vel).max()))
        u_pore = u_mean / self.porosity
        d_h = self.d_h if math.isfinite(self.d_h) else float(min(self.shape))
        dt = s.nu * self.voxel**2 / (s.viscosity / s.density)  # lattice time step in s
        return PermeabilityResult(
            direction=direction,
            permeability_m2=k_lu * self.voxel**2,
            permeability_voxel2=k_lu,
            porosity=self.porosity,
            reynolds=abs(u_pore) * d_h / s.nu,
            reynolds_k=abs(u_mean) * math.sqrt(max(k_lu, 0.0)) / s.nu,
            mach=umax * math.sqrt(3.0),
            steps=steps,
            converged=run.converged,
            relative_change=run.relative_change,
            wall_s=t_loop + t_pin,
            setup_s=self.setup_s,
            mlups=self.n_cells * (steps - pin_steps) / max(t_loop, 1e-12) / 1e6,
            force_lattice=force,
            mean_velocity_lattice=u_mean,
            hydraulic_diameter_voxel=d_h,
            tau=s.tau,
            magic=s.magic,
            dtype=s.dtype,
            target=self.target_name,
            threads=self.threads,
            voxel_m=self.voxel,
            shape=self.shape,
            z_boundary=s.z_boundary,
            warm_start=warm,
            pressure_gradient_pa_per_m=force * s.density * self.voxel / dt**2,
            mean_velocity_m_per_s=u_mean * self.voxel / dt,
            velocity=vel if keep_velocity else None,
            density_deviation=self.density_deviation() if keep_velocity else None,
            estimated_error=run.estimated_error,
        )


def permeability(mask: np.ndarray, voxel: float, direction: str = "x", *,
                 initial_velocity: np.ndarray | None = None, initial_density: np.ndarray | None = None,
                 keep_velocity: bool = True, settings: FlowSettings | None = None,
                 fraction: np.ndarray | None = None, **options: Any) -> PermeabilityResult:
    """Permeability (m^2) of a voxel mask along one direction, computed in-process.

    Args:
        mask: ``bool`` ``(nx, ny, nz)``, ``True`` = solid.
        voxel: voxel edge, m.
        direction: ``"x"`` or ``"y"`` (``"z"`` only with ``z_boundary="periodic"``).
        initial_velocity: optional warm-start velocity (lattice units, same force/tau), zero in solids.
        initial_density: optional warm-start ``rho - 1`` that goes with ``initial_velocity``.
        keep_velocity: keep the converged velocity on the result (for a later warm start).
        settings: a :class:`FlowSettings`; or give its fields as keyword ``options`` (``tau=1.5``, ...).
        fraction: optional gray fractions ``B`` ``(nx, ny, nz)`` in [0, 1] (:mod:`gray`): partial voxels are
            partially saturated cells, ``B = 1`` voxels are solid.
    """
    if settings is None:
        settings = FlowSettings(**options)
    elif options:
        raise TypeError("give either settings or keyword options, not both")
    solver = LBMFlowSolver(mask, voxel, settings, fraction=fraction)
    return solver.run(direction, initial_velocity=initial_velocity, keep_velocity=keep_velocity,
                      initial_density=initial_density)


# --------------------------------------------------------------------------------------------- warm start


def save_velocity(path: Path, result: PermeabilityResult, mask: np.ndarray) -> None:
    """Write the converged velocity of ``result`` to ``path`` (npz) atomically, for warm starts."""
    if result.velocity is None:
        raise ValueError("the result carries no velocity field")
    drho = result.density_deviation
    extra = {} if drho is None else {"density_deviation": drho}
    atomic_save_npz_compressed(Path(path), velocity=result.velocity, solid=np.asarray(mask, dtype=bool), **extra,
                               force_lattice=result.force_lattice, tau=result.tau, magic=result.magic,
                               voxel=result.voxel_m, direction=result.direction,
                               permeability_voxel2=result.permeability_voxel2)


def load_warm_start(path: str | Path, mask: np.ndarray, settings: FlowSettings,
                    force: float, voxel: float | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """Read a saved velocity (and density) and adapt them to a (possibly different) mask, force and voxel.

    Stokes flow is linear: the velocity is scaled by ``(F / nu)_new / (F / nu)_old`` and the density
    deviation (pressure) by ``F_new / F_old``. On a voxel of another size (``voxel``, m; the permeability
    stage fits it to each pressure's faces) the same pore space has the lattice permeability ``k / voxel^2``
    and lattice lengths ``L / voxel``: the velocity scales by ``(voxel_old / voxel)^2`` and the pressure by
    ``voxel_old / voxel``. A grid of a different shape (the plates moved) is resampled linearly; values in
    voxels that are solid now are zeroed.

    Returns:
        ``(velocity (nx, ny, nz, 3), density_deviation (nx, ny, nz) or None)``, lattice units.
    """
    with np.load(path, allow_pickle=False) as data:
        vel = np.asarray(data["velocity"], dtype=np.float64)
        drho = None
        if "density_deviation" in data:
            drho = np.asarray(data["density_deviation"], dtype=np.float64)
        f_old = float(data["force_lattice"])
        tau_old = float(data["tau"])
        voxel_old = float(data["voxel"]) if "voxel" in data else None
    nu_old = (tau_old - 0.5) / 3.0
    grid = voxel_old / voxel if voxel and voxel_old else 1.0
    vel *= grid**2 * (force / settings.nu) / (f_old / nu_old) if f_old else 0.0
    if drho is not None:
        drho *= grid * force / f_old if f_old else 0.0
    shape = tuple(mask.shape)
    solid = np.asarray(mask, dtype=bool)
    vel = np.stack([_resample(vel[..., d], shape) for d in range(3)], axis=-1)
    vel[solid] = 0.0
    if drho is not None:
        drho = _resample(drho, shape)
        drho[solid] = 0.0
    return vel, drho


def _resample(field3: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """Linear resampling of a cell-centred 3-D field onto a grid of another shape (identity if equal)."""
    if field3.shape == shape:
        return field3
    from scipy.ndimage import zoom

    factors = [n / o for n, o in zip(shape, field3.shape, strict=True)]
    out = zoom(field3, factors, order=1, mode="nearest", grid_mode=True)
    if out.shape != shape:  # zoom rounds the output shape; crop or zero-pad the last cells
        fixed = np.zeros(shape)
        n = [min(a, b) for a, b in zip(shape, out.shape, strict=True)]
        fixed[: n[0], : n[1], : n[2]] = out[: n[0], : n[1], : n[2]]
        out = fixed
    return out


# --------------------------------------------------------------------------------------------- stage


def read_flow_input(stage_dir: str | Path) -> dict[str, Any]:
    """Read ``flow_input.json`` and return it normalised (SI floats, defaults filled in).

    Keys: ``voxel`` (m; a number, or a string with a unit such as ``"0.02 mm"``), ``directions``
    (default ``["x", "y"]``), ``tau`` (1.5), ``magic`` (3/16), ``tolerance`` (1e-5), ``error_tolerance`` (none:
    :attr:`FlowSettings.error_tolerance`), ``check_interval`` (100),
    ``max_steps`` (200000), ``dtype`` (``"float64"``), ``viscosity`` (Pa s, default 1e-3), ``density``
    (kg/m^3), ``z_boundary`` (``"walls"``), ``force`` (lattice, default automatic), ``reynolds_target``
    (0.01), ``pin_steps`` (20), ``threads``, ``target`` (``"auto"``), ``bounce_back`` (``"fused"``), and
    ``warm_start``: a previous stage
    directory (its ``velocity_<dir>.npz`` are used), an npz path with a ``{direction}`` placeholder, or a
    mapping ``{direction: npz path}``. Relative paths are relative to ``stage_dir``.
    """
    stage_dir = Path(stage_dir)
    raw, path = read_input_json(stage_dir)
    try:
        return _parse_flow_input(raw, stage_dir, path)
    except FlowInputError:
        raise
    except (ValueError, TypeError) as exc:
        raise FlowInputError(f"{path}: {exc}") from None


def _parse_flow_input(raw: dict[str, Any], stage_dir: Path, path: Path) -> dict[str, Any]:
    """The body of :func:`read_flow_input`; ``ValueError`` / ``TypeError`` become :class:`FlowInputError`."""
    def si(key: str, dimension: str, default: float | None = None) -> float | None:
        return si_value(raw, key, dimension, default)

    directions = parse_directions(raw, path)
    known = {"voxel", "directions", "tau", "magic", "tolerance", "error_tolerance", "check_interval", "max_steps",
             "dtype", "viscosity", "density", "z_boundary", "force", "threads", "target", "warm_start",
             "reynolds_target", "pin_steps", "bounce_back"}
    unknown = sorted(set(raw) - known)
    if unknown:
        log.warning("%s: ignoring unknown keys %s", path, unknown)
    settings = FlowSettings(
        tau=None if raw.get("tau") is None else float(raw["tau"]),
        magic=float(raw.get("magic", 3.0 / 16.0)),
        tolerance=float(raw.get("tolerance", 1e-5)),
        error_tolerance=None if raw.get("error_tolerance") is None else float(raw["error_tolerance"]),
        check_interval=int(raw.get("check_interval", 100)),
        max_steps=int(raw.get("max_steps", 200_000)),
        dtype=str(raw.get("dtype", "float64")),
        z_boundary=str(raw.get("z_boundary", "walls")),
        force=None if raw.get("force") is None else float(raw["force"]),
        reynolds_target=float(raw.get("reynolds_target", 0.01)),
        pin_steps=int(raw.get("pin_steps", 20)),
        threads=None if raw.get("threads") is None else int(raw["threads"]),
        target=str(raw.get("target", "auto")),
        bounce_back=str(raw.get("bounce_back", "fused")),
        viscosity=si("viscosity", "viscosity", 1e-3),
        density=si("density", "density", 1000.0),
    )
    warm = raw.get("warm_start")
    warm_paths: dict[str, Path] = {}
    if warm:
        for d in directions:
            if isinstance(warm, Mapping):
                if d not in warm:
                    continue
                p = Path(warm[d])
            elif "{direction}" in str(warm):
                p = Path(str(warm).format(direction=d))
            elif Path(str(warm)).suffix == ".npz":
                p = Path(str(warm))
            else:
                p = Path(str(warm)) / f"velocity_{d}.npz"
            warm_paths[d] = p if p.is_absolute() else stage_dir / p
    if "z" in directions and settings.z_boundary == "walls":
        raise FlowInputError(f"{path}: no flow along z between no-slip plates; use z_boundary 'periodic'")
    voxel = si("voxel", "length")
    if voxel is None or not voxel > 0:
        raise FlowInputError(f"{path}: voxel must be a positive length, got {raw.get('voxel')!r}")
    return {"voxel": voxel, "directions": list(directions), "settings": settings, "warm_start": warm_paths}


def run_stage(stage_dir: str | Path) -> dict[str, Any]:
    """Run the flow stage in this process: read the inputs of ``stage_dir``, write its outputs."""
    stage_dir = Path(stage_dir)
    (stage_dir / OUTPUT_FILE).unlink(missing_ok=True)  # a failed rerun must not leave a stale result
    cfg = read_flow_input(stage_dir)
    mask = load_mask(stage_dir)
    fraction = gray.load_fraction(stage_dir, mask)
    settings: FlowSettings = cfg["settings"]
    voxel = float(cfg["voxel"])
    t0 = time.perf_counter()
    solver = LBMFlowSolver(mask, voxel, settings, fraction=fraction)
    results: dict[str, PermeabilityResult] = {}
    files: dict[str, str] = {}
    for d in cfg["directions"]:
        init, init_rho = None, None
        wpath = cfg["warm_start"].get(d)
        if wpath is not None:
            if wpath.exists():
                force = settings.force if settings.force is not None else solver.auto_force()
                init, init_rho = load_warm_start(wpath, mask, solver.settings, force, voxel)
                log.info("%s: warm start from %s", d, wpath)
            else:  # a silent cold start costs 60-70 % more steps and changes k within its tolerance
                raise FlowInputError(f"{d}: warm-start field {wpath} not found")
        res = solver.run(d, initial_velocity=init, initial_density=init_rho)
        results[d] = res
        vpath = stage_dir / f"velocity_{d}.npz"
        save_velocity(vpath, res, mask)
        files[d] = vpath.name
        res.velocity = res.density_deviation = None
    import lbmpy

    out: dict[str, Any] = {}
    for d in ("x", "y", "z"):
        r = results.get(d)
        out[f"k{d}_m2"] = r.permeability_m2 if r else None
        out[f"k{d}_voxel2"] = r.permeability_voxel2 if r else None
    total_steps = sum(r.steps for r in results.values())
    loop_s = sum(r.wall_s for r in results.values())
    out.update({
        "porosity": solver.porosity,
        "Re": max(r.reynolds for r in results.values()),
        "steps": total_steps,
        "converged": all(r.converged for r in results.values()),
        "wall_s": time.perf_counter() - t0,
        "mlups": solver.n_cells * total_steps / max(loop_s, 1e-12) / 1e6,
        "voxel_m": voxel,
        "shape": list(solver.shape),
        "height_m": solver.shape[2] * voxel,
        "z_boundary": settings.z_boundary,
        "dtype": settings.dtype,
        "tau": solver.settings.tau,
        "target": solver.target_name,
        "threads": solver.threads,
        "lbmpy_version": getattr(lbmpy, "__version__", "unknown"),
        "velocity_files": files,
        "directions": {d: r.to_dict() for d, r in results.items()},
    })
    if fraction is not None:
        out["gray"] = {**gray.summary(fraction, voxel), "tau": solver.settings.tau,
                       "model": "lbmpy PSM (solid collision 1), viscosity and drive corrected, AA streaming"}
    write_json_atomic(stage_dir / OUTPUT_FILE, out)
    return out


def run_flow_stage(stage_dir: str | Path, python: str | None = None, threads: int | None = None,
                   timeout: float | None = None, watch: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Run ``python -m proppant_wf.chain.flow.lbm STAGE_DIR`` as a subprocess and return its output JSON
    (``watch``: called every few seconds with the solve's progress line): on an LB server that keeps its
    compiled kernels (:mod:`proppant_wf.chain.solver_server`) unless ``PWF_SOLVER_SERVERS=0``.

    Raises :class:`FlowStageError` naming ``STAGE_DIR/flow_lbm.log`` (with its last lines) on failure.
    """
    stage_dir = Path(stage_dir).resolve()
    env = dict(os.environ)
    env.setdefault("XDG_CACHE_HOME", str(Path.home() / ".cache" / "proppant_wf"))
    env.setdefault("PYTHONHASHSEED", "0")  # see _reexec_with_fixed_hash_seed
    env.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # see main()
    if threads:
        env["OMP_NUM_THREADS"] = str(int(threads))
    return run_subprocess("lbm", stage_dir, LOG_FILE, env, python, timeout, watch, serve=True)


def _reexec_with_fixed_hash_seed() -> None:
    """Restart the command line once with ``PYTHONHASHSEED=0``.

    pystencils 2.0 emits its kernel wrappers in set-iteration order (of fields, which hash by name): with
    Python's random per-process string-hash seed the code, and so the key of pystencils' on-disk kernel
    cache, changes from process to process and every run recompiles (~5 s). A fixed seed, with the generic
    PDF field of its own in :func:`_build_lb_kernel`, makes the code and the cache hits reproducible.
    """
    if os.environ.get("PYTHONHASHSEED") is None:
        env = dict(os.environ, PYTHONHASHSEED="0")
        os.execve(sys.executable, [sys.executable, "-m", "proppant_wf.chain.flow.lbm", *sys.argv[1:]], env)


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: ``python -m proppant_wf.chain.flow.lbm STAGE_DIR`` (or ``--serve FD``, a server)."""
    # Two OpenMP regions per step of a few ms each: sleeping instead of spinning at their barriers costs
    # microseconds, and on a machine shared with other jobs it was 1.5x faster (libgomp reads it at load,
    # before the first kernel module is imported).
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    return stage_main("lbm", argv, run_stage, LOG_FILE)


if __name__ == "__main__":
    _reexec_with_fixed_hash_seed()
    sys.exit(main())
