"""Plastic rock plates (chain/rock_plastic.py): the Drucker–Prager return mapping against analytic stress paths,
a rigid smooth punch against Shield's limit pressure, the plate at the paper's loads and at five times them
(with an unloading step), and the chain with ``mechanisms: plasticity`` against the elastic chain.

The element tests are pure numpy; the others run real dolfinx (the punch in this process, the plates through
the rock stage's subprocess) and LIGGGHTS (the chain), marked ``solver``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from proppant_wf import case as case_mod
from proppant_wf.chain import coupling, rock
from proppant_wf.chain import rock_plastic as rp
from proppant_wf.chain.pack import Pack
from proppant_wf.physics.mohr_coulomb import compression_cone, unconfined_strength
from proppant_wf.physics.surfaces import face_mean
from proppant_wf.workflow import pipeline
from tests.conftest import small_case

SANDSTONE = rp.DruckerPrager(30e6, 30.0, 25e6)  # paper Table 2: c, phi, tensile strength
ELASTIC = rp.Elastic(20e9, 0.25)
SHIELD = 5.69  # smooth rigid circular punch on a Tresca half-space: p / c (Shield 1955)


# ---------------------------------------------------------------------------------------- element (numpy)


def _uniaxial(rock: rp.DruckerPrager, axial: float, steps: int = 30) -> tuple[np.ndarray, rp.PlasticState]:
    """Axial stress along a strain-driven uniaxial-stress path (lateral strains found so that the lateral stress
    is 0 at every step; the state carried from step to step)."""
    state, out = rp.PlasticState.zero(1), []
    for e in np.linspace(0.0, axial, steps + 1)[1:]:
        lo, hi = -3.0 * abs(e), 3.0 * abs(e)
        for _ in range(80):  # bisection: the lateral stress grows with the lateral strain
            x = 0.5 * (lo + hi)
            sigma, new = rp.update(np.diag([x, x, e])[None], state, rock, ELASTIC)
            lo, hi = (lo, x) if sigma[0, 0, 0] > 0.0 else (x, hi)
        state = new
        out.append(sigma[0, 2, 2])
    return np.array(out), state


def test_the_cone_has_the_mohr_coulomb_unconfined_strength_and_tresca_at_zero_friction():
    for phi in (0.0, 15.0, 30.0, 45.0):
        alpha, k = compression_cone(30e6, phi)
        assert k / (1.0 - alpha / 3.0) == pytest.approx(unconfined_strength(30e6, phi), rel=1e-12)
    assert compression_cone(5e6, 0.0) == (0.0, pytest.approx(10e6, rel=1e-12))  # von Mises q = 2c


def test_uniaxial_compression_and_tension_follow_the_analytic_yield_stress():
    ucs = unconfined_strength(SANDSTONE.cohesion, SANDSTONE.friction_angle)  # 103.9 MPa
    stress, state = _uniaxial(SANDSTONE, -3.0 * ucs / ELASTIC.youngs_modulus)
    elastic = stress[: 9]
    assert np.allclose(elastic, np.linspace(0, -3.0 * ucs, 31)[1:10], rtol=1e-6)  # E eps until the yield
    assert stress.min() == pytest.approx(-ucs, rel=1e-6)  # perfectly plastic: the plateau is the UCS
    assert stress[-1] == pytest.approx(-ucs, rel=1e-6) and state.equivalent[0] > 0.0
    # tension: the Rankine cut-off (25 MPa) below the cone's own uniaxial tensile strength k / (1 + alpha/3)
    assert SANDSTONE.k / (1.0 + SANDSTONE.alpha / 3.0) > 40e6
    stress, _ = _uniaxial(SANDSTONE, 3.0 * 25e6 / ELASTIC.youngs_modulus)
    assert stress.max() == pytest.approx(25e6, rel=1e-6) and stress[-1] == pytest.approx(25e6, rel=1e-6)
    # without the cut-off the cone itself decides
    no_cut = rp.DruckerPrager(30e6, 30.0)
    stress, _ = _uniaxial(no_cut, 3.0 * 45e6 / ELASTIC.youngs_modulus)
    assert stress[-1] == pytest.approx(no_cut.k / (1.0 + no_cut.alpha / 3.0), rel=1e-6)


def test_confined_compression_follows_the_analytic_elastic_plastic_path():
    """Uniaxial strain eps_zz = -e: elastic to e_y = k / (2 mu - alpha K), then on the cone with the associated
    flow's constant slope (the stress path is proportional: one return per step is exact)."""
    rock = rp.DruckerPrager(30e6, 15.0, math.inf)
    mu, kb, alpha, k = ELASTIC.shear, ELASTIC.bulk, rock.alpha, rock.k
    e_y = k / (2.0 * mu - alpha * kb)
    for e in (0.5 * e_y, 0.99 * e_y, 1.5 * e_y, 4.0 * e_y):
        sigma, state = rp.update(np.diag([0.0, 0.0, -e])[None], rp.PlasticState.zero(1), rock, ELASTIC)
        dl = max(0.0, (2.0 * mu - alpha * kb) * (e - e_y) / (3.0 * mu + alpha**2 * kb))
        q, sm = 2.0 * mu * e - 3.0 * mu * dl, -kb * e - kb * alpha * dl
        assert sigma[0, 2, 2] == pytest.approx(sm - 2.0 * q / 3.0, rel=1e-10)
        assert sigma[0, 0, 0] == pytest.approx(sm + q / 3.0, rel=1e-10)
        assert (state.equivalent[0] > 0.0) == (e > e_y)
    # the paper's sandstone (phi = 30 deg, nu = 0.25): 2 mu = alpha K, the confined path never reaches the cone
    sigma, state = rp.update(np.diag([0.0, 0.0, -0.05])[None], rp.PlasticState.zero(1), SANDSTONE, ELASTIC)
    assert state.equivalent[0] == 0.0


