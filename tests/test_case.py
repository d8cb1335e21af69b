import dataclasses
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from proppant_wf import case as case_mod
from proppant_wf.case import CaseError, materials, resources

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


# --- the flow section, every section up front, resources ---------------------------------------------------

def _pwf(*args, env=None):
    import os

    # the timeout: a refusal is instant, and a case that slipped through must fail the test, not run the chain
    return subprocess.run([sys.executable, "-m", "proppant_wf.cli", *map(str, args)], capture_output=True,
                          text=True, env=None if env is None else {**os.environ, **env}, timeout=120)


@pytest.mark.parametrize("flow, field, says", [
    ({"voxel": "-3 mm"}, "flow.voxel", "allowed 0.005 mm to 0.2 mm"),
    ({"voxel": "banana"}, "flow.voxel", "not a quantity"),
    ({"voxel": 0.04}, "flow.voxel", "has no unit"),
    ({"voxel": ["0.04 mm"]}, "flow.voxel", "not a quantity"),
    ({"backend": "lattice"}, "flow.backend", "allowed: lbm, openfoam, both"),
    ({"backend": ["lbm"]}, "flow.backend", "allowed: lbm, openfoam, both"),
    ({"colour": "red"}, "flow.colour", "unknown field"),
    ({"enabled": "yes"}, "flow.enabled", "true or false"),
    ({"max_steps": 1.5}, "flow.max_steps", "not an integer"),
    ({"max_steps": [1000]}, "flow.max_steps", "not an integer"),
    ({"tolerance": "small"}, "flow.tolerance", "not a number"),
    ({"threads": 0}, "flow.threads", "allowed 1 to 1024"),
    ({"directions": "x"}, "flow.directions", "list of 'x' and/or 'y'"),
    ({"directions": ["x", "x"]}, "flow.directions", "each once"),
    ({"viscosity": "1 kPa"}, "flow.viscosity", "not a viscosity unit"),
    ({"dtype": "float16"}, "flow.dtype", "allowed: float32, float64"),
])
def test_pwf_check_refuses_each_invalid_flow_value_in_one_line(tmp_path, flow, field, says):
    path = tmp_path / "case.yaml"
    path.write_text(yaml.safe_dump({"flow": flow}))
    proc = _pwf("check", path)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert f": {field}:" in lines[0] and says in lines[0], lines[0]
    assert proc.stdout == ""


def test_a_flow_section_that_is_not_a_mapping_is_refused(tmp_path):
    path = tmp_path / "case.yaml"
    path.write_text("flow: [lbm]\n")
    proc = _pwf("check", path)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and ": flow: must be a mapping" in proc.stderr


def test_pwf_run_refuses_a_bad_flow_value_before_anything_runs(tmp_path):
    path = tmp_path / "case.yaml"
    path.write_text(yaml.safe_dump({"plates": {"length_x": "2.4 mm", "length_y": "2.4 mm"},
                                    "closure_pressures": ["6.9 MPa"], "flow": {"voxel": "banana"}}))
    out = tmp_path / "run"
    proc = _pwf("run", path, "--out", out)
    assert proc.returncode == 2 and "flow.voxel" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert not out.exists()  # no pack, no DEM: the flow section used to be read only after them


def test_flow_section_becomes_si_controls():
    flow = case_mod.from_dict({"flow": {"backend": "both", "voxel": "20 um", "viscosity": "2 cP", "threads": 3,
                                        "directions": ["y"], "dtype": "float32", "enabled": False}}).flow
    assert isinstance(flow, case_mod.Flow)
    assert flow.backends == ("lbm", "openfoam") and flow.voxel == pytest.approx(20e-6)
    assert flow.viscosity == pytest.approx(2e-3) and flow.threads == 3 and flow.directions == ("y",)
    assert flow.dtype == "float32" and flow.enabled is False
    from proppant_wf.chain.flow import stage

    case = case_mod.from_dict({"flow": {"voxel": "0.03 mm"}})
    assert stage.controls(case) is case.flow and stage.FlowControls is case_mod.Flow


