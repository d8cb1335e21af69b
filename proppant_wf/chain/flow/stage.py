"""The permeability stage: the compressed (and embedded) pack → pore space → k by lattice Boltzmann
and/or OpenFOAM → fracture conductivity k·w.

File contract (the stage directory):

inputs   the DEM step's ``dem.npz`` (grains and plate positions) and, for a coupled step, its ``coupling.npz``
         and the coupling's ``kernel.npz``, from which the deformed contact faces are built
         (chain/pore_space/faces.py) and written as height grids (``faces.npz``: ``x``, ``y``, ``bottom``,
         ``top``, m, on the voxel columns)
outputs  ``mask.npy`` (solid = True, (nx, ny, nz), x–y periodic, z from the lowest point of the bottom face to
         the highest of the top face), one folder per backend (``lbm/``, ``openfoam/``) with the backend's own
         ``flow_input.json``, ``flow_output.json`` and logs, and ``flow.json``: per backend kx, ky (m²), the
         mean k, porosity, Reynolds number, iterations; the aperture w (m) and the conductivity k·w in m³,
         µm²·cm and mD·ft; and, with both backends, their relative difference.

The flow case section (``flow:`` in the case file) is validated here, like the mechanisms section is by
its plugins: ``backend`` (lbm | openfoam | both), ``voxel`` (paper: 0.02 mm), ``directions``, ``dtype``,
``tolerance``, ``max_steps``, ``warm_start``, ``enabled``, ``viscosity``, ``fit_voxel``, ``threads`` (LB OpenMP
threads, OpenFOAM MPI processes; not part of the stage's hash: k does not depend on it), ``target`` (LB: auto,
cpu, gpu).
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from proppant_wf.case import Case, CaseError, units
from proppant_wf.chain.pore_space import faces as contact_faces
from proppant_wf.chain.pore_space import voxelize
from proppant_wf.workflow.workspace import atomic_save_npz, atomic_write_text

OUTPUT = "flow.json"
FACES_OUTPUT = "faces.npz"
#: A coupled step's deformed faces: its ``coupling.npz`` and the coupling's ``kernel.npz``.
FaceSource = tuple[Path, Path]
BACKENDS = ("lbm", "openfoam")


@dataclass(frozen=True)
class FlowControls:
    """The case's ``flow:`` section, validated (SI)."""

    enabled: bool = True
    backends: tuple[str, ...] = ("lbm",)
    voxel: float = 0.04e-3  # m; the paper's 0.02 mm quadruples the cost of every voxel count in 2-D
    directions: tuple[str, ...] = ("x", "y")
    dtype: str = "float64"
    tolerance: float = 1e-5
    max_steps: int = 200_000
    warm_start: bool = True
    viscosity: float = 1e-3  # Pa s (water); k does not depend on it in the Darcy regime
    fit_voxel: bool = True  # adjust the voxel (<= 5 %) so that both faces lie on voxel boundaries
    threads: int | None = None  # None: every core this process may use
    target: str = "auto"  # LB: cpu, gpu or auto (the GPU when cupy sees one)
    extra: dict[str, Any] = field(default_factory=dict)


