"""The run's figures: ``width.png`` and ``conductivity.png`` against closure pressure (from the SI
:class:`~proppant_wf.results.summary.RunSummary`, converted to MPa, psi, mm, mD*ft and um2*cm on the axes),
maps of the contact faces of a coupled run (``maps/faces_<step>.png``, from the coupling's ``coupling.npz``) and,
beside them, the flow speed on the mid-plane between the faces (``maps/flow_<step>.png``, from the flow
stage's mask and lattice-Boltzmann velocity, scaled to 1 kPa/m as in the VTK files).

matplotlib is imported only when a figure is drawn (the Agg backend: no display needed).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from proppant_wf.case import units
from proppant_wf.chain import coupling as coupling_stage
from proppant_wf.results import vtk
from proppant_wf.results.summary import RunSummary
from proppant_wf.workflow.record import RunResult


def _pyplot() -> Any:
    """matplotlib's pyplot on the Agg backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _pressure_axes(title: str, ylabel: str) -> tuple[Any, Any]:
    """A figure with closure pressure in MPa below and psi above."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 4))
    ax.set_xlabel("closure pressure (MPa)")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3, which="both")
    top = ax.secondary_xaxis("top", functions=(lambda x: x * 1e6 / units.PSI, lambda x: x * units.PSI / 1e6))
    top.set_xlabel("closure pressure (psi)")
    return fig, ax


def _save(fig: Any, path: Path, dpi: int = 120) -> None:
    """Save a figure atomically (a temporary file renamed into place) and close it."""
    fig.tight_layout()
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.png")  # two processes may write one run's results
    fig.savefig(tmp, dpi=dpi)
    _pyplot().close(fig)
    tmp.replace(path)


def crushing_onset(summary: RunSummary) -> float | None:
    """The first closure pressure (Pa) at which grains broke, None when none did."""
    crushed = np.flatnonzero(np.asarray(summary.crushed_grains) > 0)
    return float(np.asarray(summary.closure_pressure)[crushed[0]]) if crushed.size else None


def _mark_onset(ax: Any, summary: RunSummary) -> None:
    """A dotted vertical line where crushing begins (nothing without crushing)."""
    onset = crushing_onset(summary)
    if onset is not None:
        ax.axvline(onset / 1e6, color="tab:purple", ls=":", lw=1.2,
                   label=f"crushing from {units.format_quantity(onset, 'MPa', 'pressure')}")


def plot_conductivity(path: Path, summary: RunSummary) -> None:
    """Conductivity against closure pressure on a log scale, in mD*ft (µm²·cm on the right); with fines, the
    same pack re-solved with the fines cleared beside it; the onset of crushing marked."""
    fig, ax = _pressure_axes(summary.case_name, "fracture conductivity (mD·ft)")
    p = units.convert(summary.closure_pressure, "MPa", "pressure")
    ax.semilogy(p, units.convert(summary.conductivity, "mD*ft", "conductivity"), "s-", color="tab:red",
                label="conductivity")
    clean = np.asarray(summary.conductivity_without_fines, dtype=float)
    if np.any(np.isfinite(clean)):
        ax.semilogy(p, units.convert(clean, "mD*ft", "conductivity"), "s--", color="tab:gray",
                    label="same pack, fines cleared")
    _mark_onset(ax, summary)
    if len(ax.get_lines()) > 1:
        ax.legend()
    per = units.UNITS["conductivity"]["mD*ft"] / units.UNITS["conductivity"]["um2*cm"]
    right = ax.secondary_yaxis("right", functions=(lambda y: y * per, lambda y: y / per))
    right.set_ylabel("fracture conductivity (µm²·cm)")
    _save(fig, path)


def plot_width(path: Path, summary: RunSummary) -> None:
    """Aperture (and the transducer width where it differs) against closure pressure, in mm."""
    fig, ax = _pressure_axes(summary.case_name, "fracture width (mm)")
    p = units.convert(summary.closure_pressure, "MPa", "pressure")
    w = units.convert(summary.aperture, "mm", "length")
    t = units.convert(summary.transducer_width, "mm", "length")
    ax.plot(p, w, "o-", color="tab:blue", label="aperture (flow)")
    if np.any(np.abs(w - t) > 1e-12):
        ax.plot(p, t, "s--", color="tab:orange", label="transducer (far faces)")
    _mark_onset(ax, summary)
    if len(ax.get_lines()) > 1:
        ax.legend()
    _save(fig, path)


def plot_faces(folder: Path, result: RunResult) -> None:
    """Per closure pressure: von Mises stress and u_z of both contact faces, with the contacts (paper Figs. 15,
    18, 20)."""
    folder.mkdir(exist_ok=True)
    for record in result.steps:
        with np.load(record.path(coupling_stage.ROCK_OUTPUT)) as c:
            data = {k: c[k] for k in c.files}
        fig = _faces_figure(data)
        pressure = float(record.info["closure_pressure"])
        fig.suptitle(f"{result.case.name}: {units.format_quantity(pressure, 'MPa', 'pressure')} "
                     f"({units.format_quantity(pressure, 'psi', 'pressure')}), Ra top "
                     f"{units.convert(float(data['top_ra']), 'um', 'length'):.1f} um, bottom "
                     f"{units.convert(float(data['bottom_ra']), 'um', 'length'):.1f} um")
        _save(fig, folder / f"faces_{record.name.removeprefix('dem-')}.png", dpi=110)


def _faces_figure(data: dict[str, np.ndarray]) -> Any:
    """The 2 x 2 maps of one step (rows: plates; columns: von Mises in MPa, u_z in um; plastic plates: a third,
    the equivalent plastic strain, the plastic zones), contacts as circles sized by their normal force; lengths
    in mm."""
    plt = _pyplot()
    mm = units.UNITS["length"]["mm"]
    fx, fy = data["face_x"] / mm, data["face_y"] / mm
    plastic = "top_plastic_strain" in data
    fig, axes = plt.subplots(2, 3 if plastic else 2, figsize=(14.0 if plastic else 9.5, 8.2))
    for row, plate in enumerate(coupling_stage.PLATES):
        xy, force = data[f"{plate}_contact_xy"] / mm, -data[f"{plate}_contact_force"][:, 2]
        size = 4.0 + 60.0 * force / max(float(force.max()) if force.size else 1.0, 1e-30)
        maps = [(units.convert(data[f"{plate}_von_mises"], "MPa", "pressure"), "von Mises stress (MPa)", "inferno"),
                (units.convert(data[f"{plate}_face_u"][:, :, 2], "um", "length"), "u_z (um, into the plate < 0)",
                 "viridis")]
        if plastic:
            maps.append((data[f"{plate}_plastic_strain"], "equivalent plastic strain", "magma"))
        for col, (field, label, cmap) in enumerate(maps):
            ax = axes[row, col]
            mesh = ax.pcolormesh(fx, fy, field, shading="gouraud", cmap=cmap)
            ax.scatter(xy[:, 0], xy[:, 1], s=size, facecolors="none", edgecolors="white", linewidths=0.6)
            ax.set_aspect("equal")
            ax.set_title(f"{plate} plate: {label}", fontsize=9)
            ax.set_xlabel("x (mm)")
            ax.set_ylabel("y (mm)")
            fig.colorbar(mesh, ax=ax, shrink=0.85)
    return fig


def plot_flow(folder: Path, result: RunResult) -> None:
    """Per closure pressure with a lattice-Boltzmann velocity field: the speed on the grid's mid-plane for
    each driving direction (mm/s at 1 kPa/m), the grains' sections grey, the in-plane velocity as arrows."""
    folder.mkdir(exist_ok=True)
    for step, flow in zip(result.steps, result.flow, strict=False):
        with np.load(step.path("dem.npz")) as d:
            dem = {k: d[k] for k in d.files}
        fields = vtk.flow_fields(flow.directory, dem, result.case.flow.fit_voxel)
        if not fields.velocity:
            continue  # OpenFOAM only: no velocity on the voxel grid
        fig = _flow_figure(fields)
        pressure = float(dem["closure_pressure"])
        fig.suptitle(f"{result.case.name}: {units.format_quantity(pressure, 'MPa', 'pressure')} "
                     f"({units.format_quantity(pressure, 'psi', 'pressure')}), k "
                     f"{units.convert(fields.permeability, 'um2', 'permeability'):.4g} µm²; flow speed on the "
                     f"mid-plane at {vtk.REFERENCE_GRADIENT / 1e3:g} kPa/m")
        _save(fig, folder / f"flow_{vtk.pressure_tag(step)}.png", dpi=110)


