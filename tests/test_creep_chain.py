"""Creep in the solver chain: the standard linear solid's J(t) (physics/viscoelastic.py), the time-stepped SLS plate
in dolfinx against the analytic creep, the correspondence mode of the chain (DEM re-held at each ``hold:`` time,
LIGGGHTS and lbmpy), the fast model's Lee–Radok law, and softening's E(soak time) in chain and fast model."""

from __future__ import annotations

import contextlib
import io
import math

import numpy as np
import pytest
import yaml

from proppant_wf import case as case_mod
from proppant_wf import cli
from proppant_wf import mechanisms as mech_mod
from proppant_wf.errors import CaseError
from proppant_wf.mechanisms import hooks
from proppant_wf.models import fast
from proppant_wf.physics import hertz
from proppant_wf.physics import viscoelastic as ve
from tests.conftest import small_case

H = 3600.0
R, TAU = 0.5, 20 * H  # the SLS of solvers.md: u(50 h)/u(0+) = 1.9179


def test_the_creep_compliance_is_the_standard_linear_solid():
    e0, t = 20e9, np.array([0.0, 1 * H, 20 * H, 50 * H, 1e4 * H])
    e_inf = R * e0
    analytic = 1 / e_inf - (1 / e_inf - 1 / e0) * np.exp(-t / TAU)
    assert ve.creep_compliance(t, e0, R, TAU) == pytest.approx(analytic, rel=1e-13)
    assert ve.creep_function(0.0, R, TAU) == 1.0  # exactly: no time leaves every modulus as it was
    assert ve.creep_function(50 * H, R, TAU) == pytest.approx(1.917915, rel=1e-6)
    assert ve.creep_modulus(1e4 * H, e0, R, TAU) == pytest.approx(e_inf, rel=1e-12)  # fully relaxed
    assert ve.creep_function(t, 1.0, TAU) == pytest.approx(np.ones_like(t))  # r = 1: an elastic rock
    assert ve.lee_radok_ratio(t, R, TAU) == pytest.approx((analytic * e0) ** (2 / 3), rel=1e-12)
    assert np.all(np.diff(ve.creep_function(t, R, TAU)) > 0)


def test_the_exact_maxwell_update_follows_the_analytic_creep_of_a_bar():
    # a 1-D SLS bar under a constant stress, time-stepped as the plate is: strain within 1e-4 of s J(t)
    e0, stress, dt = 20e9, 41.4e6, 50 * H / 40
    a, g = ve.maxwell_step(dt, R, TAU)
    eps = stress / e0  # t = 0+: elastic
    s_m = (1 - R) * e0 * eps
    for n in range(1, 41):
        # r e0 eps_new + a s_m + g (1 - r) e0 (eps_new - eps) = stress
        new = (stress - a * s_m + g * (1 - R) * e0 * eps) / ((R + g * (1 - R)) * e0)
        s_m = a * s_m + g * (1 - R) * e0 * (new - eps)
        eps = new
        assert eps == pytest.approx(stress * ve.creep_compliance(n * dt, e0, R, TAU), rel=1e-4)
    assert eps * e0 / stress == pytest.approx(1.9179, abs=2e-4)


def test_the_hereditary_modulus_superposes_the_load_steps():
    e0 = 20e9
    assert ve.hereditary_modulus([0.1e6, 13.8e6], [0.0, 0.0], 0.0, e0, R, TAU) == e0  # exactly
    one = ve.hereditary_modulus([0.1e6, 13.8e6], [0.0, 0.0], 50 * H, e0, R, TAU)
    assert one == pytest.approx(ve.creep_modulus(50 * H, e0, R, TAU), rel=1e-12)  # one load, held: 1/J(t)
    # 13.8 MPa held 50 h, then 41.4 MPa for 5 h: the older step has crept further than the new one
    p, starts, t = [13.8e6, 41.4e6], [0.0, 50 * H], 55 * H
    strain = 13.8e6 * ve.creep_compliance(t, e0, R, TAU) + 27.6e6 * ve.creep_compliance(5 * H, e0, R, TAU)
    assert ve.hereditary_modulus(p, starts, t, e0, R, TAU) == pytest.approx(41.4e6 / strain, rel=1e-12)
    fresh = ve.creep_modulus(5 * H, e0, R, TAU)
    assert ve.hereditary_modulus(p, starts, t, e0, R, TAU) < fresh  # the history softens it more


