"""The permeability stage: pore space of a compressed monolayer, k by both backends, conductivity units."""

from __future__ import annotations

import json

import numpy as np
import pytest

from proppant_wf.case import CaseError, units
from proppant_wf.chain.flow import stage as permeability
from tests.conftest import small_case


def fake_dem(path, spacing=0.6e-3, d=0.5e-3, width=0.46e-3, n=2):
    """A square array of spheres pressed between flat plates (what a DEM step leaves, for this stage)."""
    xy = (np.stack(np.meshgrid(np.arange(n), np.arange(n)), -1).reshape(-1, 2) + 0.5) * spacing
    centers = np.column_stack([xy, np.full(n * n, width / 2)])
    none = np.zeros((0, 3))  # no contacts recorded (the grain set of a pore_space hook reads them)
    np.savez(path, position=centers, radius=np.full(n * n, d / 2), bottom_z=0.0, top_z=width,
             grain_id=np.arange(1, n * n + 1), closure_pressure=0.0, wall_contact_grain=np.zeros(0, int),
             wall_contact_point=none, wall_contact_force=none, pair_contact_ids=np.zeros((0, 3), int),
             pair_contact_force=none)
    return n * spacing


@pytest.mark.solver
def test_both_backends_agree_and_conductivity_is_k_times_width(tmp_path):
    box = fake_dem(tmp_path / "dem.npz")
    case = small_case(plates={"length_x": f"{box * 1e3} mm", "length_y": f"{box * 1e3} mm"},
                      flow={"backend": "both", "voxel": "0.02 mm", "directions": ["x", "y"]})
    out = permeability.run_flow(tmp_path, case, tmp_path / "dem.npz")
    assert out["grid"] == [60, 60, 23]
    lbm, foam = out["backends"]["lbm"], out["backends"]["openfoam"]
    assert lbm["converged"] and foam["converged"]
    assert abs(out["backend_difference"]) < 0.05
    assert lbm["kx"] == pytest.approx(lbm["ky"], rel=1e-3)  # the square array is symmetric in x and y
    assert out["conductivity"] == pytest.approx(out["k"] * out["flow_height"])
    assert out["conductivity_mD_ft"] == pytest.approx(out["conductivity"] / (9.869233e-16 * 0.3048), rel=1e-6)
    assert out["conductivity_um2_cm"] == pytest.approx(out["conductivity"] / 1e-14, rel=1e-9)
    # the pore space: spheres cut by the plates (they overlap them by (d - w)/2 each)
    assert out["porosity"] == pytest.approx(1 - _cut_sphere_volume(0.25e-3, 0.23e-3) * 4 / (box**2 * 0.46e-3),
                                            abs=0.01)
    assert json.loads((tmp_path / "flow.json").read_text())["k"] == out["k"]


def _cut_sphere_volume(r, half_height):
    """Volume of a sphere of radius r between the planes z = -h and z = +h through its centre."""
    h = half_height
    return np.pi * (2 * h * r**2 - 2 * h**3 / 3)


@pytest.mark.parametrize("flow, field", [
    ({"backend": "lattice"}, "flow.backend"),
    ({"voxel": "1 mm"}, "flow.voxel"),
    ({"directions": ["z"]}, "flow.directions"),
    ({"tolerance": 1}, "flow.tolerance"),
    ({"colour": 1}, "flow.colour"),
    ({"threads": 0}, "flow.threads"),
    ({"target": "tpu"}, "flow.target"),
    ({"fit_voxel": "yes"}, "flow.fit_voxel"),
])
def test_invalid_flow_fields_are_refused(flow, field):
    with pytest.raises(CaseError) as err:
        permeability.controls(small_case(flow=flow))
    assert str(err.value).startswith(field) and "\n" not in str(err.value)


def test_unit_conversions_of_conductivity():
    one = units.parse("1 um2*cm", "conductivity", "c")
    assert units.convert(one, "mD*ft", "conductivity") == pytest.approx(1e-14 / (9.869233e-16 * 0.3048))


@pytest.mark.solver
@pytest.mark.parametrize("aperture_voxels", [20.625, 20.4])
def test_a_slit_between_whole_voxels_has_the_cubic_law_conductivity(tmp_path, aperture_voxels):
    # plates 20.4 nominal voxels apart: on the nominal grid a wall would move by 0.4 voxel (k w ~ h^3: 6 %)
    voxel, h = 0.02e-3, aperture_voxels * 0.02e-3
    np.savez(tmp_path / "dem.npz", position=np.zeros((0, 3)), radius=np.zeros(0), bottom_z=0.0, top_z=h)
    case = small_case(plates={"length_x": "1 mm", "length_y": "1 mm"},
                      flow={"voxel": f"{voxel * 1e3} mm", "directions": ["x"]})
    out = permeability.run_flow(tmp_path, case, tmp_path / "dem.npz")
    assert out["wall_misfit_voxels"] < 0.05
    assert out["porosity"] == pytest.approx(1.0, abs=0.05 / aperture_voxels)
    # k w = h^3 / 12 (with the TRT magic parameter's known +1/(2 N^2) on N layers)
    assert out["conductivity"] == pytest.approx(h**3 / 12, rel=0.01)


@pytest.mark.solver
def test_permeability_converges_with_resolution(tmp_path, capsys):
    # one pack (2 x 2 spheres of 0.5 mm pressed between plates 0.46 mm apart) at 12, 17 and 25 voxels/diameter;
    # measured 783 / 771 / 797 um2
    ks = []
    for voxel in (0.04e-3, 0.03e-3, 0.02e-3):
        stage = tmp_path / f"v{voxel * 1e6:.0f}"
        stage.mkdir()
        box = fake_dem(stage / "dem.npz")
        case = small_case(plates={"length_x": f"{box * 1e3} mm", "length_y": f"{box * 1e3} mm"},
                          flow={"voxel": f"{voxel * 1e3} mm", "directions": ["x"]})
        ks.append(permeability.run_flow(stage, case, stage / "dem.npz")["k"])
    with capsys.disabled():
        print("\nk at 0.04 / 0.03 / 0.02 mm voxels: " + " / ".join(f"{k * 1e12:.2f} um2" for k in ks))
    # the staircase error of the spheres is not monotone at 12-25 voxels per diameter (docs/flow.md: Zick-Homsy
    # +0.5 % at 20, -2.2 % at 40), so the bar is the spread: within 4 % of the finest
    assert np.max(np.abs(np.array(ks) / ks[-1] - 1)) < 0.04


def test_a_permeability_that_is_not_positive_is_refused_in_one_line():
    """A gap a few voxels across once gave a negative LB k (-6.7 mD*ft); it must stop the stage, not pass."""
    ok = {"lbm": {"k": 2e-10}, "openfoam": {"k": 2.1e-10}}
    permeability.check_resolved(ok, 20, 0.04e-3)
    for bad in (-3e-13, 0.0, float("nan")):
        with pytest.raises(permeability.FlowError) as err:
            permeability.check_resolved({"lbm": {"k": bad}}, 3, 0.04e-3)
        line = str(err.value)
        assert "\n" not in line and line.startswith("flow.voxel: lbm gave k = ") and "3 voxels high" in line
