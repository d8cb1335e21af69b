"""The fast model's mechanism laws against the solver chain (real LIGGGHTS, dolfinx, lbmpy): the EFFECT of
``creep``, ``roughness`` and ``plasticity`` (with / without) on a 2.4 mm 20/40 ceramic monolayer between
sandstone_2h plates, chain and fast model on the same case (docs/fast_model.md, "Mechanisms: the fast model
against the chain", where the measurements and their commands are). 2.7 min on 2 shared cores (measured:
creep 31 s, roughness 55 s, plasticity 72 s).

The numbers asserted here are the documented ones; a change of a fast law or of the chain that moves them
fails the test, and the documentation's table is then to be measured again.
"""

from __future__ import annotations

import numpy as np
import pytest

from proppant_wf import case as case_mod
from proppant_wf.models import fast
from proppant_wf.workflow import pipeline

pytestmark = [pytest.mark.solver, pytest.mark.slow]

H = 3600.0
BASE = {
    "proppant": {"type": "ceramic", "sieve": "20/40"},
    "concentration": {"layers": 1},
    "rock": "sandstone_2h",
    "plates": {"length_x": "2.4 mm", "length_y": "2.4 mm", "thickness": "5 mm"},
    "flow": {"backend": "lbm", "voxel": "0.04 mm"},
}


def tiny(name: str, **sections) -> case_mod.Case:
    return case_mod.from_dict(BASE | {"name": name} | sections)


def chain(case: case_mod.Case, root):
    result = pipeline.run(case, root / case.name, pipeline.Progress(quiet=True))
    s = result.summary
    assert np.all(s.quasi_static)
    return s


def test_creep_the_fast_law_loses_a_fifth_more_width_than_the_chain(tmp_path, needs_liggghts):
    """27.6 MPa held 0, 5, 50 h, rigid plates, creep r = 0.5, tau = 20 h (~1 min). Measured (2026-12-18): width
    loss chain 5.09 / 19.47 um at 5 / 50 h, fast 6.21 / 23.13 um (ratio 1.22 / 1.19); conductivity at 50 h over
    0 h chain 0.861, fast 0.845. The chain is deterministic here (same pack, same LIGGGHTS); the bands leave room
    for a few percent of solver tolerance (the DEM holds its force to 1 %), not for a law that is 30 % off."""
    case = tiny("creep", closure_pressures=["27.6 MPa"], hold=["0 h", "5 h", "50 h"], coupling={"enabled": False},
                mechanisms={"creep": {"modulus_ratio": 0.5, "retardation_time": "20 h"}})
    s = chain(case, tmp_path)
    assert s.hold_time.tolist() == [0.0, 5 * H, 50 * H]
    f = fast.predict(case, pressures=[27.6e6] * 3, time_h=[0.0, 5.0, 50.0])
    # the trend: width and conductivity fall with time at pressure, in both
    assert np.all(np.diff(s.aperture) < 0) and np.all(np.diff(f.width) < 0)
    assert np.all(np.diff(s.conductivity) < 0) and np.all(np.diff(f.conductivity) < 0)
    loss_chain = s.aperture[0] - s.aperture[1:]
    loss_fast = f.width[0] - f.width[1:]
    assert loss_chain[-1] > 15e-6  # a real effect (measured 19.5 um), not the DEM's force tolerance
    assert loss_fast / loss_chain == pytest.approx([1.22, 1.19], abs=0.1), (loss_chain, loss_fast)
    assert s.conductivity[-1] / s.conductivity[0] == pytest.approx(0.861, abs=0.03)
    assert f.conductivity[-1] / f.conductivity[0] == pytest.approx(0.845, abs=0.01)  # the law alone: tight


