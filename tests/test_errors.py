"""One error tree and one solver-process runner: a failing solver ends `pwf` with one line naming its log.

The solver failures here are real processes that fail cheaply: a stand-in LIGGGHTS (``PWF_LIGGGHTS``) that
exits 1, a flow backend started on a stage folder without its mask, stand-in interpreters for the rock and
flow stages that exit 0 without writing their output.
"""

from __future__ import annotations

import os
import pickle
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import yaml

from proppant_wf import cli, errors
from proppant_wf.chain import dem, rock, solver_process
from proppant_wf.chain.flow import backend

CASE = {
    "name": "failing",
    "proppant": {"type": "ceramic", "sieve": "20/40"},
    "rock": "sandstone_2h",
    "plates": {"length_x": "2.4 mm", "length_y": "2.4 mm", "thickness": "5 mm"},
    "closure_pressures": ["6.9 MPa", "13.8 MPa"],
}


def _script(path: Path, body: str) -> Path:
    """An executable shell script (a stand-in solver or interpreter)."""
    path.write_text("#!/bin/sh\n" + body)
    path.chmod(0o755)
    return path


def _alive(pid: int) -> bool:
    """Whether process ``pid`` runs (a zombie, killed and not yet reaped by init, does not)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return False
    return state != "Z"


def _case_file(tmp_path: Path) -> Path:
    path = tmp_path / "failing.yaml"
    path.write_text(yaml.safe_dump(CASE))
    return path


# ------------------------------------------------------------------------------------------- the error tree


def test_one_tree_and_the_old_names_are_its_classes() -> None:
    from proppant_wf import case
    from proppant_wf.chain.flow import openfoam
    from proppant_wf.evidence import measurements

    assert case.CaseError is errors.CaseError and measurements.StudyError is errors.StudyError
    assert issubclass(errors.StudyError, errors.CaseError) and issubclass(errors.CaseError, ValueError)
    assert dem.SolverError is errors.SolverError and issubclass(errors.SolverError, RuntimeError)
    assert rock.RockStageError is errors.RockError and backend.FlowStageError is errors.FlowError
    assert openfoam.OpenFOAMNotFoundError is errors.OpenFOAMNotFoundError
    for kind in (errors.DemError, errors.RockError, errors.FlowError, errors.OpenFOAMNotFoundError):
        assert issubclass(kind, errors.SolverError)
    for kind in (errors.CaseError, errors.SolverError, rock.RockInputError, backend.FlowInputError):
        assert issubclass(kind, errors.PwfError)
    assert issubclass(rock.RockInputError, ValueError) and issubclass(backend.FlowInputError, ValueError)


def test_a_solver_error_names_the_solver_and_its_log_then_shows_the_log_tail(tmp_path: Path) -> None:
    log = tmp_path / "solver.log"
    log.write_text("".join(f"line {i}\n" for i in range(1, 41)))
    err = errors.FlowError("exit status 3", log, solver="lbm flow backend")
    first, *rest = str(err).splitlines()
    assert first == f"lbm flow backend failed: see {log} (exit status 3)" == err.first_line
    assert [ln.strip() for ln in rest] == [f"line {i}" for i in range(26, 41)]  # the last 15 lines
    assert err.log == log and err.reason == "exit status 3"
    log.write_text("overwritten by a rerun\n")  # the tail is the one of the failed run
    again = pickle.loads(pickle.dumps(err))
    assert str(again) == str(err) and again.log == log and type(again) is errors.FlowError
    assert str(errors.DemError("LIGGGHTS not found")) == "LIGGGHTS not found"  # no log: the message as given


def test_log_tail_reads_the_last_lines_of_a_file(tmp_path: Path) -> None:
    log = tmp_path / "a.log"
    log.write_text("a\nb\nc\n\n")
    assert solver_process.log_tail(log, 2) == "b\nc"
    assert solver_process.log_tail(tmp_path / "missing.log") == ""


# ------------------------------------------------------------------------------------- the runner's paths


def test_liggghts_failing_is_a_dem_error_with_the_tail_of_liggghts_out(tmp_path: Path, monkeypatch) -> None:
    fake = _script(tmp_path / "liggghts", 'for i in $(seq 1 30); do echo "step $i"; done\n'
                                          "echo 'ERROR: lost atoms (test)'\nexit 1\n")
    monkeypatch.setenv("PWF_LIGGGHTS", str(fake))
    with pytest.raises(errors.DemError) as info:
        dem.run_liggghts(tmp_path)
    err = info.value
    assert err.log == tmp_path / "liggghts.out"
    assert err.first_line == f"LIGGGHTS failed: see {err.log} (exit status 1; ERROR: lost atoms (test))"
    assert err.tail.splitlines()[0] == "step 17" and err.tail.splitlines()[-1] == "ERROR: lost atoms (test)"


@pytest.mark.parametrize("body, why", [
    ("echo 'Total wall time: 0:00:00'\nexit 0\n", "exit status 0 without writing grains.dump"),
    ("echo 'ERROR: Illegal fix command (test)'\nexit 0\n", "ERROR: Illegal fix command (test)"),
])
def test_liggghts_exiting_0_without_its_outputs_or_with_an_error_is_an_error(tmp_path: Path, monkeypatch, body,
                                                                             why) -> None:
    monkeypatch.setenv("PWF_LIGGGHTS", str(_script(tmp_path / "liggghts", body)))
    stage = tmp_path / "stage"
    stage.mkdir()
    with pytest.raises(errors.DemError, match="liggghts.out") as info:
        dem.run_liggghts(stage)
    assert why in info.value.first_line


def test_a_liggghts_that_writes_its_outputs_and_exits_0_passes(tmp_path: Path, monkeypatch) -> None:
    names = "grains.dump wall_contacts.dump pair_contacts.dump servo.txt restart.bin"
    monkeypatch.setenv("PWF_LIGGGHTS", str(_script(tmp_path / "liggghts", f"touch {names}\necho done\n")))
    assert dem.run_liggghts(tmp_path) >= 0.0


def test_rock_stage_exiting_0_without_output_is_a_rock_error(tmp_path: Path) -> None:
    # a stand-in interpreter: `PY -m proppant_wf.chain.rock STAGE_DIR` logs and exits 0, writing nothing
    fake = _script(tmp_path / "python", 'echo "rock stage in $3 (stand-in)" > "$3/rock.log"\nexit 0\n')
    stage = tmp_path / "stage"
    stage.mkdir()
    with pytest.raises(errors.RockError) as info:
        rock.run_rock_stage(stage, python=fake)
    err = info.value
    assert err.log == stage / "rock.log"
    assert err.first_line.startswith(f"rock stage (dolfinx) failed: see {stage / 'rock.log'} (")
    assert "exit status 0 without writing rock_output.npz" in err.first_line and "(stand-in)" in err.tail


def test_rock_stage_in_an_interpreter_without_numpy_names_the_setting(tmp_path: Path) -> None:
    fake = _script(tmp_path / "python", "echo \"ModuleNotFoundError: No module named 'numpy'\" >&2\nexit 1\n")
    with pytest.raises(errors.RockError) as info:
        rock.run_rock_stage(tmp_path, python=fake)
    err = info.value
    assert "exit status 1" in err.first_line and "before writing rock.log" in err.first_line
    assert "PWF_DOLFINX_PYTHON" in err.first_line
    assert "No module named 'numpy'" in err.tail  # the interpreter's output went into the log it names
    with pytest.raises(errors.RockError, match="cannot start"):
        rock.run_rock_stage(tmp_path, python=tmp_path / "no-such-python")


def test_flow_backend_exiting_0_without_output_is_a_flow_error(tmp_path: Path) -> None:
    fake = _script(tmp_path / "python", 'echo "solving (stand-in)" >> "$3/flow_lbm.log"\nexit 0\n')
    stage = tmp_path / "stage"
    stage.mkdir()
    with pytest.raises(errors.FlowError) as info:
        backend.run_subprocess("lbm", stage, "flow_lbm.log", dict(os.environ), python=str(fake))
    err = info.value
    assert err.first_line == (f"lbm flow backend failed: see {stage / 'flow_lbm.log'} "
                              "(exit status 0 without writing flow_output.json)")
    assert "solving (stand-in)" in err.tail


def _sleeper(tmp_path: Path) -> list[str]:
    """A solver that starts a child of its own and waits: the child's pid goes to ``child.pid``."""
    return ["sh", "-c", f"sleep 60 & echo $! > {tmp_path / 'child.pid'}; wait"]