def controls(case: Case) -> FlowControls:
    """Validate ``case.flow`` (one-line :class:`CaseError` naming ``flow.<field>``)."""
    raw = dict(case.flow or {})
    allowed = {"enabled", "backend", "voxel", "directions", "dtype", "tolerance", "max_steps", "warm_start",
               "viscosity", "fit_voxel", "threads", "target"}
    unknown = sorted(set(raw) - allowed)
    if unknown:
        raise CaseError(f"flow.{unknown[0]}: unknown field; allowed: {', '.join(sorted(allowed))}")
    kw: dict[str, Any] = {}
    if "backend" in raw:
        backend = raw["backend"]
        if backend not in (*BACKENDS, "both"):
            raise CaseError(f"flow.backend: {backend!r} is not known; allowed: lbm, openfoam, both")
        kw["backends"] = BACKENDS if backend == "both" else (backend,)
    if "voxel" in raw:
        try:
            voxel = units.parse(raw["voxel"], "length", "flow.voxel")
        except units.UnitError as exc:
            raise CaseError(str(exc)) from None
        if not 5e-6 <= voxel <= 0.2e-3:
            raise CaseError(f"flow.voxel: {raw['voxel']!r} is out of range; allowed 0.005 mm to 0.2 mm")
        kw["voxel"] = voxel
    if "directions" in raw:
        dirs = raw["directions"]
        if not isinstance(dirs, list) or not dirs or any(d not in ("x", "y") for d in dirs):
            raise CaseError(f"flow.directions: {dirs!r} must be a list of 'x' and/or 'y' (along the fracture)")
        kw["directions"] = tuple(dirs)
    if "dtype" in raw:
        if raw["dtype"] not in ("float32", "float64"):
            raise CaseError(f"flow.dtype: {raw['dtype']!r} is not allowed; allowed: float32, float64")
        kw["dtype"] = raw["dtype"]
    if "tolerance" in raw:
        tol = raw["tolerance"]
        if isinstance(tol, bool) or not isinstance(tol, (int, float)) or not 1e-9 <= tol <= 1e-2:
            raise CaseError(f"flow.tolerance: {tol!r} is out of range; allowed 1e-09 to 0.01")
        kw["tolerance"] = float(tol)
    if "max_steps" in raw:
        steps = raw["max_steps"]
        if isinstance(steps, bool) or not isinstance(steps, int) or not 100 <= steps <= 10_000_000:
            raise CaseError(f"flow.max_steps: {steps!r} is out of range; allowed integers 100 to 10000000")
        kw["max_steps"] = steps
    for name in ("enabled", "warm_start", "fit_voxel"):
        if name in raw:
            if not isinstance(raw[name], bool):
                raise CaseError(f"flow.{name}: {raw[name]!r} must be true or false")
            kw[name] = raw[name]
    if "threads" in raw:
        n = raw["threads"]
        if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= 1024:
            raise CaseError(f"flow.threads: {n!r} is out of range; allowed integers 1 to 1024")
        kw["threads"] = n
    if "target" in raw:
        if raw["target"] not in ("auto", "cpu", "gpu"):
            raise CaseError(f"flow.target: {raw['target']!r} is not allowed; allowed: auto, cpu, gpu")
        kw["target"] = raw["target"]
    if "viscosity" in raw:
        try:
            mu = units.parse(raw["viscosity"], "viscosity", "flow.viscosity")
        except units.UnitError as exc:
            raise CaseError(str(exc)) from None
        if not 1e-5 <= mu <= 10.0:
            raise CaseError(f"flow.viscosity: {raw['viscosity']!r} is out of range; allowed 0.01 cP to 10000 cP")
        kw["viscosity"] = mu
    return FlowControls(**kw)


@dataclass(frozen=True)
class PoreSpace:
    """The voxelized fracture: the solid mask, the voxel it was made with and the faces' mean gap."""

    mask: np.ndarray
    voxel: float
    aperture: float
    wall_misfit: float


def pore_space(directory: Path, case: Case, dem_npz: Path, faces: FaceSource | None, voxel: float,
               fit_faces: bool = True) -> PoreSpace:
    """Voxelize the pack between its two contact faces; write ``mask.npy``.

    ``faces`` gives the deformed contact faces (a coupled step: ``(coupling.npz, kernel.npz)``); without it the
    faces are the DEM's flat plates. With ``fit_faces`` the voxel is adjusted (by at most 5 %) so that the
    faces' reference planes (their medians: the face between the craters) lie on voxel boundaries
    (:func:`voxelize.fitted_grid`).
    """
    with np.load(dem_npz) as d:
        centers, radii = d["position"], d["radius"]
        bottom_z, top_z = float(d["bottom_z"]), float(d["top_z"])
    lx, ly = case.plates.length_x, case.plates.length_y

    def columns(v: float) -> tuple[np.ndarray, np.ndarray]:
        return (np.arange(round(lx / v)) + 0.5) * v, (np.arange(round(ly / v)) + 0.5) * v

    def face_heights(v: float) -> tuple[np.ndarray, np.ndarray]:
        if faces is None:
            shape = (round(lx / v), round(ly / v))
            return np.full(shape, bottom_z), np.full(shape, top_z)
        f = contact_faces.deformed_faces(faces[0], dem_npz, faces[1], case, *columns(v))
        return f.bottom, f.top

    bottom, top = face_heights(voxel)
    if fit_faces:
        grid = voxelize.fitted_grid(lx, voxel, float(np.median(bottom)), float(np.median(top)),
                                    float(bottom.min()), float(top.max()))
        if grid.voxel != voxel:
            bottom, top = face_heights(grid.voxel)
        voxel, z_lo, z_hi, misfit = grid.voxel, grid.z_bottom, grid.z_top, grid.wall_misfit
    else:
        z_lo, z_hi, misfit = float(bottom.min()), float(top.max()), float("nan")
    x, y = columns(voxel)
    mask = voxelize.solid_mask(centers, radii, lx, ly, voxel, z_lo, z_hi, bottom_surface=(x, y, bottom),
                               top_surface=(x, y, top))
    np.save(directory / "mask.npy", mask)
    if faces is not None:
        atomic_save_npz(directory / FACES_OUTPUT, x=x, y=y, bottom=bottom, top=top)
    return PoreSpace(mask, voxel, float(np.mean(top) - np.mean(bottom)), misfit)


