"""Rock servers (chain/solver_server.py): real dolfinx solves on a kept-alive process, against the one-shot stage.

The server must give the one-shot command's outputs to the last bit (the same matrix, factors and loads), its
logs and its errors, and must end with ``pwf``.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np
import pytest

from proppant_wf import errors
from proppant_wf.chain import rock, solver_process, solver_server
from proppant_wf.chain.flow import lbm
from proppant_wf.chain.pore_space.voxelize import solid_mask

pytestmark = pytest.mark.solver

PLATE = dict(length_x=10e-3, length_y=10e-3, thickness=5e-3, cells=np.array([10, 10, 5]), grading=1.0,
             youngs_modulus=20e9, poisson_ratio=0.25, support="confined")


def _load(seed: int) -> dict[str, np.ndarray]:
    """Eight random compressive contacts on the face, like one coupling iteration's."""
    rng = np.random.default_rng(seed)
    forces = np.zeros((8, 3))
    forces[:, 2] = -rng.uniform(5.0, 50.0, 8)
    return {"contact_points": rng.uniform(0.5e-3, 9.5e-3, (8, 2)), "contact_forces": forces,
            "patch_radius": rng.uniform(0.05e-3, 0.2e-3, 8)}


def _solve(stage: Path, seed: int, **overrides: object) -> dict:
    stage.mkdir(parents=True, exist_ok=True)
    rock.write_rock_input(stage, **(PLATE | _load(seed) | overrides))
    return rock.run_rock_stage(stage, timeout=300)


@pytest.fixture(autouse=True)
def _fresh_servers():
    solver_server.close_all()
    yield
    solver_server.close_all()


def test_a_served_plate_equals_the_one_shot_stage_to_the_last_bit(tmp_path: Path, monkeypatch) -> None:
    served = [_solve(tmp_path / f"served{seed}", seed) for seed in (1, 2, 3)]
    assert "reused" in (tmp_path / "served3" / "rock.log").read_text()  # the factorisation of the first
    assert "reused" not in (tmp_path / "served1" / "rock.log").read_text()
    monkeypatch.setenv(solver_server.ENV, "0")
    for seed, out in zip((1, 2, 3), served, strict=True):
        alone = _solve(tmp_path / f"alone{seed}", seed)
        for key in ("face_u", "contact_u", "self_compliance", "von_mises_face"):
            assert np.array_equal(out[key], alone[key]), key
        assert (tmp_path / f"served{seed}" / rock.FIELD_NAME).is_file()


def test_a_plate_of_another_modulus_is_factorised_anew(tmp_path: Path) -> None:
    """The cache key is the whole input but the loads: a softer plate must not reuse the stiffer one's factors."""
    stiff = _solve(tmp_path / "stiff", 1)
    soft = _solve(tmp_path / "soft", 1, youngs_modulus=10e9)
    assert "reused" not in (tmp_path / "soft" / "rock.log").read_text()
    ratio = soft["face_u"][:, :, 2].min() / stiff["face_u"][:, :, 2].min()
    assert ratio == pytest.approx(2.0, rel=1e-9)  # linear elasticity, same Poisson ratio: u ~ 1/E


def test_a_bad_input_on_a_server_is_the_one_shot_error_and_the_server_serves_on(tmp_path: Path) -> None:
    _solve(tmp_path / "first", 1)
    with pytest.raises(errors.RockError) as info:
        _solve(tmp_path / "bad", 1, grading=0.5)
    err = info.value
    assert err.log == tmp_path / "bad" / "rock.log"
    assert err.first_line == f"rock stage (dolfinx) failed: see {err.log} (exit status 2)"  # as the one-shot's
    assert "grading" in err.tail
    assert not (tmp_path / "bad" / rock.OUTPUT_NAME).exists()
    _solve(tmp_path / "after", 2)
    assert "reused" in (tmp_path / "after" / "rock.log").read_text()  # the same server, still alive


