"""Sweeps on a real single-node Slurm cluster started (and stopped) by scripts/slurm_cluster.sh."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from proppant_wf.case import CaseError
from proppant_wf.hpc import executors, sweep

pytestmark = [pytest.mark.solver, pytest.mark.slow]
ROOT = Path(__file__).resolve().parent.parent
BASE = {
    "proppant": {"type": "ceramic", "sieve": "20/40"},
    "plates": {"length_x": "2.4 mm", "length_y": "2.4 mm", "thickness": "5 mm"},
    "closure_pressures": ["6.9 MPa", "27.6 MPa"],
}


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    if shutil.which("slurmctld") is None:
        pytest.fail("Slurm is not installed: scripts/test.sh installs slurmctld slurmd slurm-client munge")
    state = tmp_path_factory.mktemp("slurm")
    start = subprocess.run(["bash", str(ROOT / "scripts" / "slurm_cluster.sh"), "start", str(state)],
                           capture_output=True, text=True, timeout=120)
    assert start.returncode == 0, start.stderr
    old = os.environ.get("SLURM_CONF")
    os.environ["SLURM_CONF"] = start.stdout.strip().splitlines()[-1]
    yield state
    subprocess.run(["bash", str(ROOT / "scripts" / "slurm_cluster.sh"), "stop", str(state)], check=True, timeout=60)
    if old is None:
        os.environ.pop("SLURM_CONF", None)
    else:
        os.environ["SLURM_CONF"] = old
    for pid_file in ("slurmd.pid", "slurmctld.pid", "munged.pid"):
        assert not (state / pid_file).exists()


def wait_for(root, dirs, timeout=300):
    states = executors.wait(root, dirs, timeout)
    assert all(s.state in executors.FINISHED for s in states), "tasks did not finish in time"
    return [s.state for s in states]


def test_array_runs_fails_resubmits_and_cancels(cluster, tmp_path):
    (tmp_path / "base.yaml").write_text(yaml.safe_dump(BASE))
    (tmp_path / "sweep.yaml").write_text(yaml.safe_dump(
        {"name": "slurm_s", "base": "base.yaml", "grid": {"rock.youngs_modulus": ["1 GPa", "5 GPa", "20 GPa"]}},
        sort_keys=False))
    s = sweep.load(tmp_path / "sweep.yaml")
    root = tmp_path / "run"
    dirs = executors.prepare(s, root)
    good = (dirs[2] / "case.yaml").read_text()
    (dirs[2] / "case.yaml").write_text(good.replace("20 GPa", "2000 GPa"))  # an injected failure
    slurm = executors.SlurmExecutor({"cpus": 1, "time": "00:10:00", "partition": "debug"})
    job = slurm.submit(root, dirs)
    assert wait_for(root, dirs) == ["done", "done", "failed"]
    assert "rock.youngs_modulus" in executors.state(dirs[2]).log_tail
    done_stamp = (dirs[0] / "run" / "results.csv").stat().st_mtime_ns
    (dirs[2] / "case.yaml").write_text(good)
    slurm.submit(root, [dirs[2]])
    assert wait_for(root, dirs) == ["done"] * 3
    assert (dirs[0] / "run" / "results.csv").stat().st_mtime_ns == done_stamp  # finished work untouched
    assert len(executors.collect(root)) == 6
    # a cancelled array is seen as cancelled, not waited on
    held = slurm.submit(root, [dirs[1]], hold=True)
    assert executors.combined_state(dirs[1], slurm.point_states(root)[dirs[1].name]).state == "queued"
    subprocess.run(["scancel", held], check=True)
    assert wait_for(root, dirs, timeout=30) == ["done", "cancelled", "done"]
    assert slurm.scheduler_states(job)  # the first array is still known to the controller
    # pwf status shows the same, from the scheduler, without waiting on the cancelled task
    status = subprocess.run([sys.executable, "-m", "proppant_wf.cli", "status", str(tmp_path / "sweep.yaml"),
                             "--out", str(root)], capture_output=True, text=True, timeout=60)
    assert status.returncode == 0 and "cancelled" in status.stdout


def test_pbs_script_is_written_with_the_same_layout(tmp_path):
    (tmp_path / "base.yaml").write_text(yaml.safe_dump(BASE))
    (tmp_path / "sweep.yaml").write_text(yaml.safe_dump(
        {"name": "pbs_s", "base": "base.yaml", "grid": {"rock.youngs_modulus": ["1 GPa", "5 GPa"]}}))
    s = sweep.load(tmp_path / "sweep.yaml")
    dirs = executors.prepare(s, tmp_path / "run")
    script = executors.PbsScript({"cpus": 2, "memory": "4G", "time": "01:00:00"}).render(tmp_path / "run", dirs)
    text = script.read_text()
    assert "#PBS -J 0-1" in text and "select=1:ncpus=2:mem=4gb" in text and "walltime=01:00:00" in text
    listed = (script.parent / "points.txt").read_text().split()
    assert listed == [str(d) for d in dirs]


def test_strings_that_reach_the_script_are_validated():
    with pytest.raises(CaseError, match="slurm.partition"):
        executors.SlurmExecutor({"partition": "debug; rm -rf /"})
    with pytest.raises(CaseError, match="slurm.time"):
        executors.SlurmExecutor({"time": "$(reboot)"})