def _child_pid(tmp_path: Path) -> int:
    for _ in range(50):
        text = (tmp_path / "child.pid").read_text().strip() if (tmp_path / "child.pid").exists() else ""
        if text:
            return int(text)
        time.sleep(0.1)
    raise AssertionError("the stand-in solver did not start its child")


def _gone(pid: int) -> bool:
    for _ in range(50):  # SIGKILL is delivered asynchronously
        if not _alive(pid):
            return True
        time.sleep(0.1)
    return False


def test_a_timeout_kills_the_solver_and_its_children(tmp_path: Path) -> None:
    start = time.perf_counter()
    with pytest.raises(errors.FlowError, match="ran past 1.0 s and was killed") as info:
        solver_process.run_solver(_sleeper(tmp_path), error=errors.FlowError, log=tmp_path / "x.log", timeout=1.0)
    assert time.perf_counter() - start < 30
    assert info.value.log == tmp_path / "x.log"
    assert _gone(_child_pid(tmp_path))  # no orphaned solver left running


def test_keyboard_interrupt_kills_the_solver_and_its_children(tmp_path: Path) -> None:
    timer = threading.Timer(1.0, os.kill, (os.getpid(), signal.SIGINT))
    timer.start()
    try:
        with pytest.raises(KeyboardInterrupt):
            solver_process.run_solver(_sleeper(tmp_path), error=errors.DemError, log=tmp_path / "x.log",
                                      timeout=30)
    finally:
        timer.cancel()
    assert _gone(_child_pid(tmp_path))


