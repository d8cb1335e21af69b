"""Inputs are data (issue 16): a case, study or sweep file cannot choose a program, write outside its folder or
bend a batch script; and no solver outlives the ``pwf`` that started it, however ``pwf`` ends."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import yaml

from proppant_wf import case as case_mod
from proppant_wf import cli
from proppant_wf.chain import coupling
from proppant_wf.hpc import batch, executors, sweep

BASE = {"proppant": {"type": "ceramic", "sieve": "20/40"}, "rock": "sandstone_2h",
        "plates": {"length_x": "2.4 mm", "length_y": "2.4 mm", "thickness": "5 mm"},
        "closure_pressures": ["6.9 MPa", "27.6 MPa"]}


def _one_line(capsys) -> str:
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    return err.strip()


# --- no program chosen by a data file -----------------------------------------------------------------------

@pytest.mark.parametrize("value", ["/bin/rm", "python3", None, "", ["/bin/sh", "-c", "x"]])
def test_a_case_cannot_name_the_rock_interpreter(tmp_path, capsys, value):
    path = tmp_path / "case.yaml"
    path.write_text(yaml.safe_dump({"coupling": {"python": value}}))
    assert cli.main(["check", str(path)]) == 2
    line = _one_line(capsys)
    assert ": coupling.python: " in line and "cannot choose a program" in line and "PWF_DOLFINX_PYTHON" in line


def test_the_rock_interpreter_comes_from_the_environment_only():
    case = case_mod.from_dict({})
    assert not hasattr(case.coupling, "python")
    assert coupling.settings(case).python is None  # rock.run_rock_stage: $PWF_DOLFINX_PYTHON, else this Python


def test_no_sweep_section_names_a_program(tmp_path):
    for section in ({"slurm": {"python": "/bin/sh"}}, {"pbs": {"executable": "/bin/sh"}},
                    {"local": {"command": "rm"}}):
        path = tmp_path / "s.yaml"
        path.write_text(yaml.safe_dump({"name": "s", "base": BASE, "grid": {"dem.seed": [1]}, **section}))
        with pytest.raises(case_mod.CaseError, match="unknown field"):
            sweep.load(path)


@pytest.mark.parametrize("make, says", [(lambda p: None, "does not exist"),
                                         (lambda p: p.write_text("#!/bin/sh\n"), "is not an executable file")])
def test_doctor_reports_a_pwf_liggghts_that_is_no_program(tmp_path, capsys, monkeypatch, make, says):
    path = tmp_path / "liggghts"
    make(path)
    monkeypatch.setenv("PWF_LIGGGHTS", str(path))
    assert cli.doctor() == 1
    line = next(x for x in capsys.readouterr().out.splitlines() if "LIGGGHTS" in x)
    assert line.split()[0] == "MISSING" and f"PWF_LIGGGHTS='{path}' {says}" in line


# --- names and paths confined -------------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["..", ".", "...", "a/b", "../runs", "/tmp/x", "a\\b", "a\nb", "", "x" * 61])
def test_a_sweep_name_is_one_folder_under_runs(tmp_path, capsys, monkeypatch, name):
    monkeypatch.chdir(tmp_path)
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump({"name": name, "base": BASE, "grid": {"dem.seed": [1]}}))
    before = sorted(tmp_path.iterdir())
    assert cli.main(["sweep", str(path)]) == 2
    line = _one_line(capsys)
    assert line.startswith(f"pwf: {path}: name: ")
    assert sorted(tmp_path.iterdir()) == before  # nothing written, here or above


@pytest.mark.parametrize("ledger, says", [
    ("../outside.json", "leaves the study's folder"), ("/tmp/outside.json", "must be a .json file named relative"),
    ("sub/../../outside.json", "leaves the study's folder"), ("s.yaml", "must be a .json file"),
    ("d.json", "is an input of the study"), ("link.json", "leaves the study's folder"),
])
def test_a_study_ledger_stays_in_the_study_folder(tmp_path, capsys, ledger, says):
    study = tmp_path / "study"
    study.mkdir()
    (study / "d.json").write_text("closure_pressure_MPa,width_mm,sigma_width_mm\n6.9,0.6,0.002\n")
    (study / "link.json").symlink_to(tmp_path / "elsewhere.json")
    (study / "s.yaml").write_text(yaml.safe_dump({"name": "s", "base": {"rock": "sandstone_2h"}, "ledger": ledger,
                                                  "series": [{"name": "a", "data": "d.json"}]}))
    assert cli.main(["calibrate", str(study / "s.yaml"), "--add", "creep"]) == 2
    line = _one_line(capsys)
    assert ": ledger: " in line and says in line, line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["study"]  # calibrate wrote nothing outside


# --- batch scripts that cannot be bent ----------------------------------------------------------------------

@pytest.mark.parametrize("scheduler", ["slurm", "pbs"])
@pytest.mark.parametrize("field, value", [
    ("memory", "8G\n"), ("memory", "8G\n#PBS -q evil"), ("time", "01:00:00\n"), ("partition", "debug\n"),
    ("account", "me\nrm -rf ~"), ("memory", " 8G"), ("time", "1:2:3:4"), ("memory", 8.5), ("account", True),
])
def test_batch_fields_are_matched_whole(scheduler, field, value):
    with pytest.raises(case_mod.CaseError) as err:
        batch.check_batch(scheduler, {field: value})
    text = str(err.value)
    assert text.startswith(f"{scheduler}.{field}: ") and "\n" not in text and "not allowed" in text


def test_an_integer_time_is_refused_with_the_hint_to_quote_it(tmp_path, capsys):
    path = tmp_path / "s.yaml"
    path.write_text("name: s\nbase: {}\ngrid: {dem.seed: [1]}\nslurm: {time: 2:00:00}\n")  # YAML 1.1: 7200
    assert cli.main(["sweep", "--dry-run", str(path)]) == 2
    line = _one_line(capsys)
    assert "slurm.time: 7200 is an integer" in line and 'quote the time: time: "2:00:00"' in line


@pytest.mark.parametrize("time_text", ["90", "90:00", "01:00:00", "2-00", "2-12:00", "2-12:00:00"])
def test_slurm_time_formats_are_accepted(time_text):
    assert batch.check_batch("slurm", {"time": time_text, "memory": "4G", "cpus": 2}) == \
        {"time": time_text, "memory": "4G", "cpus": 2}


def test_a_valid_batch_section_renders_one_line_per_field(tmp_path):
    (tmp_path / "s.yaml").write_text(yaml.safe_dump({"name": "s", "base": BASE, "grid": {"dem.seed": [1, 2]},
                                                     "pbs": {"queue": "workq", "memory": "8G", "time": "2:00:00"}}))
    s = sweep.load(tmp_path / "s.yaml")
    dirs = executors.prepare(s, tmp_path / "run")
    script = executors.PbsScript(s.settings["pbs"]).render(tmp_path / "run", dirs).read_text()
    directives = [line for line in script.splitlines() if line.startswith("#PBS")]
    assert "#PBS -l select=1:ncpus=1:mem=8gb" in directives and "#PBS -l walltime=2:00:00" in directives
    assert "#PBS -q workq" in directives
    with pytest.raises(case_mod.CaseError, match=r"^pbs\.queue: give the queue once"):
        batch.check_batch("pbs", {"queue": "a", "partition": "b"})


# --- no solver outlives its pwf -----------------------------------------------------------------------------

def _alive(pid: int) -> bool:
    """Whether process ``pid`` runs (a zombie, killed and not yet reaped, does not)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state != "Z"


