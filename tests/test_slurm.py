"""Sweeps on a real single-node Slurm cluster started (and stopped) by scripts/slurm_cluster.sh."""

from __future__ import annotations

import os
import shutil
import subprocess
import time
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


def wait_for(dirs, timeout=300):
    deadline = time.time() + timeout
    while time.time() < deadline:
        if all((d / "status.json").exists() for d in dirs):
            return
        time.sleep(0.5)
    raise AssertionError("tasks did not finish in time")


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
    wait_for(dirs)
    assert [executors.state(d).state for d in dirs] == ["done", "done", "failed"]
    assert "rock.youngs_modulus" in executors.state(dirs[2]).log_tail
    done_stamp = (dirs[0] / "run" / "results.csv").stat().st_mtime_ns
    (dirs[2] / "case.yaml").write_text(good)
    slurm.submit(root, dirs, only=[dirs[2]])
    wait_for(dirs)
    assert [executors.state(d).state for d in dirs] == ["done"] * 3
    assert (dirs[0] / "run" / "results.csv").stat().st_mtime_ns == done_stamp  # finished work untouched
    assert len(executors.collect(root)) == 6
    # a cancelled array is seen as cancelled, not waited on
    held = slurm.submit(root, dirs, only=[dirs[1]], hold=True)
    subprocess.run(["scancel", held], check=True)
    deadline = time.time() + 30
    while time.time() < deadline and set(slurm.scheduler_states(held).values()) != {"CANCELLED"}:
        time.sleep(0.3)
    assert set(slurm.scheduler_states(held).values()) == {"CANCELLED"}
    assert slurm.scheduler_states(job)  # the first array is still known to the controller


def test_strings_that_reach_the_script_are_validated():
    with pytest.raises(CaseError, match="slurm.partition"):
        executors.SlurmExecutor({"partition": "debug; rm -rf /"})
    with pytest.raises(CaseError, match="slurm.time"):
        executors.SlurmExecutor({"time": "$(reboot)"})