# ------------------------------------------------------------------------------------------ through pwf


def _pwf(*args: str, env: dict[str, str]) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "proppant_wf.cli", *args], capture_output=True, text=True,
                          env=env, timeout=600)


def test_pwf_run_with_a_failing_liggghts_ends_in_one_line_naming_the_log(tmp_path: Path) -> None:
    fake = _script(tmp_path / "liggghts", "echo 'ERROR: simulated solver failure (test)'\nexit 1\n")
    env = {**os.environ, "PWF_LIGGGHTS": str(fake)}
    out = tmp_path / "out"
    firsts = []
    for _ in range(2):  # a rerun fails the same way: the failed stage was not marked done
        proc = _pwf("run", str(_case_file(tmp_path)), "--out", str(out), "--quiet", env=env)
        assert proc.returncode == 1, proc.stderr
        assert "Traceback" not in proc.stderr, proc.stderr
        first = proc.stderr.splitlines()[0]
        assert first.startswith("pwf: LIGGGHTS failed: see ") and "liggghts.out" in first, proc.stderr
        assert "simulated solver failure" in proc.stderr.split("\n", 1)[1]  # the log's tail follows
        log = Path(first.removeprefix("pwf: LIGGGHTS failed: see ").split(" (")[0])
        assert log.is_file() and log.name == "liggghts.out"
        assert not (log.parent / "done.json").exists() and not (log.parent / "dem.npz").exists()
        firsts.append(first)
    assert firsts[0] == firsts[1]
    assert not list(out.glob("stages/dem-*/done.json"))  # nothing cached under the failed stage


def _failing_flow(tmp_path: Path) -> None:
    """A real flow backend failing: the LB stage started on a folder without its mask."""
    stage = tmp_path / "flow-stage"
    stage.mkdir(exist_ok=True)
    (stage / "flow_input.json").write_text('{"voxel": 2e-5}')
    from proppant_wf.chain.flow import lbm

    lbm.run_flow_stage(stage)


def test_pwf_run_with_a_failing_flow_backend_exits_1_without_a_traceback(tmp_path: Path, monkeypatch,
                                                                         capsys) -> None:
    pytest.importorskip("lbmpy")
    from proppant_wf.workflow import pipeline

    monkeypatch.setattr(pipeline, "run", lambda *a, **k: _failing_flow(tmp_path))
    code = cli.main(["run", str(_case_file(tmp_path)), "--out", str(tmp_path / "out"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 1
    first = err.splitlines()[0]
    assert first == f"pwf: lbm flow backend failed: see {tmp_path / 'flow-stage' / 'flow_lbm.log'} (exit status 2)"
    assert "mask.npy" in err and "Traceback" not in err


def test_compare_at_full_fidelity_with_a_failing_solver_exits_1(tmp_path: Path, monkeypatch, capsys) -> None:
    pytest.importorskip("lbmpy")
    from proppant_wf.evidence import full, synth

    class FailingChain(full.ChainPredictor):
        def run_case(self, case, out, mechanisms=None):
            _failing_flow(tmp_path)

    study = synth.make_study(tmp_path / "study", None, seed=0)
    monkeypatch.setattr(full, "ChainPredictor", FailingChain)
    code = cli.main(["compare", str(study.path), "--fidelity", "full", "--max-solver-runs", "1000"])
    err = capsys.readouterr().err
    assert code == 1 and err.startswith("pwf: lbm flow backend failed: see ") and "Traceback" not in err


def test_a_gpu_target_without_a_device_is_refused_before_anything_runs(tmp_path: Path, monkeypatch, capsys) -> None:
    from proppant_wf.chain.flow import lbm

    monkeypatch.setattr(lbm, "gpu_available", lambda: False)
    path = tmp_path / "gpu.yaml"
    path.write_text(yaml.safe_dump(CASE | {"flow": {"target": "gpu"}}))
    code = cli.main(["run", str(path), "--out", str(tmp_path / "out"), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1
    assert "flow.target" in err[0] and "'gpu'" in err[0] and "auto or cpu" in err[0]
    assert not (tmp_path / "out" / "stages").exists()  # no solver started
