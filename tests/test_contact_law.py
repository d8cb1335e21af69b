"""The paper's linear contact law (``dem.contact_model: paper_linear``, paper Eq. 2) beside Hertz: the springs
against theory in real LIGGGHTS runs, the size classes, the time step, the case field and the fast model."""

from __future__ import annotations

import math

import numpy as np
import pytest

from proppant_wf.case import CaseError
from proppant_wf.chain import dem, grains
from proppant_wf.chain import pack as packing
from proppant_wf.chain.pack import Pack
from proppant_wf.physics import contact
from tests.conftest import small_case

LINEAR = {"contact_model": "paper_linear"}


def _column_case(diameter: float, cell: float, pressures: list[str]):
    return small_case(dem=LINEAR, coupling={"enabled": False}, closure_pressures=pressures,
                      plates={"length_x": f"{cell * 1e3} mm", "length_y": f"{cell * 1e3} mm"},
                      proppant={"type": "ceramic", "diameter": f"{diameter * 1e3} mm"})


def _run_column(tmp_path, case, centres: np.ndarray, radius: float) -> list[dict]:
    """The closure steps of a column of equal grains at ``centres``; each step's top-plate force and width."""
    r = np.full(len(centres), radius)
    pack = Pack(np.asarray(centres, float), r, case.plates.length_x, case.plates.length_y,
                top=float(np.max(centres[:, 2]) + radius))
    out, previous = [], None
    for i, p in enumerate(case.closure_pressures):
        step = tmp_path / f"p{i}"
        step.mkdir()
        info = dem.run_step(step, case, pack, p, f"p{i}", previous)
        previous = step
        with np.load(step / "dem.npz") as d:
            top = d["wall_contact_mesh"] == 0
            force = float(-d["wall_contact_force"][top, 2].sum())
        out.append({"held": info["held"], "force": force, "width": info["width"], "target": p * case.plates.length_x
                    * case.plates.length_y})
    return out


def test_wall_and_pair_stiffness_follow_eq2():
    # ceramic E_a = 0.35 GPa (paper Table 1), R = 0.3 mm against a wall: k_n = pi R E_a ~ 3.3e5 N/m
    k_wall = float(contact.wall_stiffness(0.3e-3, 0.35e9))
    assert k_wall == pytest.approx(3.3e5, rel=0.01)
    # equal grains: A = pi R^2, D = 2R, i.e. half the wall's (two grain halves in series)
    assert float(contact.pair_stiffness(0.3e-3, 0.3e-3, 0.35e9)) == pytest.approx(k_wall / 2, rel=1e-12)
    # unequal: the smaller radius sets the area, the sum the length
    assert float(contact.pair_stiffness(0.2e-3, 0.4e-3, 0.35e9)) == pytest.approx(
        math.pi * 0.2e-3**2 * 0.35e9 / 0.6e-3, rel=1e-12)
    assert float(contact.linear_approach(33.0, k_wall)) == pytest.approx(1e-4, rel=0.01)
    assert float(contact.linear_approach(-1.0, k_wall)) == 0.0


def test_paper_moduli_are_the_defaults():
    case = small_case(dem=LINEAR, coupling={"enabled": False})
    assert case.proppant.apparent_modulus == 0.35e9  # Table 1, ceramic
    sand = small_case(dem=LINEAR, coupling={"enabled": False}, proppant={"type": "sand", "sieve": "20/40"})
    assert sand.proppant.apparent_modulus == 0.2e9  # Table 3


@pytest.mark.solver
def test_single_grain_compresses_by_two_wall_springs(tmp_path, needs_liggghts):
    """One grain between rigid plates under the servo: F/k_wall at the top contact plus F/k_wall at the bottom."""
    d = 0.6e-3
    case = _column_case(d, 1.2e-3, ["6.9 MPa", "13.8 MPa"])
    k_wall = float(contact.wall_stiffness(d / 2, case.proppant.apparent_modulus))
    for step in _run_column(tmp_path, case, np.array([[0.6e-3, 0.6e-3, d / 2]]), d / 2):
        assert step["held"]
        assert step["force"] == pytest.approx(step["target"], rel=0.01)
        assert d - step["width"] == pytest.approx(2 * step["force"] / k_wall, rel=0.01)


