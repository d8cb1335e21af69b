"""Coupling of the FE rock plates to the DEM (docs/coupling.md).

Without a solver: the plate patches, contact merging, the kernel model, the width at the target force, the
Aitken step and the case section. With LIGGGHTS and dolfinx (marker ``solver``): (b) a regular square array
of equal spheres between elastic plates against the analytic reference at E = 1 and 20 GPa, (c) the coupling
converges and its history is consistent, (d, ``slow``) on a small monolayer the embedment grows with the
closure pressure and falls with the rock modulus.
"""

from __future__ import annotations

import dataclasses
import shutil

import numpy as np
import pytest

from proppant_wf import case as case_mod
from proppant_wf.chain import coupling, dem
from proppant_wf.chain.pack import Pack
from proppant_wf.physics.hertz import effective_modulus, hertz_approach
from proppant_wf.workflow import pipeline
from tests.conftest import small_case

# the coupling's tests need no permeability stage (tests/test_run.py runs the whole chain)
NO_FLOW = {"enabled": False}

# 4 zeta(1/2) beta(1/2): the regularised lattice sum of 1/|n| over the square lattice (Epstein zeta Z(1/2))
SQUARE_LATTICE_SUM = -3.900264920001956

# ----------------------------------------------------------------------------------------------- no solver


def _triangle_areas(tris: np.ndarray) -> np.ndarray:
    u, v = tris[:, 1, :2] - tris[:, 0, :2], tris[:, 2, :2] - tris[:, 0, :2]
    return 0.5 * (u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0])


