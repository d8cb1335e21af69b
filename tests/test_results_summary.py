"""The SI summary of a run (:mod:`proppant_wf.results.summary`) and the unit conversions at the results' edge.

A fake run - stage records with the files and info the DEM, coupling and flow stages write, no solver - goes
through ``summarize`` (SI) and the results table (MPa, psi, mm, in, um, um2, um2*cm, mD*ft); the values are
checked against hand-computed ones, and the CSV text against the bytes the pre-split ``results.rows`` wrote
for the same run.
"""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest

import proppant_wf
from proppant_wf import case as case_mod
from proppant_wf import results
from proppant_wf.evidence import full, measurements
from proppant_wf.models import fast, prediction
from proppant_wf.results import files
from proppant_wf.workflow import pipeline, record
from proppant_wf.workflow.workspace import StageRecord, Workspace

PSI = 6894.757293168361  # Pa
MDFT = 9.869233e-16 * 0.3048  # m^3: 1 mD = 9.869233e-16 m^2, 1 ft = 0.3048 m
UM2CM = 1e-12 * 1e-2  # m^3: 1 um^2 = 1e-12 m^2, 1 cm = 1e-2 m


def _record(root: Path, name: str, info: dict, dem: dict | None = None, rock: dict | None = None) -> StageRecord:
    """A done stage: its folder with ``dem.npz`` / ``coupling.npz`` as the chain writes them, and its info."""
    directory = root / "stages" / name
    directory.mkdir(parents=True)
    if dem is not None:
        np.savez(directory / "dem.npz", **dem)
    if rock is not None:
        np.savez(directory / "coupling.npz", **rock)
    return StageRecord(name, directory, {"dem.npz": name}, info)


def _dem(pressure: float, held: bool = True, contacts: int = 3) -> dict:
    return {"closure_pressure": np.float64(pressure), "held": np.bool_(held),
            "plate_force": np.float64(pressure * 4e-6), "wall_contact_mesh": np.array([0] * contacts + [1] * 2),
            "steps": np.int64(12000 + int(pressure / 1e5)), "grain_id": np.arange(1, 6), "radius": np.full(5, 3e-4)}


def _rock(scale: float) -> dict:
    out = {}
    for i, plate in enumerate(("top", "bottom")):
        out |= {f"{plate}_rp": np.float64(3.1e-6 * scale + i * 1e-7), f"{plate}_rv": np.float64(2.7e-6 * scale),
                f"{plate}_ra": np.float64(0.91e-6 * scale),
                f"{plate}_von_mises": np.array([[1.0e6, 5.5e7 * scale], [3.0e7, 2.0e6]]) + i * 1e6}
    return out


def fake_run(root: Path, coupled: bool = True, flow: bool = True, reference: bool = True):
    """A two-pressure run (6000 psi, 10000 psi) of a coupled or rigid-plate case, with or without a rigid
    reference and a flow stage (two backends)."""
    case = case_mod.from_dict({"name": "fake", "closure_pressures": ["6000 psi", "10000 psi"],
                               "coupling": {"enabled": coupled}, "flow": {"enabled": flow}})
    pressures = [2e6, 6000 * PSI, 10000 * PSI]
    apertures = [0.7123456789e-3, 0.635e-3, 0.6012345678901e-3]
    records = []
    for n, (p, w) in enumerate(zip(pressures, apertures, strict=True)):
        tag = "seating" if n == 0 else f"p{n}"
        if coupled:
            info = {"aperture": w, "transducer_width": w + 1.234567e-6 * (n + 1), "width": w + 9e-6,
                    "coupling_iterations": 3 + n, "coupling_converged": n != 2, "coupling_residual": 0.0377e-6 * n,
                    "rock_seconds": 1.25 * n}
            records.append(_record(root, f"dem-{tag}", info, _dem(p, held=n != 1), _rock(1.0 + n)))
        else:
            records.append(_record(root, f"dem-{tag}", {"width": w, "held": True}, _dem(p)))
    refs = []
    if reference:
        for n, w in enumerate((0.7101e-3, 0.70413e-3, 0.6997e-3)):
            refs.append(_record(root, f"reference-dem-{'seating' if n == 0 else f'p{n}'}", {"width": w},
                                _dem(pressures[n])))
    flows = []
    if flow:
        for n, cond in enumerate((1000 * MDFT, 412.3456789 * MDFT)):
            k = cond / apertures[n + 1]
            info = {"backends": {"lbm": {"k": k * 0.99, "kx": k * 0.98, "ky": k * 1.0},
                                 "openfoam": {"k": k * 1.01, "kx": k * 1.02, "ky": k * 1.0}},
                    "porosity": 0.4123 - 0.01 * n, "k": k, "conductivity": cond,
                    "conductivity_mD_ft": cond / MDFT, "conductivity_um2_cm": cond / UM2CM,
                    "backend_difference": 0.0202}
            flows.append(_record(root, f"flow-p{n + 1}", info))
    pack = _record(root, "pack", {"grains": 5})
    np.savez(pack.path("pack.npz"), centers=np.zeros((5, 3)), radii=np.full(5, 3e-4), box=np.array([2e-3, 2e-3]),
             top=np.float64(1e-3))
    return record.RunResult(case, Workspace(root), pack, records[0], records[1:], refs, flows)