@pytest.mark.solver
def test_two_grain_column_includes_the_grain_grain_spring(tmp_path, needs_liggghts):
    """Two grains stacked: wall, grain-grain and wall springs in series, 2/k_wall + 1/k_pair = 4/(pi R E_a)."""
    d = 0.5e-3
    case = _column_case(d, 1.2e-3, ["6.9 MPa"])
    k_wall = float(contact.wall_stiffness(d / 2, case.proppant.apparent_modulus))
    k_pair = float(contact.pair_stiffness(d / 2, d / 2, case.proppant.apparent_modulus))
    centres = np.array([[0.6e-3, 0.6e-3, d / 2], [0.6e-3, 0.6e-3, 1.5 * d]])
    (step,) = _run_column(tmp_path, case, centres, d / 2)
    assert step["held"]
    closure = 2 * d - step["width"]
    assert closure == pytest.approx(step["force"] * (2 / k_wall + 1 / k_pair), rel=0.01)
    assert closure > 1.9 * (2 * step["force"] / k_wall)  # the pair spring doubles the compliance: not walls alone


def test_unknown_contact_model_is_refused_in_one_line():
    with pytest.raises(CaseError) as err:
        small_case(dem={"contact_model": "hooke"})
    text = str(err.value)
    assert "\n" not in text
    assert text.startswith("dem.contact_model: 'hooke'") and "hertz, paper_linear" in text


def test_the_dem_stage_key_holds_the_contact_model():
    # the DEM stage hashes case.section("dem") (workflow/pipeline.py): a change of law is a new stage
    hertz, linear = small_case(), small_case(dem=LINEAR, coupling={"enabled": False})
    assert hertz.section("dem")["contact_model"] == "hertz"
    assert linear.section("dem")["contact_model"] == "paper_linear"
    assert hertz.section("dem") != linear.section("dem")
    assert linear.section("proppant")["apparent_modulus"] == 0.35e9  # and E_a, through the proppant section


def test_size_classes_bound_the_stiffness_error():
    case = small_case(dem=LINEAR, coupling={"enabled": False})  # 20/40 ceramic: radii 0.21-0.42 mm
    classes = dem.size_classes(case)
    assert classes.count == dem.MAX_SIZE_CLASSES
    # the plate is type 1 (LIGGGHTS wants type 1 in use; a size class may be empty), the classes 2 ... n + 1
    assert classes.plate_type == 1 and classes.types == classes.count + 1
    q = classes.edges[1] / classes.edges[0]
    bound = (q - 1) / (q + 1)  # 2^(1/8): 4.3 %
    assert bound == pytest.approx(0.0433, abs=5e-4)
    radii = packing.build(case).radii
    assert 0 < classes.stiffness_error(radii) <= bound + 1e-12
    assert set(classes.type_of(radii)) <= set(range(2, classes.count + 2))
    # one size: one class with the grain's own radius, no error
    one = dem.size_classes(_column_case(0.6e-3, 1.2e-3, ["6.9 MPa"]))
    assert one.count == 1 and one.radii[0] == pytest.approx(0.3e-3, rel=1e-12)
    # Hertz keeps one grain type and the plate as type 2
    assert dem.size_classes(small_case()).plate_type == dem.PLATE_TYPE


def test_crushing_fragments_get_the_type_of_their_radius():
    case = small_case(dem=LINEAR, coupling={"enabled": False}, mechanisms={"crushing": {"strength": "50 MPa"}})
    classes = dem.size_classes(case)
    assert classes.edges[0] < 0.21e-3 * 0.5  # the classes reach down to the first fragments
    edits = grains.GrainEdits(first_new_id=20, created=np.array([[1e-3, 1e-3, 3e-4, 0.11e-3],
                                                                 [1e-3, 1e-3, 4e-4, 0.30e-3]]),
                              changed=np.zeros((0, 5)), deleted=np.array([3]))
    text = grains.edits_deck(edits, 2650.0 * 100, classes)
    created = [ln.split()[1] for ln in text.splitlines() if ln.startswith("create_atoms")]
    assert created == [str(int(classes.type_of(0.11e-3))), str(int(classes.type_of(0.30e-3)))]
    assert created[0] != created[1]


