"""The mechanism registry: discovery, validation of a case's mechanisms section, each mechanism's hooks."""

from __future__ import annotations

import numpy as np
import pytest

from proppant_wf import case as case_mod
from proppant_wf import mechanisms as mech_mod
from proppant_wf.mechanisms import crushing

CATALOGUE = ["crushing", "softening", "roughness", "fines", "plasticity", "creep"]


def _case(**sections):
    data = {"name": "m", "proppant": {"type": "sand", "sieve": "20/40"}, "rock": "sandstone_2h",
            "closure_pressures": ["6.9 MPa", "13.8 MPa", "27.6 MPa", "41.4 MPa"]}
    data.update(sections)
    return case_mod.from_dict(data)


def test_builtins_are_registered_with_declared_parameters():
    reg = mech_mod.registry(refresh=True)
    assert set(CATALOGUE) | {"embedment"} <= set(reg)
    assert reg["embedment"].always_on
    assert sorted(mech_mod.catalogue()) == sorted(CATALOGUE)
    for name in CATALOGUE:
        m = reg[name]
        assert m.fitted, name
        for p in m.parameters:
            lo, hi = p.bounds
            assert lo <= p.default <= hi, (name, p.name)
            assert p.prior in ("uniform", "log-uniform")


def test_entry_point_plugins_are_discovered(monkeypatch):
    class Toy(mech_mod.Mechanism):
        name = "toy"
        parameters = (mech_mod.Parameter("gain", "", (0.0, 2.0), 1.0),)

    class EP:
        name = "toy"

        def load(self):
            return Toy

    def fake_entry_points(group=None):
        assert group == mech_mod.ENTRY_POINT_GROUP
        return [EP()]

    monkeypatch.setattr(mech_mod.metadata, "entry_points", fake_entry_points)
    try:
        assert "toy" in mech_mod.registry(refresh=True)
        resolved = mech_mod.resolve(_case(mechanisms={"toy": {"gain": 1.5}}))
        assert [m.name for m, _ in resolved] == ["embedment", "toy"]
    finally:
        monkeypatch.undo()
        mech_mod.registry(refresh=True)


def test_resolve_parses_units_and_fills_defaults():
    resolved = dict((m.name, p) for m, p in mech_mod.resolve(
        _case(mechanisms={"crushing": {"strength": "60 MPa"}, "softening": {"soak_time": "21 d"}})))
    assert resolved["crushing"]["strength"] == pytest.approx(60e6)
    assert resolved["crushing"]["weibull_modulus"] == 3.0
    assert resolved["softening"]["soak_time"] == pytest.approx(21 * 86400)
    assert "embedment" in resolved


@pytest.mark.parametrize("section, words", [
    ({"crushing": {"strength": "1 GPa GPa"}}, "mechanisms.crushing.strength"),
    ({"crushing": {"strength": "2 MPa"}}, "mechanisms.crushing.strength: '2 MPa' is out of range; allowed 5 MPa"),
    ({"crushing": {"strength": 50}}, "mechanisms.crushing.strength: 50 has no unit"),
    ({"crushing": {"stregth": "50 MPa"}}, "mechanisms.crushing.stregth: unknown parameter; allowed: strength"),
    ({"softening": {"modulus_ratio": 3}}, "mechanisms.softening.modulus_ratio: 3 is out of range"),
    ({"teleport": {}}, "mechanisms.teleport: unknown mechanism; allowed:"),
    ({"creep": "fast"}, "mechanisms.creep: must be a mapping"),
])
def test_bad_mechanism_sections_name_the_field(section, words):
    with pytest.raises(case_mod.CaseError) as err:
        mech_mod.resolve(_case(mechanisms=section))
    assert words in str(err.value)
    assert "\n" not in str(err.value)


def test_crushing_replaces_a_grain_by_four_fragments_of_equal_volume():
    m = mech_mod.get("crushing")
    params = m.defaults()
    particles = {"centers": np.zeros((2, 3)), "radii": np.array([0.3e-3, 0.3e-3]),
                 "stress": np.array([1e9, 1e6]), "proppant": "sand"}
    out = m.replace_crushed(particles, params)
    assert out["radii"].size == 5 and out["crushed"] == 1
    frag = np.sort(out["radii"][1:])
    assert frag == pytest.approx(1.4559 * 0.3e-3 * np.array([0.33, 0.33, 0.5, 0.5]))
    assert np.sum(frag**3) == pytest.approx(0.3e-3**3, rel=0.01)
    assert crushing.characteristic_stress(1.0, 1.0) == pytest.approx(np.sqrt(2) / (2 * np.pi))


def test_softening_material_hook_lowers_the_rock_modulus_with_soak_time():
    m = mech_mod.get("softening")
    short = m.material({"rock_youngs_modulus": 20e9}, {**m.defaults(), "soak_time": 2 * 3600.0})
    long = m.material({"rock_youngs_modulus": 20e9}, {**m.defaults(), "soak_time": 21 * 86400.0})
    assert long["rock_youngs_modulus"] < short["rock_youngs_modulus"] < 20e9


def test_roughness_plate_hook_roughens_the_faces():
    m = mech_mod.get("roughness")
    h = m.rough_heights(np.zeros((32, 32)), {"amplitude": 20e-6})
    assert 10e-6 < h.std() < 30e-6