def test_servers_count_among_the_running_solvers_and_end_with_them(tmp_path: Path) -> None:
    _solve(tmp_path / "a", 1)
    pids = [s.proc.pid for idle in solver_server._IDLE.values() for s in idle]
    assert pids
    assert solver_process.stop_all() >= len(pids)  # what an interrupted pwf does
    for pid in pids:
        for _ in range(50):
            try:
                os.kill(pid, 0)
            except ProcessLookupError:
                break
            if Path(f"/proc/{pid}/stat").is_file() and Path(f"/proc/{pid}/stat").read_text().split()[2] == "Z":
                break  # killed, not yet reaped
            time.sleep(0.1)
        else:
            raise AssertionError(f"rock server {pid} still running after stop_all")
    _solve(tmp_path / "b", 1)  # a dead server is replaced
    assert "reused" not in (tmp_path / "b" / "rock.log").read_text()


def _lb_stage(stage: Path, seed: int, **spec: object) -> Path:
    """A small random pack of spheres between plates (24 x 24 x 10 voxels) as an LB stage folder."""
    rng = np.random.default_rng(seed)
    stage.mkdir(parents=True)
    mask = solid_mask(rng.uniform(0, 24, (6, 3)) * [1, 1, 10 / 24], rng.uniform(2.5, 4.0, 6), 24.0, 24.0, 1.0,
                      0.0, 10.0)
    np.save(stage / "mask.npy", mask)
    (stage / "flow_input.json").write_text(json.dumps({"voxel": 2e-5, "directions": ["x"], "threads": 2,
                                                       "error_tolerance": 1e-3} | spec))
    return stage


def test_served_lb_stages_equal_the_one_shot_stages_to_the_last_bit(tmp_path: Path, monkeypatch) -> None:
    served = [lbm.run_flow_stage(_lb_stage(tmp_path / f"served{seed}", seed)) for seed in (1, 2, 3)]
    replies = (tmp_path / "flow_lbm_server.log").read_text().count('"converged"')
    assert replies == 3  # one server ran the three stages
    first_log = (tmp_path / "served1" / "flow_lbm.log").read_text()
    assert "served2" not in first_log and "served3" not in first_log  # each stage logs to its own folder
    monkeypatch.setenv(solver_server.ENV, "0")
    for seed, out in zip((1, 2, 3), served, strict=True):
        alone = lbm.run_flow_stage(_lb_stage(tmp_path / f"alone{seed}", seed))
        assert out["kx_m2"] == alone["kx_m2"] and out["steps"] == alone["steps"]
        with np.load(tmp_path / f"served{seed}" / "velocity_x.npz") as a, \
                np.load(tmp_path / f"alone{seed}" / "velocity_x.npz") as b:
            assert np.array_equal(a["velocity"], b["velocity"])
    assert (tmp_path / "flow_lbm_server.log").read_text().count('"converged"') == 3  # none served since


def test_a_bad_lb_input_on_a_server_is_the_stage_error_and_the_server_serves_on(tmp_path: Path) -> None:
    lbm.run_flow_stage(_lb_stage(tmp_path / "first", 1))
    with pytest.raises(errors.FlowError) as info:
        lbm.run_flow_stage(_lb_stage(tmp_path / "bad", 1, tau=0.4))
    err = info.value
    assert err.log == tmp_path / "bad" / "flow_lbm.log"
    assert err.first_line == f"lbm flow backend failed: see {err.log} (exit status 2)"  # as the one-shot's
    assert "tau" in err.tail
    assert not (tmp_path / "bad" / "flow_output.json").exists()
    lbm.run_flow_stage(_lb_stage(tmp_path / "after", 2))
    assert (tmp_path / "flow_lbm_server.log").read_text().count('"converged"') == 2  # the same server


def test_a_solver_child_runs_this_checkout_whatever_its_interpreter_has_installed() -> None:
    root = str(Path(solver_process.__file__).resolve().parents[2])
    env = solver_process.package_env({"PYTHONPATH": "/elsewhere", "HOME": "/h"})
    assert env["PYTHONPATH"].split(os.pathsep) == [root, "/elsewhere"] and env["HOME"] == "/h"
