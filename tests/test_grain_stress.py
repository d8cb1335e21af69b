"""Per-grain stress from all contacts (paper Eqs. 3-4): analytic cases and the average-stress theorem on a
real LIGGGHTS pack."""

from __future__ import annotations

import math

import numpy as np
import pytest

from proppant_wf.chain import grains
from proppant_wf.mechanisms import crushing
from proppant_wf.physics.grain_stress import grain_stress, octahedral_shear_stress
from proppant_wf.workflow import pipeline
from tests.conftest import small_case


def test_a_grain_squeezed_between_two_plates():
    r, f = 0.3e-3, 10.0
    stress = grain_stress(np.array([7]), np.array([[1e-3, 1e-3, r]]), np.array([r]), wall_grain=np.array([7, 7]),
                          wall_point=np.array([[1e-3, 1e-3, 2 * r], [1e-3, 1e-3, 0.0]]),
                          wall_force=np.array([[0, 0, -f], [0, 0, f]]), pair_ids=np.zeros((0, 2), int),
                          pair_force=np.zeros((0, 3)), box_x=2e-3, box_y=2e-3)
    expected = -2 * r * f / (4 / 3 * math.pi * r**3)  # = -3F / (2 pi R^2), compression negative
    assert stress[0, 2, 2] == pytest.approx(expected, rel=1e-12)
    assert np.count_nonzero(np.abs(stress[0]) > 1e-9 * abs(expected)) == 1
    # the two-contact special case the fast model's crushing uses is Eq. 4 of this tensor
    assert octahedral_shear_stress(stress)[0] == pytest.approx(crushing.characteristic_stress(f, r), rel=1e-12)


def test_a_pair_contact_across_the_periodic_side_loads_both_grains_alike():
    r, f, lx = 0.25e-3, 4.0, 2e-3
    pos = np.array([[0.1e-3, 1e-3, r], [lx - 0.4e-3 + 0.1e-3 + 1e-12, 1e-3, r]])  # 2r apart across x = 0
    pos[1, 0] = lx - (2 * r - 0.1e-3)
    stress = grain_stress(np.array([1, 2]), pos, np.array([r, r]), wall_grain=np.zeros(0, int),
                          wall_point=np.zeros((0, 3)), wall_force=np.zeros((0, 3)), pair_ids=np.array([[1, 2]]),
                          pair_force=np.array([[f, 0.0, 0.0]]), box_x=lx, box_y=lx)
    # grain 1 is pushed in +x by grain 2 sitting at -x (through the periodic side): compression along x
    assert stress[0, 0, 0] == pytest.approx(-r * f / (4 / 3 * math.pi * r**3), rel=1e-9)
    np.testing.assert_allclose(stress[1], stress[0], rtol=1e-9)
    assert octahedral_shear_stress(stress)[0] > 0


def test_rotation_leaves_the_octahedral_shear_stress_unchanged():
    rng = np.random.default_rng(3)
    a = rng.standard_normal((3, 3))
    s = a + a.T
    q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    assert octahedral_shear_stress(q @ s @ q.T) == pytest.approx(octahedral_shear_stress(s), rel=1e-12)
    assert octahedral_shear_stress(np.eye(3) * -5e6) == pytest.approx(0.0, abs=1e-6)  # no shear under pressure


@pytest.mark.solver
@pytest.mark.parametrize("layers", [1, 2])
def test_the_grains_mean_stress_is_the_closure_pressure(tmp_path, layers):
    """Average-stress theorem: sum_i V_i sigma_i over the cell volume is the applied stress, so the grains'
    volume-weighted sigma_zz adds up to -(plate force) x (gap) (grain-grain contacts cancel in pairs)."""
    case = small_case(coupling={"enabled": False}, flow={"enabled": False}, closure_pressures=["13.8 MPa"],
                      concentration={"layers": layers})
    result = pipeline.run(case, tmp_path, pipeline.Progress(quiet=True))
    step = result.steps[-1]
    exact = grains.grain_set(step.path("dem.npz"), case, branch="contact")
    volume = 4 / 3 * np.pi * exact.radius**3
    with np.load(step.path("dem.npz")) as d:
        force, gap = float(d["plate_force"]), float(d["width"])
        has_pairs = d["pair_contact_force"].shape[0] > 0
    total = float(np.sum(volume * exact.stress[:, 2, 2]))
    assert total == pytest.approx(-force * gap, rel=0.02)
    assert has_pairs == (layers > 1)
    # the paper's form (R n) differs from it by each contact's overlap over R: a few per cent at most here
    paper = grains.grain_set(step.path("dem.npz"), case)
    loaded = paper.octahedral_shear_stress > 0
    ratio = paper.octahedral_shear_stress[loaded] / exact.octahedral_shear_stress[loaded]
    assert np.all(ratio >= 1.0 - 1e-9) and np.all(ratio < 1.1)
    assert loaded.any() and np.all(paper.stress[loaded, 2, 2] <= 0) and paper.closure_pressure == pytest.approx(13.8e6)


def test_the_fragments_fit_inside_their_parent_without_overlaps_and_keep_its_volume():
    """Paper Fig. 4: two R/2 and two R/3 fragments, scaled by 1.4559 at full size; placed unscaled they lie
    inside the parent and touch, never overlap (the chain inserts them so and grows them in the DEM)."""
    from proppant_wf.physics.fragments import FRAGMENT_SCALE, fragments

    rng = np.random.default_rng(11)
    for _ in range(20):
        stress = rng.normal(size=(3, 3))
        radius = rng.uniform(0.05e-3, 0.5e-3)
        centre = rng.uniform(0, 1e-3, size=3)
        centres, full = fragments(centre, radius, stress + stress.T)
        inserted = full / FRAGMENT_SCALE
        assert np.sum(full**3) == pytest.approx(radius**3, rel=1e-12)
        reach = np.linalg.norm(centres - centre, axis=1) + inserted
        assert np.all(reach <= radius * (1 + 1e-12))
        gaps = [np.linalg.norm(centres[i] - centres[j]) - inserted[i] - inserted[j]
                for i in range(4) for j in range(i + 1, 4)]
        assert min(gaps) >= -1e-3 * radius
