"""Rough fracture faces on the coupled FE plates (issue 12 item 1): the FE face nodes found by index and moved to
the rough face, each contact's own FE response taken off the rough plate grid in its zone, the grids' Aitken
step and the refusal of FE face cells that cannot carry the rough grid; with LIGGGHTS and dolfinx (marker
``solver``) a 2.4 mm ceramic monolayer at 13.8 MPa on coupled sandstone plates, rough against smooth."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from proppant_wf import case as case_mod
from proppant_wf import mechanisms as mech_mod
from proppant_wf.case import CaseError
from proppant_wf.chain import coupling, rock
from proppant_wf.errors import RockInputError
from proppant_wf.physics import surfaces
from proppant_wf.workflow import pipeline
from proppant_wf.workflow.workspace import Workspace, atomic_save_npz
from tests.conftest import TINY_RUN

ROUGH = {"type": "self_affine", "rms": "30 um", "hurst": 0.8, "short_cutoff": "0.5 mm", "long_cutoff": "2.4 mm",
         "seed": 3}
SPEC = surfaces.SelfAffine(30e-6, 0.8, 0.5e-3, 2.4e-3)
LENGTH = 2.4e-3


def coupled(**sections) -> case_mod.Case:
    """The tiny monolayer on coupled FE plates (sandstone, 20 GPa) at 13.8 MPa, no flow stage."""
    return case_mod.from_dict(TINY_RUN | {"name": "rough_coupled", "closure_pressures": ["13.8 MPa"],
                                          "coupling": {"enabled": True}, "flow": {"enabled": False}} | sections)


def rough_faces(cells: int = 20) -> coupling.RoughFaces:
    x = np.linspace(0.0, LENGTH, cells + 1)
    bottom = surfaces.self_affine_face(SPEC, LENGTH, LENGTH, cells, 3)
    top = surfaces.self_affine_face(SPEC, LENGTH, LENGTH, cells, (3, 1))
    return coupling.RoughFaces(x, x, bottom.T, -top.T)


# -- the FE plate's rough face (numpy only) --------------------------------------------------------------------

def structured_nodes(nx: int, ny: int, nz: int, h: float, grading: float) -> np.ndarray:
    """The nodes of a structured graded box plate, as create_box + plate_mesh lay them out (any order)."""
    z = -rock.graded_depths(nz, h, grading)
    X, Y, Z = np.meshgrid(np.linspace(0.0, LENGTH, nx + 1), np.linspace(0.0, LENGTH, ny + 1), z, indexing="ij")
    return np.column_stack([X.ravel(), Y.ravel(), Z.ravel()])


def test_the_face_nodes_are_found_by_index_on_a_rough_graded_plate():
    nx = ny = 20
    h, faces = 5e-3, rough_faces(nx)
    xyz = structured_nodes(nx, ny, 15, h, grading=4.0)
    order = np.random.default_rng(0).permutation(len(xyz))  # dolfinx numbers nodes its own way
    xyz = xyz[order]
    face_x = face_y = faces.x
    flat_top, flat_bottom = rock.column_ends(xyz, face_x, face_y, 16)
    xyz[:, 2] = rock.rough_node_z(xyz, face_x, face_y, faces.bottom, h)
    top, bottom = rock.column_ends(xyz, face_x, face_y, 16)
    np.testing.assert_array_equal(top, flat_top)  # the same nodes as on the flat plate: selected by index
    np.testing.assert_array_equal(bottom, flat_bottom)
    np.testing.assert_array_equal(xyz[top][:, :, 2], faces.bottom)  # the contact face is the rough face, exactly
    np.testing.assert_array_equal(xyz[bottom][:, :, 2], -h)  # the far face stays where it is held
    # every layer keeps its thickness times 1 + height / h: no element degenerates, however thin its layer
    flat = structured_nodes(nx, ny, 15, h, grading=4.0)[order]
    by_column = np.lexsort((xyz[:, 2], np.rint(xyz[:, 1] / LENGTH * ny) * (nx + 1)
                            + np.rint(xyz[:, 0] / LENGTH * nx)))
    thick = np.diff(xyz[by_column, 2].reshape(-1, 16), axis=1)
    thick_flat = np.diff(flat[by_column, 2].reshape(-1, 16), axis=1)
    scale = 1.0 + faces.bottom.ravel() / h
    np.testing.assert_allclose(thick, thick_flat * scale[:, None], rtol=1e-9)
    assert thick.min() > 0.0
    with pytest.raises(rock.RockStageError, match="do not form 441 columns of 16"):
        rock.column_ends(xyz[1:], face_x, face_y, 16)  # a node missing: not a structured plate


def test_a_face_height_that_does_not_fit_the_plate_is_refused(tmp_path):
    base = dict(length_x=LENGTH, length_y=LENGTH, thickness=5e-3, cells=np.array([20, 20, 15]), youngs_modulus=20e9,
                poisson_ratio=0.25, contact_points=np.zeros((0, 2)), contact_forces=np.zeros((0, 3)),
                patch_radius=np.zeros(0))
    for height, message in ((np.zeros((20, 21)), r"face_height has shape \(20, 21\); the face nodes are \(21, 21\)"),
                            (np.full((21, 21), 3e-3), "face_height reaches 3.000e-03 m; allowed below half the "
                                                      "thickness"),
                            (np.full((21, 21), np.nan), "face_height holds non-finite values")):
        rock.write_rock_input(tmp_path, **base, face_height=height)
        with pytest.raises(RockInputError, match=message):
            rock._read_input(tmp_path / rock.INPUT_NAME)
    rock.write_rock_input(tmp_path, **base, face_height=rough_faces().bottom)
    np.testing.assert_array_equal(rock._read_input(tmp_path / rock.INPUT_NAME)["face_height"], rough_faces().bottom)


# -- the coupling's rough plate grids (numpy only) -------------------------------------------------------------

def gaussian_kernel(cells: int = 20, width: float = 0.3e-3) -> coupling.Kernel:
    x = np.linspace(0.0, LENGTH, cells + 1)
    X, Y = np.meshgrid(x, x)
    c = x[cells // 2]
    return coupling.Kernel(x, x, 1e-7 * np.exp(-((X - c) ** 2 + (Y - c) ** 2) / width**2), c, c, 0.0, 0.0)


def test_each_contacts_own_response_comes_off_the_rough_grid_in_its_zone_only():
    kernel = gaussian_kernel()
    x = kernel.face_x
    points = np.array([[0.6e-3, 0.6e-3], [1.8e-3, 1.2e-3]])
    normal = np.array([10.0, 20.0])
    near = np.array([[0.6e-3, 1.9e-3]])  # an unloaded grain near the plate
    own = coupling.own_response_grid(x, x, points, normal, near, kernel, LENGTH, LENGTH)
    X, Y = np.meshgrid(x, x)
    dist = [np.hypot(*(np.stack([X - p[0], Y - p[1]]) - LENGTH * np.round(np.stack([X - p[0], Y - p[1]]) / LENGTH)))
            for p in (*points, *near)]
    owner = np.argmin(dist, axis=0)
    for k in range(2):
        mine = owner == k
        expected = normal[k] * kernel.response(points[k, 0], points[k, 1], X[mine], Y[mine])
        np.testing.assert_allclose(own[mine], expected, rtol=1e-12, atol=0.0)
        assert expected.max() > 0.5 * normal[k] * 1e-7  # the contact's dimple is in its zone
    assert np.all(own[owner == 2] == 0.0)  # the unloaded grain's zone keeps the FE field (the others' dimples)
    assert np.all(coupling.own_response_grid(x, x, np.zeros((0, 2)), np.zeros(0), near, kernel, LENGTH,
                                             LENGTH) == 0.0)


def test_the_grids_aitken_step_is_the_patches_one():
    shape = (3, 3)
    rng = np.random.default_rng(1)
    x = coupling.PlateGrids(rng.normal(size=shape), rng.normal(size=shape))
    g = coupling.PlateGrids(rng.normal(size=shape), rng.normal(size=shape), 1.0, 2.0)
    first, omega, r1 = coupling.relax_grids(x, g, None, 1.0, 1.0, auto=False)
    np.testing.assert_allclose(first.bottom, g.bottom, rtol=0.0, atol=1e-15)  # the first step takes G(x)
    assert (omega, first.shift_top) == (1.0, 2.0)
    g2 = coupling.PlateGrids(g.bottom + 0.1, g.top - 0.2)
    nxt, omega2, r2 = coupling.relax_grids(first, g2, r1, 1.0, 1.0, auto=True)
    d = r2 - r1
    assert omega2 == pytest.approx(np.clip(-r1 @ d / (d @ d), 0.05, 2.0), rel=1e-12)
    np.testing.assert_allclose(nxt.top, first.top + omega2 * (g2.top - first.top), rtol=1e-12)


def test_the_run_faces_come_from_initial_faces_npz_with_the_top_face_mirrored(tmp_path):
    inner = Workspace(tmp_path / "coupling")
    assert coupling.run_faces(inner) is None  # no file: flat faces
    x = np.linspace(0.0, LENGTH, 21)
    atomic_save_npz(tmp_path / "initial_faces.npz", x=x, y=x, bottom=np.zeros((21, 21)), top=np.zeros((21, 21)))
    assert coupling.run_faces(inner) is None  # flat faces: the patch plates of before
    bottom = surfaces.self_affine_face(SPEC, LENGTH, LENGTH, 20, 3)
    top = surfaces.self_affine_face(SPEC, LENGTH, LENGTH, 20, (3, 1))
    atomic_save_npz(tmp_path / "initial_faces.npz", x=x, y=x, bottom=bottom, top=top)
    faces = coupling.run_faces(inner)
    np.testing.assert_array_equal(faces.bottom, bottom.T)
    np.testing.assert_array_equal(faces.top, -top.T)
    assert faces.cells == (20, 20)


def test_fe_face_cells_that_cannot_carry_the_rough_grid_are_refused_in_one_line():
    case = coupled(surface=ROUGH, coupling={"enabled": True, "cells": [6, 6, 4]})
    with pytest.raises(CaseError) as err:
        coupling.settings(case, rough_faces())
    assert str(err.value) == ("coupling.cells: [6, 6, 4] cannot carry the rough faces' 20 x 20 plate grid; "
                              "allowed: auto or [20, 20, nz]")
    assert coupling.settings(coupled(surface=ROUGH, coupling={"enabled": True, "cells": [20, 20, 4]}),
                             rough_faces()).cells == (20, 20, 4)
    assert coupling.settings(coupled(surface=ROUGH), rough_faces()).cells == (20, 20, 15)  # auto: 1/3 mm in z


def test_rough_faces_on_coupled_plates_are_no_longer_refused():
    for case in (coupled(surface=ROUGH), coupled(mechanisms={"roughness": {}})):
        plan = mech_mod.chain_plan(case)
        assert case.coupling.enabled and plan.left_out == ()


# -- the real chain (LIGGGHTS, dolfinx) ------------------------------------------------------------------------

@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The tiny monolayer at 13.8 MPa on coupled plates, rough and smooth (~40 s and ~20 s)."""
    if shutil.which("liggghts") is None:
        pytest.fail("LIGGGHTS is not installed: run scripts/install.sh (the tests need the real solver)")
    root = tmp_path_factory.mktemp("rough_coupled")
    out = {}
    for name, sections in (("rough", {"surface": ROUGH}), ("smooth", {})):
        case = coupled(name=name, **sections)
        out[name] = (case, pipeline.run(case, root / name, pipeline.Progress(quiet=True)))
    return out


