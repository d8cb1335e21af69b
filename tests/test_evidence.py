"""The evidence loop on data with a hidden effect: synth -> diagnose -> calibrate -> compare."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from proppant_wf import cli
from proppant_wf.evidence import calibrate, compare, diagnose, measurements, report, synth

CATALOGUE = ["crushing", "softening", "roughness", "fines", "plasticity", "creep"]
SEEDS = range(4)  # 10 seeds each: see docs/evidence.md for the measured rates


@pytest.mark.parametrize("hidden", CATALOGUE)
def test_diagnose_finds_the_hidden_mechanism_and_calibrate_fits_it(hidden, tmp_path):
    hits, covered = 0, 0
    for seed in SEEDS:
        study = synth.make_study(tmp_path / str(seed), hidden, seed=seed)
        result = diagnose.diagnose(study)
        hits += result["ranking"][0]["mechanism"] == hidden and result["verdict"] == hidden
        fitted, ledger = calibrate.calibrate(study, hidden)
        assert 0.5 <= fitted.reduced_chi2 <= 2.0, (seed, fitted.reduced_chi2)
        assert ledger[-1]["reduced_chi2"] < ledger[0]["reduced_chi2"]
        (key,) = [k for k in fitted.intervals if k.startswith(hidden + ".")]
        _, lo, hi = fitted.intervals[key]
        covered += lo <= synth.TRUE_PARAMETERS[hidden][key.split(".")[1]] <= hi
    assert hits == len(SEEDS)
    assert covered >= len(SEEDS) - 1


def test_no_hidden_effect_gives_a_null_verdict(tmp_path):
    nulls = 0
    for seed in range(6):
        result = diagnose.diagnose(synth.make_study(tmp_path / str(seed), None, seed=seed))
        nulls += result["verdict"] is None and result["ambiguous"] is None
        assert "no missing effect is warranted" in result["message"] or result["verdict"] is None
    assert nulls >= 5


def test_an_unseparable_design_reports_the_ambiguity_and_the_deciding_measurement(tmp_path):
    # one soak time, conductivity only, every point after 50 h at two pressures: creep can mimic softening
    ambiguous = 0
    for seed in range(5):
        study = synth.make_study(tmp_path / str(seed), "softening", seed=seed, kind="ambiguous")
        result = diagnose.diagnose(study)
        assert result["verdict"] in (None, "softening")  # never the wrong one
        if result["verdict"] is None:
            ambiguous += 1
            assert set(result["ambiguous"]["candidates"]) == {"softening", "creep"}
            experiment = result["ambiguous"]["experiment"]
            assert experiment["time_h"] == 0.0  # measuring right after loading separates them
            assert experiment["separation_sigma"] > 2.0
    assert ambiguous >= 3


def test_compare_locates_the_failure_and_writes_a_self_contained_report(tmp_path):
    study = synth.make_study(tmp_path, "fines", seed=1)
    result = compare.compare(study)
    words = " ".join(result["where_it_fails"])
    assert "the failure lies in the flow" in words
    assert "the failure lies in the mechanics" not in words
    calibrate.calibrate(study, "fines")
    path = report.write(study, compare.compare(study), calibrate.read_ledger(study), tmp_path / "r.html")
    text = path.read_text()
    assert text.count("data:image/png;base64,") >= 8 and "Error ledger" in text and "src='http" not in text


def test_cli_cycle_on_a_six_series_study_under_a_minute(tmp_path, capsys):
    assert cli.main(["synth", str(tmp_path), "--hidden", "creep", "--seed", "2", "--name", "s"]) == 0
    study = tmp_path / "s.yaml"
    t0 = time.perf_counter()
    assert cli.main(["compare", str(study), "--out", str(tmp_path / "c.html")]) == 0
    capsys.readouterr()
    assert cli.main(["diagnose", str(study), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["verdict"] == "creep"
    assert {"mechanism", "parameters", "rmse_before", "rmse_after", "delta_bic"} <= set(out["ranking"][0])
    assert cli.main(["calibrate", str(study), "--add", "creep"]) == 0
    assert time.perf_counter() - t0 < 60
    ledger = json.loads((tmp_path / "s.ledger.json").read_text())
    assert [e["version"] for e in ledger] == ["baseline: embedment", "embedment+creep"]
    assert 0.5 <= ledger[-1]["reduced_chi2"] <= 2.0
    # after the calibration nothing more is missing
    capsys.readouterr()
    assert cli.main(["diagnose", str(study), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["verdict"] is None


def _study(tmp_path, csv_text, extra=""):
    (tmp_path / "d.csv").write_text(csv_text)
    (tmp_path / "s.yaml").write_text("name: s\nbase: {rock: sandstone_2h}\n" + extra +
                                     "series:\n  - name: a\n    data: d.csv\n")
    return tmp_path / "s.yaml"


@pytest.mark.parametrize("csv_text, words", [
    ("pressure_MPa,width_mm,sigma_width_mm\n6.9,0.6,0.002\n", "no closure pressure column; use one"),
    ("closure_pressure_bar,width_mm,sigma_width_mm\n6.9,0.6,0.002\n", "unknown unit"),
    ("closure_pressure_MPa,width_mm\n6.9,0.6\n", "needs its uncertainty column 'sigma_width_mm'"),
    ("closure_pressure_MPa,width_mm,sigma_width_mm\n6.9,abc,0.002\n", "column 'width_mm' row 2: 'abc' is not a number"),
    ("closure_pressure_MPa,width_mm,sigma_width_mm\n6.9,0.6,0\n", "column 'sigma_width_mm' row 2"),
    ("closure_pressure_MPa,time_h\n6.9,1\n", "no width_… or conductivity_… column"),
])
def test_malformed_measurement_files_get_one_line_field_named_errors(tmp_path, csv_text, words, capsys):
    path = _study(tmp_path, csv_text)
    with pytest.raises(measurements.StudyError) as err:
        measurements.load_study(path)
    assert words in str(err.value) and "\n" not in str(err.value)
    assert cli.main(["diagnose", str(path)]) == 2
    err_line = capsys.readouterr().err
    assert words in err_line and err_line.count("\n") == 1


@pytest.mark.parametrize("extra, words", [
    ("free: [magic]\n", "free[0]: 'magic' is not known"),
    ("model: {mechanisms: {crushing: {strength: 1 MPa}}}\n", "model.mechanisms.crushing.strength"),
    ("colour: red\n", "colour: unknown study field"),
])
def test_malformed_study_files_name_the_field(tmp_path, extra, words):
    path = _study(tmp_path, "closure_pressure_MPa,width_mm,sigma_width_mm\n6.9,0.6,0.002\n", extra)
    with pytest.raises(measurements.StudyError, match=None) as err:
        measurements.load_study(path)
    assert words in str(err.value)


def test_units_in_column_headers_are_honoured(tmp_path):
    path = _study(tmp_path, "closure_pressure_psi,conductivity_um2_cm,sigma_conductivity_um2_cm\n1000,50,2\n")
    d = measurements.load_study(path).series[0].data
    assert d.pressure[0] == pytest.approx(6.894757e6, rel=1e-6)
    assert d.conductivity[0] == pytest.approx(50e-14)
    assert not d.has_width and np.all(d.time_h == 0)


def test_the_shipped_hidden_effect_study(tmp_path):
    import shutil
    from pathlib import Path

    src = Path(__file__).resolve().parents[1] / "cases" / "studies" / "hidden_softening"
    dst = tmp_path / "hidden_softening"
    shutil.copytree(src, dst)
    for ledger in dst.glob("*.ledger.json"):
        ledger.unlink()
    study = measurements.load_study(dst / "hidden_softening.yaml")
    assert len(study.series) == 6
    assert diagnose.diagnose(study)["verdict"] == "softening"
    fitted, _ = calibrate.calibrate(study, "softening")
    assert 0.5 <= fitted.reduced_chi2 <= 2.0
