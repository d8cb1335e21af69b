"""Crushing in the solver chain (real LIGGGHTS): grains break between increments by the octahedral-shear
criterion from the stress of all their contacts (paper Eqs. 3-5), their fragments are inserted and grown in the
running DEM, and the chain holds again at the same closure pressure until no grain breaks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from proppant_wf import results
from proppant_wf.chain import grains
from proppant_wf.chain.pack import Pack
from proppant_wf.workflow import pipeline
from tests.conftest import small_case

pytestmark = pytest.mark.solver

R = 0.3e-3  # = crushing.R_REF: the strength is the parameter itself
L = 2.4e-3
STRENGTH = 100e6
# one grain alone between the plates: F = p L^2 and sigma_oct = F / (sqrt(2) pi R^2) (Eq. 4 of a uniaxial load)
ONSET = STRENGTH * math.sqrt(2) * math.pi * R**2 / L**2  # 6.94 MPa


def one_grain_case(pressures, **crushing):
    params = {"strength": f"{STRENGTH / 1e6} MPa", "weibull_modulus": 1000, "min_fragment_radius": "0.1 mm"}
    return small_case(proppant={"type": "sand", "diameter": "0.6 mm"}, coupling={"enabled": False},
                      flow={"enabled": False}, closure_pressures=[f"{p / 1e6:.6g} MPa" for p in pressures],
                      mechanisms={"crushing": params | crushing})


def one_grain_pack() -> Pack:
    return Pack(np.array([[L / 2, L / 2, R]]), np.array([R]), L, L, 2 * R)


@pytest.fixture(scope="module")
def crushed_run(tmp_path_factory):
    case = one_grain_case([0.97 * ONSET, 1.03 * ONSET])
    out = tmp_path_factory.mktemp("crush")
    return case, pipeline.run(case, out, pipeline.Progress(quiet=True), pack=one_grain_pack())


def test_the_grain_holds_below_its_strength_and_breaks_above_it(crushed_run):
    case, result = crushed_run
    below, above = result.steps
    assert "round" not in below.name and below.info.get("grains_deleted", 0) == 0
    with np.load(below.path("dem.npz")) as d:
        assert d["radius"].size == 1 and bool(d["held"])
    assert "round" in above.name and above.info["grains_deleted"] >= 1 and above.info["grains_created"] >= 4


def test_crushing_conserves_the_grains_volume_and_mass(crushed_run):
    case, result = crushed_run
    with np.load(result.steps[-1].path("dem.npz")) as d:
        radii = d["radius"]
        assert bool(d["held"])  # quasi-static again after the fragments grew (kinetic energy under the criterion)
    assert radii.size > 1
    assert np.sum(radii**3) == pytest.approx(R**3, rel=1e-12)
    # the comminution limit ended the cascade: nothing left whose R/3 fragment would reach 0.1 mm... and
    # everything the limit allows has broken (the load stays on the fragments)
    gs = grains.grain_set(result.steps[-1].path("dem.npz"), case)
    assert np.all(gs.radius > 0.1e-3)


def test_a_rerun_crushes_the_same_grains(crushed_run, tmp_path):
    case, result = crushed_run
    again = pipeline.run(case, tmp_path, pipeline.Progress(quiet=True), pack=one_grain_pack())
    assert [r.name.split("-")[1:] for r in again.steps] == [r.name.split("-")[1:] for r in result.steps]
    with np.load(result.steps[-1].path("dem.npz")) as a, np.load(again.steps[-1].path("dem.npz")) as b:
        assert np.array_equal(np.sort(a["radius"]), np.sort(b["radius"]))


def test_fines_from_crushing_clog_the_pores_and_leave_the_width(tmp_path):
    """Sand crushed at 13.8 MPa, solved without and with the fines the crushing and the contacts shed: the same
    DEM (cached), the flow stage alone reruns, lodged fines make gray and solid voxels and k falls."""
    base = {"proppant": {"type": "sand", "sieve": "20/40"}, "coupling": {"enabled": False},
            "flow": {"backend": "lbm", "voxel": "0.04 mm", "directions": ["x"]}, "closure_pressures": ["13.8 MPa"]}
    crushing = {"crushing": {"min_fragment_radius": "0.1 mm"}}
    plain = pipeline.run(small_case(**base, mechanisms=crushing), tmp_path, pipeline.Progress(quiet=True))
    fines = pipeline.run(small_case(**base, mechanisms=crushing | {"fines": {"fines_yield": 0.02}}), tmp_path,
                         pipeline.Progress(quiet=True))
    assert all(r.cached for r in fines.steps) and not fines.flow[0].cached
    assert fines.steps[0].info["grains_deleted"] > 0  # there was crushing to shed fines
    without, with_fines = plain.flow[0].info, fines.flow[0].info
    assert with_fines["k"] < 0.95 * without["k"]
    assert with_fines["aperture"] == without["aperture"]
    solid_before = np.load(plain.flow[0].path("mask.npy")).sum()
    assert np.load(fines.flow[0].path("mask.npy")).sum() > solid_before or with_fines["gray_voxels"] > 0
    # the stage re-solves the same grains and faces with the fines cleared: the plain run's k, the loss's share
    assert "without_fines" not in without
    assert with_fines["without_fines"]["k"] == pytest.approx(without["k"], rel=3e-3)
    row = results.rows(fines)[0]
    assert row["conductivity_without_fines_mD_ft"] > row["conductivity_mD_ft"]


def test_grains_pressed_through_the_plates_are_counted_and_a_large_loss_ends_the_run(tmp_path):
    """LIGGGHTS drops a grain whose centre crossed a plate (thermo_modify lost ignore): the step counts it; a
    loss beyond dem.LOST_LIMIT of the grain volume stops the run with one line naming the log."""
    from proppant_wf.chain import dem
    from proppant_wf.errors import DemError

    (tmp_path / "liggghts.out").write_text("Step Atoms\n")
    start = np.array([0.3e-3] * 10 + [0.05e-3])
    small = dem.grains_through_plates(tmp_path, 41.4e6, start[:10], start)
    assert int(small["grains_through_plates"]) == 1 and 0 < float(small["volume_through_plates"]) < 1e-3
    none = dem.grains_through_plates(tmp_path, 41.4e6, start, start)
    assert int(none["grains_through_plates"]) == 0 and float(none["volume_through_plates"]) == 0.0
    with pytest.raises(DemError) as err:
        dem.grains_through_plates(tmp_path, 41.4e6, start[2:], start)
    first = err.value.first_line
    assert "liggghts.out" in first and "2 grains" in first and "41.4 MPa" in first and "through the plates" in first


def _crushed_by_pressure(result) -> list[int]:
    return [int(step.info.get("grains_deleted", 0)) for step in result.steps]


def test_with_the_papers_criterion_sand_breaks_from_27_6_mpa_and_ceramic_holds_at_41_4_mpa(tmp_path):
    """Paper Figs. 22-23 and its conductivity tests: a 20/40 sand monolayer does not crush at 6.9 MPa and has
    begun to by 27.6 MPa (4,000 psi); 20/40 ceramic does not crush at 41.4 MPa. The paper's Eq. 5 (one strength
    for every grain: weibull_modulus 1000), Hertz contacts, 2.4 mm, rigid 20 GPa plates (~2 min)."""
    paper_eq5 = {"strength": "50 MPa", "weibull_modulus": 1000, "min_fragment_radius": "0.1 mm"}
    base = {"rock": {"preset": "sandstone_2h", "youngs_modulus": "20 GPa"}, "coupling": {"enabled": False},
            "flow": {"enabled": False}, "mechanisms": {"crushing": paper_eq5}}
    sand = pipeline.run(small_case(proppant={"type": "sand", "sieve": "20/40"}, **base,
                                   closure_pressures=["6.9 MPa", "27.6 MPa"]),
                        tmp_path / "sand", pipeline.Progress(quiet=True))
    at_6_9, at_27_6 = _crushed_by_pressure(sand)
    assert at_6_9 == 0 and at_27_6 > 0
    ceramic = pipeline.run(small_case(proppant={"type": "ceramic", "sieve": "20/40"}, **base,
                                      closure_pressures=["41.4 MPa"]),
                           tmp_path / "ceramic", pipeline.Progress(quiet=True))
    assert _crushed_by_pressure(ceramic) == [0]