def final(result) -> dict[str, np.ndarray]:
    with np.load(result.steps[-1].path(coupling.ROCK_OUTPUT)) as c:
        return {k: c[k] for k in c.files}


@pytest.mark.solver
def test_a_coupled_run_with_rough_faces_finishes_with_its_faces_roughness(runs):
    from proppant_wf import results

    case, result = runs["rough"]
    (row,) = results.rows(result)
    assert row["quasi_static"] and row["coupling_converged"]
    bottom, top = pipeline.surface_faces(case)
    x = np.linspace(0.0, LENGTH, bottom.shape[0])
    initial = {"bottom": surfaces.roughness(x, x, bottom.T).ra, "top": surfaces.roughness(x, x, -top.T).ra}
    for plate in ("bottom", "top"):
        assert row[f"initial_Ra_{plate}_mm"] == pytest.approx(initial[plate] * 1e3, rel=1e-9)
        # the deformed face is the rough face plus the FE field: at 13.8 MPa on 20 GPa rock (a ~10 um field on a
        # 30 um RMS face) its Ra stays near the initial one, where a flattened face would lose most of it
        assert row[f"Ra_{plate}_mm"] == pytest.approx(initial[plate] * 1e3, rel=0.2)


@pytest.mark.solver
def test_the_fe_face_nodes_carry_the_rough_heights_of_the_generator(runs):
    case, result = runs["rough"]
    cells = case.dem.plate_cells
    c = final(result)
    bottom = surfaces.self_affine_face(SPEC, LENGTH, LENGTH, cells, 3)
    top = surfaces.self_affine_face(SPEC, LENGTH, LENGTH, cells, (3, 1))
    assert c["bottom_face_height"].shape == (cells + 1, cells + 1)  # the FE face grid is the plate grid
    np.testing.assert_allclose(c["bottom_face_height"], bottom.T, rtol=0.0, atol=1e-12 * SPEC.rms)
    np.testing.assert_allclose(c["top_face_height"], -top.T, rtol=0.0, atol=1e-12 * SPEC.rms)
    # face_u holds the deformed face: the rough heights plus the FE displacement, pressed into the plate
    u = c["bottom_face_u"][:, :, 2] - c["bottom_face_height"]
    assert np.all(u < 0.0) and float(np.ptp(u)) < 0.5 * SPEC.rms


