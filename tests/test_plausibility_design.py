"""Physical plausibility of fitted parameters (each mechanism's ``plausible`` range and reason, flagged by fit,
ranking, verdict, JSON and ledger) and ``pwf diagnose --design`` (which candidates a design can tell apart)."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import pytest

import proppant_wf as pwf
from proppant_wf import case, cli
from proppant_wf import mechanisms as mech_mod
from proppant_wf.evidence import calibrate, design, diagnose, synth

EXAMPLE = Path(__file__).resolve().parents[1] / "cases" / "studies" / "datasheet_example" / "datasheet_example.yaml"


def test_every_fitted_parameter_states_a_plausible_range_inside_its_bounds_with_a_reason():
    for name in mech_mod.catalogue():
        mech = mech_mod.get(name)
        for p in mech.fitted:
            lo, hi, reason = mech.plausible_range(p.name)
            assert p.bounds[0] <= lo < hi <= p.bounds[1], (name, p.name)
            assert reason and "; " not in reason  # "; " joins a bound flag and a plausibility flag
            assert mech.implausibility(p.name, p.default) == ""  # the defaults are physical


def test_the_face_amplitude_is_bounded_by_the_plates_and_by_half_the_finest_grain_radius():
    rough = mech_mod.get("roughness")
    coarse = case.from_dict({**synth.BASE_CASE, "name": "c"})  # 20/40: the prepared plates bound it
    fine = case.from_dict({**synth.BASE_CASE, "proppant": {"type": "sand", "sieve": "100"}, "name": "f"})
    assert rough.plausible_range("amplitude", [coarse])[1] == pytest.approx(100e-6)
    lo, hi, reason = rough.plausible_range("amplitude", [coarse, fine])
    assert 20e-6 < hi < 50e-6 and "monolayer" in reason  # half the ~0.07 mm Sauter radius of 70/140 sand
    assert rough.implausibility("amplitude", 60e-6, [coarse]) == ""
    flag = rough.implausibility("amplitude", 60e-6, [coarse, fine])
    assert flag.startswith("implausible: roughness.amplitude = 60 um is above ")
    assert mech_mod.get("crushing").implausibility("strength", 6e6).startswith(
        "implausible: crushing.strength = 6 MPa is below 10 MPa (")
    assert calibrate.split_flag("at its upper bound; " + flag) == ("at its upper bound", flag)
    assert calibrate.split_flag(flag) == ("", flag)
    assert calibrate.split_flag("at its lower bound") == ("at its lower bound", "")


def test_faces_a_case_names_rough_widen_the_plausible_amplitude_up_to_the_grain_limit():
    rough = mech_mod.get("roughness")
    rough_faces = {"type": "self_affine", "rms": "140 um", "hurst": 0.8, "short_cutoff": "1 mm"}
    named = case.from_dict({**synth.BASE_CASE, "name": "r", "surface": rough_faces})
    lo, hi, reason = rough.plausible_range("amplitude", [named])
    assert hi == pytest.approx(140e-6) and "surface:" in reason
    assert rough.implausibility("amplitude", 120e-6, [named]) == ""
    plain = case.from_dict({**synth.BASE_CASE, "name": "p"})
    assert rough.implausibility("amplitude", 120e-6, [plain]).startswith("implausible: ")
    fine = case.from_dict({**synth.BASE_CASE, "proppant": {"type": "sand", "sieve": "100"}, "name": "f"})
    assert rough.plausible_range("amplitude", [named, fine])[1] < 50e-6  # the grains still bound it


def test_a_hidden_effect_at_a_plausible_value_gets_no_implausible_flag(tmp_path):
    study = synth.make_study(tmp_path, "roughness", seed=0)  # amplitude 40 um between sawn plates
    result = diagnose.diagnose(study)
    assert result["verdict"] == "roughness"
    best = result["ranking"][0]
    assert best["implausible"] == [] and not any("implausible" in f for f in best["flags"].values())
    assert result["implausible"] == {} and "implausible" not in result["message"]


def test_a_best_fit_that_needs_an_implausible_value_is_flagged_and_named_with_caution(tmp_path):
    study = synth.make_study(tmp_path, "roughness", params={"amplitude": 300e-6}, seed=1)
    result = diagnose.diagnose(study)
    assert result["verdict"] == "roughness"  # the policy: the best by Delta BIC, named with caution
    flag = result["ranking"][0]["flags"]["roughness.amplitude"]
    assert flag.startswith("implausible: roughness.amplitude = 300") and "is above 100 um (sawn" in flag
    assert "the fit needs an implausible roughness.amplitude = 300" in result["message"]
    assert "so treat roughness with caution" in result["message"]
    out = json.loads(cli.strict_json(diagnose.to_json(result)))
    assert out["ranking"][0]["flags"]["roughness.amplitude"] == flag
    assert out["implausible"] == {"roughness": [flag]}
    assert "  " + flag in diagnose.format_text(result)
    entry = calibrate._entry("x", result["fits"]["roughness"], 0.0)["parameters"]["roughness.amplitude"]
    assert entry["flag"] == flag and "(implausible: above 100 um (sawn" in entry["display"]


def _row(name: str, dbic: float, implausible: list[str]) -> dict:
    return {"mechanism": name, "delta_bic": dbic, "lrt_p": 1e-9, "warranted": True, "implausible": implausible,
            "flags": {f"{name}.x": implausible[0]} if implausible else {}, "rmse_before": 3.0, "rmse_after": 1.0}


def test_the_verdict_names_an_implausible_best_with_caution_and_the_best_plausible_after_it():
    flag = "implausible: roughness.amplitude = 305 um is above 100 um (sawn plates)"
    before = SimpleNamespace(n=20, reduced_chi2=9.0)
    out = diagnose.verdict(None, [_row("roughness", -300.0, [flag]), _row("fines", -100.0, [])], {}, before)
    assert out["verdict"] == "roughness" and out["implausible"] == {"roughness": [flag]}
    assert "treat roughness with caution (the best plausible warranted candidate: fines, Delta BIC -100.0)" \
        in out["message"]
    plain = diagnose.verdict(None, [_row("fines", -100.0, [])], {}, before)
    assert plain["verdict"] == "fines" and "caution" not in plain["message"]


def test_design_on_the_ambiguous_design_cannot_separate_softening_from_creep_and_measures_at_time_zero(tmp_path):
    study = synth.make_study(tmp_path, None, seed=0, kind="ambiguous")
    report = design.design(study)
    pair = next(p for p in report["not_separable"] if set(p["candidates"]) == {"softening", "creep"})
    assert pair["experiment"]["time_h"] == 0.0  # right after loading: creep has not started, softening has
    assert pair["experiment"]["quantity"] == "conductivity"  # the only quantity this design measures
    assert pair["experiment"]["separation_sigma"] > 2.0
    assert "softening" not in report["separable"] and "creep" not in report["separable"]
    assert "softening and creep cannot be told apart" in design.format_text(report)


def test_design_on_the_default_six_series_design_separates_every_candidate(tmp_path):
    study = synth.make_study(tmp_path, None, seed=0)
    report = design.design(study)
    assert report["not_seen"] == [] and report["not_separable"] == []
    assert report["separable"] == mech_mod.catalogue()
    assert all(min(c["mimics"].values()) > diagnose.AMBIGUITY for c in report["candidates"])
    assert report["message"].startswith("every candidate is seen and separable")


def test_design_cli_prints_one_json_object_and_refuses_other_fidelities_in_one_line(capsys):
    assert cli.main(["diagnose", str(EXAMPLE), "--design", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)["design"]
    assert "softening" in out["not_seen"]  # a data sheet of one soak time cannot see softening
    assert out == pwf.api.diagnose_design(EXAMPLE)["design"]
    for fidelity in ("corrected", "full"):
        assert cli.main(["diagnose", str(EXAMPLE), "--design", "--fidelity", fidelity]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "--design" in err and "--fidelity fast" in err


def test_a_free_scale_beyond_its_plausible_range_is_flagged_as_a_mechanism_parameter_is():
    """A conductivity scale of 4 (the lab's conductivity four times the model's) is a finding to doubt, not a
    calibration: flagged, with the reason, after any bound flag; inside the range, nothing."""
    study = SimpleNamespace(series=[SimpleNamespace(case=case.from_dict({**synth.BASE_CASE, "name": "c"}))])
    result = calibrate.FitResult({}, {"conductivity_scale": 4.0, "rock_modulus_scale": 1.2}, 10.0, 12, 2)
    result.intervals = {"conductivity_scale": (4.0, 3.5, 4.6), "rock_modulus_scale": (1.2, 0.9, 1.6)}
    result.flags = {"conductivity_scale": "at its upper bound"}
    calibrate._plausibility(result, study)
    ident, flag = calibrate.split_flag(result.flags["conductivity_scale"])
    assert ident == "at its upper bound"
    assert flag.startswith("implausible: conductivity_scale = 4 is above 2 (") and "laboratories" in flag
    assert "rock_modulus_scale" not in result.flags
    entry = calibrate._entry("x", result, 0.0)
    assert entry["parameters"]["conductivity_scale"]["display"] == \
        "4 (at its upper bound) (implausible: above 2 (" + flag.split(" (", 1)[1] + ")"