def test_default_flow_controls_and_flow_section_are_unchanged():
    """The flow stage hashes asdict(controls): the default case's flow stages keep their hashes (changed once, on
    purpose: conductivity along x only by default, as API RP 19D measures it, and once for the bounce-back
    fused into the LB kernels, and once for the relaxation time chosen per pore space; each moves k within its
    convergence tolerance — issue 14)."""
    case = case_mod.from_dict({})
    assert dataclasses.asdict(case.flow) == {
        "enabled": True, "backends": ("lbm",), "voxel": 0.04e-3, "directions": ("x",), "dtype": "float64",
        "tolerance": 1e-5, "error_tolerance": 1e-3, "max_steps": 200_000, "warm_start": True, "viscosity": 1e-3,
        "fit_voxel": True, "threads": None, "target": "auto", "bounce_back": "fused", "relaxation_time": None,
        "extra": {}}
    assert case.section("flow") == {}
    written = {"voxel": "0.02 mm", "directions": ["x"]}
    assert case_mod.from_dict({"flow": written}).section("flow") == written  # as written, as before


def test_mechanisms_are_validated_with_the_case():
    with pytest.raises(CaseError) as err:
        case_mod.from_dict({"mechanisms": {"crushing": {"strength": "1 Pa"}}})
    assert str(err.value).startswith("mechanisms.crushing.strength:") and "out of range" in str(err.value)
    with pytest.raises(CaseError, match=r"^mechanisms\.warp: unknown mechanism"):
        case_mod.from_dict({"mechanisms": {"warp": {}}})


def test_sweeps_inherit_the_flow_checks(tmp_path):
    from proppant_wf.hpc import sweep

    path = tmp_path / "sweep.yaml"
    path.write_text(yaml.safe_dump({"name": "s", "base": {}, "grid": {"flow.voxel": ["0.04 mm", "-3 mm"]}}))
    with pytest.raises(CaseError) as err:
        sweep.load(path)
    assert "point 1" in str(err.value) and "flow.voxel: '-3 mm' is out of range" in str(err.value)


def test_check_range_gives_the_standard_line():
    assert case_mod.check_range(2e-3, "plates.thickness", 0.5e-3, 0.1, "mm", "length") == 2e-3
    with pytest.raises(CaseError) as err:
        case_mod.check_range(-3e-3, "flow.voxel", 5e-6, 0.2e-3, "mm", "length", given="-3 mm")
    assert str(err.value) == "flow.voxel: '-3 mm' is out of range; allowed 0.005 mm to 0.2 mm"
    with pytest.raises(CaseError) as err:
        case_mod.check_range(5e7, "rock.cohesion", 0.0, 1e6, "MPa", "pressure")
    assert str(err.value) == "rock.cohesion: '50 MPa' is out of range; allowed 0 MPa to 1 MPa"
    with pytest.raises(CaseError) as err:
        case_mod.check_range(0, "dem.seed", 1, 2**31 - 1)
    assert str(err.value) == "dem.seed: 0 is out of range; allowed 1 to 2147483647"
    with pytest.raises(CaseError, match="is out of range; allowed 0 to 1$"):
        case_mod.check_range(float("nan"), "concentration.coverage", 0.0, 1.0)


def test_pwf_check_refuses_a_grid_beyond_the_machine_with_estimate_and_limit(tmp_path):
    path = tmp_path / "big.yaml"
    path.write_text(yaml.safe_dump({"plates": {"length_x": "200 mm", "length_y": "200 mm"},
                                    "coupling": {"enabled": False}, "flow": {"voxel": "0.005 mm"}}))
    proc = _pwf("check", path)
    assert proc.returncode == 2
    (line,) = proc.stderr.strip().splitlines()
    assert "flow.voxel: 0.005 mm needs ~" in line and "TiB for the float64 lattice-Boltzmann grid" in line
    assert "(40000 x 40000 x " in line and "this machine has " in line and "GiB" in line


