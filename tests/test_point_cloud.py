"""Measured point clouds as fracture faces (issue 12 item 1): ``surface: {type: file, format: points}``.

A scattered x, y, z file (a profilometer or laser-scan export) is detrended (its least-squares plane removed),
interpolated onto a regular grid over the scan and resampled periodically onto the plate grid like a gridded
height map (``physics/surfaces.py``: :func:`read_point_cloud`, :func:`grid_point_cloud`,
:func:`point_cloud_heights`). Unit tests: no solver runs here.
"""

from __future__ import annotations

import random
import subprocess
import sys
from pathlib import Path

import fuzz_inputs
import numpy as np
import pytest
import yaml

from proppant_wf import case as case_mod
from proppant_wf.case import CaseError
from proppant_wf.physics import surfaces
from proppant_wf.workflow import pipeline
from tests.conftest import TINY_RUN

ROOT = Path(__file__).resolve().parents[1]
SIDE_MM = 2.4  # TINY_RUN's plate: 2.4 x 2.4 mm
CELLS = 20
AMPLITUDE_UM = 20.0
CLOUD = {"type": "file", "format": "points", "file": "scan.xyz", "unit": "um", "xy_unit": "mm"}


def tiny(**sections) -> dict:
    return TINY_RUN | {"name": "cloud", "closure_pressures": ["13.8 MPa"], "dem": {"plate_cells": CELLS}} | sections


def write_case(folder: Path, surface: dict) -> Path:
    path = folder / "cloud.yaml"
    path.write_text(yaml.safe_dump(tiny(surface=surface)))
    return path


def write_cloud(path: Path, xyz: np.ndarray, sep: str = " ", header: str | None = "x y z") -> Path:
    lines = ([header] if header else []) + [sep.join(f"{v:.17g}" for v in row) for row in xyz]
    path.write_text("\n".join(lines) + "\n")
    return path


def field_um(x_mm: np.ndarray, y_mm: np.ndarray) -> np.ndarray:
    """A smooth periodic face (one period per plate side) with no least-squares plane of its own."""
    return AMPLITUDE_UM * np.sin(2 * np.pi * x_mm / SIDE_MM) * np.cos(2 * np.pi * y_mm / SIDE_MM)


def tilt_um(x_mm: np.ndarray, y_mm: np.ndarray) -> np.ndarray:
    """A scanner's tilt and offset: 30 um/mm along x, -10 um/mm along y (72 um across the plate: 3.6 A)."""
    return 30.0 * x_mm - 10.0 * y_mm + 50.0


def plate_nodes() -> np.ndarray:
    return np.linspace(0.0, SIDE_MM * 1e-3, CELLS + 1)


def face_of(case: case_mod.Case) -> np.ndarray:
    """The bottom face (m) on the plate nodes, as the chain reads a point-cloud surface."""
    s = case.surface
    return surfaces.point_cloud_heights(s.file, s.unit, s.xy_unit, plate_nodes(), plate_nodes())


# -- resampling ------------------------------------------------------------------------------------------------

