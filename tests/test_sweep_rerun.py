"""A sweep point whose case changed since it ran is run again (review defect: the stale result was reused).

The point's status.json records the hash of the case it ran; ``pwf sweep`` reruns a point whose hash no longer
matches its case (an edited series value under the same point name, an edited base case), sets the old result
aside under ``previous/<hash12>/`` and says how many points it reran so. No Slurm is started here.
"""

from __future__ import annotations

import json

import pytest
import yaml

from proppant_wf import cli
from proppant_wf.hpc import executors, sweep, task

# a point in seconds: a monolayer of ~14 grains between rigid plates, one closure pressure, no flow solve
BASE = {
    "proppant": {"type": "ceramic", "sieve": "20/40"},
    "rock": "sandstone_2h",
    "plates": {"length_x": "2.4 mm", "length_y": "2.4 mm", "thickness": "5 mm"},
    "closure_pressures": ["6.9 MPa"],
    "coupling": {"enabled": False},
    "flow": {"enabled": False},
}


def _write(tmp_path, soft="1 GPa", base=None):
    """A sweep of two series (same point names whatever their values) on ``base``."""
    (tmp_path / "base.yaml").write_text(yaml.safe_dump(base or BASE))
    path = tmp_path / "sweep.yaml"
    path.write_text(yaml.safe_dump({"name": "rr", "base": "base.yaml",
                                    "series": {"soft": {"rock.youngs_modulus": soft},
                                               "hard": {"rock.youngs_modulus": "20 GPa"}}}, sort_keys=False))
    return path


def _fake_status(point_dir, **extra):
    """status.json as a finished task of the point's current case.yaml writes it (no solver)."""
    (point_dir / "run").mkdir(exist_ok=True)
    (point_dir / "run" / "results.csv").write_text("width_mm\n0.7\n")
    data = {"returncode": 0, "started": 1.0, "finished": 2.0, **extra}
    (point_dir / "status.json").write_text(json.dumps(data))


def test_a_point_is_done_only_for_the_case_it_ran(tmp_path):
    path = _write(tmp_path)
    root = tmp_path / "out"
    s = sweep.load(path)
    dirs = executors.prepare(s, root)
    for d, p in zip(dirs, s.points, strict=True):
        _fake_status(d, case_hash=task.case_hash(d))
        assert task.case_hash(d)[:12] == p.digest  # the hash --dry-run shows
    assert [executors.state(d).state for d in dirs] == ["done", "done"]
    # the same point name, another value: the soft point's result is of another case
    dirs = executors.prepare(sweep.load(_write(tmp_path, soft="5 GPa")), root)
    assert [executors.state(d).state for d in dirs] == ["changed", "done"]
    assert executors.collect(root) == [{"point": "rr-001-hard", "series": "hard", "width_mm": "0.7"}]
    # an edited base case changes every point
    dirs = executors.prepare(sweep.load(_write(tmp_path, base={**BASE, "closure_pressures": ["13.8 MPa"]})), root)
    assert [executors.state(d).state for d in dirs] == ["changed", "changed"]


def test_a_status_from_before_case_hashes_takes_the_case_beside_it(tmp_path):
    root = tmp_path / "out"
    dirs = executors.prepare(sweep.load(_write(tmp_path)), root)
    _fake_status(dirs[0])  # no case_hash: written before this version
    executors.prepare(sweep.load(_write(tmp_path)), root)
    assert executors.state(dirs[0]).state == "done"
    assert json.loads((dirs[0] / "status.json").read_text())["case_hash"] == task.case_hash(dirs[0])


def test_setting_aside_keeps_the_old_result_and_its_relative_links(tmp_path):
    root = tmp_path / "out"
    s = sweep.load(_write(tmp_path))
    (d, _) = executors.prepare(s, root)
    _fake_status(d, case_hash=task.case_hash(d), case=s.points[0].case_data)
    (root / "stages" / "pack-abc").mkdir(parents=True)
    (root / "stages" / "pack-abc" / "pack.npz").write_text("pack")
    (d / "run" / "stages").mkdir()
    (d / "run" / "stages" / "pack-abc").symlink_to("../../../../stages/pack-abc")
    (d / "task.log").write_text("old log\n")
    old_digest = s.points[0].digest
    executors.prepare(sweep.load(_write(tmp_path, soft="5 GPa")), root)
    moved = task.set_aside(d)
    assert moved == d / "previous" / old_digest
    assert (moved / "run" / "results.csv").read_text() == "width_mm\n0.7\n"
    assert (moved / "run" / "stages" / "pack-abc" / "pack.npz").read_text() == "pack"  # the link still resolves
    assert (moved / "task.log").read_text() == "old log\n" and json.loads((moved / "status.json").read_text())
    assert yaml.safe_load((moved / "case.yaml").read_text())["rock"]["youngs_modulus"] == "1 GPa"
    assert not (d / "status.json").exists() and not (d / "run").exists()
    assert executors.state(d).state == "pending"
    # the same case set aside a second time does not overwrite the first
    _fake_status(d, case_hash="0" * 64)
    (d / "previous" / ("0" * 12)).mkdir()
    assert task.set_aside(d) == d / "previous" / f"{'0' * 12}-2"


@pytest.mark.solver
def test_pwf_sweep_reruns_a_changed_point_and_says_so(tmp_path, capsys, needs_liggghts):
    root = tmp_path / "out"
    path = _write(tmp_path)
    assert cli.main(["sweep", str(path), "--out", str(root), "--jobs", "2"]) == 0
    assert "2 of 2 points done" in capsys.readouterr().out
    soft, hard = (root / "points" / n for n in ("rr-000-soft", "rr-001-hard"))
    before = {d: (d / "status.json").read_text() for d in (soft, hard)}
    width_1gpa = (soft / "run" / "results.csv").read_text()

    _write(tmp_path, soft="5 GPa")  # same point name, another modulus
    assert cli.main(["status", str(path), "--out", str(root)]) == 0
    assert "changed  rr-000-soft" in capsys.readouterr().out
    assert cli.main(["sweep", str(path), "--out", str(root)]) == 0
    out = capsys.readouterr().out
    assert "1 of 1 points done" in out and "1 rerun because its case changed" in out, out
    assert (hard / "status.json").read_text() == before[hard]  # the unchanged point is not run again
    status = json.loads((soft / "status.json").read_text())
    assert status["returncode"] == 0 and status["case_hash"] == task.case_hash(soft)
    assert (soft / "run" / "results.csv").read_text() != width_1gpa  # the new modulus' result
    (old,) = (soft / "previous").iterdir()
    assert (old / "run" / "results.csv").read_text() == width_1gpa and (old / "status.json").read_text() == \
        before[soft]
    assert "pack: cached" in (soft / "task.log").read_text()  # the stage store served the unchanged stage
    assert len(list((root / "stages").glob("pack-*/done.json"))) == 1
    assert cli.main(["sweep", str(path), "--out", str(root)]) == 0  # nothing left to do
    assert "0 of 0 points done" in capsys.readouterr().out