# what the pre-split results.rows and _write_csv wrote for these two fake runs (git 43a60e4)
HEADER = ('closure_pressure_MPa,closure_pressure_psi,width_mm,width_in,initial_width_mm,width_reduction,'
          'quasi_static,plate_force_N,top_plate_contacts,dem_steps,transducer_width_mm,'
          'initial_transducer_width_mm,transducer_width_reduction,embedment_depth_mm,embedment_ratio,'
          'rigid_width_reduction_mm,Rp_top_mm,Rv_top_mm,Ra_top_mm,Rp_bottom_mm,Rv_bottom_mm,Ra_bottom_mm,'
          'max_von_mises_top_MPa,max_von_mises_bottom_MPa,coupling_iterations,coupling_converged,'
          'coupling_residual_um,rock_seconds,kx_um2,ky_um2,porosity,conductivity_um2_cm,conductivity_mD_ft,'
          'flow_backend_difference')
COUPLED_ROWS = (
    ('41.3685,6000,0.635,0.025,0.712346,0.108579,False,165.474,3,12413,0.637469,0.71358,0.106661,'
     '0.0713757,0.100198,0.00597,0.0062,0.0054,0.00182,0.0063,0.0054,0.00182,110,111,4,True,0.0377,1.25,'
     '473.723,473.723,0.4123,30.0814,1000,0.0202'),
    ('68.9476,10000,0.601235,0.0236707,0.712346,0.155979,True,275.79,3,12689,0.604938,0.71358,0.152249,'
     '0.100711,0.14138,0.0104,0.0093,0.0081,0.00273,0.0094,0.0081,0.00273,165,166,5,False,0.0754,2.5,'
     '206.308,206.308,0.4023,12.4039,412.346,0.0202'),
)
RIGID_ROWS = (
    ('41.3685,6000,0.635,0.025,0.712346,0.108579,True,165.474,3,12413,0.635,0.712346,0.108579,0.0773457,'
     '0.108579,nan,nan,nan,nan,nan,nan,nan,nan,nan,0,False,nan,0,nan,nan,nan,nan,nan,nan'),
    ('68.9476,10000,0.601235,0.0236707,0.712346,0.155979,True,275.79,3,12689,0.601235,0.712346,0.155979,'
     '0.111111,0.155979,nan,nan,nan,nan,nan,nan,nan,nan,nan,0,False,nan,0,nan,nan,nan,nan,nan,nan'),
)


def test_summarize_is_si_from_the_stage_records(tmp_path):
    summary = results.summarize(fake_run(tmp_path))
    assert len(summary) == 2 and summary.case_name == "fake" and summary.coupled and summary.has_flow
    assert summary.closure_pressure.tolist() == [6000 * PSI, 10000 * PSI]
    assert summary.aperture.tolist() == [0.635e-3, 0.6012345678901e-3]
    assert summary.initial_aperture.tolist() == [0.7123456789e-3] * 2
    rigid = 0.7101e-3 - 0.70413e-3  # the rigid-plate reference's width reduction at the first pressure
    assert summary.rigid_width_reduction[0] == pytest.approx(rigid, rel=1e-12)
    assert summary.embedment_depth[0] == pytest.approx(0.7123456789e-3 - 0.635e-3 - rigid, rel=1e-12)
    assert summary.rp_top[0] == pytest.approx(6.2e-6) and summary.rp_bottom[0] == pytest.approx(6.3e-6)
    assert summary.max_von_mises_top.tolist() == [1.1e8, 1.65e8]  # Pa: the maxima of the face maps
    assert summary.coupling_residual[1] == pytest.approx(0.0754e-6, rel=1e-12)
    assert summary.conductivity[0] == pytest.approx(1000 * MDFT, rel=1e-15)  # m^3, the flow stage's own value
    assert summary.kx[0] == pytest.approx(summary.permeability[0], rel=1e-12)  # mean of 0.98 k and 1.02 k
    assert summary.quasi_static.dtype == bool and summary.dem_steps.dtype.kind == "i"