def test_a_scattered_cloud_of_a_known_field_is_that_field_with_its_tilt_removed(tmp_path):
    rng = np.random.default_rng(12)
    xy = rng.uniform(0.0, SIDE_MM, (4096, 2))  # mm, random: no raster to lean on
    z = field_um(xy[:, 0], xy[:, 1]) + tilt_um(xy[:, 0], xy[:, 1])
    write_cloud(tmp_path / "scan.xyz", np.column_stack([xy, z]))
    case = case_mod.load(write_case(tmp_path, CLOUD))
    assert case.surface.format == "points" and case.surface.xy_unit == 1e-3 and case.surface.unit == 1e-6
    face = face_of(case)
    grid = surfaces.load_point_cloud(case.surface.file, 1e-6, 1e-3)
    X, Y = np.meshgrid(plate_nodes() + grid.origin[0], plate_nodes() + grid.origin[1], indexing="ij")
    expected = 1e-6 * field_um(X * 1e3, Y * 1e3)
    a = AMPLITUDE_UM * 1e-6
    # 5 % of A: the least-squares plane of 4096 random samples of a plane-free field is off by ~A/sqrt(N) per
    # unit slope (up to ~4 % of A at the corners for this seed); interpolation adds under 1 %
    assert np.max(np.abs(face - expected)) < 0.05 * a
    rms = np.sqrt(np.mean(face[:-1, :-1] ** 2))  # one period: the far nodes repeat the first
    assert rms == pytest.approx(a / 2, rel=0.02)  # RMS of A sin cos: A / 2
    assert grid.plane[1] == pytest.approx(30e-6 / 1e-3, rel=0.03)  # the tilt is what went
    assert grid.plane[2] == pytest.approx(-10e-6 / 1e-3, rel=0.1)
    # the scan's period is the plate's side to within side / N, so the plate's far edge meets its near one
    assert np.max(np.abs(face[0] - face[-1])) < 0.01 * a and np.max(np.abs(face[:, 0] - face[:, -1])) < 0.01 * a
    # the paper's Rp, Rv, Ra (3 x 3 blocks) of the face, as results.csv reports the initial faces'
    got = surfaces.roughness(plate_nodes(), plate_nodes(), face.T)
    want = surfaces.roughness(plate_nodes(), plate_nodes(), expected.T)
    assert (got.rp, got.rv, got.ra) == pytest.approx((want.rp, want.rv, want.ra), abs=0.05 * a)


@pytest.mark.parametrize(("name", "sep", "header"), [
    ("scan.csv", ",", "x_mm,y_mm,z_um"), ("scan.xyz", " ", None), ("scan.txt", "\t", "X(mm)\tY(mm)\tZ(um)"),
    ("scan.txt", ";", None)])
def test_a_gridded_map_written_as_a_point_cloud_gives_the_gridded_readers_face(tmp_path, name, sep, header):
    rows, cols, spacing_mm = 12, 16, 0.15  # 2.4 x 1.8 mm: one period in x, tiled in y
    rng = np.random.default_rng(5)
    relief = rng.normal(0.0, 10.0, (rows, cols))  # um, rows along y
    j, i = np.mgrid[0:rows, 0:cols]
    x, y = i * spacing_mm, j * spacing_mm
    tilted = relief + tilt_um(x, y)
    order = rng.permutation(rows * cols)  # a scan's order is its own
    write_cloud(tmp_path / name, np.column_stack([x.ravel(), y.ravel(), tilted.ravel()])[order], sep, header)
    # the gridded reader on the same map with its least-squares plane taken off (the cloud's detrending)
    design = np.column_stack([np.ones(x.size), x.ravel(), y.ravel()])
    plane = design @ np.linalg.lstsq(design, tilted.ravel(), rcond=None)[0]
    np.save(tmp_path / "map.npy", tilted - plane.reshape(rows, cols))
    gridded = case_mod.load(write_case(tmp_path, {"type": "file", "file": "map.npy", "unit": "um",
                                                  "spacing": f"{spacing_mm} mm"}))
    expected, _ = pipeline.surface_faces(gridded)
    face = face_of(case_mod.load(write_case(tmp_path, CLOUD | {"file": name})))
    np.testing.assert_allclose(face, expected, rtol=0, atol=1e-9 * 10e-6)
    assert np.max(np.abs(face)) > 10e-6  # real relief, compared node by node


