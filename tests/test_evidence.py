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


# --- studies, CSVs and ledgers that used to end in a traceback or be taken wrongly (issue 16) --------------

GOOD_CSV = "closure_pressure_MPa,width_mm,sigma_width_mm\n6.9,0.6,0.002\n13.8,0.55,0.002\n"


def _refused(path, capsys, command="diagnose", *extra) -> str:
    assert cli.main([command, str(path), *extra]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and len(err) <= 301, err
    assert err.startswith(f"pwf: {path}: ")
    return err.strip()


@pytest.mark.parametrize("extra, series, says", [
    ("", "    overrides: 5\n", "series[0].overrides: must be a mapping of case sections, got 5"),
    ("", "    conditions: 21 d\n", "series[0].conditions: must be a mapping such as {soak_time: 21 d}, got '21 d'"),
    ("", "    conditions: {soak_time: -2 d}\n", "series[0].conditions.soak_time: '-2 d' is out of range; allowed 0 d"),
    ("", "    conditions: {soak_time: 1e400 d}\n", "series[0].conditions.soak_time: '1e400 d' is out of range"),
    ("model: {mechanisms: 3}\n", "", "model.mechanisms: must be a mapping of mechanism names"),
    ("model: 5\n", "", "model: must be a mapping with 'mechanisms'"),
    ("free: [[conductivity_scale]]\n", "", "free[0]: ['conductivity_scale'] is not known"),
    ("free: [conductivity_scale, conductivity_scale]\n", "", "free[1]: 'conductivity_scale' is listed twice"),
    ("1: a\nfoo: b\n", "", "1: unknown study field"),
    ("", "    case: missing.yaml\n", "series[0].case: case file 'missing.yaml': cannot be read"),
    ("", "    data: [d.csv]\n", "series[0].data: ['d.csv'] must be the path of a CSV file"),
])
def test_study_sections_of_the_wrong_type_are_refused_by_name(tmp_path, capsys, extra, series, says):
    (tmp_path / "d.csv").write_text(GOOD_CSV)
    text = "name: s\nbase: {rock: sandstone_2h}\n" + extra + "series:\n  - name: a\n"
    text += series + ("" if "data:" in series else "    data: d.csv\n")
    (tmp_path / "s.yaml").write_text(text)
    assert says in _refused(tmp_path / "s.yaml", capsys)


@pytest.mark.parametrize("content, says", [
    ("- rock: steel\n", "base: 'base.yaml' is not a case mapping (it holds a list)"),
    ("rock: {preset: steel\n", "base: case file 'base.yaml': not valid YAML at line 2"),
    ("name: caf\xe9\n", "base: case file 'base.yaml': not UTF-8 text"),
])
def test_a_broken_base_or_series_case_file_is_refused_by_name(tmp_path, capsys, content, says):
    (tmp_path / "d.csv").write_text(GOOD_CSV)
    (tmp_path / "base.yaml").write_bytes(content.encode("latin-1"))
    (tmp_path / "s.yaml").write_text("base: base.yaml\nseries:\n  - name: a\n    data: d.csv\n")
    assert says in _refused(tmp_path / "s.yaml", capsys)
    (tmp_path / "s.yaml").write_text("series:\n  - name: a\n    case: base.yaml\n    data: d.csv\n")
    assert says.replace("base:", "series[0].case:", 1) in _refused(tmp_path / "s.yaml", capsys)


W = b"closure_pressure_MPa,width_mm,sigma_width_mm\n"


@pytest.mark.parametrize("csv_bytes, says", [
    ("closure_pressure_MPa,width_mm,sigma_width_mm\n6.9,0.6,0.002\n".encode("utf-16"), "UTF-16 text; save the file"),
    ("closure_pressure_MPa,width_mm,sigma_width_mm\n6.9,0.6,0.002 µ\n".encode("latin-1"), "not UTF-8 text (byte 0xb5"),
    (W + b"6.9,0.6," + b"1" * 140_000 + b"\n", "field larger than field limit"),
    (W + b"6.9,0.6,1e-300\n", "the uncertainty must be at least 1e-06"),
    (W + b"1e300,0.6,0.002\n", "'1e300' is out of range; allowed 0 to 200 MPa"),
    (W + b"1e6,0.6,0.002\n", "'1e6' is out of range; allowed 0 to 200 MPa"),
    (b"closure_pressure_psi,width_mm,sigma_width_mm\n40000,0.6,0.002\n", "allowed 0 to 29007.5 psi"),
    (W + b"6.9,0,0.002\n", "'0' is out of range; allowed above 0 to 100 mm"),
    (b"closure_pressure_MPa,width_mm,width_um,sigma_width_mm\n6.9,0.6,600,0.002\n", "two width columns"),
    (b"closure_pressure_MPa,width_mm,width_mm,sigma_width_mm\n6.9,0.6,0.6,0.002\n", "column 'width_mm' is given twice"),
    (b"closure_pressure_MPa,conductivity_mD_ft,sigma_conductivity_mD_ft\n6.9,1e12,1\n",
     "allowed above 0 to 1e+08 mD ft"),
])
def test_measurement_files_beyond_reason_are_refused(tmp_path, capsys, csv_bytes, says):
    path = _study(tmp_path, "")
    (tmp_path / "d.csv").write_bytes(csv_bytes)
    line = _refused(path, capsys, "compare", "--json")
    assert says in line, line


@pytest.mark.parametrize("make, says", [
    (lambda p: p.mkdir(), "ledger 'l.json': is a folder, not a file"),
    (lambda p: p.write_text("not json"), "ledger 'l.json': not JSON at line 1"),
    (lambda p: p.write_text('{"version": 1}'), "ledger 'l.json': must be a JSON list of entries, got a dict"),
    (lambda p: p.write_text("[" * 100_000 + "]" * 100_000), "ledger 'l.json': not JSON"),
    (lambda p: p.write_text('[{"version": "v", "mechanisms": {"warp": {}}, "parameters": {}, "reduced_chi2": 1, '
                            '"rmse": 1}]'), "entry 0: mechanism 'warp' is not known"),
    (lambda p: p.write_text('[{"version": "v", "mechanisms": {}, "parameters": {}, "reduced_chi2": NaN, "rmse": 1}]'),
     "entry 0: 'reduced_chi2' must be a finite number"),
    (lambda p: p.write_text('[{"version": "v", "mechanisms": {}, "reduced_chi2": 1, "rmse": 1}]'),
     "entry 0: 'mechanisms', 'scales' and 'parameters' must be mappings"),
])
def test_a_ledger_pwf_cannot_read_is_refused_in_one_line(tmp_path, capsys, make, says):
    path = _study(tmp_path, GOOD_CSV, "ledger: l.json\n")
    make(tmp_path / "l.json")
    for command in ("compare", "diagnose", "calibrate"):
        assert says in _refused(path, capsys, command, *(["--add", "creep"] if command == "calibrate" else []))


def test_compare_out_never_overwrites_an_input_and_needs_its_folder(tmp_path, capsys):
    path = _study(tmp_path, GOOD_CSV, "ledger: s.ledger.json\n")
    (tmp_path / "s.ledger.json").write_text("[]")
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    for out, says in (("s.yaml", "is an input of the study"), ("d.csv", "is an input of the study"),
                      ("s.ledger.json", "is an input of the study"), ("missing/r.html", "folder"),
                      (".", "is a folder; name the report file")):
        line = _refused(path, capsys, "compare", "--out", str(tmp_path / out))
        assert "--out: " in line and says in line, line
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before
    assert cli.main(["compare", str(path), "--out", str(tmp_path / "r.html"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["report"] == str(tmp_path / "r.html")


def test_json_output_is_strict_with_non_finite_numbers_as_null_and_a_note():
    text = cli.strict_json({"a": float("nan"), "b": [1.0, np.inf, np.float32(2.5)], "c": {"d": -np.inf},
                            "e": np.int64(3), "f": np.array([1.0, np.nan])})
    out = json.loads(text, parse_constant=lambda c: pytest.fail(f"{c} in strict JSON"))
    assert out["a"] is None and out["b"] == [1.0, None, 2.5] and out["c"] == {"d": None} and out["e"] == 3
    assert out["f"] == [1.0, None]
    assert out["note"] == "non-finite numbers written as null: a (nan), b[1] (inf), c.d (-inf), f[1] (nan)"
    assert "note" not in json.loads(cli.strict_json({"x": 1.0}))


def test_diagnose_and_compare_json_parse_strictly(tmp_path, capsys):
    path = _study(tmp_path, GOOD_CSV)
    for command in ("diagnose", "compare"):
        assert cli.main([command, str(path), "--json"]) == 0
        json.loads(capsys.readouterr().out, parse_constant=lambda c: pytest.fail(f"{c} in --json output"))