def test_the_table_converts_si_to_the_lab_units_at_the_edge(tmp_path):
    row = results.rows(fake_run(tmp_path))[0]
    # by hand: 6000 psi = 6000 x 6894.757293168361 Pa = 41.368543759010166 MPa; 0.635 mm = 0.025 in;
    # 1000 mD*ft = 1000 x 9.869233e-16 m^2 x 0.3048 m = 3.0081422184e-13 m^3 = 30.081422184 um^2*cm;
    # k = 3.0081422184e-13 m^3 / 0.635 mm = 4.73723184e-10 m^2 = 473.723184 um^2
    expected = {"closure_pressure_psi": 6000.0, "closure_pressure_MPa": 41.368543759010166, "width_mm": 0.635,
                "width_in": 0.025, "conductivity_mD_ft": 1000.0, "conductivity_um2_cm": 30.081422184,
                "kx_um2": 473.723184, "ky_um2": 473.723184, "Rp_top_mm": 0.0062, "Ra_bottom_mm": 0.00182,
                "max_von_mises_top_MPa": 110.0, "coupling_residual_um": 0.0377, "plate_force_N": 165.47417503604066,
                "initial_width_mm": 0.7123456789, "transducer_width_mm": 0.637469134}
    for key, value in expected.items():
        assert row[key] == pytest.approx(value, rel=1e-12), key
    assert row["quasi_static"] is False and row["coupling_converged"] is True
    assert row["top_plate_contacts"] == 3 and isinstance(row["top_plate_contacts"], int)
    assert row["coupling_iterations"] == 4 and isinstance(row["coupling_iterations"], int)
    assert tuple(row) == results.CSV_COLUMNS


def test_the_csv_has_the_bytes_of_the_pre_split_results(tmp_path):
    for run, rows, anisotropy in ((fake_run(tmp_path / "coupled"), COUPLED_ROWS, "1"),
                                  (fake_run(tmp_path / "rigid", coupled=False, flow=False, reference=False),
                                   RIGID_ROWS, "nan")):
        path = run.workspace.root / "results.csv"
        files.write_csv(path, results.summarize(run))
        # the columns added since come last: 5 grains, none crushed, no fragments; kx/ky (both directions solved)
        # the initial faces' roughness: NaN, a fake run has no initial_faces.npz
        expected = [HEADER + ",grains,crushed_grains,fragment_volume_fraction,anisotropy,"
                             "conductivity_without_fines_mD_ft,hold_time_h,initial_Rp_top_mm,initial_Rv_top_mm,"
                             "initial_Ra_top_mm,initial_Rp_bottom_mm,initial_Rv_bottom_mm,initial_Ra_bottom_mm,"
                             "plastic_volume_m3,grains_through_plates",
                    *(row + f",5,0,0,{anisotropy},nan,0" + ",nan" * 6 + (",0" if rows is COUPLED_ROWS else ",nan")
                      + ",0" for row in rows)]
        assert path.read_text() == "\n".join(expected) + "\n"
    assert results.CSV_COLUMNS[:len(HEADER.split(","))] == tuple(HEADER.split(","))
    rigid = results.rows(run)
    assert all(np.isnan(r[k]) for r in rigid for k in ("Rp_top_mm", "kx_um2", "conductivity_mD_ft"))
    assert [r["coupling_iterations"] for r in rigid] == [0, 0] and [r["rock_seconds"] for r in rigid] == [0.0, 0.0]


def test_the_h5_summary_holds_the_csv_columns(tmp_path):
    h5py = pytest.importorskip("h5py")
    run = fake_run(tmp_path, coupled=False, flow=False, reference=False)
    files.write_h5(tmp_path / "results.h5", run, results.summarize(run))
    table = results.rows(run)
    with h5py.File(tmp_path / "results.h5") as h5:
        assert set(h5["summary"]) == set(results.CSV_COLUMNS)
        assert h5["summary/width_in"][()].tolist() == [r["width_in"] for r in table]
        assert h5["summary/quasi_static"].dtype == bool
        assert "6000 psi" in h5.attrs["case_yaml"] and list(h5["dem"]) == ["p1", "p2", "seating"]