def test_the_return_is_the_closest_point_and_lies_on_both_surfaces():
    """Random trial stresses: the result is admissible, a trial inside is untouched, and no admissible stress
    nearby is closer in the energy norm (the return of associated perfect plasticity)."""
    rng = np.random.default_rng(3)
    trial = rng.normal(0.0, 80e6, (400, 3, 3))
    trial = 0.5 * (trial + trial.transpose(0, 2, 1))
    sigma = rp.return_map(trial, SANDSTONE, ELASTIC)
    sm = np.trace(sigma, axis1=1, axis2=2) / 3.0
    q = rp.von_mises(sigma)
    assert np.all(q + SANDSTONE.alpha * sm <= SANDSTONE.k * (1 + 1e-6))
    assert np.all(np.linalg.eigvalsh(sigma)[:, -1] <= 25e6 * (1 + 1e-6))
    inside = np.all(np.abs(sigma - trial) == 0.0, axis=(1, 2))
    assert 0 < inside.sum() < len(trial)

    def energy(d: np.ndarray) -> np.ndarray:
        return np.einsum("nij,nij->n", ELASTIC.strain(d), d)

    best = energy(trial - sigma)
    for _ in range(20):  # admissible neighbours of the returned stress are never closer to the trial
        noise = rng.normal(0.0, 2e6, sigma.shape)
        other = rp.return_map(sigma + 0.5 * (noise + noise.transpose(0, 2, 1)), SANDSTONE, ELASTIC)
        assert np.all(energy(trial - other) >= best * (1 - 1e-6) - 1e-9)


# ---------------------------------------------------------------------------------------- the punch (dolfinx)


