"""The permeability stage: the compressed (and embedded) pack → pore space → k by lattice Boltzmann
and/or OpenFOAM → fracture conductivity k·w.

File contract (the stage directory):

inputs   the DEM step's ``dem.npz`` (grains and plate positions) and, for a coupled step, its ``coupling.npz``
         and the coupling's ``kernel.npz``, from which the deformed contact faces are built
         (chain/pore_space/faces.py) and written as height grids (``faces.npz``: ``x``, ``y``, ``bottom``,
         ``top``, m, on the voxel columns)
outputs  ``mask.npy`` (solid = True, (nx, ny, nz), x–y periodic, z from the lowest point of the bottom face to
         the highest of the top face), ``solid_fraction.npy`` when a ``pore_space`` hook leaves gray voxels
         (chain/flow/gray.py), one folder per backend (``lbm/``, ``openfoam/``) with the backend's own
         ``flow_input.json``, ``flow_output.json`` and logs, and ``flow.json``: per backend kx, ky (m²), the
         mean k, porosity, Reynolds number, iterations; the gray voxels and their volume (m³); the aperture
         w (m) and the conductivity k·w in m³, µm²·cm and mD·ft; and, with both backends, their relative
         difference.

The flow case section (``flow:`` in the case file) is :class:`proppant_wf.case.Flow`, validated with the
rest of the case before anything runs; :func:`controls` returns it.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.interpolate import RegularGridInterpolator

from proppant_wf.case import FLOW_BACKENDS, Case, Flow, units
from proppant_wf.chain import grains
from proppant_wf.chain.flow import gray
from proppant_wf.chain.pore_space import faces as contact_faces
from proppant_wf.chain.pore_space import voxelize
from proppant_wf.errors import FlowError
from proppant_wf.mechanisms import hooks
from proppant_wf.workflow.workspace import atomic_save_npz, atomic_write_text

OUTPUT = "flow.json"
FACES_OUTPUT = "faces.npz"
#: A coupled step's deformed faces: its ``coupling.npz`` and the coupling's ``kernel.npz``.
FaceSource = tuple[Path, Path]
BACKENDS = FLOW_BACKENDS


#: The validated ``flow:`` section; its class lives with the other sections in the case module.
FlowControls = Flow


def controls(case: Case) -> FlowControls:
    """The case's flow controls, validated by :func:`proppant_wf.case.from_dict` with every other section."""
    return case.flow


@dataclass(frozen=True)
class PoreSpace:
    """The voxelized fracture: the solid mask, the voxel it was made with and the faces' mean gap."""

    mask: np.ndarray
    voxel: float
    aperture: float
    wall_misfit: float
    fraction: np.ndarray | None = None  # the hooks' solid fraction when some voxel is partial (gray), else None
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)  # m, the corner of voxel (0, 0, 0)


@dataclass(frozen=True)
class FlowHooks:
    """The mechanisms acting in the flow stage (mechanisms/hooks.py), and the plate faces they made."""

    pore_space: list = field(default_factory=list)  # [(mechanism, params)] with a pore_space hook
    permeability: list = field(default_factory=list)  # [(mechanism, params)] with a permeability hook
    plate_faces: hooks.PlateFaces | None = None  # heights of the rigid plates' faces (None: flat)
    pack_grains: int = 0  # grains of the initial pack (ids above it are fragments)
    progress: Callable[[str], None] | None = None  # where a long solve's live progress goes (None: nowhere)