def test_a_raster_with_a_point_missing_is_triangulated_through_its_own_points():
    """Not a full raster: interpolated (Delaunay, linear), which returns a raster's points at its nodes and fills
    the missing one from its neighbours."""
    n = 10
    j, i = np.mgrid[0:n, 0:n]
    z = np.random.default_rng(8).normal(0.0, 5e-6, (n, n))
    points = np.column_stack([(i * 1e-4).ravel(), (j * 1e-4).ravel(), z.ravel()])
    gone = 4 * n + 5  # node (i, j) = (5, 4)
    grid = surfaces.grid_point_cloud(np.delete(points, gone, axis=0))
    assert grid.heights.shape == (n, n) and grid.period_x == pytest.approx(n * 1e-4)
    a, b, c = grid.plane
    detrended = z - (a + b * i * 1e-4 + c * j * 1e-4)
    kept = np.ones((n, n), bool)
    kept[4, 5] = False
    np.testing.assert_allclose(grid.heights[kept], detrended[kept], rtol=0, atol=1e-18)
    ring = np.delete(detrended[3:6, 4:7].ravel(), 4)  # its 8 neighbours: a convex combination of some
    assert np.min(ring) <= grid.heights[4, 5] <= np.max(ring)


def test_a_full_even_raster_is_its_own_grid_and_nothing_else_is():
    j, i = np.mgrid[0:6, 0:8]
    x, y, z = (i * 1e-4).ravel(), (j * 2e-4).ravel(), np.arange(48.0)
    np.testing.assert_array_equal(surfaces._raster_on_grid(x, y, z, 8, 6), z.reshape(6, 8))
    assert surfaces._raster_on_grid(x[1:], y[1:], z[1:], 8, 6) is None  # a point missing
    uneven = np.where(i == 7, 7.5e-4, i * 1e-4).ravel()
    assert surfaces._raster_on_grid(uneven, y, z, 8, 6) is None  # columns not evenly spaced


def test_the_interpolation_is_scipys_linear_griddata():
    from scipy.interpolate import griddata

    rng = np.random.default_rng(9)
    x, y = rng.uniform(0.0, 1e-3, 150), rng.uniform(0.0, 0.6e-3, 150)  # few: scipy's own weights are slow
    z = 1e-6 * np.sin(7e3 * x) + 1e-7 * rng.normal(size=150)
    px, py = surfaces.cloud_period(x - x.min()), surfaces.cloud_period(y - y.min())
    x, y = x - x.min(), y - y.min()
    cols, rows = 19, 11
    ours = surfaces._interpolate_on_grid(x, y, z, px, py, cols, rows)
    tx, ty, tz = surfaces._periodic_images(x, y, z, px, py, 3.0 * max(px / cols, py / rows))
    GX, GY = np.meshgrid(np.arange(cols) * px / cols, np.arange(rows) * py / rows)
    np.testing.assert_allclose(ours, griddata((tx, ty), tz, (GX, GY), method="linear"), rtol=0, atol=1e-18)


def test_a_scan_smaller_than_the_plate_tiles_it_as_a_gridded_map_does(tmp_path):
    n, step_mm = 6, 0.2  # a 1.2 x 1.2 mm period on the 2.4 mm plate: two periods
    j, i = np.mgrid[0:n, 0:n]
    z = np.random.default_rng(2).normal(0.0, 5.0, (n, n))
    write_cloud(tmp_path / "scan.xyz", np.column_stack([(i * step_mm).ravel(), (j * step_mm).ravel(), z.ravel()]))
    face = face_of(case_mod.load(write_case(tmp_path, CLOUD)))
    half = CELLS // 2  # plate node 10 lies at 1.2 mm, one period on
    np.testing.assert_allclose(face[:half + 1], face[half:], atol=1e-16)
    np.testing.assert_allclose(face[:, :half + 1], face[:, half:], atol=1e-16)
    assert np.std(face) > 1e-6


