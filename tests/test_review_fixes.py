"""Review fixes: ``pwf diagnose --json`` carries the fit flags, run.pvd gives every hold frame a time of its own,
and ``--fidelity full`` counts the creep hold steps among the solver runs it plans."""

from __future__ import annotations

import itertools
import json
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
import yaml

from proppant_wf import cli
from proppant_wf.evidence import diagnose, full, measurements, synth
from proppant_wf.results import vtk
from tests.test_datasheets import SHEET, _study

H = 3600.0
CREEP = {"creep": {"modulus_ratio": 0.5, "retardation_time": 20 * H}}


@pytest.fixture(scope="module")
def creep_study(tmp_path_factory):
    """Six series, one held at 10 h and 50 h at two pressures, with a hidden creep (the fast model, seconds)."""
    return synth.make_study(tmp_path_factory.mktemp("creep"), "creep", seed=1)


# --- diagnose --json: the flags the text shows -------------------------------------------------------------

def test_diagnose_json_has_the_flags_of_the_text(tmp_path, capsys):
    study = measurements.load_study(_study(tmp_path, SHEET))  # one series, conductivity only (test_datasheets)
    assert cli.main(["diagnose", str(study.path)]) == 0
    text = capsys.readouterr().out
    assert cli.main(["diagnose", str(study.path), "--json"]) == 0
    ranking = {r["mechanism"]: r for r in json.loads(capsys.readouterr().out)["ranking"]}
    expected = {r["mechanism"]: r["flags"] for r in diagnose.diagnose(study)["ranking"]}
    assert {name: r["flags"] for name, r in ranking.items()} == expected
    assert ranking["softening"]["flags"]["softening.modulus_ratio"].startswith("not identified: ")
    rough = ranking["roughness"]["flags"]["roughness.amplitude"]  # at the bound, and beyond sawn plates' RMS
    assert rough.startswith("at its upper bound; implausible: roughness.amplitude = 500 um is above"), rough
    for key, flag in [(k, f) for r in ranking.values() for k, f in r["flags"].items()]:
        # the same words as the text: the reason line, or the parameter's parenthesis (and the implausible
        # flag on its own line under the row)
        bound, _, implausible = flag.partition("; ")
        shown = f"{key}: {bound}" if bound.startswith("not identified") else f"({bound.split(':')[0]})"
        assert shown in text and implausible in text, (key, flag)


# --- run.pvd: one distinct, increasing time per frame ------------------------------------------------------

def _pvd_times(path: Path) -> list[tuple[float, str]]:
    """(timestep, file) of every data set of a run.pvd, in file order."""
    return [(float(d.get("timestep")), d.get("file")) for d in ET.parse(path).getroot().iter("DataSet")]


def _frame_times(entries: list[tuple[float, str]]) -> list[float]:
    """One time per frame (the parts of a frame share it): the frame is the file name's tag."""
    times: dict[str, set[float]] = {}
    for t, file in entries:
        times.setdefault(file.split("_", 1)[1].rsplit(".", 1)[0], set()).add(t)
    assert all(len(v) == 1 for v in times.values()), times
    return [next(iter(v)) for v in times.values()]


def test_hold_frames_of_a_creep_run_get_increasing_times(tmp_path):
    steps = [("seating", 0.1e6, 0.0), ("p1", 20.7e6, 0.0), ("p1-t1", 20.7e6, 10 * H), ("p1-t2", 20.7e6, 50 * H),
             ("p2", 41.4e6, 0.0), ("p2-t1", 41.4e6, 10 * H), ("p2-t2", 41.4e6, 50 * H)]
    frames = [vtk.Frame(tag, p, tmp_path / f"grains_{tag}.vtp", tmp_path / f"plates_{tag}.vtu", None, hold_time=t)
              for tag, p, t in steps]
    (tmp_path / "run.pvd").write_text(vtk.pvd_text(frames, tmp_path))
    entries = _pvd_times(tmp_path / "run.pvd")
    assert len(entries) == 2 * len(steps)
    times = _frame_times(entries)
    assert len(times) == len(steps) and all(b > a for a, b in itertools.pairwise(times))
    text = (tmp_path / "run.pvd").read_text()
    assert "p1-t2: 20.7 MPa, 50 h at pressure" in text  # what each time stands for, beside it
    # a run without holds keeps the closure pressure (MPa) as its time
    plain = [f for f in frames if "-t" not in f.tag]
    (tmp_path / "plain.pvd").write_text(vtk.pvd_text(plain, tmp_path))
    assert _frame_times(_pvd_times(tmp_path / "plain.pvd")) == pytest.approx([0.1, 20.7, 41.4])


