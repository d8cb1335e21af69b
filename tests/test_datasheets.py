"""Laboratory and data-sheet conductivity tables as studies; API mesh presets; series overrides of the size
specification; the report's panels and axes; flags for a parameter at its bound or not identified."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from proppant_wf import case, cli
from proppant_wf.case import CaseError, materials, units
from proppant_wf.evidence import calibrate, compare, diagnose, measurements, report

MDFT = units.UNITS["conductivity"]["mD*ft"]
EXAMPLE = Path(__file__).resolve().parents[1] / "cases" / "studies" / "datasheet_example"
SHEET = """# Mesh: 20/40
# Concentration: 2 lb/ft2
# Hold time per stress: 50 h
Closure Stress (psi),Conductivity (md-ft),Temperature (°F),Fluid
2000,9800,250,2% KCl
6000,7700,250,2% KCl
10000,4900,250,2% KCl
"""


def _study(tmp_path: Path, sheet: str, series_extra: str = "    uncertainty: {conductivity: 10 %}\n",
           overrides: str = "{concentration: {areal_density: 2 lb/ft2}}") -> Path:
    (tmp_path / "sheet.csv").write_text(sheet)
    (tmp_path / "s.yaml").write_text(
        "name: s\nbase: {proppant: {type: ceramic, sieve: 20/40}, concentration: {layers: 1}, rock: sandstone_2h}\n"
        f"series:\n  - name: a\n    overrides: {overrides}\n{series_extra}    data: sheet.csv\n")
    return tmp_path / "s.yaml"


def _refused(path: Path, capsys) -> str:
    assert cli.main(["diagnose", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    return err


def test_a_data_sheet_reads_in_its_own_units_and_keeps_what_the_model_does_not_use(tmp_path):
    study = measurements.load_study(_study(tmp_path, SHEET))
    d = study.series[0].data
    assert d.pressure == pytest.approx(np.array([2000, 6000, 10000]) * 6894.757293, rel=1e-9)
    assert d.conductivity == pytest.approx(np.array([9800, 7700, 4900]) * MDFT, rel=1e-9)
    assert d.sigma_conductivity == pytest.approx(0.1 * d.conductivity)
    assert not d.has_width and np.all(d.time_h == 50.0)  # API RP 19D: 50 h at each stress
    assert d.metadata["temperature"] == "250 °F" and d.metadata["fluid"] == "2% KCl"
    assert study.series[0].case.concentration.areal_density == pytest.approx(2 * units.UNITS["areal_density"]["lb/ft2"])
    page = report.write(study, compare.compare(study), [], tmp_path / "r.html").read_text()
    assert "What the data sheets state" in page and "250 °F" in page and "2% KCl" in page
    assert "does not" in page and "temperature" in page


@pytest.mark.parametrize("pressure", ["closure_pressure_psi", "Closure Stress (PSI)", '"Closure stress, psi"',
                                      "Closure [psi]"])
@pytest.mark.parametrize("conductivity", ["conductivity_mD_ft", "Conductivity (md-ft)", "conductivity (MD*FT)",
                                          "Conductivity (mD·ft)", "Fracture Conductivity [md.ft]"])
def test_the_column_spellings_of_data_sheets_are_read_alike(tmp_path, pressure, conductivity):
    path = _study(tmp_path, f"{pressure},{conductivity}\n4000,8000\n")
    d = measurements.load_study(path).series[0].data
    assert d.pressure[0] == pytest.approx(4000 * units.PSI) and d.conductivity[0] == pytest.approx(8000 * MDFT)
    assert d.time_h[0] == 0.0


def test_permeability_with_a_width_gives_conductivity_and_without_one_is_refused(tmp_path, capsys):
    sheet = "Closure Stress (psi),Width (in),Permeability (Darcy),± Permeability (%)\n2000,0.12,150,5\n"
    d = measurements.load_study(_study(tmp_path, sheet, "")).series[0].data
    assert d.conductivity[0] == pytest.approx(150 * units.DARCY * 0.12 * units.INCH)
    assert d.sigma_conductivity[0] == pytest.approx(0.05 * d.conductivity[0])
    assert not d.has_width  # the width had no uncertainty: it converts, it is not compared
    d = measurements.load_study(_study(tmp_path, sheet, "    uncertainty: {width: 0.006 in}\n")).series[0].data
    assert d.has_width and d.sigma_width[0] == pytest.approx(0.006 * units.INCH)
    assert d.sigma_conductivity[0] == pytest.approx(0.05 * 2**0.5 * d.conductivity[0])  # in quadrature
    path = _study(tmp_path, "Closure Stress (psi),Permeability (Darcy)\n2000,150\n")
    assert "permeability without a width column cannot be compared" in _refused(path, capsys)


@pytest.mark.parametrize("sheet, extra, overrides, says", [
    ("Closure Stress (psi),Conductivity (md-ft)\n2000,9800\n", "", "{}",
     "needs its uncertainty column 'sigma Conductivity (md-ft)' (or the series' uncertainty.conductivity"),
    ("Closure Stress (bar),Conductivity (md-ft)\n2000,9800\n", "", "{}", "has an unknown unit; use one of"),
    ("Closure Stress (psi),Conductivity (md/ft)\n2000,9800\n", "", "{}", "has an unknown unit 'md/ft'"),
    ("Closure Stress (psi),Conductivity (md-ft)\n2000,9800\n", "    uncertainty: {conductivity: 150 %}\n", "{}",
     "series[0].uncertainty.conductivity: '150 %' is out of range"),
    ("Closure Stress (psi),Conductivity (md-ft)\n2000,9800\n", "    uncertainty: {colour: 1 %}\n", "{}",
     "series[0].uncertainty.colour: unknown quantity"),
    (SHEET, "    uncertainty: {conductivity: 10 %}\n", "{}",
     "the sheet states concentration '2 lb/ft2' but the case has 1 layer(s)"),
    (SHEET, "    uncertainty: {conductivity: 10 %}\n",
     "{concentration: {areal_density: 2 lb/ft2}, proppant: {sieve: 30/50}}",
     "the sheet states mesh '20/40' but the case has sieve '30/50'"),
    ("Closure Stress (psi),Conductivity (md-ft),Temperature (°F)\n2000,9800,hot\n",
     "    uncertainty: {conductivity: 10 %}\n", "{}", "column 'Temperature (°F)' row 2: 'hot' is not a number"),
])
def test_sheets_the_model_cannot_honour_are_refused_in_one_line(tmp_path, capsys, sheet, extra, overrides, says):
    assert says in _refused(_study(tmp_path, sheet, extra, overrides), capsys)


def test_api_mesh_presets_follow_astm_e11_and_keep_the_old_presets():
    for sieve, (coarse, fine) in {"12/18": (1.68, 1.00), "16/20": (1.19, 0.841), "16/30": (1.19, 0.595),
                                  "20/40": (0.841, 0.420), "30/50": (0.595, 0.297), "40/70": (0.420, 0.210),
                                  "40/80": (0.420, 0.177), "100": (0.210, 0.105)}.items():
        dist = case.from_dict({"name": "x", "proppant": {"type": "sand", "sieve": sieve}}).size_distribution
        assert (dist.d_max, dist.d_min) == pytest.approx((coarse * 1e-3, fine * 1e-3)), sieve
        lo, hi, split = materials.SIEVES[sieve]
        assert materials.SIEVE_OPENING[lo] > materials.SIEVE_OPENING[split] > materials.SIEVE_OPENING[hi]
    bins = materials.sieve_distribution("20/40", "ceramic").bins
    assert [(b.d_min, b.d_max, b.mass_fraction) for b in bins] == [(0.595e-3, 0.841e-3, 0.8), (0.42e-3, 0.595e-3, 0.2)]
    assert materials.sieve_distribution("100", "sand").bins[0].d_min == 0.105e-3


@pytest.mark.parametrize("override, label", [
    ("{proppant: {diameter: 0.6 mm}}", "0.6 mm"),
    ("{proppant: {size_distribution: [{d_min: 0.3 mm, d_max: 0.5 mm, mass_fraction: 1}]}}", "custom"),
    ("{proppant: {sieve: 40/70}}", "40/70"),
])
def test_a_series_override_of_the_size_specification_replaces_the_base_one(tmp_path, override, label):
    (tmp_path / "d.csv").write_text("closure_pressure_MPa,width_mm,sigma_width_mm\n6.9,0.6,0.002\n")
    for base in ("{type: sand, sieve: 20/40}", "{type: sand, diameter: 0.7 mm}"):
        (tmp_path / "s.yaml").write_text(f"base: {{proppant: {base}}}\nseries:\n  - name: a\n"
                                         f"    overrides: {override}\n    data: d.csv\n")
        c = measurements.load_study(tmp_path / "s.yaml").series[0].case
        assert c.size_label == label and c.proppant.name == "sand", (base, override)
    # `proppant: sand` as a name: an override of the size keeps the type
    (tmp_path / "s.yaml").write_text("base: {proppant: sand}\nseries:\n  - name: a\n"
                                     "    overrides: {proppant: {sieve: 30/50}}\n    data: d.csv\n")
    c = measurements.load_study(tmp_path / "s.yaml").series[0].case
    assert (c.proppant.name, c.size_label) == ("sand", "30/50")


def test_one_case_file_naming_two_size_specifications_is_still_refused(tmp_path):
    with pytest.raises(CaseError, match="give only one of sieve, diameter, size_distribution"):
        case.from_dict({"name": "x", "proppant": {"sieve": "20/40", "diameter": "0.6 mm"}})
    (tmp_path / "d.csv").write_text("closure_pressure_MPa,width_mm,sigma_width_mm\n6.9,0.6,0.002\n")
    (tmp_path / "s.yaml").write_text("base: {proppant: {sieve: 20/40}}\nseries:\n  - name: a\n"
                                     "    overrides: {proppant: {sieve: 30/50, diameter: 0.6 mm}}\n    data: d.csv\n")
    with pytest.raises(measurements.StudyError, match="give only one of"):
        measurements.load_study(tmp_path / "s.yaml")


def _figures(monkeypatch) -> list:
    shown = []
    monkeypatch.setattr(report, "_png", lambda fig: shown.append(fig) or "data:image/png;base64,")
    return shown


def test_the_report_draws_only_measured_panels_with_psi_and_mpa_and_every_ledger_step(tmp_path, monkeypatch):
    folder = tmp_path / "study"
    shutil.copytree(EXAMPLE, folder)
    study = measurements.load_study(folder / "datasheet_example.yaml")
    calibrate.calibrate(study, "crushing")
    ledger = calibrate.read_ledger(study)
    figures = _figures(monkeypatch)
    report._plots(study, compare.compare(study), ledger)
    first = figures[0]
    panels = [a for a in first.axes if a.get_ylabel()]
    assert [a.get_ylabel() for a in panels] == ["conductivity (mD·ft)"]  # no width panel: none was measured
    ax = panels[0]
    labels = {a.get_xlabel() for a in first.axes} | {c.get_xlabel() for c in ax.child_axes}
    assert {"closure pressure (MPa)", "closure pressure (psi)"} <= labels
    lines = {line.get_label(): line.get_ydata() for line in ax.get_lines() if not line.get_label().startswith("_")}
    assert set(lines) == {"0: baseline: embedment", "1: embedment+crushing"}
    assert not np.allclose(lines["0: baseline: embedment"], lines["1: embedment+crushing"])
    residual_panels = [a for a in figures[len(study.series)].axes if a.get_ylabel()]
    assert [a.get_ylabel() for a in residual_panels] == ["standardized residual, log conductivity"]


def test_a_parameter_the_data_cannot_identify_is_said_so_and_one_at_its_bound_is_flagged(tmp_path):
    study = measurements.load_study(_study(tmp_path, SHEET))  # one series, no soak time, conductivity only
    res = calibrate.fit(study, {}, {}, ["softening"])
    flag = res.flags["softening.modulus_ratio"]
    assert flag.startswith("not identified: ") and "prior range" in flag
    value, lo, hi = res.intervals["softening.modulus_ratio"]
    assert (lo, hi) == pytest.approx((0.005, 1.0))  # its prior range, never 1e-40 to 1e41
    entry = calibrate._entry("x", res, 0.0)["parameters"]["softening.modulus_ratio"]
    assert entry["interval"] == flag
    ranking = {r["mechanism"]: r for r in diagnose.diagnose(study)["ranking"]}
    assert ranking["roughness"]["parameters"]["amplitude"].endswith("(at its upper bound)")
    assert "softening.modulus_ratio: not identified" in diagnose.format_text(diagnose.diagnose(study))
    assert calibrate.identification(0.5, 0.01, 0.0, 1.0) == ""
    assert calibrate.identification(0.995, 0.01, 0.0, 1.0) == "at its upper bound"
    assert calibrate.identification(0.5, 0.2, 0.0, 1.0).startswith("not identified: its 2-sigma interval")
