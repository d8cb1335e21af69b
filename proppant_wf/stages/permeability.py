"""The permeability stage: the compressed (and embedded) pack → pore space → k by lattice Boltzmann
and/or OpenFOAM → fracture conductivity k·w.

File contract (the stage directory):

inputs   the DEM step's ``dem.npz`` (grains and plate positions) and, with deformed plates, the two contact
         faces as height grids (``faces.npz``: ``x``, ``y``, ``bottom``, ``top``, m)
outputs  ``mask.npy`` (solid = True, (nx, ny, nz), x–y periodic, z from the lowest point of the bottom face to
         the highest of the top face), one folder per backend (``lbm/``, ``openfoam/``) with the backend's own
         ``flow_input.json``, ``flow_output.json`` and logs, and ``flow.json``: per backend kx, ky (m²), the
         mean k, porosity, Reynolds number, iterations; the aperture w (m) and the conductivity k·w in m³,
         µm²·cm and mD·ft; and, with both backends, their relative difference.

The flow case section (``flow:`` in the case file) is validated here, like the mechanisms section is by
its plugins: ``backend`` (lbm | openfoam | both), ``voxel`` (paper: 0.02 mm), ``directions``, ``dtype``,
``tolerance``, ``max_steps``, ``warm_start``, ``enabled``.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .. import units
from ..case import Case, CaseError
from ..workspace import atomic_write_text
from . import voxelize

OUTPUT = "flow.json"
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
    extra: dict[str, Any] = field(default_factory=dict)


def controls(case: Case) -> FlowControls:
    """Validate ``case.flow`` (one-line :class:`CaseError` naming ``flow.<field>``)."""
    raw = dict(case.flow or {})
    allowed = {"enabled", "backend", "voxel", "directions", "dtype", "tolerance", "max_steps", "warm_start",
               "viscosity"}
    unknown = sorted(set(raw) - allowed)
    if unknown:
        raise CaseError(f"flow.{unknown[0]}: unknown field; allowed: {', '.join(sorted(allowed))}")
    kw: dict[str, Any] = {}
    if "enabled" in raw:
        if not isinstance(raw["enabled"], bool):
            raise CaseError(f"flow.enabled: {raw['enabled']!r} must be true or false")
        kw["enabled"] = raw["enabled"]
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
    if "warm_start" in raw:
        if not isinstance(raw["warm_start"], bool):
            raise CaseError(f"flow.warm_start: {raw['warm_start']!r} must be true or false")
        kw["warm_start"] = raw["warm_start"]
    if "viscosity" in raw:
        try:
            mu = units.parse(raw["viscosity"], "viscosity", "flow.viscosity")
        except units.UnitError as exc:
            raise CaseError(str(exc)) from None
        if not 1e-5 <= mu <= 10.0:
            raise CaseError(f"flow.viscosity: {raw['viscosity']!r} is out of range; allowed 0.01 cP to 10000 cP")
        kw["viscosity"] = mu
    return FlowControls(**kw)


def pore_space(directory: Path, case: Case, dem_npz: Path, faces: Path | None,
               voxel: float) -> tuple[np.ndarray, float]:
    """Voxelize the pack between its two contact faces; write ``mask.npy``; return (mask, aperture)."""
    with np.load(dem_npz) as d:
        centers, radii = d["position"], d["radius"]
        bottom_z, top_z = float(d["bottom_z"]), float(d["top_z"])
    bottom: voxelize.Surface | None = None
    top: voxelize.Surface | None = None
    z_lo, z_hi = bottom_z, top_z
    aperture = top_z - bottom_z
    if faces is not None:
        with np.load(faces) as f:
            x, y, b, t = f["x"], f["y"], f["bottom"], f["top"]
        bottom, top = (x, y, b), (x, y, t)
        z_lo, z_hi = float(b.min()), float(t.max())
        aperture = float(np.mean(t) - np.mean(b))  # mean gap between the deformed contact faces
    mask = voxelize.solid_mask(centers, radii, case.plates.length_x, case.plates.length_y, voxel, z_lo, z_hi,
                               bottom_surface=bottom, top_surface=top)
    np.save(directory / "mask.npy", mask)
    return mask, aperture


def run_flow(directory: Path, case: Case, dem_npz: Path, faces: Path | None = None,
             previous: Path | None = None) -> dict[str, Any]:
    """The stage: pore space, each backend as a subprocess, conductivity; writes ``flow.json``."""
    flow = controls(case)
    mask, aperture = pore_space(directory, case, dem_npz, faces, flow.voxel)
    height = mask.shape[2] * flow.voxel  # the flow domain's height (k is over the whole domain, Eq. 7)
    out: dict[str, Any] = {"voxel": flow.voxel, "grid": list(mask.shape), "aperture": aperture,
                           "flow_height": height, "porosity": voxelize.porosity(mask), "backends": {}}
    for backend in flow.backends:
        sub = directory / backend
        sub.mkdir(exist_ok=True)
        shutil.copyfile(directory / "mask.npy", sub / "mask.npy")
        spec: dict[str, Any] = {"voxel": flow.voxel, "directions": list(flow.directions), "dtype": flow.dtype,
                                "tolerance": flow.tolerance, "max_steps": flow.max_steps,
                                "viscosity": flow.viscosity}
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
        from . import flow_lbm

        return flow_lbm
    from . import flow_openfoam

    return flow_openfoam


def _summary(result: dict[str, Any]) -> dict[str, Any]:
    """kx, ky (m²) and the convergence facts from a backend's flow_output.json."""
    k = {d: float(result[f"k{d}_m2"]) for d in ("x", "y") if result.get(f"k{d}_m2") is not None}
    keep = {key: result[key] for key in ("porosity", "Re", "steps", "iterations", "converged", "wall_s", "mlups")
            if key in result}
    return {"k": float(np.mean(list(k.values()))), **{f"k{d}": v for d, v in k.items()}, **keep}
