"""Sweep expansion and the local executor (real pwf runs of a tiny case)."""

from __future__ import annotations

import json
import multiprocessing
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from proppant_wf.case import CaseError
from proppant_wf.hpc import executors, sweep, task
from proppant_wf.workflow.workspace import Workspace

BASE = {
    "proppant": {"type": "ceramic", "sieve": "20/40"},
    "rock": "sandstone_2h",
    "plates": {"length_x": "2.4 mm", "length_y": "2.4 mm", "thickness": "5 mm"},
    "closure_pressures": ["6.9 MPa", "27.6 MPa"],
}


def write(tmp_path, data):
    (tmp_path / "base.yaml").write_text(yaml.safe_dump(BASE))
    path = tmp_path / "sweep.yaml"
    path.write_text(yaml.safe_dump({"name": "s", "base": "base.yaml", **data}, sort_keys=False))
    return path


def test_grid_expands_every_combination_with_stable_names(tmp_path):
    s = sweep.load(write(tmp_path, {"grid": {"rock.youngs_modulus": ["1 GPa", "20 GPa"],
                                             "concentration.layers": [1, 2, 3]}}))
    assert len(s.points) == 6
    assert s.points[0].name == "s-000-youngs_modulus1GPa-layers1"
    assert s.points[0].case_data["rock"] == {"preset": "sandstone_2h", "youngs_modulus": "1 GPa"}
    again = sweep.load(tmp_path / "sweep.yaml")
    assert [p.digest for p in again.points] == [p.digest for p in s.points]
    assert len({p.digest for p in s.points}) == 6