def _punch_plate(a: float, fine: int, coarse: int, nz: int, c: float):
    """A quarter of a half-space under a rigid smooth circular punch of radius a at the corner (0, 0): a 3a cube,
    rollers on the sides (symmetry planes and the far sides), far face held in z; uniform cells of a/8 over
    [0, 1.5 a] in x and y, then growing; z graded toward the face. Returns the plastic plate, the punch dofs
    and their tributary area (the punch's area in the mesh)."""
    comm = rock._import_fenicsx()  # MPI first, then dolfinx
    from dolfinx import fem, mesh
    from scipy.optimize import brentq

    length, fine_length = 3.0 * a, 1.5 * a
    n = fine + coarse
    inp = dict(length_x=length, length_y=length, thickness=length, cells=(n, n, nz), grading=3.0, support="confined")
    domain = rock.plate_mesh(comm, inp)
    h = fine_length / fine
    ratio = brentq(lambda r: h * r * (r**coarse - 1.0) / (r - 1.0) - (length - fine_length), 1.0001, 10.0)
    nodes = np.concatenate([np.arange(fine + 1) * h, fine_length + h * np.cumsum(ratio ** np.arange(1, coarse + 1))])
    xg = domain.geometry.x
    for axis in (0, 1):
        xg[:, axis] = np.interp(xg[:, axis], np.linspace(0.0, length, n + 1), nodes)
    V = fem.functionspace(domain, ("Lagrange", 1, (3,)))
    xyz = V.tabulate_dof_coordinates()
    bcs = rock.boundary_conditions(domain, V, inp)
    under = mesh.locate_entities_boundary(domain, 0, lambda x: (np.abs(x[2]) < 1e-12 * a)
                                          & (np.hypot(x[0], x[1]) <= a * (1 + 1e-9)))
    dofs = fem.locate_dofs_topological(V.sub(2), 0, under)
    bcs.append(fem.dirichletbc(0.0, dofs, V.sub(2)))
    p = xyz[dofs // 3]
    area = float(np.sum(np.where(p[:, 0] < 1e-12, 0.5, 1.0) * np.where(p[:, 1] < 1e-12, 0.5, 1.0))) * h * h
    el = rp.Elastic(1000.0 * c, 0.3)
    space = rock.PlateSpace(V, xyz, nodes, nodes, np.zeros((0, 0), int), np.zeros((0, 0), int), 1e-12 * a)
    solver = rock.PlateSolver(rock.ElasticityForm(*rp.bbar_form(domain, V, el)), bcs, space, "confined", comm)
    return rp.PlasticPlate(domain, solver, rp.DruckerPrager(c, 0.0), el), dofs, area


@pytest.mark.solver
def test_a_rigid_smooth_punch_on_a_cohesive_plate_reaches_shields_limit_pressure():
    """Rigid smooth circular punch on a frictionless (phi = 0: von Mises q = 2c) plate pushed down by d: the
    mean pressure rises to a plateau, the limit pressure, within 5 % of Shield's 5.69 c. Measured (docs/rock.md):
    5.57 c at cells of a/5.3, 5.75 c at a/8 (this test), 5.88 c at a/12: rising with refinement, so this checks
    the meshes tried, not a converged limit (docs/rock.md, "Plasticity")."""
    a, c = 1e-3, 1e6
    plate, dofs, area = _punch_plate(a, fine=12, coarse=4, nz=10, c=c)
    assert math.sqrt(4.0 * area / math.pi) == pytest.approx(a, rel=0.02)  # the mesh's punch is the punch
    pressures = []
    for d in (0.01, 0.03, 0.07):
        record = plate.equilibrate(np.zeros(plate.u.x.array.size), (dofs, np.full(dofs.size, -d * a)),
                                   tolerance=1e-5)
        assert record["converged"], record["residual"]
        plate.commit()
        pressures.append(-float(plate.f_int[dofs].sum()) / area / c)
    assert pressures[0] < pressures[1] < pressures[2]  # load rises to the plateau ...
    assert pressures[2] - pressures[1] < 0.02 * pressures[2]  # ... and has reached it
    assert pressures[2] == pytest.approx(SHIELD, rel=0.05)
    assert plate.plastic_volume() > 0.0


# ---------------------------------------------------------------------------------------- the rock stage


def _grid_plate(stage, force: float, state: dict | None = None) -> dict:
    """A 4 x 4 x 3 mm sandstone plate (the paper's cells, 1/3 mm), 4 contacts on a 2 mm grid, each ``force`` on
    the coupling's patch (2 cells), through the rock stage's subprocess; ``state``: the plastic state to start
    from (a rock stage's output)."""
    g = (np.arange(2) + 0.5) * 2e-3
    x, y = np.meshgrid(g, g)
    forces = np.zeros((4, 3))
    forces[:, 2] = -force
    args = dict(length_x=4e-3, length_y=4e-3, thickness=3e-3, cells=np.array([12, 12, 9]), grading=1.0,
                youngs_modulus=ELASTIC.youngs_modulus, poisson_ratio=ELASTIC.poisson_ratio, support="confined",
                contact_points=np.column_stack((x.ravel(), y.ravel())), contact_forces=forces,
                patch_radius=np.full(4, 2e-3 / 3), cohesion=SANDSTONE.cohesion,
                friction_angle=SANDSTONE.friction_angle, tensile_strength=SANDSTONE.tensile_strength)
    if state is not None:
        args |= {"initial_plastic_strain": state["plastic_state_strain"],
                 "initial_equivalent_plastic_strain": state["plastic_state_equivalent"]}
    stage.mkdir(parents=True, exist_ok=True)
    rock.write_rock_input(stage, **args)
    return rock.run_rock_stage(stage, timeout=300)


@pytest.mark.solver
def test_the_paper_loads_stay_elastic_and_five_times_them_leave_permanent_embedment(tmp_path):
    """45 N a contact (the largest grain loads the chain measures on monolayers, ../shared/notes/solvers.md) on
    the paper's sandstone (Table 2): no point yields, and unloading returns the face to 0. Five times the load:
    plastic zones under the contacts, reaching the face, and after unloading (a step from that state with no
    load) a permanent dent. (With patches that overlap, e.g. 1 mm apart, even 5x stays elastic: uniform confined
    compression never reaches this cone, 2 mu = alpha K at phi = 30 deg, nu = 0.25.)"""
    paper = _grid_plate(tmp_path / "paper", 45.0)
    assert paper["plastic_volume"] == 0.0 and paper["plastic_points"] == 0
    assert np.all(paper["plastic_strain_face"] == 0.0)
    back = _grid_plate(tmp_path / "paper-unload", 0.0, paper)
    assert np.abs(back["face_u"]).max() < 1e-12 * np.abs(paper["face_u"]).max() + 1e-18

    five = _grid_plate(tmp_path / "five", 5 * 45.0)
    volume = 4e-3 * 4e-3 * 3e-3
    assert 0.0 < five["plastic_volume"] < 0.5 * volume and five["plastic_points"] > 0
    assert five["plastic_strain_face"].max() > 0.0  # the plastic zones reach the contact face
    after = _grid_plate(tmp_path / "five-unload", 0.0, five)
    def dent(out: dict) -> float:
        """Depth of the face under the contacts below the face's mean plane (the embedment's measure)."""
        return face_mean(out["face_x"], out["face_y"], out["face_u"][:, :, 2]) - float(np.mean(out["contact_uz"]))

    assert 1e-3 * dent(five) < dent(after) < 0.5 * dent(five)  # permanent; most of it (elastic) springs back
    assert after["plastic_volume"] == pytest.approx(five["plastic_volume"], rel=1e-12)  # unloading yields nothing
    # elastic loading response: 5x the load gives more than 5x the dent where the rock yields
    assert -five["face_u"][:, :, 2].min() > 5.0 * -paper["face_u"][:, :, 2].min()


# ---------------------------------------------------------------------------------------- the chain


def _sparse_case(cohesion: str):
    """4 grains of 0.5 mm on a 1.2 mm lattice between 2.4 x 2.4 x 1.2 mm plates (0.3 mm cells) with plastic
    plates of the given cohesion: ~20 N a grain at 13.8 MPa on FE patches of 0.6 mm, a soft shale (2 GPa)."""
    n, spacing, diameter = 2, 1.2e-3, 0.5e-3
    case = small_case(rock="shale_smooth",
                      plates={"length_x": "2.4 mm", "length_y": "2.4 mm", "thickness": "1.2 mm"},
                      proppant={"type": "ceramic", "diameter": "0.5 mm"}, closure_pressures=["13.8 MPa"],
                      coupling={"cells": [8, 8, 4], "support": "confined"}, flow={"enabled": False},
                      dem={"seating_pressure": "1 MPa"}, mechanisms={"plasticity": {"cohesion": cohesion}})
    xy = (np.stack(np.meshgrid(np.arange(n), np.arange(n)), -1).reshape(-1, 2) + 0.5) * spacing
    r = np.full(n * n, diameter / 2)
    return case, Pack(np.column_stack([xy, r]), r, n * spacing, n * spacing, top=diameter)


@pytest.mark.solver
@pytest.mark.slow
def test_the_chain_with_plasticity_embeds_more_than_the_elastic_chain(tmp_path, needs_liggghts):
    """A weak rock (c = 1 MPa, Table 2's phi and tensile strength) against the same plates that never yield
    (c = 500 MPa: the same B-bar discretisation, elastic): the grains sink further into the yielding faces.
    Measured: aperture 0.39327 mm against 0.39345 mm; 19 % of the top plate yielded (55-80 s, two runs)."""
    runs = {}
    for name, cohesion in (("weak", "1 MPa"), ("strong", "500 MPa")):
        case, pack = _sparse_case(cohesion)
        runs[name] = pipeline.run(case, tmp_path / name, pipeline.Progress(quiet=True), pack=pack)
    weak, strong = (runs[k].steps[-1] for k in ("weak", "strong"))
    assert weak.info["held"] and strong.info["held"] and weak.info["coupling_converged"]
    assert weak.info["aperture"] < strong.info["aperture"] - 0.05e-6  # more embedment where the rock yields
    assert strong.info["plastic_volume_top"] == 0.0 and weak.info["plastic_volume_top"] > 0.0
    with np.load(weak.path(coupling.ROCK_OUTPUT)) as c:
        assert float(c["top_plastic_strain"].max()) > 0.0  # the plastic zone on the face map
        assert c["top_plastic_state_equivalent"].size == 8 * 8 * 4 * 8  # the state at every quadrature point
        final = float(c["top_plastic_volume"])
        both = final + float(c["bottom_plastic_volume"])
    with np.load(runs["weak"].seating.path(coupling.ROCK_OUTPUT)) as c:
        assert final >= float(c["top_plastic_volume"])  # carried over: plastic strain only accumulates
    header, row = (tmp_path / "weak" / "results.csv").read_text().splitlines()[:2]
    column = header.split(",").index("plastic_volume_m3")
    assert float(row.split(",")[column]) == pytest.approx(both, rel=1e-6)
    import pyvista

    plates = pyvista.read(tmp_path / "weak" / "vtk" / "plates_p1.vtu")
    assert float(np.max(plates.point_data["plastic_strain"])) > 0.0


def test_plasticity_between_rigid_plates_is_refused_before_any_solver(tmp_path):
    case = small_case(coupling={"enabled": False}, mechanisms={"plasticity": {"cohesion": "10 MPa"}})
    with pytest.raises(case_mod.CaseError) as err:
        pipeline.run(case, tmp_path / "run", pipeline.Progress(quiet=True))
    message = str(err.value)
    assert "\n" not in message and message.startswith("coupling.enabled: false") and "plasticity" in message
    assert not (tmp_path / "run" / "stages").exists()


def test_the_mechanism_puts_the_rock_plasticity_on_the_case_and_into_the_stage_keys():
    case = small_case(rock={"preset": "sandstone_2h", "cohesion": "12 MPa"})
    mech = __import__("proppant_wf.mechanisms", fromlist=["get"]).get("plasticity")
    params = mech.defaults(case)
    assert params["cohesion"] == 12e6  # the rock's cohesion is the default
    plastic = mech.apply_to_case(case, params)
    assert plastic.coupling.plasticity == rp.DruckerPrager(12e6, 30.0, 25e6)
    assert case.coupling.plasticity is None
    assert "plasticity" not in coupling.hashed_inputs(case)["coupling"]  # elastic runs keep their keys
    assert coupling.hashed_inputs(plastic)["coupling"]["plasticity"]["cohesion"] == 12e6
    args = coupling._rock_args(plastic, coupling.settings(plastic), np.zeros((1, 2)), np.zeros((1, 3)))
    assert args["cohesion"] == 12e6 and "initial_plastic_strain" not in args
    # a case file cannot set it: it comes from the mechanism
    with pytest.raises(case_mod.CaseError, match=r"^coupling\.plasticity"):
        case_mod.from_dict({"coupling": {"plasticity": {"cohesion": 1}}})
    # the fast model's hardness: the same UCS
    assert mech.hardness(params, 30.0) == pytest.approx(3.0 * unconfined_strength(12e6, 30.0), rel=1e-12)
