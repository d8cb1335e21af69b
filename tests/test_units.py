import math

import pytest

from proppant_wf.case import units


def test_pressure_units_agree():
    assert units.parse("6000 psi", "pressure", "p") == pytest.approx(41.3685e6, rel=1e-5)
    assert units.parse("41.4 MPa", "pressure", "p") == 41.4e6
    assert units.convert(41.4e6, "psi", "pressure") == pytest.approx(6004.6, rel=1e-4)


def test_concentration_lb_per_ft2():
    # 1 lb/ft2 = 0.45359237 kg / 0.09290304 m2
    assert units.parse("2 lb/ft2", "areal_density", "c") == pytest.approx(2 * 4.882428, rel=1e-6)


def test_conductivity_units():
    # 1 D = 0.9869233 um2, so 1 mD*ft = 0.9869233e-3 um2 * 30.48 cm
    one_mdft = units.parse("1 mD*ft", "conductivity", "kw")
    assert units.convert(one_mdft, "um2*cm", "conductivity") == pytest.approx(0.9869233e-3 * 30.48, rel=1e-6)


def test_round_trip_every_unit():
    for dim, table in units.UNITS.items():
        for unit in table:
            assert units.convert(units.parse(f"3.5 {unit}", dim, "f"), unit, dim) == pytest.approx(3.5)


@pytest.mark.parametrize("bad, message", [
    (41.4, "has no unit"),
    ("41.4", "not a quantity"),
    ("41.4 furlongs", "not a pressure unit"),
    ("MPa", "not a quantity"),
])
def test_bad_quantities_name_the_field(bad, message):
    with pytest.raises(units.UnitError) as err:
        units.parse(bad, "pressure", "closure_pressures[0]")
    text = str(err.value)
    assert text.startswith("closure_pressures[0]:") and message in text and "\n" not in text


def test_exact_round_trips_doubles():
    x = math.pi * 1e-4
    assert float(units.exact(x)) == x