@pytest.mark.solver
def test_run_pvd_of_a_real_creep_run_has_increasing_times(tmp_path, needs_liggghts):
    import subprocess
    import sys

    import pyvista as pv

    case = {"name": "held", "proppant": {"type": "ceramic", "sieve": "20/40"}, "rock": "sandstone_2h",
            "plates": {"length_x": "2.4 mm", "length_y": "2.4 mm", "thickness": "5 mm"},
            "closure_pressures": ["27.6 MPa"], "hold": ["0 h", "5 h", "50 h"], "coupling": {"enabled": False},
            "flow": {"enabled": False}, "mechanisms": {"creep": {"modulus_ratio": 0.5, "retardation_time": "20 h"}}}
    (tmp_path / "held.yaml").write_text(yaml.safe_dump(case))
    proc = subprocess.run([sys.executable, "-m", "proppant_wf.cli", "run", str(tmp_path / "held.yaml"), "--out",
                           str(tmp_path / "out"), "--quiet"], capture_output=True, text=True, check=False)
    assert proc.returncode == 0, proc.stderr
    pvd = tmp_path / "out" / "vtk" / "run.pvd"
    times = _frame_times(_pvd_times(pvd))
    assert len(times) == 4 and all(b > a for a, b in itertools.pairwise(times))  # seating, 0 h, 5 h, 50 h
    series = pv.PVDReader(str(pvd))
    assert len(series.time_values) == 4
    series.set_active_time_value(series.time_values[-1])
    grains = series.read()[0]
    assert grains.field_data["hold_time"][0] == pytest.approx(50 * H)
    assert grains.field_data["closure_pressure"][0] == pytest.approx(27.6e6)


# --- --fidelity full: the hold steps are solver runs ----------------------------------------------------------

def test_the_solver_run_count_includes_the_creep_hold_steps(creep_study):
    held = [s for s in creep_study.series if len({float(t) for t in s.data.time_h}) > 1]
    assert [(s.name, len(full.run_pressures(s))) for s in held] == [("ceramic_hold_2h", 2)]
    plain = full.count_runs(creep_study)  # the study's model has no creep: the chain holds nothing
    assert plain == 5 * 7 + 2
    # with creep each of the two pressures is loaded, then held at 10 h and at 50 h: 3 DEM steps each
    assert full.count_runs(creep_study, [(CREEP, {})]) == 5 * 7 + 2 * 3
    assert full.count_runs(creep_study, [({}, {}), (CREEP, {})]) == plain + 5 * 7 + 2 * 3


def test_diagnose_full_refuses_a_budget_the_hold_steps_exceed(creep_study, capsys, monkeypatch):
    def no_solver(*args, **kwargs):
        raise AssertionError("a solver run started")

    monkeypatch.setattr(full.ChainPredictor, "run_case", no_solver)
    fast = diagnose.diagnose(creep_study)
    assert fast["verdict"] == "creep"
    need = (5 * 7 + 2) + (5 * 7 + 2 * 3)  # without the candidate, then with it (and its holds)
    code = cli.main(["diagnose", str(creep_study.path), "--fidelity", "full", "--max-solver-runs", str(need - 1)])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and f"needs {need} solver runs" in err, err
    assert "2x3" in err  # the held series: 2 closure pressures of 3 DEM steps each
