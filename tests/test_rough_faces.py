"""Rough fracture faces (issue 12 item 1): the self-affine generator and its spectral fit, measured height maps,
the case's ``surface:`` section, the ``roughness`` mechanism's plate faces, and the real chain (LIGGGHTS, lbmpy)
between rough and smooth rigid plates."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from proppant_wf import case as case_mod
from proppant_wf import mechanisms as mech_mod
from proppant_wf.case import CaseError
from proppant_wf.chain import pack as packing
from proppant_wf.mechanisms import roughness as roughness_mod
from proppant_wf.physics import surfaces
from proppant_wf.workflow import pipeline
from tests.conftest import TINY_RUN

ROOT = Path(__file__).resolve().parents[1]
PLATE = {"length_x": "2.4 mm", "length_y": "2.4 mm", "thickness": "5 mm"}
ROUGH = {"type": "self_affine", "rms": "30 um", "hurst": 0.8, "short_cutoff": "0.5 mm", "long_cutoff": "2.4 mm",
         "seed": 3}


def tiny(**sections) -> dict:
    return TINY_RUN | {"closure_pressures": ["13.8 MPa"]} | sections


# -- the generator ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("hurst", [0.5, 0.8])
@pytest.mark.parametrize("seed", [1, 2])
def test_generated_surface_has_the_requested_rms_and_hurst_exponent(hurst, seed):
    spec = surfaces.SelfAffine(30e-6, hurst, 0.1e-3, 5e-3)
    m, n, d = surfaces.self_affine_modes(spec, 10e-3, 10e-3, seed)
    heights = surfaces.sample_modes(m, n, d, 256, 256)
    fit = surfaces.spectral_fit(heights, 10e-3, 10e-3, spec.short_cutoff, spec.long_cutoff)
    assert fit.rms == pytest.approx(30e-6, rel=0.05)
    assert fit.hurst == pytest.approx(hurst, rel=0.05)
    assert abs(heights.mean()) < 1e-12 * 30e-6  # heights from the mean plane: the mean aperture is the width


def test_a_surface_of_another_hurst_exponent_is_told_apart():
    """The fit can fail: a face of H = 0.5 is not fitted as 0.8."""
    m, n, d = surfaces.self_affine_modes(surfaces.SelfAffine(30e-6, 0.5, 0.1e-3, 5e-3), 10e-3, 10e-3, 1)
    fit = surfaces.spectral_fit(surfaces.sample_modes(m, n, d, 256, 256), 10e-3, 10e-3, 0.1e-3, 5e-3)
    assert abs(fit.hurst - 0.8) > 0.2


def test_the_surface_is_periodic_and_the_same_on_every_grid_that_resolves_the_short_cutoff():
    spec = surfaces.SelfAffine(20e-6, 0.8, 0.5e-3, 5e-3)
    coarse = surfaces.self_affine_face(spec, 2.4e-3, 2.4e-3, 20, 7)
    fine = surfaces.self_affine_face(spec, 2.4e-3, 2.4e-3, 40, 7)
    np.testing.assert_array_equal(coarse[0], coarse[-1])
    np.testing.assert_array_equal(coarse[:, 0], coarse[:, -1])
    # the cutoffs are in metres, not cells: the finer grid samples the same continuous surface at its nodes
    np.testing.assert_allclose(fine[::2, ::2], coarse, atol=1e-12 * 20e-6 + 1e-18)
    assert np.std(coarse[:-1, :-1]) == pytest.approx(20e-6, rel=1e-12)
    m, n, d = surfaces.self_affine_modes(spec, 2.4e-3, 2.4e-3, 7)
    with pytest.raises(ValueError, match="aliasing"):
        surfaces.sample_modes(m, n, d, 8, 8)


def test_the_seed_makes_the_surface():
    spec = surfaces.SelfAffine(30e-6, 0.8, 0.5e-3, 2.4e-3)
    a = surfaces.self_affine_face(spec, 2.4e-3, 2.4e-3, 20, 3)
    np.testing.assert_array_equal(a, surfaces.self_affine_face(spec, 2.4e-3, 2.4e-3, 20, 3))
    assert not np.allclose(a, surfaces.self_affine_face(spec, 2.4e-3, 2.4e-3, 20, 4))


def test_ra_scales_the_face_to_the_papers_ra():
    face = surfaces.self_affine_face(surfaces.SelfAffine(1e-6, 0.8, 0.5e-3, 5e-3), 2.4e-3, 2.4e-3, 20, 1, ra=40e-6)
    x = np.linspace(0.0, 2.4e-3, 21)
    assert surfaces.roughness(x, x, face.T).ra == pytest.approx(40e-6, rel=1e-12)


# -- the case's surface: section -------------------------------------------------------------------------------

def test_independent_and_matched_faces_and_the_plate_grid_that_resolves_them():
    case = case_mod.from_dict(tiny(surface=ROUGH))
    assert case.dem.plate_cells == surfaces.required_cells(2.4e-3, 0.5e-3) == 20  # raised from the default 8
    bottom, top = pipeline.surface_faces(case)
    assert bottom.shape == top.shape == (21, 21) and not np.allclose(bottom, top)
    again = pipeline.surface_faces(case_mod.from_dict(tiny(surface=ROUGH)))
    np.testing.assert_array_equal(bottom, again[0])
    np.testing.assert_array_equal(top, again[1])
    matched = case_mod.from_dict(tiny(surface=ROUGH | {"faces": "matched"}))
    b, t = pipeline.surface_faces(matched)
    np.testing.assert_array_equal(b, bottom)
    np.testing.assert_array_equal(t, b)  # the top face is the bottom one moved up by the aperture
    assert pipeline.plate_faces(case_mod.from_dict(tiny()), mech_mod.chain_plan(case_mod.from_dict(tiny()))) is None
    assert case_mod.from_dict(tiny(surface="smooth")).surface == case_mod.from_dict(tiny()).surface


@pytest.mark.parametrize(("surface", "start"), [
    ({"type": "rough"}, "surface.type: 'rough' is not known"),
    (ROUGH | {"rms": "30"}, "surface.rms: '30' is not a quantity"),
    (ROUGH | {"rms": "2 mm"}, "surface.rms: '2 mm' is out of range"),
    (ROUGH | {"ra": "30 um"}, "surface.rms: give exactly one of"),
    (ROUGH | {"hurst": 1.5}, "surface.hurst: 1.5 is out of range; allowed 0.05 to 1"),
    (ROUGH | {"short_cutoff": "3 mm"}, "surface.short_cutoff: '3 mm' is out of range; allowed 0.01 mm to 2.4 mm"),
    (ROUGH | {"long_cutoff": "0.1 mm"}, "surface.long_cutoff: '0.1 mm' is out of range"),
    (ROUGH | {"faces": "mismatched"}, "surface.faces: 'mismatched' is not known; allowed: independent, matched"),
    (ROUGH | {"unit": "um"}, "surface.unit: unknown field"),
    ({"type": "file", "unit": "um"}, "surface.file: missing"),
])
def test_a_bad_surface_is_refused_with_one_line_naming_the_field(surface, start):
    with pytest.raises(CaseError) as err:
        case_mod.from_dict(tiny(surface=surface))
    assert str(err.value).startswith(start) and "\n" not in str(err.value)


def test_a_plate_grid_set_too_coarse_for_the_short_cutoff_is_refused():
    with pytest.raises(CaseError, match=r"^dem.plate_cells: 8 cannot resolve surface.short_cutoff \(0.5 mm\); "
                                        r"allowed 20 to 200$"):
        case_mod.from_dict(tiny(surface=ROUGH, dem={"plate_cells": 8}))


def test_pwf_check_refuses_a_bad_surface_with_one_line(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(tiny(name="bad", surface=ROUGH | {"hurst": 0})))
    proc = subprocess.run([sys.executable, "-m", "proppant_wf.cli", "check", str(path)], capture_output=True,
                          text=True, cwd=ROOT)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "surface.hurst: 0 is out of range; allowed 0.05 to 1" in proc.stderr


def test_rough_faces_on_coupled_fe_plates_are_planned():  # the chain runs them: tests/test_rough_coupled.py
    case = case_mod.from_dict(tiny(surface=ROUGH, coupling={"enabled": True}, mechanisms={"roughness": {}}))
    assert "roughness" in {m.name for m, _ in mech_mod.chain_plan(case).active}


# -- measured height maps --------------------------------------------------------------------------------------

def test_a_measured_map_is_resampled_periodically_onto_the_plate_grid(tmp_path):
    cols, rows = 16, 12
    X, Y = np.meshgrid(np.arange(cols) / cols, np.arange(rows) / rows)  # rows along y
    heights_um = 25.0 * np.cos(2 * np.pi * X) + 10.0 * np.sin(2 * np.pi * Y) + 7.0
    np.save(tmp_path / "bottom.npy", heights_um)
    np.savetxt(tmp_path / "top.csv", heights_um, delimiter=",")
    (tmp_path / "c.yaml").write_text(yaml.safe_dump(tiny(name="c", surface={
        "type": "file", "file": "bottom.npy", "top_file": "top.csv", "unit": "um"}, dem={"plate_cells": 8})))
    case = case_mod.load(tmp_path / "c.yaml")
    bottom, top = pipeline.surface_faces(case)
    np.testing.assert_allclose(bottom, top, atol=1e-15)
    x = np.linspace(0.0, 1.0, 9)
    expected = 25e-6 * np.cos(2 * np.pi * x)[:, None] + 10e-6 * np.sin(2 * np.pi * x)[None, :]  # mean 7 um gone
    # plate nodes every 2 map samples along x (exact) and every 1.5 along y (bilinear between samples)
    np.testing.assert_allclose(bottom[:, ::2], expected[:, ::2], atol=1e-11)
    assert np.max(np.abs(bottom - expected)) < 0.02 * 35e-6
    np.testing.assert_array_equal(bottom[0], bottom[-1])  # periodic


@pytest.mark.parametrize(("surface", "start"), [
    ({"type": "file", "file": "../outside.npy", "unit": "um"}, "surface.file: '../outside.npy' leaves the case's"),
    ({"type": "file", "file": "/etc/passwd", "unit": "um"}, "surface.file: '/etc/passwd' must be a file named"),
    ({"type": "file", "file": "missing.npy", "unit": "um"}, "surface.file: 'missing.npy' No such file"),
    ({"type": "file", "file": "line.npy", "unit": "um"}, "surface.file: 'line.npy' must be a 2-D grid"),
    ({"type": "file", "file": "map.npy", "unit": "furlong"}, "surface.unit: 'furlong' is not a length unit"),
])
def test_a_bad_map_is_refused_with_one_line(tmp_path, surface, start):
    (tmp_path / "case").mkdir()
    np.save(tmp_path / "outside.npy", np.zeros((4, 4)))
    np.save(tmp_path / "case" / "map.npy", np.zeros((4, 4)))
    np.save(tmp_path / "case" / "line.npy", np.zeros(4))
    path = tmp_path / "case" / "c.yaml"
    path.write_text(yaml.safe_dump(tiny(name="c", surface=surface)))
    with pytest.raises(CaseError) as err:
        case_mod.load(path)
    assert str(err.value).startswith(start) and "\n" not in str(err.value)


# -- the roughness mechanism in the chain ----------------------------------------------------------------------

def test_the_roughness_mechanism_makes_independent_self_affine_faces_of_rms_amplitude():
    case = case_mod.from_dict(tiny(mechanisms={"roughness": {"amplitude": "20 um"}}))
    plan = mech_mod.chain_plan(case)  # in the chain now: not refused between rigid plates
    chained = plan.apply_to_case(case)
    assert chained.dem.plate_cells == surfaces.required_cells(2.4e-3, roughness_mod.SHORT_CUTOFF) > 8
    faces = pipeline.plate_faces(chained, plan)
    for face in (faces.bottom, faces.top):
        assert np.std(face[:-1, :-1]) == pytest.approx(20e-6, rel=1e-12)
    assert not np.allclose(faces.bottom, faces.top)
    assert not hasattr(mech_mod.get("roughness"), "rough_heights")
    with pytest.raises(CaseError, match="^dem.plate_cells: 8 cannot resolve the roughness mechanism's short cutoff"):
        mech_mod.chain_plan(case_mod.from_dict(tiny(mechanisms={"roughness": {}}, dem={"plate_cells": 8}))
                            ).apply_to_case(case_mod.from_dict(tiny(mechanisms={"roughness": {}},
                                                                    dem={"plate_cells": 8})))


def test_a_pack_on_rough_faces_starts_clear_of_both_faces():
    case = case_mod.from_dict(tiny(surface=ROUGH))
    faces = pipeline.plate_faces(case, mech_mod.chain_plan(case))
    pack = packing.build(case)
    seated = pipeline.seated_pack(pack, faces)
    touch, reach = surfaces.seating_heights(faces.x, faces.y, faces.bottom, faces.top, seated.centers, seated.radii)
    assert np.all(seated.centers[:, 2] >= touch - 1e-15)  # clear of the bottom face
    resting = np.isclose(seated.centers[:, 2], touch, rtol=0.0, atol=1e-15)
    assert np.count_nonzero(resting) >= 0.8 * pack.count  # a monolayer rests on it (a few lifted off a neighbour)
    assert np.all(seated.centers[:, 2] + reach <= seated.top + 1e-15)  # and of the top face
    np.testing.assert_array_equal(seated.centers[:, :2], pack.centers[:, :2])
    assert seated.max_overlap() <= 1e-9 * float(pack.radii.min())


# -- the real chain (LIGGGHTS, lbmpy) --------------------------------------------------------------------------

def pwf_run(folder: Path, data: dict, out: Path) -> subprocess.CompletedProcess:
    path = folder / f"{data['name']}.yaml"
    path.write_text(yaml.safe_dump(data))
    env = dict(os.environ)
    return subprocess.run([sys.executable, "-m", "proppant_wf.cli", "run", str(path), "--out", str(out)],
                          capture_output=True, text=True, cwd=ROOT, env=env)


def rows(out: Path) -> list[dict[str, float]]:
    import csv

    with open(out / "results.csv") as fh:
        return [{k: float(v) if v not in ("True", "False") else v == "True" for k, v in r.items()}
                for r in csv.DictReader(fh)]


@pytest.mark.solver
def test_a_smooth_surface_reproduces_the_smooth_chain_exactly(tmp_path, needs_liggghts):
    out = tmp_path / "out"
    base = tiny(name="flat", flow={"enabled": False})
    first = pwf_run(tmp_path, base, out)
    assert first.returncode == 0, first.stderr
    before = rows(out)
    again = pwf_run(tmp_path, base | {"surface": "smooth"}, out)
    assert again.returncode == 0, again.stderr
    dem_lines = [ln for ln in again.stderr.splitlines() if "] dem " in ln and ": " in ln.split("] ", 1)[1]]
    assert len(dem_lines) == 2 and all("cached" in ln for ln in dem_lines)  # the same stage keys
    after = rows(out)
    assert [r["width_mm"] for r in before] == [r["width_mm"] for r in after]
    assert all(r["initial_Ra_top_mm"] == 0.0 and r["initial_Ra_bottom_mm"] == 0.0 for r in after)


@pytest.mark.solver
@pytest.mark.slow
def test_rough_faces_give_a_larger_width_and_a_higher_conductivity_than_smooth_ones(tmp_path, needs_liggghts):
    """The paper's finding (Fig. 10, conclusion 2) on a 2.4 mm ceramic monolayer between rigid plates at
    13.8 MPa, independent faces of RMS 30 um (measured: initial width 0.791 vs 0.765 mm, 13.8 MPa width 0.764 vs
    0.708 mm, conductivity ~3400 vs ~1800 mD ft)."""
    smooth = pwf_run(tmp_path, tiny(name="smooth"), tmp_path / "smooth")
    rough = pwf_run(tmp_path, tiny(name="rough", surface=ROUGH), tmp_path / "rough")
    assert smooth.returncode == 0, smooth.stderr
    assert rough.returncode == 0, rough.stderr
    (s,), (r,) = rows(tmp_path / "smooth"), rows(tmp_path / "rough")
    assert r["quasi_static"] and s["quasi_static"]
    assert r["initial_width_mm"] > s["initial_width_mm"]
    assert r["width_mm"] > s["width_mm"]
    assert r["conductivity_mD_ft"] > s["conductivity_mD_ft"]
    # the initial faces' Rp/Rv/Ra are those of the generated faces (the top one mirrored into its plate frame)
    case = case_mod.from_dict(tiny(name="rough", surface=ROUGH))
    bottom, top = pipeline.surface_faces(case)
    x = np.linspace(0.0, 2.4e-3, bottom.shape[0])
    assert r["initial_Ra_bottom_mm"] == pytest.approx(surfaces.roughness(x, x, bottom.T).ra * 1e3, rel=1e-5)
    assert r["initial_Ra_top_mm"] == pytest.approx(surfaces.roughness(x, x, -top.T).ra * 1e3, rel=1e-5)
    assert s["initial_Ra_bottom_mm"] == 0.0
    record = json.loads((tmp_path / "rough" / "mechanisms.json").read_text())
    assert record["left_out"] == []