def test_the_time_step_follows_the_law():
    radii = np.array([0.25e-3, 0.4e-3])
    linear = small_case(dem=LINEAR, coupling={"enabled": False})
    grain = linear.proppant
    mass = grain.density * linear.dem.density_scale * 4 / 3 * math.pi * 0.25e-3**3
    k = float(contact.wall_stiffness(dem.size_classes(linear).spring_radius(0.25e-3), grain.apparent_modulus))
    assert dem.step_settings(linear, radii, 6.9e6).timestep == pytest.approx(
        linear.dem.timestep_fraction * 2 * math.sqrt(mass / k), rel=1e-12)
    hertz = small_case()
    assert dem.step_settings(hertz, radii, 6.9e6).timestep == pytest.approx(
        hertz.dem.timestep_fraction * dem.rayleigh_time(0.25e-3, grain.density * 100, grain.youngs_modulus,
                                                        grain.poisson_ratio), rel=1e-12)


@pytest.mark.solver
def test_monolayer_compacts_more_with_the_paper_moduli(tmp_path, needs_liggghts, capsys):
    """The same tiny monolayer under Hertz (Young's moduli) and the paper's springs (E_a = 0.35 GPa): reported."""
    widths = {}
    for model in contact.CONTACT_MODELS:
        case = small_case(dem={"contact_model": model}, coupling={"enabled": False},
                          closure_pressures=["6.9 MPa", "41.4 MPa"])
        pack = packing.build(case)
        previous, widths[model] = None, []
        for i, p in enumerate((case.dem.seating_pressure, *case.closure_pressures)):
            step = tmp_path / model / f"p{i}"
            step.mkdir(parents=True)
            info = dem.run_step(step, case, pack, p, f"p{i}", previous)
            previous = step
            assert info["held"], (model, p)
            widths[model].append(info["width"])
    with capsys.disabled():
        for model, w in widths.items():
            print(f"\n{model}: width {w[0] * 1e3:.4f} mm seated, {w[1] * 1e3:.4f} mm at 6.9 MPa, "
                  f"{w[2] * 1e3:.4f} mm at 41.4 MPa")
    hertz, linear = np.array(widths["hertz"]), np.array(widths["paper_linear"])
    assert hertz[0] == pytest.approx(linear[0], abs=2e-6)  # same seated pack (0.1 MPa: a few um of overlap)
    assert np.all(hertz[0] - hertz[1:] < linear[0] - linear[1:])  # the apparent modulus is far softer


def test_fast_model_takes_the_linear_law():
    """One grain size on steel: each face contact is the grain's spring F / (pi R E_a) in series with a rigid
    sphere's Hertz indentation of the steel, F = p / n_wall; the Hertz law's width is far wider."""
    from proppant_wf.models import fast

    d = 0.6e-3
    pressures = ["6.9 MPa", "41.4 MPa"]
    case = small_case(dem=LINEAR, coupling={"enabled": False}, rock="steel", closure_pressures=pressures,
                      proppant={"type": "ceramic", "diameter": "0.6 mm"})
    pred = fast.predict(case)
    p = np.array(case.closure_pressures)
    force = p / (case.concentration.coverage / (math.pi * d**2 / 4))
    rock = case.rock
    steel = (9 * force**2 / (16 * (d / 2) * (rock.youngs_modulus / (1 - rock.poisson_ratio**2)) ** 2)) ** (1 / 3)
    spring = force / (math.pi * d / 2 * case.proppant.apparent_modulus)
    assert pred.width == pytest.approx(d - 2 * (spring + steel), rel=1e-9)
    assert pred.embedment == pytest.approx(steel, rel=1e-9)
    hertz = fast.predict(small_case(coupling={"enabled": False}, rock="steel", closure_pressures=pressures,
                                    proppant={"type": "ceramic", "diameter": "0.6 mm"}))
    assert np.all(d - pred.width > 3 * (d - hertz.width))


@pytest.mark.parametrize("concentration", [{"layers": 1}, {"layers": 2}, {"layers": 3}])
def test_fast_model_linear_packs_close_more_and_monotonically(concentration):
    """Polydisperse monolayers and multilayers under the linear law: narrower than under Hertz (the apparent
    modulus is softer), narrowing with pressure, and the series solve is exact."""
    from proppant_wf.models import fast

    pressures = ["6.9 MPa", "13.8 MPa", "27.6 MPa", "41.4 MPa"]
    linear = fast.predict(small_case(dem=LINEAR, coupling={"enabled": False}, concentration=concentration,
                                     closure_pressures=pressures))
    hertz = fast.predict(small_case(coupling={"enabled": False}, concentration=concentration,
                                    closure_pressures=pressures))
    assert linear.initial_width == hertz.initial_width
    assert np.all(np.diff(linear.width) < 0) and np.all(linear.width < hertz.width)
    gap = np.array([1e-6, 2e-5])
    force = contact.series_force(gap, 2e-6, 3.3e5)
    assert 2e-6 * force ** (2 / 3) + force / 3.3e5 == pytest.approx(gap, rel=1e-12)


