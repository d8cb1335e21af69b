"""Sweep expansion and the local executor (real pwf runs of a tiny case)."""

from __future__ import annotations

import json

import pytest
import yaml

from proppant_wf.case import CaseError
from proppant_wf.hpc import executors, sweep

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
