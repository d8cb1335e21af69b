"""``--fidelity full``: the evidence loop through the solver chain.

Unit tests of the case transformation (which mechanisms reach the chain and how), the refusal of studies too
big for the chain, and diagnose's confirmation logic (on a stand-in chain); one real end-to-end run of
``pwf compare --fidelity full`` through LIGGGHTS and the lattice-Boltzmann flow, and its cached rerun.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml

from proppant_wf import case as case_mod
from proppant_wf import cli
from proppant_wf import mechanisms as mech_mod
from proppant_wf.evidence import calibrate, diagnose, full, measurements, synth
from proppant_wf.models import fast
from proppant_wf.results.summary import RunSummary

MPA = 1e6


class FastOnlyPlasticity(mech_mod.Mechanism):
    """The fast model's plasticity without chain hooks: a mechanism the chain does not represent (every built-in
    is in the chain now), to check that such a one is said so and not run as if it were."""

    name = "plasticity_fast_only_test"
    parameters = mech_mod.get("plasticity").parameters
    hardness = mech_mod.get("plasticity").__class__.hardness
    fast_embedment = mech_mod.get("plasticity").__class__.fast_embedment


@pytest.fixture
def fast_only():
    """FastOnlyPlasticity registered for one test."""
    mech = mech_mod.register(FastOnlyPlasticity)
    yield mech.name
    mech_mod.registry().pop(mech.name, None)


def _series(tmp_path, overrides=None, conditions=None, pressures=(13.8, 41.4, 13.8), model="",
            mechanism="plasticity"):
    rows = "\n".join(f"{p},700,5" for p in pressures)
    (tmp_path / "d.csv").write_text(f"closure_pressure_MPa,width_um,sigma_width_um\n{rows}\n")
    study = {"name": "s", "base": {"proppant": {"type": "ceramic", "sieve": "20/40"}, "rock": "sandstone_2h",
                                   "plates": {"length_x": "2.4 mm", "length_y": "2.4 mm", "thickness": "5 mm"},
                                   "mechanisms": {mechanism: {}}},
             "series": [{"name": "one", "overrides": overrides or {}, "conditions": conditions or {},
                         "data": "d.csv"}]}
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(study) + model)
    return measurements.load_study(path)


def test_another_pack_draw_draws_the_grain_strengths_anew():
    """Stop 21 noticed one strength seed for all pack draws: the pack-draw spread then held no strength spread."""
    crushing, softening = mech_mod.get("crushing"), mech_mod.get("softening")
    model = [(crushing, {"strength": 5e7, "seed": 7.0}), (softening, {"modulus_ratio": 0.5})]
    assert full.redrawn(model, 0) == model  # the case's own draw
    draws = [full.redrawn(model, k) for k in (1, 2)]
    assert [d[0][1]["seed"] for d in draws] == [8.0, 9.0]
    assert all(d[0][1]["strength"] == 5e7 and d[1] == model[1] for d in draws)
    assert model[0][1]["seed"] == 7.0  # not changed in place


def test_which_mechanisms_the_solver_chain_represents():
    reg = mech_mod.registry()
    assert {n for n, m in reg.items() if mech_mod.in_solver_chain(m)} >= {"embedment", "softening", "crushing",
                                                                          "fines", "creep", "roughness",
                                                                          "plasticity"}


def test_softening_is_applied_to_the_case_as_a_lower_rock_modulus(tmp_path):
    study = _series(tmp_path)
    case = study.series[0].case
    soft = mech_mod.get("softening")
    params = dict(soft.defaults(), modulus_ratio=0.05, soak_time=21 * 86400.0)
    new = soft.apply_to_case(case, params)
    factor = 0.05 + 0.95 * math.exp(-21 / 3)
    assert new.rock.youngs_modulus == pytest.approx(case.rock.youngs_modulus * factor, rel=1e-12)
    assert case.rock.youngs_modulus == 20e9  # the given case is not changed
    assert dataclasses.replace(new, rock=case.rock) == case  # nothing but the rock's modulus
    assert soft.apply_to_case(case, dict(params, soak_time=0.0)).rock == case.rock
    assert mech_mod.get("embedment").apply_to_case(case, {}) is case  # intrinsic: the chain's contacts


def test_the_chain_case_carries_the_model_and_the_measured_pressures(tmp_path, fast_only):
    model = "model: {mechanisms: {softening: {modulus_ratio: 0.1}}}\n"
    study = _series(tmp_path, conditions={"soak_time": "21 d"}, model=model, mechanism=fast_only)
    s = study.series[0]
    mechs, _, _ = calibrate.model_state(study)
    case, info = full.chain_case(s, mechs, {"rock_modulus_scale": 0.5, "conductivity_scale": 2.0})
    expected = 20e9 * 0.5 * (0.1 + 0.9 * math.exp(-21 / 3))
    assert case.rock.youngs_modulus == pytest.approx(expected, rel=1e-12)
    assert case.closure_pressures == (13.8 * MPA, 41.4 * MPA)  # distinct measured pressures, increasing
    assert case.mechanisms == {} and "mechanisms" not in case.source  # applied effects are in the inputs
    # provenance: the run's case YAML reproduces the transformed rock
    again = case_mod.from_dict(case.source)
    assert again.rock.youngs_modulus == pytest.approx(expected, rel=1e-12)
    assert again.closure_pressures == case.closure_pressures
    assert info["applied"] == ["rock_modulus_scale = 0.5", "embedment", "softening"]
    # the case's own fast-only plasticity cannot be run by the chain: said so, not run as if it were
    assert info["not_in_chain"] == [full.not_in_chain_line(fast_only)]
    assert info["not_in_chain"][0].startswith(f"{fast_only}: not in the solver chain yet — fast model only")
    assert any(n.startswith("conductivity_scale = 2 not applied") for n in info["notes"])
    # the fast model on the chain's case (embedment only) agrees with the fast model of the full model
    # without plasticity: the transformation is the fast path's softening and rock scale
    s_plain = dataclasses.replace(s, case=dataclasses.replace(s.case, mechanisms={}))
    a = calibrate.predict_series(s_plain, mechs, {"rock_modulus_scale": 0.5})
    b = fast.predict(case, s.data.pressure)
    assert np.allclose(a.width, b.width, rtol=1e-12)


def test_a_plugin_opts_in_through_apply_to_case(tmp_path):
    class Stiffer(mech_mod.Mechanism):
        name = "stiffer_grains_test"
        parameters = (mech_mod.Parameter("factor", "", (1.0, 10.0), 2.0),)

        def apply_to_case(self, case, params):
            return mech_mod.case_with_material(
                case, {"proppant_youngs_modulus": case.proppant.youngs_modulus * params["factor"]})

    class Invisible(mech_mod.Mechanism):
        name = "invisible_test"

    reg = mech_mod.registry()
    try:
        mech_mod.register(Stiffer)
        mech_mod.register(Invisible)
        study = _series(tmp_path)
        s = study.series[0]
        case, info = full.chain_case(s, {"stiffer_grains_test": {"factor": 3.0}, "invisible_test": {}})
        assert case.proppant.youngs_modulus == pytest.approx(3.0 * s.case.proppant.youngs_modulus)
        assert "stiffer_grains_test" in info["applied"]
        assert "invisible_test: not in the solver chain yet — fast model only" in info["not_in_chain"]
        again = case_mod.from_dict(case.source)
        assert again.proppant.youngs_modulus == pytest.approx(case.proppant.youngs_modulus)
    finally:
        reg.pop("stiffer_grains_test", None)
        reg.pop("invisible_test", None)


def test_measured_pressures_the_chain_cannot_run_are_named(tmp_path):
    study = _series(tmp_path, pressures=(0.05, 13.8))
    with pytest.raises(measurements.StudyError) as err:
        full.chain_case(study.series[0], {})
    text = str(err.value)
    assert "\n" not in text and "series[0] (one)" in text and "closure_pressures[0]" in text


@pytest.fixture(scope="module")
def six_series(tmp_path_factory):
    return synth.make_study(tmp_path_factory.mktemp("six"), "softening", seed=3)


def test_a_study_too_big_for_the_chain_is_refused_before_anything_runs(six_series, capsys):
    need = full.count_runs(six_series)
    assert need == 7 * 5 + 2  # five series of seven pressures, the hold series at two
    code = cli.main(["compare", str(six_series.path), "--fidelity", "full"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1
    assert f"needs {need} solver runs" in err and "the limit is 12" in err and "--max-solver-runs" in err
    assert not (six_series.path.parent / "runs").exists()
    # diagnose counts its model variants (without and with the candidate)
    code = cli.main(["diagnose", str(six_series.path), "--fidelity", "full", "--max-solver-runs", str(need)])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and f"needs {2 * need} solver runs (2 model variants" in err
    assert not (six_series.path.parent / "runs").exists()
    for argv, words in ((["--fidelity", "full", "--max-solver-runs", "0"], "allowed integers 1 to"),
                        (["--runs", "x"], "--runs: only with --fidelity corrected or full")):
        assert cli.main(["compare", str(six_series.path), *argv]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and words in err


class FastChain(full.ChainPredictor):
    """A stand-in for the solver chain: the fast model with embedment only, on the chain's case.

    Whatever the full path gets right or wrong about the case (the mechanisms' transformation, the series'
    conditions, the free scales, the measured pressures) shows in its predictions as it would in the chain's.
    """

    def run_case(self, case, out, mechanisms=None):
        self.cases.append(case)
        pred = fast.predict(case, case.closure_pressures)
        n = pred.pressure.size
        summary = RunSummary.filled(case.name, pred.pressure, coupled=False, has_flow=True, aperture=pred.width,
                                    initial_aperture=np.full(n, pred.initial_width), conductivity=pred.conductivity,
                                    embedment_depth=pred.embedment_depth, porosity=pred.porosity,
                                    quasi_static=np.ones(n, dtype=bool), coupling_converged=np.ones(n, dtype=bool))
        return summary, False


def test_the_real_plasticity_reaches_the_coupled_chain_and_is_refused_between_rigid_plates(tmp_path):
    """plasticity is in the chain on coupled FE plates (its Drucker-Prager rock on the case); a rigid-plate series
    says why it is not run there instead of failing the request."""
    coupled = _series(tmp_path)
    case, info = full.chain_case(coupled.series[0], {})
    assert "plasticity" in info["applied"] and case.coupling.plasticity is not None and not info["not_in_chain"]
    (tmp_path / "rigid").mkdir()
    rigid = _series(tmp_path / "rigid", overrides={"coupling": {"enabled": False}})
    case, info = full.chain_case(rigid.series[0], {})
    assert "plasticity" not in info["applied"] and case.coupling.plasticity is None
    (line,) = info["not_in_chain"]
    assert line.startswith("plasticity: not run through the chain for this series") and "rigid plates" in line


def test_diagnose_full_confirms_softening_and_says_a_fast_only_mechanism_is_so(six_series, tmp_path, monkeypatch,
                                                                             fast_only):
    cases = []
    monkeypatch.setattr(full, "ChainPredictor", type("P", (FastChain,), {"cases": cases}))
    fast_result = diagnose.diagnose(six_series)
    assert fast_result["verdict"] == "softening"
    out = full.diagnose_full(six_series, fast_result, max_runs=1000)
    (cand,) = out["candidates"]
    assert cand["in_solver_chain"] and cand["confirmed"] is True and out["confirmed"] is True
    # the stand-in reproduces the fast fit exactly, before and after: the full path builds the same model
    assert cand["chi2_before"] == pytest.approx(fast_result["before"].chi2, rel=1e-9)
    assert cand["chi2_after"] == pytest.approx(fast_result["fits"]["softening"].chi2, rel=1e-9)
    assert len(cases) == 2 * len(six_series.series)
    soaked = [c.rock.youngs_modulus for c in cases[len(six_series.series):] if c.name.endswith("21d")]
    assert soaked and max(soaked) < 0.2 * 20e9  # the 21-day series ran on the softened rock

    plastic = synth.make_study(tmp_path / "plastic", fast_only, params={"cohesion": 20e6}, seed=1)
    fast_result = diagnose.diagnose(plastic, candidates=[fast_only, "softening"])
    assert fast_result["verdict"] == fast_only
    cases.clear()
    out = full.diagnose_full(plastic, fast_result, max_runs=1000)
    (cand,) = out["candidates"]
    assert cand["in_solver_chain"] is False and cand["confirmed"] is None and out["confirmed"] is None
    assert out["message"].startswith(f"{fast_only}: not in the solver chain yet — fast model only")
    assert len(cases) == len(plastic.series)  # only the model without it ran: plasticity was not run as if
    assert all(c.mechanisms == {} for c in cases)


# --- the real chain ---------------------------------------------------------------------------------------

TINY = {"proppant": {"type": "ceramic", "sieve": "20/40"}, "concentration": {"layers": 1}, "rock": "sandstone_2h",
        "plates": {"length_x": "2.4 mm", "length_y": "2.4 mm", "thickness": "5 mm"},
        "closure_pressures": ["13.8 MPa", "41.4 MPa"], "coupling": {"enabled": False}, "flow": {"voxel": "0.06 mm"}}


def _pwf(*args):
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "proppant_wf.cli", *args], capture_output=True, text=True)
    return proc, time.perf_counter() - t0


@pytest.mark.slow
@pytest.mark.solver
def test_compare_full_fidelity_through_the_solver_chain_and_its_cache(tmp_path, needs_liggghts):
    # a 2.4 x 2.4 mm ceramic monolayer (14 grains), rigid plates, 0.06 mm flow voxels; softening in the model,
    # the second series soaked 21 days
    study = {"name": "tiny_full", "base": TINY, "model": {"mechanisms": {"softening": {"modulus_ratio": 0.05}}},
             "series": [{"name": "soak_2h", "conditions": {"soak_time": "2 h"}, "data": "a.csv"},
                        {"name": "soak_21d", "conditions": {"soak_time": "21 d"}, "data": "b.csv"}]}
    header = "closure_pressure_MPa,width_um,sigma_width_um,conductivity_mD_ft,sigma_conductivity_mD_ft\n"
    (tmp_path / "a.csv").write_text(header + "13.8,708,5,2000,200\n41.4,671,5,1150,115\n")
    (tmp_path / "b.csv").write_text(header + "13.8,600,5,700,70\n41.4,520,5,300,30\n")
    path = tmp_path / "tiny_full.yaml"
    path.write_text(yaml.safe_dump(study))

    first, t_first = _pwf("compare", str(path), "--fidelity", "full", "--json")
    assert first.returncode == 0, first.stderr
    res = json.loads(first.stdout)
    assert res["fidelity"] == "full" and res["solver_chain"]["solver_runs"] == 4
    assert not res["solver_chain"]["cached"]
    html = (tmp_path / "tiny_full.report.html").read_text()
    assert "Fidelity: <b>full</b>" in html and str(tmp_path / "runs" / "soak_21d") in html
    assert (tmp_path / "runs" / "soak_2h" / "results.csv").exists()

    widths = {s["series"]: np.array(s["width_mm"]) for s in res["series"]}
    conds = {s["series"]: np.array(s["conductivity_mD_ft"]) for s in res["series"]}
    for name in widths:
        w, k = widths[name], conds[name]
        assert np.all(w > 0.3) and np.all(w < 0.85), (name, w)  # a 20/40 grain (0.42-0.84 mm), compressed
        assert w[1] < w[0] and k[1] < k[0] and np.all(k > 0), (name, w, k)  # closes with pressure
    # the softened rock (about 1 GPa against 19.5) reached the chain: the grains sink deeper
    e = {s["series"]: s["rock_youngs_modulus_GPa"] for s in res["solver_chain"]["series"]}
    assert e["soak_21d"] < 0.1 * e["soak_2h"]
    assert np.all(widths["soak_21d"] < widths["soak_2h"] - 0.02)
    # the same residual analysis as the fast path, on the chain's predictions
    assert res["n"] == 8 and res["chi2"] > 0

    second, t_second = _pwf("compare", str(path), "--fidelity", "full", "--json")
    assert second.returncode == 0, second.stderr
    again = json.loads(second.stdout)
    assert again["solver_chain"]["cached"]
    stages = [m for m in re.findall(r"\] (\w[^:\n]*): (cached|\d+\.\d s)", second.stderr) if m[0] != "results"]
    assert len(stages) >= 2 * 6 and all(how == "cached" for _, how in stages), stages  # pack, 3 dem, 2 flow each
    assert [s["width_mm"] for s in again["series"]] == [s["width_mm"] for s in res["series"]]
    print(f"compare --fidelity full: {t_first:.1f} s, cached rerun {t_second:.1f} s")  # (no assertion on time)


def test_the_fast_report_and_json_say_fast(six_series, capsys):
    assert cli.main(["compare", str(six_series.path), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["fidelity"] == "fast" and "solver_chain" not in res
    assert "Fidelity: <b>fast</b>" in six_series.path.with_suffix(".report.html").read_text()
