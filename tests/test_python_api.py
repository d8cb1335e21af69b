"""The Python API (``import proppant_wf as pwf``): light to import, no name shadowed by a subpackage, the
evidence functions return what ``--json`` prints, and docs/python_api.md runs as written (on a tiny case)."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import proppant_wf as pwf

ROOT = Path(__file__).resolve().parents[1]
STUDY = ROOT / "cases" / "studies" / "hidden_softening"


def test_import_is_light():
    code = ("import sys, proppant_wf; print(sorted({m.split('.')[0] for m in sys.modules} & "
            "{'numpy', 'scipy', 'yaml', 'h5py', 'matplotlib', 'pyvista', 'vtk', 'dolfinx', 'lbmpy'}))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_every_public_name_resolves_and_no_subpackage_shadows_one():
    import proppant_wf.case  # noqa: F401 - every subpackage loaded, as after a run
    import proppant_wf.evidence.calibrate  # noqa: F401
    import proppant_wf.evidence.compare  # noqa: F401
    import proppant_wf.evidence.diagnose  # noqa: F401
    import proppant_wf.results  # noqa: F401
    import proppant_wf.workflow.pipeline  # noqa: F401

    for name in pwf.__all__:
        assert getattr(pwf, name) is not None, name
    for name in ("load_case", "run", "predict", "load_study", "compare", "diagnose", "calibrate", "diagnose_design"):
        assert getattr(pwf, name).__module__ == "proppant_wf.api", name
    from proppant_wf import errors
    from proppant_wf.case import Case
    from proppant_wf.mechanisms import Mechanism

    assert pwf.Case is Case and pwf.Mechanism is Mechanism and pwf.CaseError is errors.CaseError
    assert issubclass(pwf.CaseError, ValueError) and issubclass(pwf.SolverError, pwf.PwfError)


def test_load_case_from_a_dict_and_the_fast_model_in_quantities():
    case = pwf.load_case({"name": "d", "closure_pressures": ["6.9 MPa", "41.4 MPa"]})
    assert isinstance(case, pwf.Case) and case.closure_pressures == (6.9e6, 41.4e6)
    fast = pwf.predict(case, ["1000 psi", 41.4e6])
    assert isinstance(fast, pwf.Prediction) and fast.pressure[0] == pytest.approx(6.894757e6)
    assert fast.width[1] < fast.width[0] and np.all(fast.conductivity > 0)
    with pytest.raises(pwf.CaseError, match="rock.youngs_modulus"):
        pwf.load_case({"rock": {"youngs_modulus": "-3 GPa"}})


@pytest.fixture
def study(tmp_path):
    shutil.copytree(STUDY, tmp_path / "study")
    return tmp_path / "study" / "hidden_softening.yaml"


def _cli_json(*args: str) -> dict:
    proc = subprocess.run([sys.executable, "-m", "proppant_wf.cli", *args, "--json"], capture_output=True,
                          text=True, check=True)
    return json.loads(proc.stdout)


def test_compare_and_diagnose_return_what_json_prints(study):
    report = study.with_suffix(".report.html")
    assert json.loads(json.dumps(pwf.compare(study, report=report), default=float)) == _cli_json("compare",
                                                                                                 str(study))
    assert json.loads(json.dumps(pwf.diagnose(pwf.load_study(study)), default=float)) == _cli_json("diagnose",
                                                                                                   str(study))
    with pytest.raises(pwf.CaseError, match="only with fidelity='corrected' or 'full'"):
        pwf.diagnose(study, runs="elsewhere")


def test_calibrate_returns_the_ledger_that_pwf_calibrate_writes(study):
    ledger_file = pwf.load_study(study).ledger_path
    dry = pwf.calibrate(study, "softening", write=False)
    assert not ledger_file.exists()
    out = pwf.calibrate(study, "softening", report=study.with_suffix(".html"))
    assert json.loads(ledger_file.read_text()) == json.loads(json.dumps(out["ledger"], default=float))
    assert out["entry"] == out["ledger"][-1] and out["entry"]["version"] == dry["entry"]["version"]
    assert out["entry"]["reduced_chi2"] < 2.0 < out["ledger"][0]["reduced_chi2"]  # the hidden effect found
    assert study.with_suffix(".html").stat().st_size > 0


def _doc_blocks() -> list[str]:
    text = (ROOT / "docs" / "python_api.md").read_text()
    return re.findall(r"```python\n(.*?)```", text, flags=re.S)


@pytest.mark.solver
def test_the_documented_example_runs(tiny_run, study, tmp_path, monkeypatch, capsys):
    case_file, out, _ = tiny_run
    blocks = _doc_blocks()
    assert len(blocks) >= 5
    code = "\n".join(blocks)
    # the documented case and study, swapped for the tiny run (its stages are done) and a copy of the study
    code = code.replace('"cases/quick_monolayer.yaml"', repr(str(case_file)))
    code = code.replace('"runs/quick_monolayer', f'"{out}')
    code = code.replace('"cases/studies/hidden_softening/hidden_softening.yaml"', repr(str(study)))
    monkeypatch.chdir(tmp_path)
    exec(compile(code, "docs/python_api.md", "exec"), {})  # noqa: S102 - the docs' own example
    printed = capsys.readouterr().out
    assert "13.8 MPa: aperture" in printed and "softening" in printed and "rock.youngs_modulus" in printed
    assert (out / "summary_si.csv").read_text().startswith("closure_pressure_Pa,aperture_m,")


@pytest.mark.solver
def test_run_returns_the_record_with_its_si_summary(tiny_run):
    case_file, out, _ = tiny_run
    result = pwf.run(case_file, out, quiet=True)  # every stage done: nothing reruns
    assert isinstance(result, pwf.RunResult)
    summary = result.summary
    assert isinstance(summary, pwf.RunSummary) and len(summary) == 2
    rows = summary.records()
    assert [r["closure_pressure"] for r in rows] == [13.8e6, 27.6e6]
    assert all(isinstance(v, (int, float, bool)) for r in rows for v in r.values())
    header, *lines = summary.to_csv().splitlines()
    assert header.split(",")[:3] == ["closure_pressure_Pa", "aperture_m", "initial_aperture_m"]
    assert len(lines) == 2 and float(lines[1].split(",")[1]) == rows[1]["aperture"]
    table = (out / "results.csv").read_text().splitlines()
    assert float(table[2].split(",")[2]) == pytest.approx(rows[1]["aperture"] * 1e3, rel=1e-5)  # width_mm