def test_the_fast_model_creeps_as_hertz_with_e_of_t_and_as_lee_radok_for_a_rigid_grain():
    times = np.array([0.0, 5.0, 25.0, 50.0])
    creep = mech_mod.get("creep")
    params = dict(creep.defaults(), modulus_ratio=R, retardation_time=TAU)
    for grain_e, rigid in ((60e9, False), (1e12, True)):
        c = small_case(proppant={"type": "custom", "diameter": "0.6 mm", "youngs_modulus": f"{grain_e / 1e9:g} GPa",
                                 "density": "2700 kg/m3"})
        pred = fast.predict(c, pressures=[27.6e6] * 4, time_h=times, mechanisms=[(creep, params)])
        phi = ve.creep_function(times * H, R, TAU)
        c_r = hertz.compliance(c.rock.youngs_modulus, c.rock.poisson_ratio)
        c_g = hertz.compliance(grain_e, c.proppant.poisson_ratio)
        # Hertz at constant load with the rock's compliance times E0 J(t): the rock's share of the approach
        expected = phi * ((c_r * phi + c_g) / (c_r + c_g)) ** (-1 / 3)
        assert pred.embedment / pred.embedment[0] == pytest.approx(expected, rel=1e-9)
        if rigid:  # Lee & Radok: delta(t)/delta0 = (J(t)/J(0))^(2/3)
            assert pred.embedment / pred.embedment[0] == pytest.approx(ve.lee_radok_ratio(times * H, R, TAU),
                                                                       rel=0.01)
        assert np.all(np.diff(pred.width) < 0) and np.all(np.diff(pred.conductivity) < 0)


def test_chain_and_fast_model_use_one_creep_law_and_one_softening_law():
    c = small_case()
    creep, soft = mech_mod.get("creep"), mech_mod.get("softening")
    params = dict(creep.defaults(), modulus_ratio=0.3, retardation_time=7 * H)
    for t in (0.0, 1 * H, 50 * H):
        chain = creep.hold_material(mech_mod.material_props(c), params,
                                    hooks.LoadHistory((0.1e6, 27.6e6), (0.0, 0.0), t, t))
        state = fast.initial_state(c, np.array([27.6e6]), np.array([t]), fast.pack_geometry(c), {})
        creep.fast_material(state, params)
        assert chain["rock_youngs_modulus"] == pytest.approx(float(state.rock_E[0]), rel=1e-13)
    # softening (item 4 of issue 12): the chain's E(soak time) through the material hook is the fast model's
    for days in (0.0, 2 / 24, 21.0):
        sp = dict(soft.defaults(), modulus_ratio=0.05, soak_time=days * 86400.0)
        chained = soft.apply_to_case(c, sp).rock.youngs_modulus
        state = fast.initial_state(c, np.array([27.6e6]), np.array([0.0]), fast.pack_geometry(c), {})
        soft.fast_material(state, sp)
        assert chained == pytest.approx(float(state.rock_E[0]), rel=1e-13)
        assert chained == pytest.approx(c.rock.youngs_modulus * (0.05 + 0.95 * math.exp(-days / 3)), rel=1e-12)


@pytest.mark.parametrize("hold, says", [
    ("-5 h", "hold: '-5 h' is out of range; allowed 0 h to 2000 h"),
    (["0 h", "50 h", "5 h"], "hold[2]: '5 h' must be larger than the time before"),
    (50, "hold: 50 has no unit"),
    ("3000 h", "hold: '3000 h' is out of range; allowed 0 h to 2000 h"),
    ([f"{k} h" for k in range(1, 15)], "hold: 14 times after loading is out of range; allowed 1 to 12"),
])
def test_bad_hold_is_refused_in_one_line(tmp_path, hold, says):
    with pytest.raises(CaseError) as err:
        case_mod.from_dict({"hold": hold})
    assert says in str(err.value) and "\n" not in str(err.value)
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump({"hold": hold}))
    stderr = io.StringIO()
    with contextlib.redirect_stderr(stderr), contextlib.redirect_stdout(io.StringIO()):
        assert cli.main(["check", str(path)]) == 2
    (line,) = stderr.getvalue().strip().splitlines()
    assert says in line


def test_hold_times_are_read_in_si():
    assert case_mod.from_dict({"hold": "50 h"}).hold == (50 * H,)
    assert case_mod.from_dict({"hold": ["0 h", "5 h", "25 h", "50 h"]}).hold == (5 * H, 25 * H, 50 * H)
    assert case_mod.from_dict({}).hold == ()


