"""The fast model: trends of the paper, the Hertz limit, and each mechanism's direction."""

from __future__ import annotations

import math

import numpy as np
import pytest

from proppant_wf import case as case_mod
from proppant_wf import mechanisms as mech_mod
from proppant_wf.models import fast


def _case(**sections):
    data = {"name": "f", "proppant": {"type": "ceramic", "sieve": "20/40"}, "concentration": {"layers": 1},
            "rock": "sandstone_2h", "closure_pressures": ["6.9 MPa", "13.8 MPa", "27.6 MPa", "41.4 MPa"]}
    data.update(sections)
    return case_mod.from_dict(data)


def test_embedment_grows_with_pressure_and_conductivity_falls():
    pred = fast.predict(_case())
    assert np.all(np.diff(pred.embedment) > 0)
    assert np.all(np.diff(pred.width) < 0)
    assert np.all(np.diff(pred.conductivity) < 0)
    assert np.all(pred.width < pred.initial_width)


def test_embedment_falls_with_rock_modulus():
    emb = [fast.predict(_case(rock={"youngs_modulus": f"{e} GPa"})).embedment[-1] for e in (0.5, 1, 5, 20, 60)]
    assert np.all(np.diff(emb) < 0)
    cond = [fast.predict(_case(rock={"youngs_modulus": f"{e} GPa"})).conductivity[-1] for e in (0.5, 5, 60)]
    assert np.all(np.diff(cond) > 0)


def test_more_layers_less_embedment_more_conductivity():
    preds = [fast.predict(_case(concentration={"layers": n})) for n in (1, 2, 3)]
    assert preds[0].embedment[-1] > preds[1].embedment[-1] > preds[2].embedment[-1]
    # a monolayer conducts least; between 2 and 3 layers the order follows the DEM stage's packs: the
    # 2-layer slab seats loose (porosity 0.55), the 3-layer pack jams at 0.465 (docs/fast_model.md), and
    # Kozeny-Carman turns that into a lower 3-layer permeability (the paper's Fig. 17b has 2 < 3)
    assert preds[0].conductivity[-1] < min(preds[1].conductivity[-1], preds[2].conductivity[-1])
    assert preds[1].porosity[-1] > preds[2].porosity[-1]


def test_hertz_limit_matches_the_analytic_formula():
    c = _case(proppant={"type": "ceramic", "diameter": "0.6 mm"}, rock={"youngs_modulus": "5 GPa"})
    pred = fast.predict(c)
    d = 0.6e-3
    n_a = c.concentration.coverage / (math.pi * d**2 / 4)
    force = np.array(c.closure_pressures) / n_a
    rock_c = (1 - c.rock.poisson_ratio**2) / c.rock.youngs_modulus
    grain_c = (1 - c.proppant.poisson_ratio**2) / c.proppant.youngs_modulus
    e_star = 1 / (rock_c + grain_c)
    delta = (9 * force**2 / (16 * e_star**2 * d / 2)) ** (1 / 3)
    assert pred.embedment == pytest.approx(delta * rock_c * e_star, rel=1e-9)
    assert pred.width == pytest.approx(d - 2 * delta, rel=1e-9)
    assert pred.plate_compression == pytest.approx(2 * np.array(c.closure_pressures) * 5e-3 / 5e9)


def test_kozeny_carman_on_the_unloaded_monolayer():
    c = _case(proppant={"type": "ceramic", "diameter": "0.6 mm"}, rock="steel")
    pred = fast.predict(c, pressures=[0.2e6])
    phi = 1 - c.concentration.coverage * 2 / 3  # spheres of d on a face area fraction c, aperture d
    assert pred.porosity[0] == pytest.approx(phi, rel=1e-3)
    # hydraulic radius: pore volume over wetted area per face area, grains 6 (1 - phi) w / d and both faces 2
    d = 0.6e-3
    r_h = phi * d / (6 * (1 - phi) + 2)
    assert pred.permeability[0] == pytest.approx(phi * r_h**2 * 36 / fast.KOZENY_CARMAN, rel=1e-2)


def test_far_from_the_faces_the_permeability_is_carmans():
    # without the faces' area, phi R_h^2 / 5 with R_h = phi d / (6 (1 - phi)) is d^2 phi^3 / (180 (1 - phi)^2)
    d, phi = 0.6e-3, 0.4
    r_h = phi * d / (6 * (1 - phi))
    assert phi * r_h**2 * 36 / fast.KOZENY_CARMAN == pytest.approx(d**2 * phi**3 / (180 * (1 - phi) ** 2), rel=1e-12)


def test_polydisperse_monolayer_is_carried_by_its_tallest_grains():
    c = _case(plates={"length_x": "10 mm", "length_y": "10 mm"})
    pred = fast.predict(c)
    d_max = c.size_distribution.d_max
    assert 0.9 * d_max < pred.initial_width <= d_max
    # more load per carrying grain than if every grain touched both faces: more closure than the Sauter
    mono = fast.predict(_case(proppant={"type": "ceramic", "diameter": "0.66 mm"}))
    assert (pred.initial_width - pred.width[-1]) > 1.5 * (mono.initial_width - mono.width[-1])


def _with(case, name, time_h=None, **params):
    mechs = mech_mod.resolve(case, {name: params})
    return fast.predict(case, time_h=time_h, mechanisms=mechs)


@pytest.mark.parametrize("name, params, width_way, cond_way", [
    ("crushing", {"strength": "30 MPa"}, -1, -1),
    ("softening", {"soak_time": "21 d", "modulus_ratio": 0.05}, -1, -1),
    ("roughness", {"amplitude": "40 um"}, +1, +1),
    ("fines", {"fines_yield": 0.05}, 0, -1),
    ("plasticity", {"cohesion": "10 MPa"}, -1, -1),
])
def test_each_mechanism_moves_the_prediction_the_expected_way(name, params, width_way, cond_way):
    c = _case(proppant={"type": "sand", "sieve": "20/40"})
    base = fast.predict(c)
    on = _with(c, name, **params)
    dw = on.width[-1] - base.width[-1]
    dk = on.conductivity[-1] / base.conductivity[-1] - 1
    if width_way == 0:
        assert dw == pytest.approx(0.0, abs=1e-12)
    else:
        assert np.sign(dw) == width_way and abs(dw) > 1e-6
    assert np.sign(dk) == cond_way and abs(dk) > 0.02


def test_creep_needs_time_at_pressure():
    c = _case()
    p = [27.6e6] * 3
    no_time = _with(c, "creep", modulus_ratio=0.5)
    assert no_time.embedment == pytest.approx(fast.predict(c).embedment)
    held = fast.predict(c, pressures=p, time_h=[0, 10, 50], mechanisms=mech_mod.resolve(c, {"creep": {}}))
    assert np.all(np.diff(held.embedment) > 0) and np.all(np.diff(held.conductivity) < 0)


def test_crushing_spares_the_crush_resistant_ceramic():
    sand = _case(proppant={"type": "sand", "sieve": "20/40"})
    ceramic = _case()
    sand_crushed, ceramic_crushed = _with(sand, "crushing").crushed, _with(ceramic, "crushing").crushed
    assert sand_crushed[-1] > 0.3 and np.all(ceramic_crushed < sand_crushed)
    # judged grain by grain, the tallest ceramic grains begin to break at 41.4 MPa (0.18; the chain's 2.8 mm
    # ceramic monolayers stay below 0.6 of their strength there: docs/fast_model.md); none by 27.6 MPa
    assert ceramic_crushed[-2] < 0.05
