"""Off-screen 3-D pictures of a run (pyvista), one PNG per closure pressure: ``renders/pack_<tag>.png``.

Left, the pack from above with the top plate lifted off: the grains as spheres coloured by the load each
carries (N; fragments of crushed grains in magenta) on the bottom plate's contact face, coloured by its von
Mises stress (MPa) in a coupled run (grey between rigid plates). Right, two cuts through the flow speed of the
lattice-Boltzmann solve (mm/s, flow along x at 1 kPa/m): the mid-plane between the faces and the x-z plane
through the middle of the box, the grains as translucent spheres.

The pictures are drawn from the run's VTK files (:mod:`.vtk`) in a process of their own
(``python -m proppant_wf.results.render``, the frames as JSON on stdin): without a usable OpenGL (no display,
no EGL or OSMesa library) VTK may crash the process that renders, and that must never be ``pwf run``.
:func:`render_frames` returns why it drew nothing instead. Headless machines render through EGL with Mesa's
software rasterizer (Debian ``libegl1``, ``libgl1-mesa-dri``; ``scripts/install.sh`` installs them).
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

WINDOW = (1800, 820)  # pixels: two views side by side
FRAGMENT_COLOUR = "magenta"
TIMEOUT_BASE, TIMEOUT_PER_FRAME = 120.0, 60.0  # s: llvmpipe draws a 10 x 10 mm pack in a few seconds
_ANSI = re.compile(r"\x1b\[[0-9;]*m")


def render_frames(frames: list[dict[str, Any]], command: list[str] | None = None) -> str | None:
    """Draw each frame (``png``, ``title``, ``grains``, ``plates``, ``pore`` paths as str, ``coupled``) in a
    child process; ``None`` when every PNG is written, else one line saying why none or not all were.

    ``command``: the child (default ``python -m proppant_wf.results.render``)."""
    if os.environ.get("PWF_RENDER", "").lower() in ("0", "off", "no", "false"):
        return "PWF_RENDER is off"
    command = command or [sys.executable, "-m", "proppant_wf.results.render"]
    timeout = TIMEOUT_BASE + TIMEOUT_PER_FRAME * len(frames)
    try:
        proc = subprocess.run(command, input=json.dumps(frames), capture_output=True, text=True, timeout=timeout,
                              check=False)
    except subprocess.TimeoutExpired:
        return f"the renderer took more than {timeout:.0f} s"
    except OSError as exc:
        return f"the renderer could not start ({exc.strerror})"
    if proc.returncode == 0:
        return None
    return _reason(proc.returncode, proc.stderr)


def _reason(code: int, stderr: str) -> str:
    """One line for a renderer that failed: its own message, or what its signal means."""
    lines = [_ANSI.sub("", ln).strip() for ln in stderr.splitlines() if ln.strip()]
    ours = [ln.removeprefix("pwf-render: ") for ln in lines if ln.startswith("pwf-render: ")]
    if ours:
        return ours[-1]
    if code < 0:
        return (f"the renderer crashed (signal {-code}): no usable OpenGL; on Debian install libegl1 and "
                f"libgl1-mesa-dri (scripts/install.sh does)")
    return f"the renderer failed (exit {code}): {lines[-1][:200] if lines else 'no message'}"


def main() -> int:
    """The child: read the frames from stdin, draw each; exit 3 with a ``pwf-render:`` line on failure."""
    frames = json.loads(sys.stdin.read())
    try:
        import pyvista as pv
    except ImportError:
        print("pwf-render: pyvista is not installed (pip install 'proppant_wf[solvers]')", file=sys.stderr)
        return 3
    pv.OFF_SCREEN = True
    for frame in frames:
        png = Path(frame["png"])
        png.parent.mkdir(parents=True, exist_ok=True)
        tmp = png.with_name(f".{png.stem}.tmp{os.getpid()}.png")
        plotter = draw_frame(pv, frame)
        plotter.screenshot(str(tmp))
        plotter.close()
        if _blank(tmp):
            tmp.unlink()
            print("pwf-render: OpenGL drew an empty picture (no working driver)", file=sys.stderr)
            return 3
        tmp.replace(png)
    return 0


def _blank(path: Path) -> bool:
    """Whether a screenshot is one flat colour (what a window without a working context returns)."""
    from PIL import Image

    with Image.open(path) as image:
        extrema = image.convert("L").getextrema()
    return extrema[0] == extrema[1]


def _bar(title: str, x: float) -> dict[str, Any]:
    """Scalar bar settings: a horizontal bar along the bottom of its view, starting at ``x``."""
    return {"title": title, "vertical": False, "position_x": x, "position_y": 0.04, "width": 0.38,
            "height": 0.07, "title_font_size": 18, "label_font_size": 15, "n_labels": 5, "fmt": "%.3g",
            "color": "black"}


def draw_frame(pv: Any, frame: dict[str, Any]) -> Any:
    """The plotter of one frame (module docstring), ready for its screenshot."""
    plotter = pv.Plotter(off_screen=True, shape=(1, 2), window_size=WINDOW, border=False)
    plotter.set_background("white")
    grains = pv.read(frame["grains"])
    spheres = _spheres(pv, grains)
    plotter.subplot(0, 0)
    plates = pv.read(frame["plates"])
    _pack_view(pv, plotter, spheres, plates, bool(frame.get("coupled")))
    crushed = spheres["fragment_count"]
    caption = "grains by the load they carry" + (f", {crushed} fragments of crushed grains {FRAGMENT_COLOUR}"
                                                 if crushed else "") + "; top plate lifted off"
    plotter.add_text(f"{frame['title']}\n{caption}", position="upper_left", font_size=10, color="black")
    plotter.subplot(0, 1)
    if frame.get("pore"):
        _flow_view(pv, plotter, spheres, plates, pv.read(frame["pore"]))
    else:
        plotter.add_text("no flow stage at this step", position="upper_left", font_size=11, color="black")
        plotter.add_mesh(spheres["all"], color="lightgrey", smooth_shading=True)
        _camera(plotter)
    _labels_below(plotter)
    return plotter


def _spheres(pv: Any, grains: Any) -> dict[str, Any]:
    """Sphere glyphs of the grains (``all``), split into ``intact`` grains and ``fragments``."""
    sphere = pv.Sphere(radius=1.0, theta_resolution=28, phi_resolution=18)
    out = {"all": grains.glyph(geom=sphere, scale="radius", orient=False)}
    fragment = np.asarray(grains.point_data["fragment"], dtype=bool)
    out["fragment_count"] = int(fragment.sum())
    for name, keep in (("intact", ~fragment), ("fragments", fragment)):
        part = grains.extract_points(np.flatnonzero(keep), adjacent_cells=False) if keep.any() else None
        out[name] = part.glyph(geom=sphere, scale="radius", orient=False) if part is not None else None
    return out


def _contact_faces(plates: Any) -> Any:
    """The bottom plate's contact face: the surface cells of plate 0 whose points all lie above the middle of
    its body (the far face and the sides reach down to it)."""
    plate = plates.extract_cells(np.flatnonzero(np.asarray(plates.cell_data["plate"]) == 0))
    bottom = plate.extract_surface(algorithm="dataset_surface")
    z = np.asarray(bottom.points)[:, 2]
    return bottom.extract_points(z > 0.5 * (z.min() + z.max()), adjacent_cells=False)


def _pack_view(pv: Any, plotter: Any, spheres: dict[str, Any], plates: Any, coupled: bool) -> None:
    """Grains by load on the bottom contact face by von Mises stress (top plate lifted off)."""
    face = _contact_faces(plates)
    if coupled and "von_mises" in face.point_data:
        face.point_data["von Mises (MPa)"] = np.asarray(face.point_data["von_mises"]) / 1e6
        plotter.add_mesh(face, scalars="von Mises (MPa)", cmap="OrRd", smooth_shading=True,
                         scalar_bar_args=_bar("bottom plate: von Mises stress (MPa)", 0.06))
    else:
        plotter.add_mesh(face, color="silver", smooth_shading=True)
    if spheres["intact"] is not None:
        plotter.add_mesh(spheres["intact"], scalars="contact_force", cmap="viridis", smooth_shading=True,
                         scalar_bar_args=_bar("grain load (N)", 0.56))
    if spheres["fragments"] is not None:
        plotter.add_mesh(spheres["fragments"], color=FRAGMENT_COLOUR, smooth_shading=True)  # named in the caption
    _camera(plotter)


def _flow_view(pv: Any, plotter: Any, spheres: dict[str, Any], plates: Any, pore: Any) -> None:
    """A cut through the flow speed on the mid-plane between the faces (solid voxels left out), with the grains
    cut there and the bottom face below."""
    if "speed" not in pore.cell_data:
        plotter.add_text("no lattice-Boltzmann velocity field", position="upper_left", font_size=10, color="black")
        plotter.add_mesh(spheres["all"], color="lightgrey", smooth_shading=True)
        _camera(plotter)
        return
    fluid = pore.threshold(0.5, scalars="solid", invert=True)  # solid = 0: the pore space
    fluid.cell_data["speed (mm/s)"] = np.asarray(fluid.cell_data["speed"]) * 1e3
    x0, x1, y0, y1, z0, z1 = pore.bounds
    middle = (0.5 * (x0 + x1), 0.5 * (y0 + y1), 0.5 * (z0 + z1))
    cut = fluid.slice(normal="z", origin=middle)
    if cut.n_cells:
        plotter.add_mesh(cut, scalars="speed (mm/s)", cmap="turbo",
                         clim=(0.0, float(np.max(cut.cell_data["speed (mm/s)"]))),
                         scalar_bar_args=_bar("flow speed (mm/s)", 0.31))
    # opaque grains cut at the plane (translucent ones upset VTK's scalar-bar layout)
    below = (middle[0], middle[1], middle[2] - 0.3 * pore.spacing[2])  # the caps just under the cut: no z-fighting
    lower = spheres["all"].clip_closed_surface(normal=(0.0, 0.0, -1.0), origin=below)  # keeps the part below
    plotter.add_mesh(lower, color="gainsboro", smooth_shading=True, split_sharp_edges=True)
    plotter.add_mesh(_contact_faces(plates), color="silver")
    plotter.add_text("lattice Boltzmann: speed on the mid-plane between the faces,\nflow along x at a pressure "
                     "gradient of 1 kPa/m; grains cut at the plane", position="upper_left", font_size=10,
                     color="black")
    _camera(plotter)


def _labels_below(plotter: Any) -> None:
    """Put the horizontal scalar bars' numbers under the bar, clear of the title above it."""
    for actor in plotter.scalar_bars.values():
        actor.SetTextPositionToPrecedeScalarBar()


def _camera(plotter: Any, elevation: float = 48.0, azimuth: float = -25.0) -> None:
    """A view from above the front edge (degrees above the x-y plane, around z from -y), the box in frame."""
    bounds = np.asarray(plotter.bounds, dtype=float).reshape(3, 2)
    centre = bounds.mean(axis=1)
    el, az = np.radians(elevation), np.radians(azimuth)
    direction = np.array([np.sin(az) * np.cos(el), -np.cos(az) * np.cos(el), np.sin(el)])
    plotter.camera.focal_point = tuple(centre)
    plotter.camera.position = tuple(centre + 4.0 * float(np.ptp(bounds, axis=1).max()) * direction)
    plotter.camera.up = (0.0, 0.0, 1.0)
    plotter.reset_camera()
    # lift the scene clear of the colour bars along the bottom: move the camera down along its view-up
    camera = plotter.camera
    camera.OrthogonalizeViewUp()
    shift = -0.1 * float(np.ptp(bounds[:2], axis=1).max()) * np.asarray(camera.GetViewUp())
    camera.position = tuple(np.asarray(camera.position) + shift)
    camera.focal_point = tuple(np.asarray(camera.focal_point) + shift)


if __name__ == "__main__":
    sys.exit(main())
