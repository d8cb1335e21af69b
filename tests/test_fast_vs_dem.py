"""The fast model against the DEM stage (real LIGGGHTS): the paper-scale monolayer and a small two-layer pack
(docs/fast_model.md)."""

from __future__ import annotations

import numpy as np
import pytest

from proppant_wf import case as case_mod
from proppant_wf.chain import dem
from proppant_wf.chain import pack as packing
from proppant_wf.models import fast

pytestmark = [pytest.mark.solver, pytest.mark.slow]


def dem_widths(case: case_mod.Case, root, held: bool = True) -> list[float]:
    """Widths of the case's own pack at the seating and every closure pressure, from real LIGGGHTS steps.

    ``held=False`` checks only that the force was reached (a loose multilayer keeps rattlers whose kinetic
    energy can stay above the hold tolerance; its width is converged to ~10 nm, docs/fast_model.md)."""
    pack = packing.build(case)
    widths, previous = [], None
    for i, p in enumerate((case.dem.seating_pressure, *case.closure_pressures)):
        step = root / f"s{i}"
        step.mkdir()
        info = dem.run_step(step, case, pack, p, f"s{i}", previous)
        assert info["held"] if held else info["force_error"] <= case.dem.force_tolerance
        widths.append(info["width"])
        previous = step
    return widths


def test_fast_model_follows_the_dem_on_a_polydisperse_monolayer(tmp_path):
    case = case_mod.from_dict({"proppant": {"type": "ceramic", "sieve": "20/40"}, "rock": "sandstone_2h",
                               "plates": {"length_x": "10 mm", "length_y": "10 mm", "thickness": "5 mm"}})
    widths = dem_widths(case, tmp_path)
    prediction = fast.predict(case)
    assert prediction.initial_width == pytest.approx(widths[0], rel=0.02)
    assert np.allclose(prediction.width, widths[1:], rtol=0.02)
    # the closure itself: measured 8-21 % apart (more at low pressure, where a few tallest grains carry
    # the load and the pack's own tallest grain is one random draw, the model's a quantile)
    closure_dem = widths[0] - np.array(widths[1:])
    closure_fast = prediction.initial_width - prediction.width
    assert np.allclose(closure_fast, closure_dem, rtol=0.25)
    assert np.all(np.diff(closure_fast) > 0) and np.all(np.diff(closure_dem) > 0)


def test_fast_model_follows_the_dem_on_a_two_layer_pack(tmp_path):
    """Two layers of 20/40 ceramic between soft rock faces (E = 1 GPa), 4 x 4 mm (79 grains, ~1 min).

    Seed 4 draws a pack whose solid volume is within 0.4 % of the nominal one (seeds 1-8 spread it by
    +-8 % at this size, and the seated width with it); the fast model knows only the nominal distribution.
    Measured (docs/fast_model.md): widths within 2 %, closure 3-15 % apart.
    """
    case = case_mod.from_dict({"proppant": {"type": "ceramic", "sieve": "20/40"}, "rock": "sandstone_21d",
                               "concentration": {"layers": 2}, "dem": {"seed": 4},
                               "plates": {"length_x": "4 mm", "length_y": "4 mm", "thickness": "5 mm"}})
    widths = dem_widths(case, tmp_path, held=False)
    prediction = fast.predict(case, mechanisms=[])
    assert prediction.initial_width == pytest.approx(widths[0], rel=0.03)
    assert np.allclose(prediction.width, widths[1:], rtol=0.03)
    closure_dem = widths[0] - np.array(widths[1:])
    closure_fast = prediction.initial_width - prediction.width
    assert np.allclose(closure_fast, closure_dem, rtol=0.2)
    # the pack compacts far more than its grain-face contacts alone would allow (the old model: 10 %)
    assert closure_dem[-1] / widths[0] > 0.2 and closure_fast[-1] / prediction.initial_width > 0.2