def far_from_contacts(c: dict[str, np.ndarray], plate: str, reach: float) -> np.ndarray:
    X, Y = np.meshgrid(c["face_x"], c["face_y"])
    far = np.ones(X.shape, bool)
    for px, py in c[f"{plate}_contact_xy"]:
        dx, dy = X - px, Y - py
        far &= np.hypot(dx - LENGTH * np.round(dx / LENGTH), dy - LENGTH * np.round(dy / LENGTH)) > reach
    return far


@pytest.mark.solver
def test_the_coupled_rough_face_is_not_flattened(runs):
    """The DEM plate after the coupling (the grid the last DEM step ran with and the next one) is the rough face
    plus the FE field less each contact's own response: away from the contacts (farther than half a grain) its
    RMS height is the initial face's within 20 % (the FE field at 13.8 MPa spans ~10 um against the face's
    30 um), and what it adds to the rough face is a smooth field, not a flattening (flat patches per grain, the
    plates of smooth faces, built from the same run: 0.71 and 0.82 of the face's RMS off it, correlation 0.76 and
    0.61)."""
    _, result = runs["rough"]
    c = final(result)
    ran = coupling.read_dem_step(result.steps[-1].directory).grids
    assert ran is not None
    for plate, sign in (("bottom", 1.0), ("top", -1.0)):
        initial = sign * c[f"{plate}_face_height"]  # DEM frame heights (the top face's along +z)
        far = far_from_contacts(c, plate, 0.3e-3)
        assert far.sum() > 0.6 * far.size
        for grid in (c[f"next_{plate}_grid"], ran.of(plate)):
            rq0, rq = np.std(initial[far]), np.std(grid[far])
            assert rq == pytest.approx(rq0, rel=0.2)
            assert np.std(grid[far] - initial[far]) < 0.3 * rq0
            assert np.corrcoef(grid[far], initial[far])[0, 1] > 0.95


@pytest.mark.solver
def test_rough_faces_keep_a_coupled_monolayer_wider_than_smooth_ones(runs):
    """The paper's finding (Figs. 9-12) on coupled plates: at the same closure pressure the rough faces keep the
    monolayer wider (measured: 0.765 mm against 0.707 mm at 13.8 MPa) and the load on more wall contacts."""
    from proppant_wf import results

    (rough,), (smooth,) = results.rows(runs["rough"][1]), results.rows(runs["smooth"][1])
    assert rough["coupling_converged"] and smooth["coupling_converged"]
    assert rough["width_mm"] > smooth["width_mm"] + 0.02
    assert rough["top_plate_contacts"] > smooth["top_plate_contacts"]
