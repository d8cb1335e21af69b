"""Shared fixtures: small cases that the real solvers finish in seconds."""

from __future__ import annotations

import shutil

import pytest

from proppant_wf import case as case_mod


def small_case(**sections):
    """A 2.4 x 2.4 mm 20/40 ceramic monolayer: tens of grains, seconds in LIGGGHTS."""
    data = {
        "name": "small",
        "proppant": {"type": "ceramic", "sieve": "20/40"},
        "concentration": {"layers": 1},
        "rock": "sandstone_2h",
        "plates": {"length_x": "2.4 mm", "length_y": "2.4 mm", "thickness": "5 mm"},
        "closure_pressures": ["6.9 MPa", "13.8 MPa", "27.6 MPa", "41.4 MPa"],
    }
    data.update(sections)
    return case_mod.from_dict(data)


@pytest.fixture
def needs_liggghts():
    if shutil.which("liggghts") is None:
        pytest.fail("LIGGGHTS is not installed: run scripts/install.sh (the tests need the real solver)")


TINY_RUN = {
    "name": "tiny_run",
    "proppant": {"type": "ceramic", "sieve": "20/40"},
    "rock": "sandstone_2h",
    "plates": {"length_x": "2.4 mm", "length_y": "2.4 mm", "thickness": "5 mm"},
    "closure_pressures": ["13.8 MPa", "27.6 MPa"],
    "coupling": {"enabled": False},
    "flow": {"backend": "lbm", "voxel": "0.04 mm"},
}


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory):
    """``pwf run`` of a 2.4 mm monolayer between rigid plates at two pressures (LIGGGHTS, lbmpy, the result
    files, VTK and pictures; ~30 s): (case file, run directory, the finished process)."""
    import subprocess
    import sys

    import yaml

    root = tmp_path_factory.mktemp("tiny_run")
    case_file = root / "tiny_run.yaml"
    case_file.write_text(yaml.safe_dump(TINY_RUN))
    proc = subprocess.run([sys.executable, "-m", "proppant_wf.cli", "run", str(case_file), "--out", str(root / "out")],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return case_file, root / "out", proc