@pytest.mark.solver
def test_a_uniformly_loaded_sls_plate_follows_the_analytic_creep(tmp_path):
    from proppant_wf.chain import rock, rock_creep

    times = np.array([5.0, 25.0, 50.0]) * H
    plate = dict(length_x=10e-3, length_y=10e-3, thickness=5e-3, cells=np.array([6, 6, 3]), youngs_modulus=20e9,
                 poisson_ratio=0.25, support="confined")
    rock_creep.write_creep_input(tmp_path / "u", times, R, TAU, uniform_pressure=41.4e6, **plate,
                                 contact_points=np.zeros((0, 2)), contact_forces=np.zeros((0, 3)),
                                 patch_radius=np.zeros(0))
    out = rock_creep.run_creep_stage(tmp_path / "u")
    nu, e0 = 0.25, 20e9
    confined = e0 * (1 - nu) / ((1 + nu) * (1 - 2 * nu))  # uniaxial strain: u = p h / M at t = 0+
    assert out["face_uz_mean"][0] == pytest.approx(-41.4e6 * 5e-3 / confined, rel=1e-9)
    ratio = out["face_uz_mean"] / out["face_uz_mean"][0]
    analytic = ve.creep_function(out["times"], R, TAU)
    assert ratio == pytest.approx(analytic, rel=0.01)
    assert ratio == pytest.approx(analytic, rel=2e-4)  # measured 3.5e-5 at 50 h with 40 steps
    # contact loads (Hertz patches): the time-stepped plate against one elastic solve at E = 1/J(50 h), the
    # correspondence mode of the chain
    contacts = dict(contact_points=np.array([[3e-3, 4e-3], [6.5e-3, 6e-3]]),
                    contact_forces=np.array([[0, 0, -60.0], [0, 0, -40.0]]), patch_radius=np.full(2, 0.2e-3))
    rock_creep.write_creep_input(tmp_path / "c", times[-1:], R, TAU, **plate, **contacts)
    stepped = rock_creep.run_creep_stage(tmp_path / "c")["face_uz"][-1]
    (tmp_path / "e").mkdir()
    rock.write_rock_input(tmp_path / "e", **(plate | contacts | {"youngs_modulus": ve.creep_modulus(50 * H, e0, R,
                                                                                                     TAU)}))
    elastic = rock.run_rock_stage(tmp_path / "e")["face_u"][:, :, 2]
    assert np.max(np.abs(stepped - elastic)) / np.max(np.abs(elastic)) < 2e-4


@pytest.mark.solver
def test_width_and_conductivity_fall_with_time_at_pressure(tmp_path, needs_liggghts):
    from proppant_wf.workflow import pipeline

    sections = dict(closure_pressures=["27.6 MPa"], hold=["0 h", "5 h", "50 h"], coupling={"enabled": False},
                    flow={"backend": "lbm", "voxel": "0.06 mm"})
    crept = small_case(**sections, mechanisms={"creep": {"modulus_ratio": 0.5, "retardation_time": "20 h"}})
    result = pipeline.run(crept, tmp_path / "run", pipeline.Progress(quiet=True))
    s = result.summary
    assert [r.name for r in result.steps] == ["dem-p1", "dem-p1-t1", "dem-p1-t2"]
    assert s.hold_time.tolist() == [0.0, 5 * H, 50 * H] and np.all(s.closure_pressure == 27.6e6)
    assert np.all(s.quasi_static)
    assert np.all(np.diff(s.aperture) < 0), s.aperture
    assert np.all(np.diff(s.conductivity) < 0), s.conductivity
    moduli = [r.info["rock_youngs_modulus"] for r in result.steps]
    assert moduli == pytest.approx([ve.creep_modulus(t, crept.rock.youngs_modulus, 0.5, TAU) for t in s.hold_time])
    # time without creep does nothing: one row, the loading step itself (the same stage)
    plain = small_case(**sections)
    still = pipeline.run(plain, tmp_path / "run", pipeline.Progress(quiet=True))
    assert len(still.steps) == 1 and still.steps[0].cached and still.summary.aperture[0] == s.aperture[0]


def test_full_fidelity_holds_the_measured_times_and_reads_each_point_at_its_time(tmp_path):
    from proppant_wf.evidence import full, synth
    from proppant_wf.results.summary import RunSummary

    study = synth.make_study(tmp_path, "creep", seed=1)
    (series,) = [s for s in study.series if s.name == "ceramic_hold_2h"]
    case, info = full.chain_case(series, {"creep": {"modulus_ratio": 0.5, "retardation_time": TAU}})
    assert case.hold == (10 * H, 50 * H) and "creep" in info["applied"] and not info["not_in_chain"]
    # the chain's rows: each pressure at 0, 10 and 50 h; the width tells the row
    p = np.repeat([20.7e6, 41.4e6], 3)
    t = np.tile([0.0, 10 * H, 50 * H], 2)
    summary = RunSummary.filled("s", p, aperture=np.arange(6.0), hold_time=t)
    pred = full.chain_prediction(series, summary)
    expected = [3 * (pp > 30e6) + [0.0, 10.0, 50.0].index(tt)
                for pp, tt in zip(series.data.pressure, series.data.time_h, strict=True)]
    assert pred.width.tolist() == [float(e) for e in expected]