def _flow_figure(fields: vtk.FlowFields) -> Any:
    """One map per driving direction of the mid-plane speed (mm/s) with arrows of the in-plane velocity;
    solid voxels grey; lengths in mm."""
    plt = _pyplot()
    mm = units.UNITS["length"]["mm"]
    nx, ny, nz = fields.mask.shape
    layer = nz // 2
    extent = (0.0, nx * fields.voxel / mm, 0.0, ny * fields.voxel / mm)
    directions = list(fields.velocity)
    speeds = {d: np.linalg.norm(v[:, :, layer, :], axis=-1) * 1e3 for d, v in fields.velocity.items()}
    top = max(float(s.max()) for s in speeds.values()) or 1.0
    fig, axes = plt.subplots(1, len(directions), figsize=(5.2 * len(directions) + 1.0, 5.4), squeeze=False)
    cmap = plt.get_cmap("turbo").copy()
    cmap.set_bad("0.75")  # the grains' sections
    step = max(1, nx // 16)  # about 16 arrows across
    cx = (np.arange(nx) + 0.5) * fields.voxel / mm
    cy = (np.arange(ny) + 0.5) * fields.voxel / mm
    for ax, d in zip(axes[0], directions, strict=True):
        solid = fields.mask[:, :, layer]
        speed = np.ma.masked_where(solid, speeds[d])
        image = ax.imshow(speed.T, origin="lower", extent=extent, cmap=cmap, vmin=0.0, vmax=top,
                          interpolation="nearest")
        u = fields.velocity[d][::step, ::step, layer, :2]
        keep = ~solid[::step, ::step]
        gx, gy = np.meshgrid(cx[::step], cy[::step], indexing="ij")
        # the fastest arrow spans about one arrow spacing
        ax.quiver(gx[keep], gy[keep], u[..., 0][keep], u[..., 1][keep], color="white", edgecolor="black",
                  linewidth=0.3, width=0.0035, headwidth=3.5, angles="xy", scale_units="xy",
                  scale=top * 1e-3 / (step * fields.voxel / mm))
        ax.set_title(f"flow driven along {d}", fontsize=10)
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.set_aspect("equal")
        fig.colorbar(image, ax=ax, shrink=0.85, label="speed (mm/s)")
    return fig