def _face_on_columns(faces: hooks.PlateFaces, heights: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """A plate-face height grid (on the DEM plate nodes) at the voxel columns, linear between nodes as the
    STL triangles are."""
    interpolate = RegularGridInterpolator((faces.x, faces.y), heights)
    gx, gy = np.meshgrid(x, y, indexing="ij")
    return interpolate(np.column_stack([gx.ravel(), gy.ravel()])).reshape(gx.shape)


def pore_space(directory: Path, case: Case, dem_npz: Path, faces: FaceSource | None, voxel: float,
               fit_faces: bool = True, plate_faces: hooks.PlateFaces | None = None) -> PoreSpace:
    """Voxelize the pack between its two contact faces; write ``mask.npy``.

    ``faces`` gives the deformed contact faces (a coupled step: ``(coupling.npz, kernel.npz)``); without it the
    faces are the DEM's rigid plates, flat or shaped by ``plate_faces``. With
    ``fit_faces`` the voxel is adjusted (by at most 5 %) so that the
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
        if faces is None and plate_faces is None:
            shape = (round(lx / v), round(ly / v))
            return np.full(shape, bottom_z), np.full(shape, top_z)
        if faces is None:
            assert plate_faces is not None
            cx, cy = columns(v)
            return (bottom_z + _face_on_columns(plate_faces, plate_faces.bottom, cx, cy),
                    top_z + _face_on_columns(plate_faces, plate_faces.top, cx, cy))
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
    if faces is not None or plate_faces is not None:
        atomic_save_npz(directory / FACES_OUTPUT, x=x, y=y, bottom=bottom, top=top)
    return PoreSpace(mask, voxel, float(np.mean(top) - np.mean(bottom)), misfit, origin=(0.0, 0.0, z_lo))


def pack_porosity(mask: np.ndarray, voxel: float, aperture: float, case: Case) -> float:
    """Fluid volume over the fracture volume between the faces (mean aperture times the plate area): the
    pack's porosity, which the grid's own (:func:`voxelize.porosity`) understates by the plate voxels that
    the craters and the fitted grid add below and above the faces."""
    fluid = float(np.count_nonzero(~np.asarray(mask, dtype=bool))) * voxel**3
    return fluid / (aperture * case.plates.length_x * case.plates.length_y)


def _hooked_pore_space(directory: Path, pores: PoreSpace, acting: list, grains: hooks.GrainSet | None = None,
                       pack_grains: int = 0) -> PoreSpace:
    """The mechanisms' ``pore_space`` hooks on the solid fraction; ``mask.npy`` rewritten with their result.

    Voxels of fraction 1 are solid in ``mask.npy``; when some voxel is partial (0 < fraction < 1: gray,
    e.g. fines), ``solid_fraction.npy`` holds the whole field beside it (chain/flow/gray.py) and the
    backends solve the gray medium. A pure 0/1 field writes no fraction file (the solvers run as before).
    """
    stale = directory / gray.FRACTION_FILE
    stale.unlink(missing_ok=True)
    if not acting:
        return pores
    field_ = hooks.PoreSpaceField(pores.mask.astype(np.float64), pores.voxel, pores.aperture, pores.origin, grains,
                                  pack_grains)
    for mech, params in acting:
        field_ = mech.pore_space(field_, params)
        fraction = np.asarray(field_.solid_fraction, dtype=np.float64)
        if fraction.shape != pores.mask.shape:
            raise FlowError(f"mechanisms.{mech.name}: pore_space returned a field of shape {fraction.shape}; "
                            f"the pore space is {pores.mask.shape}")
        if not np.all(np.isfinite(fraction)) or fraction.min() < 0.0 or fraction.max() > 1.0:
            raise FlowError(f"mechanisms.{mech.name}: pore_space returned solid fractions outside [0, 1]")
    fraction = np.asarray(field_.solid_fraction, dtype=np.float64)
    mask = fraction >= 1.0
    if mask.all():
        raise FlowError(f"mechanisms.{acting[-1][0].name}: pore_space left no fluid voxel")
    np.save(directory / "mask.npy", mask)
    partial = bool(np.any((fraction > 0.0) & (fraction < 1.0)))
    if partial:
        np.save(directory / gray.FRACTION_FILE, fraction)
    return PoreSpace(mask, pores.voxel, pores.aperture, pores.wall_misfit, fraction if partial else None,
                     pores.origin)


def _hooked_permeability(out: dict[str, Any], acting: list) -> None:
    """The mechanisms' ``permeability`` hooks on the backends' mean kx, ky (the solvers' own k stay in
    ``out["backends"]``); ``out["k"]`` becomes the hooked value."""
    if not acting:
        return
    ks = list(out["backends"].values())
    solved_y = any("ky" in b for b in ks)  # with x alone a hook sees ky = kx, and no ky is reported
    k = hooks.Permeability(float(np.mean([b.get("kx", b["k"]) for b in ks])),
                           float(np.mean([b.get("ky", b["k"]) for b in ks])),
                           out["porosity"], out["aperture"], out["flow_height"])
    for mech, params in acting:
        k = mech.permeability(k, params)
    if not (np.isfinite(k.kx) and np.isfinite(k.ky) and k.kx > 0 and k.ky > 0):
        raise FlowError(f"mechanisms.{acting[-1][0].name}: permeability returned kx {k.kx!r}, ky {k.ky!r}; "
                        f"must be finite and > 0")
    out.update({"k_solver": out["k"], "k": k.k if solved_y else k.kx, "kx": k.kx,
                "hooks": {"permeability": [m.name for m, _ in acting]}})
    if solved_y:
        out["ky"] = k.ky


def run_flow(directory: Path, case: Case, dem_npz: Path, faces: FaceSource | None = None,
             previous: Path | None = None, hooked: FlowHooks | None = None) -> dict[str, Any]:
    """The stage: pore space, each backend as a subprocess, conductivity; writes ``flow.json``.

    ``faces``: ``(coupling.npz, kernel.npz)`` of a coupled step (deformed faces), or ``None`` (rigid plates).
    ``hooked``: the mechanisms acting on the pore space and the permeability, and the rigid plates' faces.
    With gray (fines) voxels the first backend solves the same grains and faces once more with the gray
    voxels cleared (``<backend>-without-fines/``): ``conductivity_without_fines`` tells the fines' share of
    the loss from the width's and the fragments'.
    """
    flow = controls(case)
    hooked = hooked or FlowHooks()
    clean = pore_space(directory, case, dem_npz, faces, flow.voxel, flow.fit_voxel, hooked.plate_faces)
    grain_set = grains.grain_set(dem_npz, case) if hooked.pore_space else None
    pores = _hooked_pore_space(directory, clean, hooked.pore_space, grain_set, hooked.pack_grains)
    mask, voxel = pores.mask, pores.voxel
    height = mask.shape[2] * voxel  # the flow domain's height (k is over the whole domain, Eq. 7)
    out: dict[str, Any] = {"voxel": voxel, "voxel_nominal": flow.voxel, "wall_misfit_voxels": pores.wall_misfit,
                           "grid": list(mask.shape), "aperture": pores.aperture, "deformed_faces": faces is not None,
                           "flow_height": height, "grid_porosity": voxelize.porosity(mask),
                           "porosity": pack_porosity(mask, voxel, pores.aperture, case),
                           **gray.summary(pores.fraction, voxel), "backends": {}}
    for backend in flow.backends:
        warm = (previous / backend).resolve() if previous is not None else None
        out["backends"][backend] = _solve(directory / backend, backend, mask, pores.fraction, voxel, flow,
                                            warm, hooked)
    check_resolved(out["backends"], mask.shape[2], voxel)
    ks = [b["k"] for b in out["backends"].values()]
    out["k"] = float(np.mean(ks))
    _hooked_permeability(out, hooked.permeability)
    out.update(_conductivities(out["k"] * height))
    if len(ks) == 2:
        out["backend_difference"] = float((ks[1] - ks[0]) / ks[0])
    if pores.fraction is not None:
        out["without_fines"] = _without_fines(directory, clean, flow, hooked, height)
    atomic_write_text(directory / OUTPUT, json.dumps(out, indent=1))
    return out


def check_resolved(backends: dict[str, dict[str, Any]], layers: int, voxel: float) -> None:
    """Refuse a permeability that is not positive: the pore space was not resolved (a gap a few voxels across can
    give a negative lattice-Boltzmann k), which must not pass as a conductivity."""
    bad = {name: r["k"] for name, r in backends.items() if not (np.isfinite(r["k"]) and r["k"] > 0.0)}
    if bad:
        name, k = next(iter(bad.items()))
        raise FlowError(f"flow.voxel: {name} gave k = {k:.3g} m^2 on a pore space {layers} voxels high at "
                        f"{voxel * 1e3:.3g} mm voxels: not resolved; use a smaller flow.voxel")


def _conductivities(conductivity: float) -> dict[str, float]:
    """k·w (m³) and in the field's units."""
    return {"conductivity": conductivity,
            "conductivity_mD_ft": units.convert(conductivity, "mD*ft", "conductivity"),
            "conductivity_um2_cm": units.convert(conductivity, "um2*cm", "conductivity")}


def _without_fines(directory: Path, clean: PoreSpace, flow: Flow, hooked: FlowHooks, height: float
                   ) -> dict[str, Any]:
    """The first backend on the same grains, fragments and faces with the gray (fines) voxels cleared, warm
    started from the fines-laden field just solved (the flows differ little outside the clogged throats)."""
    backend = flow.backends[0]
    sub = directory / f"{backend}-without-fines"
    result = _solve(sub, backend, clean.mask, None, clean.voxel, flow, directory / backend, hooked)
    check_resolved({backend: result}, clean.mask.shape[2], clean.voxel)
    out: dict[str, Any] = {"backend": backend, "backends": {backend: result}, "k": result["k"],
                           "porosity": voxelize.porosity(clean.mask), "aperture": clean.aperture,
                           "flow_height": height}
    _hooked_permeability(out, hooked.permeability)  # a permeability factor applies to both
    return out | _conductivities(out["k"] * height)


def _solve(sub: Path, backend: str, mask: np.ndarray, fraction: np.ndarray | None, voxel: float, flow: Flow,
           warm: Path | None, hooked: FlowHooks) -> dict[str, Any]:
    """One backend's solve in its own folder ``sub`` (mask, gray fraction, ``flow_input.json``) → its summary."""
    sub.mkdir(exist_ok=True)
    np.save(sub / "mask.npy", mask)
    (sub / gray.FRACTION_FILE).unlink(missing_ok=True)
    if fraction is not None:
        np.save(sub / gray.FRACTION_FILE, fraction)
    spec: dict[str, Any] = {"voxel": voxel, "directions": list(flow.directions), "dtype": flow.dtype,
                            "tolerance": flow.tolerance, "max_steps": flow.max_steps, "viscosity": flow.viscosity}
    if flow.threads is not None:
        spec["threads"] = flow.threads  # LB: OpenMP threads; OpenFOAM: MPI processes
    if backend == "lbm":
        spec["target"] = flow.target
        spec["error_tolerance"] = flow.error_tolerance
        spec["bounce_back"] = flow.bounce_back
        if flow.relaxation_time is not None and fraction is None:  # gray cells keep the tau their B is for
            spec["tau"] = flow.relaxation_time
    # absolute: the backend resolves a relative path against its own stage folder, where a run directory
    # given relative to the working folder (the default runs/<name>) is not
    if backend == "lbm" and flow.warm_start and warm is not None and list(warm.resolve().glob("velocity_*.npz")):
        spec["warm_start"] = str(warm.resolve())
    atomic_write_text(sub / "flow_input.json", json.dumps(spec, indent=1))
    return _summary(_backend(backend).run_flow_stage(sub, watch=hooked.progress))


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