def test_latin_hypercube_fills_each_stratum_once(tmp_path):
    s = sweep.load(write(tmp_path, {"design": {"count": 10, "seed": 3,
                                               "bounds": {"rock.youngs_modulus": ["1 GPa", "11 GPa"]}}}))
    values = sorted(float(p.values["rock.youngs_modulus"].split()[0]) for p in s.points)
    strata = [int((v - 1.0) // 1.0) for v in values]
    assert strata == list(range(10))
    other = sweep.load(write(tmp_path, {"design": {"count": 10, "seed": 4,
                                                   "bounds": {"rock.youngs_modulus": ["1 GPa", "11 GPa"]}}}))
    assert [p.values for p in other.points] != [p.values for p in s.points]


@pytest.mark.parametrize("data, start", [
    ({"grid": {"rock.youngs_modulus": ["1 GPa", "900 GPa"]}},
     "point 1 (rock.youngs_modulus=900 GPa): rock.youngs_modulus"),
    ({"grid": {"rock.youngs_modulus": []}}, "grid.rock.youngs_modulus"),
    ({"grid": {"rock; rm -rf /": [1]}}, "grid.rock; rm -rf /"),
    ({"design": {"count": 0, "bounds": {"rock.youngs_modulus": ["1 GPa", "2 GPa"]}}}, "design.count"),
    ({"grid": {"a": [1]}, "design": {}}, "grid"),
])
def test_invalid_sweeps_give_one_line_errors(tmp_path, data, start):
    with pytest.raises(CaseError) as err:
        sweep.load(write(tmp_path, data))
    assert str(err.value).startswith(start) and "\n" not in str(err.value)


@pytest.mark.solver
def test_local_pool_runs_points_collects_and_reruns_only_failures(tmp_path):
    s = sweep.load(write(tmp_path, {"grid": {"rock.youngs_modulus": ["1 GPa", "20 GPa"]}}))
    root = tmp_path / "sweep-run"
    dirs = executors.prepare(s, root)
    # make the second point fail: a case the validator refuses at run time
    good_text = (dirs[1] / "case.yaml").read_text()
    (dirs[1] / "case.yaml").write_text(good_text.replace("20 GPa", "2000 GPa"))
    codes = executors.LocalExecutor(jobs=2).submit(dirs)
    assert codes == [0, 2]
    states = [executors.state(d) for d in dirs]
    assert [st.state for st in states] == ["done", "failed"]
    assert "rock.youngs_modulus" in states[1].log_tail
    finished = (dirs[0] / "run" / "results.csv").stat().st_mtime_ns
    # repair and resubmit only the failed one
    (dirs[1] / "case.yaml").write_text(good_text)
    failed = [d for d, st in zip(dirs, states, strict=True) if st.state == "failed"]
    assert executors.LocalExecutor().submit(failed) == [0]
    assert (dirs[0] / "run" / "results.csv").stat().st_mtime_ns == finished
    rows = executors.collect(root)
    assert len(rows) == 4 and {r["rock.youngs_modulus"] for r in rows} == {"1 GPa", "20 GPa"}
    soft = [float(r["width_mm"]) for r in rows if r["rock.youngs_modulus"] == "1 GPa"]
    hard = [float(r["width_mm"]) for r in rows if r["rock.youngs_modulus"] == "20 GPa"]
    assert all(s < h for s, h in zip(soft, hard, strict=True))  # softer rock: more embedment
    assert json.loads((root / "sweep.json").read_text())["points"][0]["hash"] == s.points[0].digest
    files = executors.write_collection(rows, root, ["rock.youngs_modulus"])
    import h5py

    with h5py.File(root / "collected.h5") as h5:
        assert sorted(h5["width_mm"][()]) == sorted(float(r["width_mm"]) for r in rows)
    assert (root / "collected_rock_youngs_modulus.png").stat().st_size > 0 and len(files) == 3


# ------------------------------------------------------------------------------------------------------------
# the stage store the points of a sweep share
# ------------------------------------------------------------------------------------------------------------


def _slow_stage(run_dir: Path, store: Path, counter: Path, seconds: float) -> None:
    """Ask for one stage whose computation appends a line to ``counter`` and takes ``seconds``; exit code 0
    when it was computed here, 3 when it was found done."""

    def compute(directory: Path) -> dict[str, int]:
        with open(counter, "a") as fh:
            fh.write(f"{os.getpid()}\n")
        time.sleep(seconds)
        (directory / "out.txt").write_text("result")
        return {"pid": os.getpid()}

    record = Workspace(run_dir, store=store).stage("pack", {"x": 1}, [], compute, ["out.txt"])
    os._exit(3 if record.cached else 0)


def test_two_processes_asking_for_one_stage_compute_it_once(tmp_path):
    fork = multiprocessing.get_context("fork")
    counter = tmp_path / "computed.txt"
    procs = [fork.Process(target=_slow_stage, args=(tmp_path / f"run{i}", tmp_path / "store", counter, 0.5))
             for i in range(2)]
    for proc in procs:
        proc.start()
    for proc in procs:
        proc.join(30)
    assert sorted(proc.exitcode for proc in procs) == [0, 3]
    assert len(counter.read_text().splitlines()) == 1
    (folder,) = [d for d in (tmp_path / "store").iterdir() if d.is_dir()]
    for i in range(2):  # each run's stages/ links into the store, relative, so the sweep folder can move
        view = tmp_path / f"run{i}" / "stages" / folder.name
        assert view.is_symlink() and not os.readlink(view).startswith("/")
        assert view.resolve() == folder.resolve() and (view / "out.txt").read_text() == "result"


def test_a_killed_holder_does_not_keep_the_stage_locked(tmp_path):
    fork = multiprocessing.get_context("fork")
    counter = tmp_path / "computed.txt"
    holder = fork.Process(target=_slow_stage, args=(tmp_path / "run0", tmp_path / "store", counter, 60.0))
    holder.start()
    deadline = time.time() + 20
    while not counter.exists() and time.time() < deadline:
        time.sleep(0.02)
    os.kill(holder.pid, signal.SIGKILL)
    holder.join(10)
    start = time.time()
    waiter = fork.Process(target=_slow_stage, args=(tmp_path / "run1", tmp_path / "store", counter, 0.0))
    waiter.start()
    waiter.join(20)
    assert waiter.exitcode == 0 and time.time() - start < 10  # the partial attempt is redone, not waited on
    assert len(counter.read_text().splitlines()) == 2


def test_a_run_of_its_own_keeps_its_stage_folders(tmp_path):
    ws = Workspace(tmp_path / "run")
    record = ws.stage("pack", {"x": 1}, [], lambda d: (d / "out.txt").write_text("r") and None, ["out.txt"])
    assert record.directory.parent == tmp_path / "run" / "stages" and not record.directory.is_symlink()
    assert not ws.shared and ws.nested_store("coupling") is None
    shared = Workspace(tmp_path / "point", store=tmp_path / "store")
    assert shared.nested_store("coupling") == tmp_path / "store" / "coupling"


def test_every_point_runs_with_the_sweeps_stage_store(tmp_path):
    point = tmp_path / "sw" / "points" / "sw-000"
    command = task.run_command(point)
    assert command[-2:] == ["--stage-store", str(tmp_path / "sw" / "stages")]
    assert "--stage-store" not in task.run_command(tmp_path / "elsewhere")


VOXEL_BASE = {
    "proppant": {"type": "ceramic", "sieve": "20/40"},
    "rock": "sandstone_2h",
    "plates": {"length_x": "2.4 mm", "length_y": "2.4 mm", "thickness": "5 mm"},
    "closure_pressures": ["6.9 MPa"],
    "coupling": {"enabled": False},
    "flow": {"directions": ["x"], "threads": 1},
}


def _stage_hashes(run_dir: Path) -> dict[str, dict[str, str]]:
    """Stage folder name -> its outputs' hashes, as the run directory shows them."""
    return {d.name: json.loads((d / "done.json").read_text())["outputs"] for d in (run_dir / "stages").iterdir()
            if d.is_dir()}


@pytest.mark.solver
@pytest.mark.slow
def test_a_voxel_sweep_computes_pack_and_dem_once(tmp_path):
    (tmp_path / "base.yaml").write_text(yaml.safe_dump(VOXEL_BASE))
    (tmp_path / "sweep.yaml").write_text(yaml.safe_dump(
        {"name": "vox", "base": "base.yaml", "grid": {"flow.voxel": ["0.1 mm", "0.12 mm", "0.15 mm"]}}))
    root = tmp_path / "sweep-run"
    dirs = executors.prepare(sweep.load(tmp_path / "sweep.yaml"), root)
    assert executors.LocalExecutor(jobs=3).submit(dirs) == [0, 0, 0]
    store = root / "stages"
    counts = {stage: len(list(store.glob(f"{stage}-*/done.json"))) for stage in ("pack", "dem-seating", "dem-p1",
                                                                               "flow-p1")}
    assert counts == {"pack": 1, "dem-seating": 1, "dem-p1": 1, "flow-p1": 3}
    logs = [(d / "task.log").read_text() for d in dirs]
    assert sum(log.count("dem 1/1 6.9 MPa (1001 psi): cached") for log in logs) == 2  # computed by one point only
    # a point's results are those of a run of its own (same stage hashes, same table)
    alone = tmp_path / "alone"
    proc = subprocess.run([sys.executable, "-m", "proppant_wf.cli", "run", str(dirs[2] / "case.yaml"), "--out",
                           str(alone), "--quiet"], capture_output=True, text=True, check=False)
    assert proc.returncode == 0, proc.stderr
    shared, own = _stage_hashes(dirs[2] / "run"), _stage_hashes(alone)
    assert shared.keys() == own.keys()  # the same stage keys: same inputs and same upstream output hashes
    for name in shared:  # flow.json records the solver's wall time: its bytes differ from run to run
        assert {f: h for f, h in shared[name].items() if f != "flow.json"} == \
               {f: h for f, h in own[name].items() if f != "flow.json"}
    assert (dirs[2] / "run" / "results.csv").read_text() == (alone / "results.csv").read_text()
    assert not any(p.is_symlink() for p in (alone / "stages").iterdir())


# ------------------------------------------------------------------------------------------------------------
# sweep files that used to end in a traceback or a multi-line message (issue 16)
# ------------------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("text, says", [
    ("name: s\nbase: {}\ngrid: {1: [a]}\n", "grid.1: not a case field path"),
    ("name: s\nbase: {}\ngrid: {~: [a]}\n", "grid.~: not a case field path"),
    ("name: s\nbase: {closure_pressures: [6.9 MPa]}\ngrid: {closure_pressures.first: [1]}\n",
     "grid.closure_pressures.first: closure_pressures is ['6.9 MPa'], not a section with fields"),
    ("name: s\nbase: {}\ngrid: {dem.seed: [1]}\npbs: fast\n", "pbs: must be a mapping of fields, got 'fast'"),
    ("name: s\nbase: {}\ngrid: {dem.seed: [1]}\nlocal: {jobs: 0}\n", "local.jobs: 0 is out of range"),
    ("name: s\nbase: {}\ngrid: {dem.seed: [1]\n", "not valid YAML at line 4"),
    ("name: s\nbase: [1]\ngrid: {dem.seed: [1]}\n", "base: [1] must be a case mapping or the path of a case file"),
    ("name: s\nbase: {}\ngrid: {dem.seed: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10], dem.max_steps: [1000, 2000, 3000, 4000,"
     " 5000, 6000, 7000, 8000, 9000, 10000], dem.check_interval: [100, 200, 300, 400, 500, 600, 700, 800, 900, 1000],"
     " flow.max_steps: [100, 200, 300, 400, 500, 600, 700, 800, 900, 1000, 1100]}\n",
     "grid: 11,000 combinations; a sweep may have at most 10,000 points"),
    ("name: s\nbase: {}\ndesign: {count: 5, bounds: {rock.youngs_modulus: ['', 2 GPa]}}\n",
     "design.bounds.rock.youngs_modulus: unit '' is not known"),
    ("name: s\nbase: {}\ndesign: {count: 5, bounds: {coupling.grading: [1, .inf]}}\n", "must be finite"),
    ("name: s\nbase: {}\ngrid: {'rock.youngs_modulus\\n': [1 GPa]}\n", "not a case field path"),
    ("name: s\nbase: {}\ngrid: {rock.youngs_modulus: [\"1\\nTPa\"]}\n", "point 0 (rock.youngs_modulus='1\\nTPa'): "),
])
def test_sweep_files_are_refused_in_one_line(tmp_path, capsys, text, says):
    from proppant_wf import cli

    path = tmp_path / "sweep.yaml"
    path.write_text(text)
    assert cli.main(["sweep", "--dry-run", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and says in err, err


def test_a_grid_value_with_a_newline_keeps_its_point_on_one_line(tmp_path, capsys):
    from proppant_wf import cli

    path = write(tmp_path, {"grid": {"rock.youngs_modulus": ["1\nGPa", "2 GPa"]}})  # whitespace: still 1 GPa
    assert cli.main(["sweep", "--dry-run", str(path)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 2 and lines[0].endswith("rock.youngs_modulus='1\\nGPa'") and "\n" not in lines[0]
    assert lines[0].startswith("s-000-youngs_modulus1GPa  ")
