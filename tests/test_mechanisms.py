"""The mechanism registry: discovery, validation of a case's mechanisms section, each mechanism's hooks."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from proppant_wf import case as case_mod
from proppant_wf import mechanisms as mech_mod
from proppant_wf.mechanisms import crushing, hooks
from proppant_wf.physics.grain_stress import octahedral_shear_stress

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
    ({"crushing": {"stregth": "50 MPa"}},
     "mechanisms.crushing.stregth: unknown parameter; allowed: ceramic_weibull_modulus, min_fragment_radius, seed, "
     "strength, weibull_modulus"),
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
    params = m.defaults() | {"weibull_modulus": 1000.0}
    r = 0.3e-3
    stress = np.zeros((2, 3, 3))
    stress[:, 2, 2] = [-1e9, -1e6]  # the first far above the strength, the second far below
    grains = hooks.GrainSet(np.array([1, 2]), np.array([[1e-3, 1e-3, r], [2e-3, 1e-3, r]]), np.full(2, r), stress,
                            octahedral_shear_stress(stress), 13.8e6, "sand")
    out = m.between_increments(grains, params)
    assert out.count == 5 and list(out.grain_id) == [2, -1, -1, -1, -1]
    frag = np.sort(out.radius[1:])
    assert frag == pytest.approx(crushing.FRAGMENT_SCALE * r * np.array([1 / 3, 1 / 3, 0.5, 0.5]), rel=1e-12)
    assert np.sum(frag**3) == pytest.approx(r**3, rel=1e-12)  # volume and mass exactly
    # unscaled, the fragments sit inside the parent without overlapping, side by side normal to the load (z)
    centres, unscaled = out.position[1:], out.radius[1:] / crushing.FRAGMENT_SCALE
    assert np.all(np.linalg.norm(centres - grains.position[0], axis=1) + unscaled <= r * (1 + 1e-12))
    gap = np.linalg.norm(centres[:, None] - centres[None], axis=2) - (unscaled[:, None] + unscaled[None])
    assert gap[np.triu_indices(4, 1)].min() >= -1e-12 * r
    assert np.allclose(centres[:, 2], r)
    assert np.allclose(np.linalg.norm(centres[:2] - grains.position[0], axis=1), r / 2)
    assert crushing.characteristic_stress(1.0, 1.0) == pytest.approx(np.sqrt(2) / (2 * np.pi))
    # the comminution limit: a grain whose R/3 fragment would be below it does not crush
    tiny = dataclasses.replace(grains, radius=np.full(2, 0.1e-3))
    assert m.between_increments(tiny, params | {"min_fragment_radius": 0.06e-3}) is tiny


def test_crushing_strengths_are_weibull_and_repeatable():
    m = mech_mod.get("crushing")
    params = m.defaults() | {"weibull_modulus": 3.0}
    n = 4000
    stress = np.zeros((n, 3, 3))
    stress[:, 2, 2] = -50e6 * 3 / np.sqrt(2)  # sigma_s = the strength at R_ref: P(crush) = 1 - 1/e
    grains = hooks.GrainSet(np.arange(1, n + 1), np.zeros((n, 3)), np.full(n, crushing.R_REF), stress,
                            octahedral_shear_stress(stress), 27.6e6, "sand")
    first = m.crushed(grains, params)
    assert first.mean() == pytest.approx(1 - np.exp(-1), abs=0.03)
    assert np.array_equal(first, m.crushed(grains, params))  # the same grains on a rerun
    assert not m.crushed(dataclasses.replace(grains, proppant="ceramic"), params).mean() > 0.05


def test_softening_material_hook_lowers_the_rock_modulus_with_soak_time():
    m = mech_mod.get("softening")
    short = m.material({"rock_youngs_modulus": 20e9}, {**m.defaults(), "soak_time": 2 * 3600.0})
    long = m.material({"rock_youngs_modulus": 20e9}, {**m.defaults(), "soak_time": 21 * 86400.0})
    assert long["rock_youngs_modulus"] < short["rock_youngs_modulus"] < 20e9


def test_roughness_plate_hook_roughens_the_faces():
    m = mech_mod.get("roughness")
    x = np.linspace(0.0, 10e-3, 41)
    faces = m.plate_faces(hooks.PlateFaces(x, x, np.zeros((41, 41)), np.zeros((41, 41))), {"amplitude": 20e-6})
    assert np.std(faces.bottom[:-1, :-1]) == pytest.approx(20e-6, rel=1e-12)  # RMS = amplitude