def pack_porosity(mask: np.ndarray, voxel: float, aperture: float, case: Case) -> float:
    """Fluid volume over the fracture volume between the faces (mean aperture times the plate area): the
    pack's porosity, which the grid's own (:func:`voxelize.porosity`) understates by the plate voxels that
    the craters and the fitted grid add below and above the faces."""
    fluid = float(np.count_nonzero(~np.asarray(mask, dtype=bool))) * voxel**3
    return fluid / (aperture * case.plates.length_x * case.plates.length_y)


def run_flow(directory: Path, case: Case, dem_npz: Path, faces: FaceSource | None = None,
             previous: Path | None = None) -> dict[str, Any]:
    """The stage: pore space, each backend as a subprocess, conductivity; writes ``flow.json``.

    ``faces``: ``(coupling.npz, kernel.npz)`` of a coupled step (deformed faces), or ``None`` (flat plates).
    """
    flow = controls(case)
    pores = pore_space(directory, case, dem_npz, faces, flow.voxel, flow.fit_voxel)
    mask, voxel = pores.mask, pores.voxel
    height = mask.shape[2] * voxel  # the flow domain's height (k is over the whole domain, Eq. 7)
    out: dict[str, Any] = {"voxel": voxel, "voxel_nominal": flow.voxel, "wall_misfit_voxels": pores.wall_misfit,
                           "grid": list(mask.shape), "aperture": pores.aperture, "deformed_faces": faces is not None,
                           "flow_height": height, "grid_porosity": voxelize.porosity(mask),
                           "porosity": pack_porosity(mask, voxel, pores.aperture, case), "backends": {}}
    for backend in flow.backends:
        sub = directory / backend
        sub.mkdir(exist_ok=True)
        shutil.copyfile(directory / "mask.npy", sub / "mask.npy")
        spec: dict[str, Any] = {"voxel": voxel, "directions": list(flow.directions), "dtype": flow.dtype,
                                "tolerance": flow.tolerance, "max_steps": flow.max_steps,
                                "viscosity": flow.viscosity}
        if flow.threads is not None:
            spec["threads"] = flow.threads  # LB: OpenMP threads; OpenFOAM: MPI processes
        if backend == "lbm":
            spec["target"] = flow.target
        warm = previous / backend if previous is not None else None
        if backend == "lbm" and flow.warm_start and warm is not None and list(warm.glob("velocity_*.npz")):
            spec["warm_start"] = str(warm)
        atomic_write_text(sub / "flow_input.json", json.dumps(spec, indent=1))
        result = _backend(backend).run_flow_stage(sub)
        out["backends"][backend] = _summary(result)
    ks = [b["k"] for b in out["backends"].values()]
    k = float(np.mean(ks))
    conductivity = k * height
    out.update({
        "k": k,
        "conductivity": conductivity,
        "conductivity_mD_ft": units.convert(conductivity, "mD*ft", "conductivity"),
        "conductivity_um2_cm": units.convert(conductivity, "um2*cm", "conductivity"),
    })
    if len(ks) == 2:
        out["backend_difference"] = float((ks[1] - ks[0]) / ks[0])
    atomic_write_text(directory / OUTPUT, json.dumps(out, indent=1))
    return out


def _backend(name: str):
    if name == "lbm":
        from proppant_wf.chain.flow import lbm as flow_lbm

        return flow_lbm
    from proppant_wf.chain.flow import openfoam as flow_openfoam

    return flow_openfoam


def _summary(result: dict[str, Any]) -> dict[str, Any]:
    """kx, ky (m²) and the convergence facts from a backend's flow_output.json."""
    k = {d: float(result[f"k{d}_m2"]) for d in ("x", "y") if result.get(f"k{d}_m2") is not None}
    keep = {key: result[key] for key in ("porosity", "Re", "steps", "iterations", "converged", "wall_s", "mlups")
            if key in result}
    return {"k": float(np.mean(list(k.values()))), **{f"k{d}": v for d, v in k.items()}, **keep}