def test_one_unit_serves_x_y_and_z_when_xy_unit_is_left_out(tmp_path):
    rng = np.random.default_rng(3)
    xy = rng.uniform(0.0, SIDE_MM * 1e3, (400, 2))  # um
    write_cloud(tmp_path / "scan.xyz", np.column_stack([xy, field_um(xy[:, 0] / 1e3, xy[:, 1] / 1e3)]))
    surface = {k: v for k, v in CLOUD.items() if k != "xy_unit"}
    case = case_mod.load(write_case(tmp_path, surface))
    assert case.surface.xy_unit == case.surface.unit == 1e-6
    rms = np.sqrt(np.mean(face_of(case)[:-1, :-1] ** 2))
    assert rms == pytest.approx(AMPLITUDE_UM * 1e-6 / 2, rel=0.1)  # 400 points: a coarse scan, still the field


def test_the_chain_reads_a_point_cloud_surface(tmp_path):
    rng = np.random.default_rng(4)
    xy = rng.uniform(0.0, SIDE_MM, (1024, 2))
    write_cloud(tmp_path / "scan.csv", np.column_stack([xy, field_um(xy[:, 0], xy[:, 1])]), ",", "x,y,z")
    case = case_mod.load(write_case(tmp_path, CLOUD | {"file": "scan.csv"}))
    bottom, top = pipeline.surface_faces(case)
    np.testing.assert_allclose(bottom, face_of(case), atol=1e-15)
    np.testing.assert_allclose(top, bottom, atol=1e-15)  # no top_file: matched


# -- refusals --------------------------------------------------------------------------------------------------

def _raster(n: int = 5, step: float = 0.5) -> list[list[float]]:
    return [[i * step, j * step, float((i * 7 + j * 3) % 5)] for j in range(n) for i in range(n)]


def _text(rows: list[list[float]], header: str = "x y z") -> str:
    return "\n".join([header] + [" ".join(f"{v:g}" for v in r) for r in rows]) + "\n"


GOOD = _text(_raster())  # 25 points 0.5 mm apart


@pytest.mark.parametrize(("surface", "text", "start"), [
    ({}, _text(_raster()[:15]), "surface.file: 'scan.xyz' has 15 points; allowed 16 to 4,194,304"),
    ({}, "", "surface.file: 'scan.xyz' has 0 points; allowed 16 to"),
    ({}, "x y z\n# nothing measured\n", "surface.file: 'scan.xyz' has 0 points"),
    ({}, GOOD.replace("0.5 0 2", "0.5 nan 3"), "surface.file: 'scan.xyz' line 3 holds a NaN or infinite value; "
                                               "allowed finite x, y, z"),
    ({}, GOOD.replace("0.5 0 2", "0.5 0 inf"), "surface.file: 'scan.xyz' line 3 holds a NaN or infinite value"),
    ({}, GOOD.replace("0.5 0 2", "0.5 0 abc"), "surface.file: 'scan.xyz' line 3: 'abc' is not a number; allowed "
                                               "x, y, z numbers"),
    ({}, GOOD.replace("0.5 0 2", "0.5 0"), "surface.file: 'scan.xyz' line 3 has 2 columns; allowed 3 (x, y, z)"),
    ({}, GOOD.replace("0.5 0 2", "0.5 0 3 7"), "surface.file: 'scan.xyz' line 3 has 4 columns; allowed 3"),
    ({}, GOOD + "0.5 0 1\n", "surface.file: 'scan.xyz' repeats the point x = 0.5, y = 0 on lines 3 and 27; "
                             "allowed each x, y once"),
    ({}, _text([[0.1 * k, 0.2 * k, k % 3] for k in range(20)]), "surface.file: 'scan.xyz' has its points on one "
                                                               "line; allowed a scan of an area"),
    ({"xy_unit": "m"}, GOOD, "surface.file: 'scan.xyz' samples 5e+05 um apart in x; allowed 0.01 um to 2400 um "
                             "(check surface.xy_unit)"),
    ({"file": "scan.dat"}, GOOD, "surface.file: 'scan.dat' must be a .csv, .txt or .xyz point cloud"),
    ({"file": "../outside.xyz"}, GOOD, "surface.file: '../outside.xyz' leaves the case's folder"),
    ({"file": "/etc/passwd"}, GOOD, "surface.file: '/etc/passwd' must be a file named relative to the case's"),
    ({"file": "missing.xyz"}, GOOD, "surface.file: 'missing.xyz' No such file"),
    ({"top_file": "missing.xyz"}, GOOD, "surface.top_file: 'missing.xyz' No such file"),
    ({"xy_unit": "furlong"}, GOOD, "surface.xy_unit: 'furlong' is not a length unit of the cloud's x, y; allowed: m,"),
    ({"unit": "furlong"}, GOOD, "surface.unit: 'furlong' is not a length unit of the cloud's heights (z)"),
    ({"format": "mesh"}, GOOD, "surface.format: 'mesh' is not known; allowed: grid, points"),
    ({"spacing": "10 um"}, GOOD, "surface.spacing: '10 um' is for a gridded map; a point cloud's x, y place"),
    ({"format": "grid", "xy_unit": "mm"}, GOOD, "surface.xy_unit: 'mm' is for a point cloud's x, y"),
    ({"format": "grid", "xy_unit": None}, GOOD, "surface.file: 'scan.xyz' must be a .npy or .csv height map; a "
                                                ".txt or .xyz point cloud needs surface.format: points"),
])
def test_a_bad_point_cloud_is_refused_with_one_line_naming_the_field(tmp_path, surface, text, start):
    (tmp_path / "case").mkdir()
    (tmp_path / "outside.xyz").write_text(GOOD)
    for name in ("scan.xyz", "scan.dat"):
        (tmp_path / "case" / name).write_text(text)
    surface = {k: v for k, v in (CLOUD | surface).items() if v is not None}
    with pytest.raises(CaseError) as err:
        case_mod.load(write_case(tmp_path / "case", surface))
    message = str(err.value)
    assert message.startswith(start), message
    assert "\n" not in message and len(message) < 300 and message.isprintable()