def _gone(pids: list[int], seconds: float = 5.0) -> bool:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if not any(_alive(p) for p in pids):
            return True
        time.sleep(0.05)
    return False


def _processes() -> list[tuple[int, int, int, str]]:
    """(pid, parent pid, process group, command line) of every process that runs now."""
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except (FileNotFoundError, ProcessLookupError, PermissionError):
            continue
        if stat[0] != "Z":
            out.append((int(entry.name), int(stat[1]), int(stat[2]), cmdline))
    return out


_PARENT = textwrap.dedent("""
    import sys
    from pathlib import Path
    from proppant_wf.chain import solver_process
    from proppant_wf.errors import FlowError
    folder = Path(sys.argv[1])
    script = f"sleep 60 & echo $! > {folder}/grandchild; echo $$ > {folder}/child; wait"
    with solver_process.ending_solvers_on_signals():
        solver_process.run_solver(["sh", "-c", script], error=FlowError, log=folder / "x.log")
""")


def _start_parent(tmp_path: Path) -> tuple[subprocess.Popen, int, int]:
    """A Python that runs a stand-in solver (a shell waiting on a sleep) through ``run_solver``."""
    proc = subprocess.Popen([sys.executable, "-c", _PARENT, str(tmp_path)])
    for _ in range(200):
        if (tmp_path / "grandchild").exists() and (tmp_path / "child").exists():
            child, grandchild = (tmp_path / "child").read_text(), (tmp_path / "grandchild").read_text()
            if child.strip() and grandchild.strip():
                return proc, int(child), int(grandchild)
        time.sleep(0.05)
    proc.kill()
    raise AssertionError("the stand-in solver did not start")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the parent-death signal is Linux's")