def test_the_stated_memory_decides(tmp_path):
    path = tmp_path / "default.yaml"
    path.write_text(yaml.safe_dump({"flow": {"backend": "both"}}))
    est = resources.estimate(case_mod.demand(case_mod.load(path)))
    assert 2**30 < est.openfoam_bytes < 3 * 2**30 and est.lattice_boltzmann_bytes < 2**30
    proc = _pwf("check", path, env={resources.MEMORY_ENV: "3"})
    assert proc.returncode == 0, proc.stderr
    proc = _pwf("check", path, env={resources.MEMORY_ENV: "1"})
    assert proc.returncode == 2
    (line,) = proc.stderr.strip().splitlines()
    assert f"for the OpenFOAM mesh ({' x '.join(map(str, est.grid))} cells on 10 mm x 10 mm plates)" in line
    assert line.endswith(f"; {resources.MEMORY_ENV} allows 1 GiB")
    assert f"needs ~{resources.format_bytes(est.openfoam_bytes)} for" in line
    proc = _pwf("check", path, env={resources.MEMORY_ENV: "lots"})
    assert proc.returncode == 2 and f"{resources.MEMORY_ENV}: 'lots'" in proc.stderr


def test_machine_memory_is_read_from_meminfo(tmp_path, monkeypatch):
    monkeypatch.delenv(resources.MEMORY_ENV, raising=False)
    meminfo = tmp_path / "meminfo"
    meminfo.write_text("MemTotal:        1048576 kB\nMemFree:          1000 kB\n")
    monkeypatch.setattr(resources, "MEMINFO", meminfo)
    assert resources.machine_memory() == (2.0**30, "this machine has 1 GiB")
    with pytest.raises(CaseError, match=r"^flow\.voxel: 0\.04 mm needs ~.* this machine has 1 GiB$"):
        case_mod.from_dict({"flow": {"backend": "openfoam"}})  # ~2 GiB of OpenFOAM mesh
    monkeypatch.setattr(resources, "MEMINFO", tmp_path / "missing")
    memory, where = resources.machine_memory()
    assert memory == resources.MEMORY_FALLBACK and "24 GiB (assumed" in where


def test_grain_count_beyond_the_limit_is_refused():
    data = {"plates": {"length_x": "200 mm", "length_y": "200 mm"}, "proppant": {"type": "sand", "sieve": "100"},
            "concentration": {"layers": 3}, "coupling": {"enabled": False}}
    with pytest.raises(CaseError) as err:
        case_mod.from_dict(data)
    text = str(err.value)
    assert text.startswith("concentration.layers: 3 layer(s) of 0.105-0.21 mm grains on 200 mm x 200 mm plates")
    assert f"the limit is {resources.MAX_GRAINS:,}" in text and "MAX_GRAINS" in text
    grains = int(text.split("is ~")[1].split(" grains")[0].replace(",", ""))
    assert grains > resources.MAX_GRAINS


def test_grain_estimate_matches_the_pack_builder():
    import numpy as np

    from proppant_wf.chain import pack

    for data in ({}, {"concentration": {"layers": 3}}, {"concentration": {"areal_density": "2 lb/ft2"}},
                 {"proppant": {"type": "sand", "sieve": "40/70"}}):
        case = case_mod.from_dict(data)
        built = pack.grain_count(case, np.random.default_rng(case.dem.seed)).size
        assert resources.estimate(case_mod.demand(case)).grains == pytest.approx(built, rel=0.03), data


def test_wall_triangles_and_the_rock_solver_are_checked():
    big = {"plates": {"length_x": "200 mm", "length_y": "200 mm"}, "flow": {"enabled": False}}
    with pytest.raises(CaseError) as err:
        case_mod.from_dict(big)  # coupled: one Voronoi fan per grain on each face
    assert str(err.value).startswith("coupling.enabled: the deformed faces of ~")
    assert f"wall triangles; the limit is {resources.MAX_WALL_TRIANGLES:,}" in str(err.value)
    with pytest.raises(CaseError) as err:
        case_mod.from_dict({"coupling": {"cells": [200, 200, 200]}})
    text = str(err.value)
    assert text.startswith("coupling.cells: 200 x 200 x 200 rock cells (24,361,803 dofs) need ~")
    assert "for the rock plate's direct solver (MUMPS LU); this machine has" in text
    paper = resources.estimate(case_mod.demand(case_mod.from_dict({})))
    assert paper.rock_cells == (30, 30, 15) and paper.rock_bytes < 1.0 * 2**30  # measured 0.83 GB