def test_a_cloud_that_is_not_utf8_text_is_refused(tmp_path):
    (tmp_path / "scan.xyz").write_bytes(GOOD.encode("utf-16"))
    with pytest.raises(CaseError, match=r"^surface.file: 'scan.xyz' is not UTF-8 text; allowed x, y, z numbers"):
        case_mod.load(write_case(tmp_path, CLOUD))


def test_the_good_cloud_of_the_refusals_is_valid(tmp_path):
    """The refusals above each break this one file: unbroken, it is a valid case."""
    (tmp_path / "scan.xyz").write_text(GOOD)
    case = case_mod.load(write_case(tmp_path, CLOUD))
    assert case.surface.file == str((tmp_path / "scan.xyz").resolve()) and case.surface.top_file is None


def test_pwf_check_passes_a_point_cloud_case_and_refuses_a_bad_one_in_one_line(tmp_path):
    (tmp_path / "scan.xyz").write_text("# profilometer export\n" + GOOD.replace("\n", "\r\n"))
    path = write_case(tmp_path, CLOUD | {"top_file": "scan.xyz"})
    proc = subprocess.run([sys.executable, "-m", "proppant_wf.cli", "check", str(path)], capture_output=True,
                          text=True, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    assert "valid case 'cloud'" in proc.stdout
    (tmp_path / "scan.xyz").write_text(GOOD.replace("1 0 4", "1 0 4 9"))
    proc = subprocess.run([sys.executable, "-m", "proppant_wf.cli", "check", str(path)], capture_output=True,
                          text=True, cwd=ROOT)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "surface.file: 'scan.xyz' line 4 has 4 columns" in proc.stderr


# -- fuzzing ---------------------------------------------------------------------------------------------------

TOKENS = ["nan", "NaN", "inf", "-inf", "1e400", "-1e400", "1e-320", "1e300", "abc", "0x10", "1,5", "--1", "1e",
          "∞", "\x00", "1_0", "", "  ", "#", "x", "+", "1.2.3", "\u202e1", "é", "1e308", "-0"]


def malformed_cloud(rng: random.Random) -> bytes:
    """A point-cloud file broken at random from a valid scan (seeded: ``rng`` reproduces it)."""
    n = rng.choice([3, 15, 16, 17, 40, 200])
    rows = [[rng.uniform(0, 2.4), rng.uniform(0, 2.4), rng.gauss(0, 20)] for _ in range(n)]
    if rng.random() < 0.1:  # on one line, or tiny or huge coordinates
        rows = [[r[0], rng.choice([r[0], 1.0, 2 * r[0]]), r[2]] for r in rows]
    if rng.random() < 0.1:
        scale = rng.choice([1e-300, 1e-12, 1e12, 1e300])
        rows = [[r[0] * scale, r[1] * scale, r[2]] for r in rows]
    sep = rng.choice([" ", ",", "\t", ";", ", ", "  "])
    lines = [sep.join(repr(v) for v in r) for r in rows]
    for _ in range(rng.choice([0, 0, 1, 1, 2, 5])):
        if not lines:
            break
        k = rng.randrange(len(lines))
        action = rng.choice(["truncate", "token", "drop", "add", "duplicate", "empty", "comment", "header", "long"])
        if action == "truncate":
            lines[k] = lines[k][:rng.randrange(len(lines[k]) + 1)]
        elif action == "token":
            parts = lines[k].split(sep)
            parts[rng.randrange(len(parts))] = rng.choice(TOKENS)
            lines[k] = sep.join(parts)
        elif action == "drop":
            lines[k] = sep.join(lines[k].split(sep)[:-1])
        elif action == "add":
            lines[k] += sep + rng.choice(["1", "2.5", "nan", "x"])
        elif action == "duplicate":
            lines.insert(rng.randrange(len(lines) + 1), lines[k])
        elif action == "empty":
            lines = lines[:k]
        elif action == "comment":
            lines[k] = rng.choice(["#", "", "   "]) + lines[k]
        elif action == "header":
            lines.insert(k, rng.choice(["x y z", "X(mm),Y(mm),Z(um)", "x y", "1 2 z"]))
        else:
            lines[k] = lines[k] + sep + "9" * rng.choice([400, 5000])
    text = rng.choice(["\n", "\r\n", "\r"]).join(lines)
    if rng.random() < 0.2:
        text = text[:rng.randrange(len(text) + 1)]  # a cut-off download
    return fuzz_inputs.encode(text, rng) if rng.random() < 0.3 else text.encode("utf-8")


def test_the_fuzz_generator_is_seeded():
    assert malformed_cloud(random.Random(7)) == malformed_cloud(random.Random(7))
    assert malformed_cloud(random.Random(7)) != malformed_cloud(random.Random(8))


def test_every_malformed_point_cloud_is_valid_or_refused_with_a_case_error(tmp_path):
    """Never a traceback: ``case.load`` gives a case, whose face is finite, or one CaseError line naming the
    surface file; every 20th file also through ``pwf check`` in this process (tests/fuzz_inputs.py's property)."""
    outcomes = {"ok": 0, "refused": 0}
    for seed in range(300):
        rng = random.Random(seed)
        (tmp_path / "scan.xyz").write_bytes(malformed_cloud(rng))
        path = write_case(tmp_path, CLOUD)
        try:
            case = case_mod.load(path)
        except CaseError as exc:
            message = str(exc)
            assert message.startswith("surface.file: 'scan.xyz' "), (seed, message)
            assert "\n" not in message and message.isprintable() and len(message) < 300, (seed, message)
            outcomes["refused"] += 1
        else:
            assert np.all(np.isfinite(face_of(case))), seed
            outcomes["ok"] += 1
        if seed % 20 == 0:
            fuzz_inputs.check_outcome(fuzz_inputs.run_cli(["check", str(path)]), path)
    # the generator makes both: a fuzz test that only ever refuses (or accepts) tests little
    assert outcomes["ok"] >= 20 and outcomes["refused"] >= 100, outcomes