def test_roughness_both_widen_but_the_chains_gain_grows_with_pressure_and_the_fast_laws_falls(tmp_path,
                                                                                               needs_liggghts):
    """The roughness mechanism at 30 um against smooth faces, rigid plates, 6.9 and 41.4 MPa (~1 min). Measured
    (2026-12-18, this two-pressure path; the four-pressure one in the docs agrees to 0.2 um): see ROUGH_2P."""
    sections = dict(closure_pressures=["6.9 MPa", "41.4 MPa"], coupling={"enabled": False})
    smooth_case = tiny("smooth", **sections)
    rough_case = tiny("rough", **sections, mechanisms={"roughness": {"amplitude": "30 um"}})
    smooth, rough = chain(smooth_case, tmp_path), chain(rough_case, tmp_path)
    fs, fr = fast.predict(smooth_case), fast.predict(rough_case)
    gain_chain, gain_fast = rough.aperture - smooth.aperture, fr.width - fs.width
    # the trend both agree on: rough faces give the wider and the more conductive fracture
    assert np.all(gain_chain > 0) and np.all(gain_fast > 0)
    assert np.all(rough.conductivity > smooth.conductivity) and np.all(fr.conductivity > fs.conductivity)
    # where they disagree (documented): the chain's width gain grows with pressure, the law's falls
    assert gain_chain[1] > 1.4 * gain_chain[0]
    assert gain_fast[1] < gain_fast[0]
    assert gain_fast / gain_chain == pytest.approx(ROUGH_2P["width_gain_fast_over_chain"], abs=0.15), gain_chain
    k_chain = rough.conductivity / smooth.conductivity
    k_fast = fr.conductivity / fs.conductivity
    assert k_chain == pytest.approx(ROUGH_2P["conductivity_ratio_chain"], abs=0.05)
    assert k_fast == pytest.approx(1.20, abs=0.01)  # the law alone: flat in pressure
    assert k_chain[1] > k_chain[0] + 0.1


def test_plasticity_the_chain_yields_at_its_mesh_scale_and_barely_narrows_where_the_law_punches_through(
        tmp_path, needs_liggghts):
    """Coupled FE plates (the paper's 1/3 mm cells), cohesion 3 MPa against 500 MPa (the same B-bar plates that
    do not yield), 13.8 and 41.4 MPa, no flow stage (~70 s). Measured (2026-12-18): the chain's plates yield
    (11.0 / 16.2 mm3 of both plates) and the aperture is 1.13 / 1.30 um narrower; the fast law's hardness
    (3 UCS = 31 MPa) sinks the grains 131 / 450 um further (the chain's Hertz contacts stay elastic: it resolves
    no contact-scale yield)."""
    sections = dict(closure_pressures=["13.8 MPa", "41.4 MPa"], coupling={"enabled": True}, flow={"enabled": False})
    weak_case = tiny("weak", **sections, mechanisms={"plasticity": {"cohesion": "3 MPa"}})
    strong_case = tiny("strong", **sections, mechanisms={"plasticity": {"cohesion": "500 MPa"}})
    weak, strong = chain(weak_case, tmp_path), chain(strong_case, tmp_path)
    assert np.all(weak.coupling_converged) and np.all(strong.coupling_converged)
    assert np.all(weak.plastic_volume > 5e-9) and np.all(strong.plastic_volume < 1e-10)
    extra_chain = strong.aperture - weak.aperture
    fw, fs = fast.predict(weak_case), fast.predict(strong_case)
    extra_fast = fs.width - fw.width
    # both: the yielding rock gives the narrower fracture, more so at the higher pressure
    assert np.all(extra_chain > 0) and np.all(extra_fast > 0)
    assert extra_chain[1] > extra_chain[0] and extra_fast[1] > extra_fast[0], (extra_chain, extra_fast)
    # the chain's effect: about a micrometre (measured 1.13, 1.30 um) ...
    assert extra_chain == pytest.approx([1.13e-6, 1.30e-6], abs=0.4e-6), extra_chain
    # ... the law's two orders of magnitude more (measured 116x and 347x)
    assert np.all(extra_fast / extra_chain > 50)
    assert extra_fast == pytest.approx([131.4e-6, 450.4e-6], rel=0.01)  # the law alone


#: measured (2026-12-18) on the roughness test's two-pressure path: chain width gain +16.8 / +30.8 um, fast
#: +27.6 / +24.0 um; k w rough over smooth chain x1.071 / x1.303, fast x1.197 / x1.199 (the four-pressure run
#: gives +16.8 / +31.0 um and x1.071 / x1.302 there). The chain is deterministic on one pack; the bands (0.15 on a
#: ratio near 1, i.e. ~1.5 um of the chain's 6.9 MPa gain, and 0.05 on the conductivity ratio, a few percent
#: of LB convergence) would catch a law or a face generator that moves the effect by a tenth.
ROUGH_2P = {
    "width_gain_fast_over_chain": [1.64, 0.78],
    "conductivity_ratio_chain": [1.071, 1.303],
}