@pytest.mark.solver
def test_coupled_plates_keep_each_contacts_own_dimple(tmp_path, needs_liggghts):
    """FE plates (E = 1 GPa) under a 2 x 2 array with the paper's springs: no Hertz indentation is added, the
    plate surface under each grain is the whole FE field (its own dimple included), and the aperture closes by the
    two wall springs plus the two faces' dimples under the grains (relative to each face's mean)."""
    from proppant_wf.chain import coupling
    from proppant_wf.workflow import pipeline

    n, spacing, d = 2, 0.6e-3, 0.5e-3
    length = n * spacing
    case = small_case(rock={"preset": "sandstone_2h", "youngs_modulus": "1 GPa"},
                      plates={"length_x": f"{length * 1e3} mm", "length_y": f"{length * 1e3} mm", "thickness": "2 mm"},
                      proppant={"type": "ceramic", "diameter": f"{d * 1e3} mm"}, closure_pressures=["13.8 MPa"],
                      coupling={"cells": [12, 12, 5], "support": "confined"}, flow={"enabled": False},
                      dem={"seating_pressure": "1 MPa", **LINEAR})
    xy = (np.stack(np.meshgrid(np.arange(n), np.arange(n)), -1).reshape(-1, 2) + 0.5) * spacing
    r = np.full(n * n, d / 2)
    result = pipeline.run(case, tmp_path, pipeline.Progress(quiet=True), pack=Pack(np.column_stack([xy, r]), r,
                                                                                   length, length, top=d))
    info = result.steps[-1].info
    assert info["held"] and info["coupling_converged"]
    k_wall = float(contact.wall_stiffness(d / 2, case.proppant.apparent_modulus))
    with np.load(result.steps[-1].path(coupling.ROCK_OUTPUT)) as c:
        force = -c["top_contact_force"][:, 2]
        dimples = 0.0
        for plate in coupling.PLATES:
            assert np.all(c[f"{plate}_hertz_plate"] == 0.0)
            assert c[f"{plate}_contact_surface"] == pytest.approx(c[f"{plate}_contact_uz"], rel=1e-6)  # own field kept
            dimple = float(c[f"{plate}_mean_uz"]) - c[f"{plate}_contact_surface"]
            assert np.all(dimple > 1e-6)  # the grains sit in their own FE dimples, microns deep on 1 GPa
            dimples += float(np.mean(dimple))
        closure = d - float(c["aperture"])
    assert closure == pytest.approx(2 * force.mean() / k_wall + dimples, rel=0.01)


@pytest.mark.solver
def test_crushed_fragments_carry_the_springs_of_their_size_class(tmp_path, needs_liggghts):
    """One sand grain crushed in LIGGGHTS under the paper's springs: its fragments are created with the atom type
    of their radius class, so each carries its own Eq. 2 stiffness (and the chain holds again)."""
    from proppant_wf.workflow import pipeline

    radius, cell, strength = 0.3e-3, 2.4e-3, 20e6
    onset = strength * math.sqrt(2) * math.pi * radius**2 / cell**2  # sigma_oct = F / (sqrt(2) pi R^2)
    case = small_case(proppant={"type": "sand", "diameter": "0.6 mm"}, coupling={"enabled": False},
                      flow={"enabled": False}, closure_pressures=[f"{1.03 * onset / 1e6:.6g} MPa"], dem=LINEAR,
                      mechanisms={"crushing": {"strength": f"{strength / 1e6} MPa", "weibull_modulus": 1000,
                                               "min_fragment_radius": "0.1 mm"}})
    pack = Pack(np.array([[cell / 2, cell / 2, radius]]), np.array([radius]), cell, cell, 2 * radius)
    result = pipeline.run(case, tmp_path, pipeline.Progress(quiet=True), pack=pack)
    classes = dem.size_classes(case)
    with np.load(result.steps[-1].path("dem.npz")) as d:
        assert bool(d["held"]) and d["radius"].size > 1
        assert np.sum(d["radius"] ** 3) == pytest.approx(radius**3, rel=1e-12)
        assert np.array_equal(d["grain_type"], classes.type_of(d["radius"]))
        assert len(set(d["grain_type"].tolist())) > 1  # fragments of different classes
