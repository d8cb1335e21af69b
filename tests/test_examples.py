"""The examples users start from: the sweep files in cases/sweeps expand into valid points, and the README
names them."""

from __future__ import annotations

from pathlib import Path

import pytest

from proppant_wf.hpc import sweep

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize(("name", "points"), [("quick_rock_modulus", 3), ("modulus_layers", 15)])
def test_example_sweeps_expand_into_valid_points(name, points):
    s = sweep.load(ROOT / "cases" / "sweeps" / f"{name}.yaml")  # validates every point like a case
    assert s.name == name and len(s.points) == points
    assert len({p.digest for p in s.points}) == points


def test_readme_points_to_the_sweep_example_and_the_new_result_files():
    readme = (ROOT / "README.md").read_text()
    assert "cases/sweeps/quick_rock_modulus.yaml" in readme
    for name in ("vtk/run.pvd", "renders/pack_", "maps/flow_", "docs/python_api.md"):
        assert name in readme, name