def _case_files():
    files = []
    for path in sorted(CASES.glob("**/*.yaml")):
        data = yaml.safe_load(path.read_text())
        if isinstance(data, dict) and set(data) <= case_mod._TOP_KEYS:  # studies and sweeps have other sections
            files.append(path)
    return files


def test_pwf_check_passes_every_shipped_case():
    files = _case_files()
    assert len(files) >= 10 and CASES / "quick_monolayer.yaml" in files
    for path in files:
        proc = _pwf("check", path)
        assert proc.returncode == 0, (path, proc.stderr)
        assert all(": note: " in line for line in proc.stderr.splitlines()), proc.stderr  # notes, no refusal
        assert proc.stdout.strip().endswith(f"valid case '{path.stem}'")


# --- the one loader and the whole-case checks of issue 16 ----------------------------------------------------

def _check_line(tmp_path, content: bytes, env=None) -> str:
    """``pwf check`` of a file holding ``content``: exit 2 and its one stderr line."""
    from proppant_wf import cli

    path = tmp_path / "case.yaml"
    path.write_bytes(content)
    proc = _pwf("check", path, env=env) if env else None
    if proc is not None:
        assert proc.returncode == 2, proc.stdout + proc.stderr
        (line,) = proc.stderr.strip().splitlines()
        return line
    import contextlib
    import io

    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        assert cli.main(["check", str(path)]) == 2
    assert err.getvalue().count("\n") == 1, err.getvalue()
    return err.getvalue().strip()


@pytest.mark.parametrize("content, says", [
    ("name: café\n".encode("latin-1"), "not UTF-8 text (byte 0xe9 on line 1); save the file as UTF-8"),
    ("name: x\n".encode("utf-16"), "UTF-16 text; save the file as UTF-8"),
    ("name: x\n".encode("utf-16-le"), "NUL bytes on line 1 (UTF-16 text or a binary file?); save the file as UTF-8"),
    (b"[" * 500 + b"]" * 500, "line 1: nested deeper than 32 levels"),
    (b"1: a\nfoo: b\n", "1: unknown section"),
    (b"dem: {~: 1, foo: 2}\n", "dem.foo: unknown field"),
    (b"rock: {preset: [steel]}\n", "rock.preset: ['steel'] is not known"),
    (b"coupling: {rigid_reference: [auto]}\n", "coupling.rigid_reference: ['auto'] must be auto, true or false"),
    (b"proppant: {type: [ceramic]}\n", "proppant.type: ['ceramic'] is not known"),
    (b"name: a\nname: b\n", "line 2: key 'name' is given twice"),
    (b"rock: !!python/object:os.system x\n", "tag 'tag:yaml.org,2002:python/object:os.system' is not allowed"),
    (b"a: &a [*a]\n", "alias *a refers to a value that contains it"),
    (b"dem: {seed: 99999999999999999999999}\n", "integer '99999999999999999999999' is beyond 64 bits"),
    (b"plates: {length_x: 3 mm\n", "not valid YAML at line 2"),
    (b"name: x\x07\n", "not valid YAML at line 1 (character U+0007 is not allowed)"),
    (b"--- {}\n--- {}\n", "not valid YAML at line 2"),
])
def test_every_unreadable_case_file_is_refused_in_one_line(tmp_path, content, says):
    line = _check_line(tmp_path, content)
    assert line.startswith(f"pwf: {tmp_path / 'case.yaml'}: ") and says in line, line
    assert len(line) <= 300