def test_results_do_not_import_the_pipeline():
    root = Path(proppant_wf.__file__).parent
    for path in (root / "results").glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) else []
            assert not any(n.startswith("proppant_wf.workflow.pipeline") for n in names), path
    assert pipeline.RunResult is record.RunResult  # the old import path still works


def test_the_chain_prediction_is_the_summary_at_the_measured_points(tmp_path):
    (tmp_path / "d.csv").write_text("closure_pressure_MPa,width_um,sigma_width_um\n68.9476,600,5\n41.3685,700,5\n")
    (tmp_path / "s.yaml").write_text("name: s\nbase: {rock: sandstone_2h}\nseries: [{name: one, data: d.csv}]\n")
    series = measurements.load_study(tmp_path / "s.yaml").series[0]
    summary = results.summarize(fake_run(tmp_path / "run"))
    pred = full.chain_prediction(series, summary)
    assert pred.fidelity == "full" and isinstance(pred, fast.Prediction)
    assert pred.width.tolist() == summary.aperture[::-1].tolist()  # SI, no mm round trip
    assert pred.conductivity.tolist() == summary.conductivity[::-1].tolist()
    assert pred.initial_width == summary.initial_aperture[0]
    assert np.all(np.isnan(pred.embedment)) and np.all(np.isnan(pred.crushed))  # not computed by the chain
    assert pred.embedment_ratio.tolist() == (summary.embedment_depth[::-1] / summary.initial_aperture[0]).tolist()
    assert pred.plate_compression[1] == pytest.approx(2 * 1.234567e-6, rel=1e-9)  # far faces less the aperture


def test_one_prediction_type_for_both_fidelities():
    case = case_mod.from_dict({"name": "c", "closure_pressures": ["20 MPa", "40 MPa"]})
    pred = fast.predict(case)
    assert type(pred) is prediction.Prediction and pred.fidelity == "fast" and pred.run == {}
    assert pred.embedment_depth.tolist() == (2.0 * pred.embedment).tolist()
    assert pred.embedment_ratio == pytest.approx(2.0 * pred.embedment / pred.initial_width, rel=1e-15)
    fields = {k: getattr(pred, k) for k in ("pressure", "time", "width", "initial_width", "conductivity",
                                            "permeability", "porosity", "embedment", "embedment_depth", "crushed",
                                            "plate_compression")}
    with pytest.raises(ValueError, match="fidelity"):
        prediction.Prediction(fidelity="medium", **fields)
    with pytest.raises(ValueError, match="width"):
        prediction.Prediction(fidelity="full", **(fields | {"width": pred.width[:1]}))


def test_the_plots_mark_where_crushing_begins_and_the_fines_share(tmp_path, monkeypatch):
    """crushing_onset is the first pressure with broken grains; the width and conductivity plots draw it, and the
    conductivity plot draws the fines-cleared pack beside the fines-laden one."""
    import dataclasses

    from proppant_wf.results import plots

    summary = results.summarize(fake_run(tmp_path / "coupled"))
    assert plots.crushing_onset(summary) is None
    crushed = dataclasses.replace(summary, crushed_grains=np.array([0, 7]),
                                  conductivity_without_fines=2.0 * np.asarray(summary.conductivity))
    assert plots.crushing_onset(crushed) == pytest.approx(summary.closure_pressure[1])
    labels: list = []
    real_save = plots._save

    def save(fig, path, dpi=120):
        labels.append(fig.axes[0].get_legend_handles_labels()[1])
        real_save(fig, path, dpi)

    monkeypatch.setattr(plots, "_save", save)
    plots.plot_width(tmp_path / "w.png", crushed)
    plots.plot_conductivity(tmp_path / "k.png", crushed)
    assert any(label.startswith("crushing from 68.9") for label in labels[0])
    assert "same pack, fines cleared" in labels[1] and any(lab.startswith("crushing from") for lab in labels[1])
    assert (tmp_path / "w.png").stat().st_size > 0 and (tmp_path / "k.png").stat().st_size > 0
