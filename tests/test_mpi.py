"""LIGGGHTS on 2 MPI ranks gives the serial result (within the hold tolerance)."""

import pytest

from proppant_wf.workflow import pipeline
from tests.conftest import small_case

pytestmark = [pytest.mark.solver, pytest.mark.slow]


def test_two_ranks_match_serial(tmp_path):
    widths = {}
    for ranks in (1, 2):
        case = small_case(plates={"length_x": "4 mm", "length_y": "4 mm"}, dem={"mpi_ranks": ranks},
                          closure_pressures=["6.9 MPa", "41.4 MPa"], flow={"enabled": False})
        result = pipeline.run(case, tmp_path / f"r{ranks}", pipeline.Progress(quiet=True))
        assert all(r.info["held"] for r in result.steps)
        widths[ranks] = [r.info["width"] for r in result.steps]
    # the hold stops within 1 % of the target force: widths agree far better than that (Hertz: 2/3 of it)
    assert widths[2] == pytest.approx(widths[1], rel=1e-4)