def test_an_alias_bomb_is_refused_before_it_grows(tmp_path):
    import time

    rows = ['a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    rows += [f"{c}: &{c} [" + ",".join([f"*{p}"] * 9) + "]" for p, c in zip("abcdefgh", "bcdefghi", strict=True)]
    bomb = ("\n".join(rows) + "\n").encode()
    assert len(bomb) < 600  # the file was 484 bytes: 389 MB of error line, 1.6 GB, 22 s
    start = time.perf_counter()
    line = _check_line(tmp_path, bomb)
    assert time.perf_counter() - start < 2.0
    assert "holds more than 100,000 values once its aliases are expanded (an alias bomb?)" in line


def test_values_are_echoed_short_and_on_one_line(tmp_path):
    line = _check_line(tmp_path, yaml.safe_dump({"flow": {"voxel": "9" * 100_000 + " mm"}}).encode())
    assert line.startswith(f"pwf: {tmp_path / 'case.yaml'}: flow.voxel: '99999") and len(line) < 250
    line = _check_line(tmp_path, yaml.safe_dump({"rock": {"preset": "a\nb\x1b[31m"}}).encode())
    assert "rock.preset: 'a\\nb\\x1b[31m' is not known" in line
    line = _check_line(tmp_path, yaml.safe_dump({"mechanisms": {"creep": {"rate": list(range(5000))}}}).encode())
    assert "mechanisms.creep.rate: [0, 1, 2, 3, 4, 5, ...] is not a number or a quantity" in line
    with pytest.raises(CaseError, match=r"^proppant\.sieve: \[\[\[\[...\]\]\]\] is not known"):
        case_mod.from_dict({"proppant": {"sieve": [[[[["20/40"]]]]]}})


def test_loaded_keys_are_the_strings_written_and_dates_stay_text():
    from proppant_wf.case import loading

    data = loading.parse_yaml("1: a\n~: b\nyes: c\n1.5: d\nwhen: 2001-12-14\nbig: 12\n", "f")
    assert data == {"1": "a", "~": "b", "yes": "c", "1.5": "d", "when": "2001-12-14", "big": 12}
    assert loading.parse_yaml("base: &b {x: 1}\nc: {<<: *b, y: 2}\n", "f")["c"] == {"x": 1, "y": 2}
    assert loading.parse_yaml("", "f") is None


def test_a_mapping_from_python_with_mixed_keys_is_refused_by_name():
    with pytest.raises(CaseError, match=r"^1: unknown section"):
        case_mod.from_dict({1: "a", "foo": "b"})
    with pytest.raises(CaseError, match=r"^case: must be a mapping of sections"):
        case_mod.from_dict(["steel"])


def test_the_count_limits_are_stated_and_raised_explicitly(tmp_path, monkeypatch):
    big = {"plates": {"length_x": "200 mm", "length_y": "200 mm"}, "proppant": {"type": "sand", "sieve": "100"},
           "concentration": {"layers": 3}, "coupling": {"enabled": False}, "flow": {"enabled": False}}
    with pytest.raises(CaseError, match=rf"the limit is {resources.MAX_GRAINS:,} \(PWF_MAX_GRAINS raises it\)$"):
        case_mod.from_dict(big)
    monkeypatch.setenv(resources.MAX_GRAINS_ENV, "5e7")
    assert case_mod.from_dict(big).concentration.layers == 3  # raised on purpose: accepted
    monkeypatch.setenv(resources.MAX_GRAINS_ENV, "many")
    with pytest.raises(CaseError, match=r"^PWF_MAX_GRAINS: 'many' is not a count"):
        case_mod.from_dict(big)
    monkeypatch.delenv(resources.MAX_GRAINS_ENV)
    coupled = {"plates": {"length_x": "200 mm", "length_y": "200 mm"}, "flow": {"enabled": False}}
    with pytest.raises(CaseError, match=r"PWF_MAX_WALL_TRIANGLES raises it\)$"):
        case_mod.from_dict(coupled)
    monkeypatch.setenv(resources.MEMORY_ENV, "1")  # the memory limit: PWF_MEMORY_GB states it
    with pytest.raises(CaseError, match=r"PWF_MEMORY_GB allows 1 GiB$"):
        case_mod.from_dict({"coupling": {"cells": [60, 60, 30]}})


def test_a_case_name_is_one_folder_name():
    for name in ("..", ".", "a/b", "a\\b", "x" * 201, "", "a b"):
        with pytest.raises(CaseError, match=r"^name: "):
            case_mod.from_dict({"name": name})
    assert case_mod.from_dict({"name": "run-1.b_2"}).name == "run-1.b_2"
