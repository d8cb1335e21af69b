import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from proppant_wf import case as case_mod
from proppant_wf.case import CaseError, materials

CASES = Path(__file__).resolve().parent.parent / "cases"


def test_defaults_follow_the_paper():
    c = case_mod.from_dict({})
    assert c.rock.youngs_modulus == 20e9 and c.rock.poisson_ratio == 0.25  # Table 2, sandstone 2 h
    assert c.closure_pressures == (6.9e6, 13.8e6, 27.6e6, 41.4e6)
    assert c.plates.length_x == pytest.approx(10e-3) and c.plates.thickness == pytest.approx(5e-3)
    assert c.concentration.layers == 1


def test_presets_match_tables():
    assert case_mod.from_dict({"rock": "sandstone_21d"}).rock.youngs_modulus == 1e9
    assert case_mod.from_dict({"rock": "shale_smooth"}).rock.youngs_modulus == 2e9
    sand = case_mod.from_dict({"proppant": "sand"}).proppant
    assert sand.apparent_modulus == 0.2e9 and sand.crushing_strength == 50e6 and sand.density == 1540
    assert materials.PROPPANTS["ceramic"].apparent_modulus == 0.35e9


def test_units_in_the_file_become_si():
    c = case_mod.from_dict({"closure_pressures": ["1000 psi", "6000 psi"], "plates": {"length_x": "0.5 in"},
                            "rock": {"youngs_modulus": "5 GPa"}})
    assert c.closure_pressures[1] == pytest.approx(41.3685e6, rel=1e-5)
    assert c.plates.length_x == pytest.approx(12.7e-3)
    assert c.rock.youngs_modulus == 5e9


def test_sieve_distributions():
    ceramic = materials.sieve_distribution("20/40", "ceramic")
    assert ceramic.d_min == pytest.approx(0.42e-3) and ceramic.d_max == pytest.approx(0.841e-3)
    import numpy as np

    d = ceramic.sample(200_000, np.random.default_rng(0))
    mass = d**3
    coarse = mass[d > 0.595e-3].sum() / mass.sum()
    assert coarse == pytest.approx(0.8, abs=0.01)  # most ceramic mass between mesh 20 and 30
    sand = materials.sieve_distribution("20/40", "sand").sample(200_000, np.random.default_rng(0))
    m = sand**3
    assert m[sand > 0.6305e-3].sum() / m.sum() == pytest.approx(0.5, abs=0.01)  # even by mass over 20/40


@pytest.mark.parametrize("data, field, allowed", [
    ({"closure_pressures": ["500 MPa"]}, "closure_pressures[0]", "0.1 MPa to 200 MPa"),
    ({"closure_pressures": ["20 MPa", "10 MPa"]}, "closure_pressures[1]", "larger than the one before"),
    ({"rock": {"preset": "granite"}}, "rock.preset", "sandstone_2h"),
    ({"rock": {"youngs_modulus": "1 kPa"}}, "rock.youngs_modulus", "0.1 GPa to 400 GPa"),
    ({"proppant": {"sieve": "12/20"}}, "proppant.sieve", "20/40"),
    ({"proppant": {"diameter": "7 mm"}}, "proppant.diameter", "0.02 mm to 5 mm"),
    ({"concentration": {"layers": 5}}, "concentration.layers", "1 to 3"),
    ({"concentration": {"areal_density": "9 lb/ft2"}}, "concentration.areal_density", "0.01 lb/ft2 to 4 lb/ft2"),
    ({"dem": {"force_tolerance": 0.5}}, "dem.force_tolerance", "0.0001 to 0.05"),
    ({"dem": {"warp": 1}}, "dem.warp", "unknown field"),
    ({"plates": {"thickness": 5}}, "plates.thickness", "has no unit"),
    ({"colour": "red"}, "colour", "unknown section"),
])
def test_invalid_values_give_one_line_naming_the_field(data, field, allowed):
    with pytest.raises(CaseError) as err:
        case_mod.from_dict(data)
    text = str(err.value)
    assert text.startswith(field + ":"), text
    assert allowed in text and "\n" not in text


def test_cli_refuses_bad_case_with_exit_2_before_any_solver(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({"closure_pressures": ["6.9 MPa", "90000 psi"]}))
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "proppant_wf.cli", "run", str(bad), "--out", str(out)],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "closure_pressures[1]" in lines[0] and "200 MPa" in lines[0]
    assert not out.exists()  # nothing was started


def test_shipped_cases_are_valid():
    files = sorted(CASES.glob("*.yaml"))
    assert files
    for f in files:
        case_mod.load(f)