def _containing(tris: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Indices of the triangles whose interior contains p (strictly, 1e-9 relative margin)."""
    a, b, c = tris[:, 0, :2], tris[:, 1, :2], tris[:, 2, :2]

    def side(p0, p1):
        return (p1[:, 0] - p0[:, 0]) * (p[1] - p0[:, 1]) - (p1[:, 1] - p0[:, 1]) * (p[0] - p0[:, 0])

    scale = 1e-9 * np.abs(_triangle_areas(tris))
    return np.flatnonzero((side(a, b) > scale) & (side(b, c) > scale) & (side(c, a) > scale))


def test_patches_tile_the_periodic_box_once_at_each_grains_height():
    rng = np.random.default_rng(5)
    lx, ly = 2.4e-3, 3.0e-3
    points = rng.uniform(0, 1, (40, 2)) * [lx, ly]
    points[:3] = [[1e-7, 1.5e-3], [lx - 1e-7, 0.2e-3], [0.0, 0.0]]  # on and next to the seams
    heights = rng.uniform(-20e-6, 20e-6, 40)
    tris = dem.patch_triangles(points, heights, lx, ly, z0=0.5e-3)
    areas = _triangle_areas(tris)
    assert np.all(areas > 0)  # counter-clockwise from +z, like write_plate_stl
    assert areas.sum() == pytest.approx(lx * ly, rel=2e-3)  # pieces below 1 % of a cell are dropped
    assert np.all(tris[:, :, 0] >= 0) and np.all(tris[:, :, 0] <= lx) and np.all(tris[:, :, 1] <= ly)
    assert np.all(np.ptp(tris[:, :, 2], axis=1) == 0)  # every patch is flat
    for k in (5, 17, 33):
        inside = _containing(tris, points[k])
        assert inside.size == 1, "a grain's point lies inside exactly one triangle, off every fan edge"
        assert tris[inside[0], 0, 2] == pytest.approx(0.5e-3 + heights[k])
    assert np.allclose(dem.patch_height_at(points, heights, lx, ly, points[5:8]), heights[5:8])
    # periodic: a point just across the seam is in the same cell as its neighbour on the other side
    assert dem.patch_height_at(points, heights, lx, ly, np.array([[lx - 1e-9, 1.5e-3]]))[0] == heights[0]


def test_regular_array_patches_avoid_the_grain_points():
    g = (np.arange(4) + 0.5) * 0.6e-3
    points = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    tris = dem.patch_triangles(points, np.zeros(16), 2.4e-3, 2.4e-3)
    assert all(_containing(tris, p).size == 1 for p in points)


def test_contacts_of_one_grain_are_merged():
    lx = ly = 2.0e-3
    points = np.array([[0.01e-3, 1.0e-3], [1.99e-3, 1.0e-3], [0.5e-3, 0.5e-3]])  # grain 7 straddles the seam
    forces = np.array([[0.0, 0.0, -3.0], [0.0, 0.0, -1.0], [0.1, 0.0, -2.0]])
    xy, total, grains = coupling.merge_grain_contacts(points, forces, np.array([7, 7, 2]), lx, ly)
    assert grains.tolist() == [2, 7]
    assert np.allclose(total, [[0.1, 0.0, -2.0], [0.0, 0.0, -4.0]])
    # force-weighted mean across the seam: 3/4 at +0.01 mm, 1/4 at -0.01 mm -> +0.005 mm
    assert xy[1, 0] == pytest.approx(0.005e-3, abs=1e-8)  # circular mean: linear to 0.1 %
    assert xy[1, 1] == pytest.approx(1.0e-3)


def test_kernel_moves_and_scales_the_centre_response():
    x = np.linspace(0.0, 4e-3, 9)  # 0.5 mm cells, centre node at 2 mm
    xx, yy = np.meshgrid(x, x)
    depression = 1e-7 * np.exp(-((xx - 2e-3) ** 2 + (yy - 2e-3) ** 2) / (0.8e-3) ** 2)
    g_half, g_quarter = 0.95, 0.97
    a = 1.0 - g_half
    kernel = coupling.Kernel(x, x, depression, 2e-3, 2e-3, a, 1.0 - 0.5 * a - g_quarter)
    assert kernel.self_node == pytest.approx(1e-7)
    # sub-cell factor: the measured values at a quarter and half cell, and the product rule in x and y
    assert kernel.self_compliance(np.array([1.125e-3]), np.array([3e-3]))[0] == pytest.approx(g_quarter * 1e-7)
    assert kernel.self_compliance(np.array([1.25e-3]), np.array([1.25e-3]))[0] == pytest.approx(g_half**2 * 1e-7)
    # a load at another node: the centre response moved there
    r = kernel.response(np.array([1.0e-3]), np.array([1.5e-3]), np.array([1.5e-3]), np.array([1.5e-3]))
    assert r[0] == pytest.approx(depression[4, 5])
    assert kernel.response(np.array([0.0]), np.array([0.0]), np.array([3.9e-3]), np.array([0.0]))[0] == 0.0


def test_width_at_target_follows_the_last_slope():
    # z falls linearly with the force: 1 um per 10 N
    servo = np.array([[2000, 980.0, 700.2e-6, 0, 0, 0], [4000, 990.0, 700.1e-6, 0, 0, 0]])
    assert dem.width_at_target(servo, 1000.0) == pytest.approx(700.0e-6, abs=1e-12)
    # a slope of the wrong sign (dynamics, not compliance): no correction
    wrong = servo.copy()
    wrong[1, 2] = 700.3e-6
    assert dem.width_at_target(wrong, 1000.0) == pytest.approx(700.3e-6)
    # never more than twice the last change
    assert dem.width_at_target(servo, 1100.0) == pytest.approx(700.1e-6 - 0.2e-6)
    assert dem.width_at_target(servo[:1], 1000.0) == pytest.approx(700.2e-6)


def _plates(bottom: np.ndarray, top: np.ndarray) -> dem.PlateMeshes:
    return dem.PlateMeshes(np.zeros((len(bottom), 2)), bottom, np.zeros((len(top), 2)), top)


def test_aitken_relaxation_solves_a_linear_map_in_one_step():
    """For x -> c + lambda (x - c), omega = 1 / (1 - lambda): the relaxed step lands on c, also where the
    plain iteration diverges (lambda = -3, grains trading load through a soft plate)."""
    rng = np.random.default_rng(2)
    fixed = {"bottom": rng.normal(size=6), "top": rng.normal(size=6)}
    grains = {"bottom": np.arange(6), "top": np.arange(6)}
    for lam in (0.4, -0.8, -3.0):
        def step(p: dem.PlateMeshes, lam: float = lam) -> dem.PlateMeshes:
            return _plates(fixed["bottom"] + lam * (p.bottom_heights - fixed["bottom"]),
                           fixed["top"] + lam * (p.top_offsets - fixed["top"]))
        x0 = _plates(np.zeros(6), np.zeros(6))
        x1, omega0, r0 = coupling.relax(x0, grains, step(x0), grains, None, 1.0, 1.0, False)
        assert omega0 == 1.0 and np.allclose(x1.bottom_heights, step(x0).bottom_heights)
        x2, omega1, _ = coupling.relax(x1, grains, step(x1), grains, r0, omega0, omega0, True)
        assert omega1 == pytest.approx(1.0 / (1.0 - lam))
        assert np.allclose(x2.bottom_heights, fixed["bottom"]) and np.allclose(x2.top_offsets, fixed["top"])
    # a grain that appears takes its new height as it is
    grains2 = {"bottom": np.arange(7), "top": np.arange(6)}
    out = dem.PlateMeshes(np.zeros((7, 2)), np.arange(7.0), np.zeros((6, 2)), np.zeros(6))
    x, _, _ = coupling.relax(_plates(np.zeros(6), np.zeros(6)), grains, out, grains2, None, 1.0, 0.5, False)
    assert np.allclose(x.bottom_heights, [0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 6.0])


def test_coupling_section_of_the_case():
    c = case_mod.from_dict({})
    assert c.coupling.enabled and c.coupling.tolerance == pytest.approx(0.1e-6)
    assert c.coupling.rock_cells(c.plates) == (30, 30, 15)  # the paper's mesh on the paper's plate
    c = case_mod.from_dict({"plates": {"length_x": "2.4 mm", "length_y": "4 mm"},
                            "coupling": {"tolerance": "0.05 um", "support": "free_sides", "max_iterations": 4}})
    assert c.coupling.rock_cells(c.plates) == (7, 12, 15) and c.coupling.support == "free_sides"
    assert not case_mod.from_dict({"coupling": False}).coupling.enabled
    for bad, field in (({"cells": [10, 10]}, "coupling.cells"), ({"support": "glued"}, "coupling.support"),
                       ({"tolerance": 0.1}, "coupling.tolerance"), ({"warp": 1}, "coupling.warp"),
                       ({"relaxation": 2.0}, "coupling.relaxation"), ({"enabled": "yes"}, "coupling.enabled")):
        with pytest.raises(case_mod.CaseError) as err:
            case_mod.from_dict({"coupling": bad})
        assert str(err.value).startswith(field + ":")
    # a case file cannot name the rock stage's interpreter (issue 16): PWF_DOLFINX_PYTHON does
    with pytest.raises(case_mod.CaseError, match=r"^coupling\.python: .*PWF_DOLFINX_PYTHON"):
        case_mod.from_dict({"coupling": {"python": "/opt/py/bin/python3"}})
    assert "python" not in coupling.hashed_inputs(case_mod.from_dict({}))["coupling"]


# ---------------------------------------------------------------------------------------- real solvers


def _array_case(youngs_modulus: float, pressure: str, n: int, spacing: float, diameter: float, cells: list[int]):
    length = n * spacing
    case = small_case(rock={"preset": "sandstone_2h", "youngs_modulus": f"{youngs_modulus / 1e9} GPa"},
                      plates={"length_x": f"{length * 1e3} mm", "length_y": f"{length * 1e3} mm", "thickness": "5 mm"},
                      proppant={"type": "ceramic", "diameter": f"{diameter * 1e3} mm"}, closure_pressures=[pressure],
                      coupling={"cells": cells, "support": "confined"},
                      # 0.1 MPa on this exact lattice at 20 GPa: the servo reports a wrong force and never holds
                      dem={"seating_pressure": "1 MPa"})
    xy = (np.stack(np.meshgrid(np.arange(n), np.arange(n)), -1).reshape(-1, 2) + 0.5) * spacing
    r = np.full(n * n, diameter / 2)
    return case, Pack(np.column_stack([xy, r]), r, length, length, top=diameter)


@pytest.mark.solver
@pytest.mark.parametrize("youngs_modulus", [1e9, 20e9])
def test_square_array_between_elastic_plates_matches_the_analytic_reference(tmp_path, needs_liggghts,
                                                                             youngs_modulus):
    """(b) Equal spheres on a square lattice (spacing s) between confined elastic plates, far faces held.

    Transducer width reduction = 2 Hertz approach (sphere on a half-space, E* of grain and rock)
    + 2 kappa p h / E (uniaxial strain of the plate bodies) + 2 F (1 - nu^2) Z / (pi E s): the last term is
    the displacement that the other contacts of the lattice add at each contact, relative to the mean
    (Z = 4 zeta(1/2) beta(1/2) = -3.900); it is exact linear elasticity for a periodic array of point loads on a
    half-space and the plate is 8 spacings thick. Without it (the two-term reference) the answer is 5-10 % off.
    """
    n, spacing, diameter, p = 4, 0.6e-3, 0.5e-3, 13.8e6
    case, pack = _array_case(youngs_modulus, "13.8 MPa", n, spacing, diameter, [12, 12, 15])
    result = pipeline.run(case, tmp_path, pipeline.Progress(quiet=True), pack=pack)
    info = result.steps[-1].info
    assert info["held"] and info["coupling_converged"]
    grain, rock, h = case.proppant, case.rock, case.plates.thickness
    force = p * spacing**2
    hertz = float(hertz_approach(force, diameter / 2, effective_modulus(
        grain.youngs_modulus, grain.poisson_ratio, rock.youngs_modulus, rock.poisson_ratio)))
    nu = rock.poisson_ratio
    body = (1 + nu) * (1 - 2 * nu) / (1 - nu) * p * h / rock.youngs_modulus
    lattice = force * (1 - nu**2) * SQUARE_LATTICE_SUM / (np.pi * rock.youngs_modulus * spacing)
    transducer = diameter - info["transducer_width"]
    aperture = diameter - info["aperture"]
    assert transducer == pytest.approx(2 * hertz + 2 * body + 2 * lattice, rel=0.03)
    assert transducer == pytest.approx(2 * hertz + 2 * body, rel=0.10)  # the two-term reference of issue 3
    # the aperture excludes the body compression: what is left is the local part (Hertz + neighbours)
    assert aperture == pytest.approx(2 * hertz + 2 * lattice, rel=0.05)
    assert transducer - aperture == pytest.approx(2 * body, rel=1e-6)  # faces' mean moved by kappa p h / E each
    with np.load(result.steps[-1].path(coupling.HISTORY_OUTPUT)) as hist:
        assert np.all(hist["multi_contacts"] == 0)  # each grain touches one triangle of each plate
    with np.load(result.steps[-1].path(coupling.ROCK_OUTPUT)) as c:
        forces = -c["top_contact_force"][:, 2]
        assert forces.size == n * n and np.ptp(forces) < 0.02 * forces.mean()  # symmetric: equal loads


@pytest.mark.solver
def test_coupling_converges_and_keeps_its_history(tmp_path, needs_liggghts):
    """(c) On a small monolayer (E = 1 GPa): the last two iterations' widths differ by less than the
    tolerance, the history is complete, and an unchanged rerun recomputes nothing."""
    case = small_case(rock="sandstone_21d", closure_pressures=["13.8 MPa"], flow=NO_FLOW)
    result = pipeline.run(case, tmp_path / "run", pipeline.Progress(quiet=True))
    for record in (result.seating, result.steps[0]):
        hist = coupling.load_history(record)
        assert bool(hist["converged"]) and str(hist["reason"]) == "tolerance"
        widths = hist["aperture"]
        assert len(widths) >= 2 and abs(widths[-1] - widths[-2]) < case.coupling.tolerance
        assert np.allclose(hist["width_change"][1:], np.abs(np.diff(widths)))
        # the residual is the width change of a full step (the relaxed step was omega of it)
        assert np.allclose(hist["residual"][1:], hist["width_change"][1:] / np.minimum(1.0, hist["relaxation"][1:]))
        assert hist["residual"][-1] < case.coupling.tolerance
        assert np.all(hist["held"]) and np.all(hist["plate_force"] > 0)
        assert record.info["coupling_iterations"] == len(widths)
        assert record.info["aperture"] == pytest.approx(widths[-1])
    with np.load(result.steps[0].path(coupling.ROCK_OUTPUT)) as c:
        # Betti: each face's mean moved by kappa p h / E (uniaxial strain, rollers), exactly
        nu, e, h = case.rock.poisson_ratio, case.rock.youngs_modulus, case.plates.thickness
        body = (1 + nu) * (1 - 2 * nu) / (1 - nu) * 13.8e6 * h / e
        assert -float(c["top_mean_uz"]) == pytest.approx(body, rel=1e-9)
        assert float(c["aperture"]) - float(c["transducer_width"]) == pytest.approx(2 * body, rel=1e-9)
        # the FE was loaded with exactly the target force
        assert -c["bottom_contact_force"][:, 2].sum() == pytest.approx(float(c["target_force"]), rel=1e-12)
        assert np.all(c["top_own"] > 0) and np.all(c["top_embedded_uz"] < c["top_contact_surface"])
    stamps = {p: p.stat().st_mtime_ns for p in (tmp_path / "run").rglob("*.npz")}
    again = pipeline.run(case, tmp_path / "run", pipeline.Progress(quiet=True))
    assert again.steps[0].cached and again.seating.cached
    assert {p: p.stat().st_mtime_ns for p in (tmp_path / "run").rglob("*.npz")} == stamps


@pytest.mark.solver
def test_a_killed_coupling_resumes_at_its_iteration(tmp_path, needs_liggghts):
    """The iterations are cached stages of their own: losing the per-pressure stage loses no solve."""
    case = small_case(rock="sandstone_21d", closure_pressures=["13.8 MPa"], coupling={"max_iterations": 3},
                      flow=NO_FLOW)
    first = pipeline.run(case, tmp_path, pipeline.Progress(quiet=True))
    shutil.rmtree(first.steps[0].directory)  # as if killed before the pressure's stage was done
    messages: list[str] = []
    progress = pipeline.Progress(quiet=True)
    progress.note = messages.append  # type: ignore[method-assign]
    second = pipeline.run(case, tmp_path, progress)
    assert not second.steps[0].cached
    assert messages and all("reused" in m for m in messages if m.startswith("coupling p1"))
    assert second.steps[0].info["aperture"] == first.steps[0].info["aperture"]


@pytest.mark.solver
@pytest.mark.slow
def test_embedment_grows_with_pressure_and_falls_with_rock_modulus(tmp_path, needs_liggghts):
    """(d) The paper's trends on a small monolayer: embedment depth up with closure pressure at every modulus,
    down with the rock's Young's modulus at every pressure (0.5, 1, 5, 20 GPa)."""
    from proppant_wf import results

    depths = {}
    for e in (0.5e9, 1e9, 5e9, 20e9):
        case = small_case(rock={"preset": "sandstone_2h", "youngs_modulus": f"{e / 1e9} GPa"},
                          closure_pressures=["13.8 MPa", "41.4 MPa"], flow=NO_FLOW)
        result = pipeline.run(case, tmp_path / f"e{e / 1e9:g}", pipeline.Progress(quiet=True))
        table = results.rows(result)
        depths[e] = [row["embedment_depth_mm"] for row in table]
        assert all(row["coupling_converged"] for row in table), (e, table)
        assert all(row["Ra_top_mm"] > 0 for row in table)
    for e, d in depths.items():
        assert d[1] > d[0] > 0, (e, d)
    for k in range(2):
        column = [depths[e][k] for e in sorted(depths)]
        assert all(a > b for a, b in zip(column, column[1:], strict=False)), column


def test_with_rock_changes_only_the_modulus():
    case = small_case()
    soft = coupling.with_rock(case, 0.5e9)
    assert soft.rock.youngs_modulus == 0.5e9 and dataclasses.replace(soft, rock=case.rock) == case
