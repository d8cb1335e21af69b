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
