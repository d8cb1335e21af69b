"""`pwf run` end to end on a small case: the files, the cache, resuming a killed run."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import h5py
import meshio
import numpy as np
import pytest
import yaml

pytestmark = pytest.mark.solver

CASE = {
    "name": "tiny",
    "proppant": {"type": "ceramic", "sieve": "20/40"},
    "rock": "sandstone_2h",
    "plates": {"length_x": "2.4 mm", "length_y": "2.4 mm", "thickness": "5 mm"},
    "closure_pressures": ["6.9 MPa", "13.8 MPa", "27.6 MPa", "41.4 MPa"],
}


def pwf(*args: str, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "proppant_wf.cli", *args], capture_output=True, text=True, **kw)


@pytest.fixture(scope="module")
def first_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("run")
    case_file = root / "tiny.yaml"
    case_file.write_text(yaml.safe_dump(CASE))
    proc = pwf("run", str(case_file), "--out", str(root / "out"))
    assert proc.returncode == 0, proc.stderr
    return case_file, root / "out", proc


def test_run_writes_the_result_files(first_run):
    _, out, proc = first_run
    for name in ("results.h5", "results.csv", "width.png", "conductivity.png"):
        assert (out / name).stat().st_size > 0, name
    header, *rows = (out / "results.csv").read_text().splitlines()
    assert header.split(",")[:3] == ["closure_pressure_MPa", "closure_pressure_psi", "width_mm"]
    assert len(rows) == 4
    psi = [float(r.split(",")[1]) for r in rows]
    cols = header.split(",")
    conductivity = [float(r.split(",")[cols.index("conductivity_mD_ft")]) for r in rows]
    assert all(c > 0 for c in conductivity)  # the flow stage ran at every closure pressure
    assert np.all(np.diff(conductivity) < 0)  # a more compressed, more embedded pack conducts less
    # the pore space lies between the deformed faces of the coupled plates: craters below the bottom face's median
    faces = [np.load(f) for f in sorted(out.glob("stages/flow-p*/faces.npz"))]
    assert len(faces) == 4 and all(f["bottom"].min() < np.median(f["bottom"]) for f in faces)
    assert psi[-1] == pytest.approx(6004.6, rel=1e-4)
    with h5py.File(out / "results.h5") as h5:
        assert "3.8.0" in h5.attrs["version_liggghts"]
        assert yaml.safe_load(h5.attrs["case_yaml"])["name"] == "tiny"
        assert h5["dem/p4/wall_contact_force"].shape[1] == 3
        assert np.all(np.diff(h5["summary/width_mm"][()]) < 0)
    # progress lines name the stage and the pressure
    assert "dem 4/4 41.4 MPa (6005 psi)" in proc.stderr


def test_vtk_series_and_pictures_of_a_coupled_run(first_run):
    import pyvista as pv

    _, out, proc = first_run
    grains = pv.read(out / "vtk" / "grains_p4.vtp")
    with h5py.File(out / "results.h5") as h5:
        radius = h5["dem/p4/radius"][()]
        mises = max(h5["summary/max_von_mises_top_MPa"][3], h5["summary/max_von_mises_bottom_MPa"][3]) * 1e6
    assert np.array_equal(grains["radius"], radius) and {"stress_oct", "fragment", "contact_force"} <= set(
        grains.point_data)
    plates = meshio.read(out / "vtk" / "plates_p4.vtu")  # the deformed FE plates
    assert plates.cells[0].type == "hexahedron" and len(plates.cells[0].data) > 2
    assert plates.point_data["displacement"].shape == (len(plates.points), 3)
    assert plates.point_data["von_mises"].max() == pytest.approx(mises, rel=1e-9)
    series = pv.PVDReader(str(out / "vtk" / "run.pvd"))
    assert series.time_values == pytest.approx([0.1, 6.9, 13.8, 27.6, 41.4])
    assert all((out / "renders" / f"pack_p{i}.png").stat().st_size > 10_000 for i in range(1, 5))
    assert all((out / "maps" / f"flow_p{i}.png").exists() for i in range(1, 5))
    assert "renderings skipped" not in proc.stderr


def test_rerun_recomputes_nothing_and_changes_nothing(first_run):
    case_file, out, _ = first_run
    before = (out / "results.csv").read_text()
    stamps = {p: p.stat().st_mtime_ns for p in (out / "stages").rglob("dem.npz")}
    proc = pwf("run", str(case_file), "--out", str(out))
    assert proc.returncode == 0
    assert proc.stderr.count("cached") == 10  # pack, seating, four pressures, their four flow stages
    assert (out / "results.csv").read_text() == before
    assert {p: p.stat().st_mtime_ns for p in (out / "stages").rglob("dem.npz")} == stamps


def test_killed_run_resumes_from_the_last_completed_pressure(tmp_path):
    case = dict(CASE, name="killed")
    case_file = tmp_path / "killed.yaml"
    case_file.write_text(yaml.safe_dump(case))
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "proppant_wf.cli", "run", str(case_file), "--out", str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline and not list((out / "stages").glob("dem-p1-*/done.json")):
        time.sleep(0.05)
    proc.kill()
    proc.wait()
    done_before = sorted(p.parent.name for p in (out / "stages").glob("*/done.json"))
    assert any(name.startswith("dem-p1-") for name in done_before)
    resumed = pwf("run", str(case_file), "--out", str(out))
    assert resumed.returncode == 0, resumed.stderr
    lines = resumed.stderr.splitlines()
    cached = [ln for ln in lines if ln.endswith("cached") or " cached " in ln]
    assert len(cached) >= len(done_before)
    assert "dem 1/4 6.9 MPa (1001 psi): cached" in resumed.stderr
    assert len((out / "results.csv").read_text().splitlines()) == 5


def test_invalid_case_leaves_an_existing_run_untouched(first_run, tmp_path):
    _, out, _ = first_run
    before = {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()}
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(dict(CASE, rock={"youngs_modulus": "-3 GPa"})))
    proc = pwf("run", str(bad), "--out", str(out))
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "rock.youngs_modulus" in proc.stderr
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()} == before


def test_doctor_lists_liggghts_with_version_and_path():
    proc = pwf("doctor")
    line = next(ln for ln in proc.stdout.splitlines() if "LIGGGHTS" in ln)
    assert "ok" in line and "3.8.0" in line and "/liggghts" in line


def test_a_failing_solver_keeps_its_log_and_is_not_marked_done(tmp_path, monkeypatch):
    case_file = tmp_path / "fail.yaml"
    case_file.write_text(yaml.safe_dump(dict(CASE, name="fail")))
    fake = tmp_path / "liggghts"
    fake.write_text("#!/bin/sh\necho 'ERROR: simulated solver failure (test)'\nexit 1\n")
    fake.chmod(0o755)
    proc = pwf("run", str(case_file), "--out", str(tmp_path / "out"), env={**_env(), "PWF_LIGGGHTS": str(fake)})
    assert proc.returncode == 1
    assert "simulated solver failure" in proc.stderr and "liggghts.out" in proc.stderr
    failed = list((tmp_path / "out" / "stages").glob("dem-seating-*"))
    assert failed and (failed[0] / "liggghts.out").exists() and not (failed[0] / "done.json").exists()


def _env() -> dict[str, str]:
    import os

    return dict(os.environ)


def test_package_data_ships_the_templates():
    from proppant_wf.chain import dem

    assert (Path(dem.TEMPLATES) / "closure.in.j2").exists()
