"""The run's 3-D results: VTK XML files read back (pyvista, meshio) with every array, the run.pvd time series,
the off-screen pictures and the mid-plane flow maps, and a run that cannot render (one line, exit 0)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import h5py
import meshio
import numpy as np
import pytest
import pyvista as pv
from PIL import Image

from proppant_wf.case import from_dict
from proppant_wf.chain import grains as grain_sets
from proppant_wf.results import INCOMPLETE, render, vtk


def _stage(out: Path, prefix: str) -> Path:
    (found,) = sorted((out / "stages").glob(f"{prefix}-*"))
    return found


def _colours(path: Path) -> int:
    with Image.open(path) as image:
        return len(image.convert("RGB").getcolors(1 << 20) or [])


# -- a real tiny run (LIGGGHTS, lbmpy) ----------------------------------------------------------------------

@pytest.mark.solver
def test_run_pvd_is_one_series_of_grains_plates_and_pore_space(tiny_run):
    _, out, _ = tiny_run
    series = pv.PVDReader(str(out / "vtk" / "run.pvd"))
    assert series.time_values == pytest.approx([0.1, 13.8, 27.6])  # MPa: seating, then the closure pressures
    series.set_active_time_value(27.6)
    blocks = series.read()
    assert blocks.n_blocks == 3
    grains, plates, pore = blocks
    assert grains.n_points == pv.read(out / "vtk" / "grains_p2.vtp").n_points
    assert plates.n_cells == 2 and pore.n_cells == pv.read(out / "vtk" / "pore_p2.vti").n_cells
    series.set_active_time_value(0.1)
    seating = series.read()
    assert seating.n_blocks == 2 and seating[0].n_points == grains.n_points  # no flow stage at the seating step


@pytest.mark.solver
def test_grains_vtp_holds_radius_force_stress_and_fragment_flag(tiny_run):
    case_file, out, _ = tiny_run
    dem = _stage(out, "dem-p2") / "dem.npz"
    grains = pv.read(out / "vtk" / "grains_p2.vtp")
    with h5py.File(out / "results.h5") as h5:
        radius = h5["dem/p2/radius"][()]
    assert grains.n_points == radius.size and np.array_equal(grains["radius"], radius)
    with np.load(dem) as d:
        assert np.array_equal(grains.points, d["position"])
        assert np.array_equal(grains["grain_id"], d["grain_id"]) and np.array_equal(grains["force"], d["force"])
    import yaml

    expected = grain_sets.grain_set(dem, from_dict(yaml.safe_load(case_file.read_text())))
    assert np.allclose(grains["stress"].reshape(-1, 3, 3), expected.stress, rtol=1e-12, atol=0.0)
    assert np.allclose(grains["stress_oct"], expected.octahedral_shear_stress, rtol=1e-12, atol=0.0)
    assert np.all(grains["fragment"] == 0)  # nothing crushed
    loaded = grains["contact_force"] > 0
    assert loaded.any() and np.all(grains["contact_force"] >= 0)
    assert np.all(grains["stress_oct"][loaded] > 0)
    # the grains carry the closure force between the plates (and more where they press on each other)
    with np.load(dem) as d:
        assert grains["contact_force"].sum() >= 0.99 * float(d["plate_force"])


@pytest.mark.solver
def test_rigid_plates_vtu_reads_in_meshio(tiny_run):
    _, out, _ = tiny_run
    plates = meshio.read(out / "vtk" / "plates_p2.vtu")
    assert [c.type for c in plates.cells] == ["hexahedron"] and len(plates.cells[0].data) == 2
    assert plates.cell_data["plate"][0].tolist() == [0, 1]
    with np.load(_stage(out, "dem-p2") / "dem.npz") as d:
        faces = sorted(set(np.round(plates.points[:, 2], 15)))
        assert faces[1] == pytest.approx(float(d["bottom_z"])) and faces[2] == pytest.approx(float(d["top_z"]))
    assert np.all(pv.read(out / "vtk" / "plates_p2.vtu").compute_cell_sizes()["Volume"] > 0)


@pytest.mark.solver
def test_pore_vti_is_the_flow_stage_mask_with_a_darcy_consistent_velocity(tiny_run):
    _, out, _ = tiny_run
    flow = _stage(out, "flow-p2")
    pore = pv.read(out / "vtk" / "pore_p2.vti")
    mask = np.load(flow / "mask.npy")
    info = json.loads((flow / "flow.json").read_text())
    assert tuple(d - 1 for d in pore.dimensions) == mask.shape
    assert pore.spacing == pytest.approx((info["voxel"],) * 3)
    assert np.array_equal(pore["solid"].astype(bool), mask.ravel(order="F"))
    velocity = np.asarray(pore["velocity"], dtype=float)
    assert np.allclose(pore["speed"], np.linalg.norm(velocity, axis=1), rtol=1e-6)
    assert np.all(velocity[mask.ravel(order="F")] == 0.0)
    # Darcy: the mean velocity over the whole grid is k / mu * grad p, at the files' 1 kPa/m
    mu = 1e-3  # Pa s, the flow section's default viscosity
    assert velocity[:, 0].mean() == pytest.approx(info["backends"]["lbm"]["kx"] / mu * vtk.REFERENCE_GRADIENT,
                                                  rel=1e-5)
    # conductivity along x alone by default (flow.directions): no y solve, so no y field either
    assert "ky" not in info["backends"]["lbm"] and "velocity_along_y" not in pore.array_names
    # the grid lies between the plates, in the grains' frame
    with np.load(_stage(out, "dem-p2") / "dem.npz") as d:
        assert pore.bounds[4] == pytest.approx(float(d["bottom_z"]), abs=1e-12)
        assert pore.bounds[5] == pytest.approx(float(d["top_z"]), abs=0.5 * info["voxel"])


@pytest.mark.solver
def test_each_closure_pressure_has_a_rendering_and_a_flow_map(tiny_run):
    _, out, proc = tiny_run
    assert "renderings skipped" not in proc.stderr
    for tag in ("p1", "p2"):
        picture = out / "renders" / f"pack_{tag}.png"
        with Image.open(picture) as image:
            assert image.size == render.WINDOW
        assert _colours(picture) > 200  # shaded spheres and colour bars, not a blank window
        assert _colours(out / "maps" / f"flow_{tag}.png") > 50
    assert not (out / "renders" / "pack_seating.png").exists()
    assert not list((out / "vtk").glob("*.vtk"))  # the legacy ASCII files are gone


@pytest.mark.solver
def test_a_machine_without_opengl_gets_one_line_and_the_other_files(tiny_run):
    case_file, out, _ = tiny_run
    if any(Path(d, "libOSMesa.so.8").exists() for d in ("/usr/lib/x86_64-linux-gnu", "/usr/lib")):
        pytest.skip("OSMesa is installed here: the forced OSMesa window would render")
    for picture in (out / "renders").glob("*.png"):
        picture.unlink()
    (out / "results.key").unlink()
    # no OSMesa library: VTK's OSMesa window crashes the renderer's process (SIGSEGV), as on a bare machine
    env = dict(os.environ, VTK_DEFAULT_OPENGL_WINDOW="vtkOSOpenGLRenderWindow")
    cmd = [sys.executable, "-m", "proppant_wf.cli", "run", str(case_file), "--out", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
    assert proc.returncode == 0, proc.stderr
    notes = [ln for ln in proc.stderr.splitlines() if "renderings skipped" in ln]
    assert len(notes) == 1 and notes[0].startswith("pwf: note: 3-D renderings skipped: the renderer crashed")
    assert "Traceback" not in proc.stderr and (out / "results.csv").exists() and (out / "vtk" / "run.pvd").exists()
    assert not list((out / "renders").glob("*.png"))
    assert (out / "results.key").read_text().endswith(INCOMPLETE)
    # the next run on a machine that renders draws them (and nothing else reruns)
    again = subprocess.run(cmd, capture_output=True, text=True)
    assert again.returncode == 0 and "renderings skipped" not in again.stderr
    assert len(list((out / "renders").glob("pack_p*.png"))) == 2
    assert not (out / "results.key").read_text().endswith(INCOMPLETE)


# -- the pieces, without solvers ------------------------------------------------------------------------------

def test_renderer_failures_are_one_line():
    crash = [sys.executable, "-c", "import os; os.abort()"]
    assert render.render_frames([], crash).startswith("the renderer crashed (signal 6)")
    told = [sys.executable, "-c", "import sys; print('pwf-render: no pyvista here', file=sys.stderr); sys.exit(3)"]
    assert render.render_frames([], told) == "no pyvista here"
    assert render.render_frames([], [sys.executable, "-c", "pass"]) is None


def test_pwf_render_off_skips_the_pictures(monkeypatch):
    monkeypatch.setenv("PWF_RENDER", "off")
    assert render.render_frames([{"png": "never.png"}]) == "PWF_RENDER is off"


def test_fragments_are_flagged_and_contact_loads_summed(tmp_path):
    dem = {"grain_id": np.array([1, 2, 3, 7, 8]), "position": np.arange(15.0).reshape(5, 3) * 1e-4,
           "radius": np.full(5, 3e-4), "force": np.zeros((5, 3)), "closure_pressure": np.float64(1e7),
           "wall_contact_grain": np.array([1, 7]), "wall_contact_force": np.array([[0, 0, -10.0], [0, 0, 4.0]]),
           "pair_contact_ids": np.array([[1, 2, 0]]), "pair_contact_force": np.array([[0.0, 3.0, 4.0]])}
    cloud = vtk.grains_polydata(dem, np.zeros((5, 3, 3)), np.arange(5.0), pack_grains=3)
    vtk.save(cloud, tmp_path / "g.vtp")
    back = pv.read(tmp_path / "g.vtp")
    assert back["fragment"].tolist() == [0, 0, 0, 1, 1]
    assert back["contact_force"].tolist() == pytest.approx([7.5, 2.5, 0.0, 2.0, 0.0])
    assert back["stress"].shape == (5, 9) and back.n_points == 5


def test_deformed_plates_are_hexahedra_from_the_far_faces_to_the_contact_faces(tmp_path):
    n, h = 4, 5e-3
    f = np.linspace(0.0, 1e-3, n)
    u = np.zeros((n, n, 3))
    u[:, :, 2] = -1e-6
    data = {"face_x": f, "face_y": f, "used_shift_bottom": np.float64(0.0), "transducer_width": np.float64(6e-4),
            "bottom_face_u": u, "top_face_u": u, "bottom_von_mises": np.full((n, n), 2e7),
            "top_von_mises": np.full((n, n), 3e7)}
    vtk.save(vtk.deformed_plates_grid(data, h), tmp_path / "plates.vtu")
    mesh = meshio.read(tmp_path / "plates.vtu")
    assert len(mesh.cells[0].data) == 2 * (n - 1) ** 2
    grid = pv.read(tmp_path / "plates.vtu")
    assert np.all(grid.compute_cell_sizes()["Volume"] > 0)
    z, mises = grid.points[:, 2], grid["von_mises"]
    assert sorted(set(np.round(z, 12))) == pytest.approx([-h, -1e-6, 6e-4 + 1e-6, 6e-4 + h])
    assert np.all(mises[np.isclose(z, -1e-6)] == 2e7) and np.all(mises[np.isclose(z, 6e-4 + 1e-6)] == 3e7)
    assert np.all(mises[np.isclose(np.abs(z - 3e-4), 3e-4 + h)] == 0.0)  # the far faces