def test_a_solver_dies_with_its_parent_killed_outright(tmp_path):
    proc, child, grandchild = _start_parent(tmp_path)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    try:
        assert _gone([child], 5.0)  # the kernel's parent-death signal, no handler involved
    finally:  # the solver's own child is not the runner's to end (docs/inputs.md): the test ends it
        with contextlib.suppress(ProcessLookupError):
            os.kill(grandchild, signal.SIGKILL)


def test_sigterm_ends_the_solvers_before_pwf(tmp_path):
    proc, child, grandchild = _start_parent(tmp_path)
    os.kill(proc.pid, signal.SIGTERM)
    assert proc.wait(timeout=30) == 128 + signal.SIGTERM
    assert _gone([child, grandchild], 5.0)  # the whole process group: the solver and what it started


@pytest.mark.solver
def test_kill_9_of_pwf_during_the_lb_step_leaves_no_solver(tmp_path):
    """A real tiny run (pack, LIGGGHTS, lattice Boltzmann); ``pwf`` alone killed -9 once the LB child runs."""
    pytest.importorskip("lbmpy")
    case = dict(BASE, name="orphan", closure_pressures=["6.9 MPa"], coupling=False,
                flow={"backend": "lbm", "tolerance": 1e-9, "max_steps": 10_000_000, "threads": 1})
    case_file = tmp_path / "orphan.yaml"
    case_file.write_text(yaml.safe_dump(case))
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONHASHSEED": "0"}  # pystencils' kernel cache is keyed by the hash seed
    proc = subprocess.Popen([sys.executable, "-m", "proppant_wf.cli", "run", str(case_file), "--out", str(out),
                             "--quiet"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    try:
        lb = _wait_for_child(proc, "proppant_wf.chain.flow.lbm", 600)
        time.sleep(1.0)  # into the LB step
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        group = [pid for pid, _, pgid, _ in _processes() if pgid == lb]
        assert _gone([lb, *group], 5.0), "the LB solver outlived pwf"
        assert not [cmd for *_, cmd in _processes() if str(out) in cmd]  # nothing foreign in the stage folders
    finally:
        if proc.poll() is None:
            proc.kill()


def _wait_for_child(proc: subprocess.Popen, module: str, seconds: float) -> int:
    """The pid of ``proc``'s child that runs ``python -m <module>``, once it appears."""
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        for pid, ppid, _, cmd in _processes():
            if ppid == proc.pid and module in cmd:
                return pid
        if proc.poll() is not None:
            raise AssertionError(f"pwf ended ({proc.returncode}) before the LB step: {proc.stderr.read()[-2000:]}")
        time.sleep(0.2)
    raise AssertionError("no LB child appeared")
