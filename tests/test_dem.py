"""The DEM stage against LIGGGHTS itself: servo, hold criteria, monotone closure, Hertz theory."""

from __future__ import annotations

import numpy as np
import pytest

from proppant_wf.chain import dem
from proppant_wf.chain.pack import Pack
from proppant_wf.workflow import pipeline
from tests.conftest import small_case

pytestmark = pytest.mark.solver


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    case = small_case()
    return pipeline.run(case, tmp_path_factory.mktemp("small"), pipeline.Progress(quiet=True))


def test_servo_reaches_each_target_within_one_percent(small_run):
    for record in [small_run.seating, *small_run.steps]:
        with np.load(record.path("dem.npz")) as d:
            target = float(d["target_force"])
            assert bool(d["held"]), record.name
            assert abs(float(d["plate_force"]) / target - 1) < 0.01
            # independent of the servo's own report: the sum of the per-contact forces on the top plate
            top = d["wall_contact_mesh"] == 0
            assert abs(-d["wall_contact_force"][top, 2].sum() / target - 1) < 0.01
            # ... and the bottom plate carries the same load (quasi-static: no net force on the grains)
            bottom = d["wall_contact_mesh"] == 1
            assert abs(d["wall_contact_force"][bottom, 2].sum() / target - 1) < 0.01


def test_hold_criteria_are_checked_not_assumed(small_run):
    for record in small_run.steps:
        with np.load(record.path("dem.npz")) as d:
            servo = d["servo"]
            assert servo[-1, 4] < 0.01  # force error at the last check
            assert servo[-1, 5] < small_run.case.dem.kinetic_energy_tolerance
            # the loop stopped at the first check meeting both criteria
            earlier = servo[:-1]
            assert not np.any((earlier[:, 4] < 0.01) & (earlier[:, 5] < small_run.case.dem.kinetic_energy_tolerance))


def test_width_decreases_monotonically_with_pressure(small_run):
    widths = [small_run.seating.info["width"]] + [r.info["width"] for r in small_run.steps]
    assert all(b < a for a, b in zip(widths, widths[1:], strict=False)), widths
    with np.load(small_run.steps[-1].path("dem.npz")) as d:
        assert d["position"].shape == (d["radius"].size, 3)
        assert d["wall_contact_point"].shape[1] == 3 and d["wall_contact_grain"].min() >= 1


def test_unreachable_hold_is_reported_not_hidden(tmp_path):
    # too few steps to reach the target: the step ends, and says it did not hold
    case = small_case(dem={"max_steps": 1000, "check_interval": 500, "force_tolerance": 1e-4,
                           "kinetic_energy_tolerance": 1e-14}, closure_pressures=["41.4 MPa"])
    result = pipeline.run(case, tmp_path, pipeline.Progress(quiet=True))
    assert result.steps[-1].info["held"] is False
    assert "False" in (tmp_path / "results.csv").read_text()


def hertz_approach(force: float, radius: float, e1: float, nu1: float, e2: float, nu2: float) -> float:
    """Approach of a sphere pressed on a half-space: delta = (9 F^2 / (16 R E*^2))^(1/3)."""
    e_star = 1.0 / ((1 - nu1**2) / e1 + (1 - nu2**2) / e2)
    return (9.0 * force**2 / (16.0 * radius * e_star**2)) ** (1.0 / 3.0)


@pytest.mark.parametrize("rock", ["sandstone_2h", "sandstone_21d"])
def test_square_array_follows_hertz_theory(tmp_path, rock):
    """Equal spheres on a square lattice between flat plates: each sphere has two sphere-plate
    contacts carrying p * spacing^2, so the width is d - 2 delta_Hertz(p)."""
    spacing, diameter, n = 0.8e-3, 0.6e-3, 3
    case = small_case(rock=rock, plates={"length_x": f"{n * spacing * 1e3} mm", "length_y": f"{n * spacing * 1e3} mm"},
                      proppant={"type": "ceramic", "diameter": f"{diameter * 1e3} mm"})
    xy = (np.stack(np.meshgrid(np.arange(n), np.arange(n)), -1).reshape(-1, 2) + 0.5) * spacing
    r = np.full(n * n, diameter / 2)
    pack = Pack(np.column_stack([xy, r]), r, n * spacing, n * spacing, top=diameter)
    previous = None
    for i, p in enumerate(case.closure_pressures):
        step = tmp_path / f"p{i}"
        step.mkdir()
        info = dem.run_step(step, case, pack, p, f"p{i}", previous)
        previous = step
        delta = hertz_approach(p * spacing**2, diameter / 2, case.proppant.youngs_modulus, case.proppant.poisson_ratio,
                               case.rock.youngs_modulus, case.rock.poisson_ratio)
        reduction = diameter - info["width"]
        assert info["held"]
        assert reduction == pytest.approx(2 * delta, rel=0.05), (p, reduction, 2 * delta)
