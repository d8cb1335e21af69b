"""The paper's figures (`pwf paper`): their sweep files count the full design, the scales of a sweep file
expand as documented, and each of the paper's conclusions, as a trend check, gives on the tiny chain the verdict
docs/paper.md reports (where the chain agrees with the paper: passes) and the opposite verdict when its trend is
reversed."""

from __future__ import annotations

import csv
import dataclasses
import math
import os
import shutil
from pathlib import Path

import pytest
import yaml

from proppant_wf import cli, paper
from proppant_wf.hpc import sweep
from proppant_wf.paper import checks, figures
from proppant_wf.paper.checks import Record

# the paper's designs: series x rock moduli (Figs. 11, 12-13, 16-17, 18-19, 20-21, 23)
FULL_DESIGN = {"fig11": 1, "fig12_13": 6, "fig16_17": 15, "fig18_19": 15, "fig20_21": 10, "fig23": 8}
TINY_DESIGN = {"fig11": 1, "fig12_13": 4, "fig16_17": 6, "fig18_19": 4, "fig20_21": 4, "fig23": 2}


@pytest.mark.parametrize("scale", ["reduced", "paper"])
@pytest.mark.parametrize("name", sorted(FULL_DESIGN))
def test_the_dry_run_counts_the_figures_full_design(name, scale, capsys):
    path = figures.FIGURES[name].sweep_file
    assert cli.main(["sweep", str(path), "--scale", scale, "--dry-run"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == FULL_DESIGN[name]
    assert all(line.startswith(f"{name}-{scale}-") for line in lines)


def test_the_paper_scale_is_the_papers_model_and_tiny_is_small():
    for name in FULL_DESIGN:
        fig = figures.FIGURES[name]
        big = sweep.load(fig.sweep_file, "paper").points
        assert all(p.case_data["plates"]["length_x"] == "10 mm" for p in big)
        assert all(p.case_data["flow"]["voxel"] == "0.02 mm" for p in big)
        assert len(sweep.load(fig.sweep_file, "tiny").points) == TINY_DESIGN[name]
    # the default scale is reduced; the modulus grid of Fig. 16-17 is the paper's
    default = sweep.load(figures.FIGURES["fig16_17"].sweep_file)
    assert default.scale == "reduced" and default.name == "fig16_17-reduced"
    assert sorted({p.values["rock.youngs_modulus"] for p in default.points}) == [
        "0.5 GPa", "1 GPa", "20 GPa", "30 GPa", "5 GPa"]


def _write(tmp_path, data):
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


BASE = {"plates": {"length_x": "2.4 mm", "length_y": "2.4 mm"}, "closure_pressures": ["13.8 MPa"]}


def test_a_scale_sets_fields_replaces_grid_lists_and_keeps_series(tmp_path):
    path = _write(tmp_path, {
        "name": "s", "base": BASE,
        "series": {"one": {"concentration.layers": 1}, "two": {"concentration": {"layers": 2}}},
        "grid": {"rock.youngs_modulus": ["1 GPa", "5 GPa", "20 GPa"]},
        "scales": {"big": {"set": {"plates.length_x": "4 mm"}},
                   "small": {"grid": {"rock.youngs_modulus": ["2 GPa"]}, "series": ["two"]}}})
    big = sweep.load(path)  # the first scale is the default
    assert big.name == "s-big" and len(big.points) == 6
    assert {p.case_data["plates"]["length_x"] for p in big.points} == {"4 mm"}
    assert [p.values["series"] for p in big.points] == ["one"] * 3 + ["two"] * 3
    assert big.points[4].case_data["concentration"] == {"layers": 2}
    small = sweep.load(path, "small")
    assert small.name == "s-small" and [p.values for p in small.points] == [
        {"series": "two", "rock.youngs_modulus": "2 GPa"}]
    assert small.points[0].case_data["plates"]["length_x"] == "2.4 mm"


def test_series_alone_make_one_point_each(tmp_path):
    path = _write(tmp_path, {"name": "s", "base": BASE, "series": {"a": {"rock": "sandstone_21d"}, "b": {}}})
    points = sweep.load(path).points
    assert [p.case_data.get("rock") for p in points] == ["sandstone_21d", None]


@pytest.mark.parametrize("data, argv_scale, words", [
    ({"scales": {"a": {}}}, "b", "'b' is not a scale of this sweep; allowed: a"),
    ({}, "a", "this sweep file has no scales"),
    ({"scales": {"a": {"sett": {}}}}, None, "scales.a.sett: unknown field"),
    ({"scales": {"a": {"grid": {"rock.poisson_ratio": [0.2]}}}}, None, "not a field of grid"),
    ({"scales": {"a": {"series": ["nope"]}}, "series": {"x": {}}}, None, "must list series of this sweep"),
    ({"scales": {"a": {"grid": 5}}}, None, "scales.a.grid: must map fields of the sweep's grid"),
    ({"scales": {"a b": {}}}, None, "scales.a b: a scale name is letters"),
    ({"series": {"x y": {}}}, None, "series.x y: a series name is letters"),
])
def test_a_bad_scale_is_refused_in_one_line(tmp_path, capsys, data, argv_scale, words):
    path = _write(tmp_path, {"name": "s", "base": BASE, "grid": {"rock.youngs_modulus": ["1 GPa"]}, **data})
    argv = ["sweep", str(path), "--dry-run"] + (["--scale", argv_scale] if argv_scale else [])
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and words in err[0]


def test_an_unknown_figure_and_an_unknown_contact_law_are_refused_before_any_solver(capsys):
    assert cli.main(["paper", "fig99"]) == 2
    assert "fig99" in capsys.readouterr().err
    assert cli.main(["paper", "fig16", "--scale", "tiny", "--contact-model", "springs"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "dem.contact_model" in err[0]


def test_a_batch_executor_writes_the_array_and_draws_nothing_yet(tmp_path):
    run = paper.run_figure("fig16_17", "paper", executor="pbs", out=tmp_path)
    assert run.points == 15 and run.done == 0 and run.files == []
    script = Path(run.submitted)
    assert script.exists() and "#PBS" in script.read_text()
    text = paper.report(run)
    assert "0 of 15 points done" in text and f"submitted: {script}" in text


def test_a_contact_law_renames_the_points_and_sets_every_case():
    fig = paper.figure("fig17")
    assert fig.name == "fig16_17"
    s = paper.load_sweep(fig, "tiny", "paper_linear")
    assert s.name == "fig16_17-tiny-paper_linear"
    assert {p.case_data["dem"]["contact_model"] for p in s.points} == {"paper_linear"}
    # its plates are rigid walls: the rock's modulus must come from the coupled FE plates
    assert {p.case_data["coupling"]["enabled"] for p in s.points} == {True}
    assert paper.load_sweep(fig, "tiny").points[0].digest != s.points[0].digest


# ---- the conclusions: what the checks must see, and what reversing a trend does to them ----

def _swap_series(rows, a, b):
    swap = {a: b, b: a}
    return [dataclasses.replace(r, series=swap.get(r.series, r.series)) for r in rows]


def _reverse_moduli(rows):
    moduli = sorted({r.rock_modulus for r in rows})
    flip = dict(zip(moduli, reversed(moduli), strict=True))
    return [dataclasses.replace(r, rock_modulus=flip[r.rock_modulus]) for r in rows]


def _reverse_pressures(rows):
    pressures = sorted({r.closure_pressure for r in rows})
    flip = dict(zip(pressures, reversed(pressures), strict=True))
    return [dataclasses.replace(r, closure_pressure=flip[r.closure_pressure]) for r in rows]


# figure -> check name -> how to reverse its trend
REVERSALS = {
    "fig16_17": {"embedment_falls_with_modulus": _reverse_moduli, "embedment_flattens_above_5_gpa": _reverse_moduli,
                 "layers_keep_conductivity": lambda t: _swap_series(t, "monolayer", "two_layers")},
    "fig18_19": {"large_grains_more_sensitive": lambda t: _swap_series(t, "mesh_20_40", "mesh_40_70"),
                 "small_grains_keep_width": lambda t: _swap_series(t, "mesh_20_40", "mesh_40_70")},
    "fig20_21": {"distribution_matters_less_on_stiff_rock": _reverse_moduli},
    "fig12_13": {"long_soaking_costs_conductivity":
                 lambda t: _swap_series(t, "ceramic_sandstone_2h", "ceramic_sandstone_21d"),
                 "rough_faces_keep_monolayer":
                 lambda t: _swap_series(t, "ceramic_shale_rough", "ceramic_shale_smooth")},
    "fig23": {"crushing_onset": _reverse_pressures,
              "layers_keep_conductivity": lambda t: _swap_series(t, "sand_20_40", "two_layers")},
}


def _record(series, modulus_gpa, pressure_mpa=41.4, **values):
    base = dict(width=0.5e-3, width_reduction=0.2, embedment_depth=0.1e-3, embedment_ratio=0.15,
                conductivity=1e-13, crushed_fraction=0.0)
    base.update(values)
    return Record(series, modulus_gpa * 1e9, pressure_mpa * 1e6, **base)


def test_the_embedment_checks_read_the_papers_shape_and_its_reverse():
    # a Hertz-like fall: embedment ~ E^-2/3, most of it below 5 GPa
    rows = [_record("monolayer", e, embedment_depth=0.2e-3 * e ** (-2 / 3)) for e in (0.5, 1, 5, 20, 30)]
    assert checks.embedment_falls_with_modulus(rows).passed
    flat = checks.embedment_flattens_above_5_gpa(rows)
    assert flat.passed and flat.effect > 0.8
    linear = [_record("monolayer", e, embedment_depth=(31 - e) * 1e-5) for e in (0.5, 1, 5, 20, 30)]
    assert checks.embedment_flattens_above_5_gpa(linear).passed is False  # a steady fall does not flatten
    assert checks.embedment_falls_with_modulus(_reverse_moduli(rows)).passed is False


def test_the_figure_table_and_picture_are_in_the_papers_units(tmp_path):
    rows = [_record(s, e, p, conductivity=c * 1e-14) for s, c0 in (("monolayer", 50.0), ("two_layers", 90.0))
            for e in (0.5, 30) for p, c in ((6.9, c0 * 2), (41.4, c0))]
    figures.write_csv(tmp_path / "t.csv", rows)
    table = list(csv.DictReader((tmp_path / "t.csv").open()))
    top = [r for r in table if r["closure_pressure_MPa"] == "41.4"]
    assert {r["closure_pressure_psi"] for r in top} == {"6005"}  # 41.4 MPa = 6,000 psi, as the paper rounds it
    assert float(top[0]["conductivity_um2_cm"]) == pytest.approx(50.0)  # 50e-14 m^3 = 50 um2*cm
    assert float(top[0]["rock_modulus_GPa"]) == 0.5
    for name in ("fig16_17", "fig23"):
        figures.draw(figures.FIGURES[name], rows, tmp_path / f"{name}.png")
        assert (tmp_path / f"{name}.png").stat().st_size > 10_000


def test_a_check_without_its_series_is_not_run_never_passed():
    result = checks.rough_faces_keep_monolayer([_record("ceramic_shale_smooth", math.nan)])
    assert result.passed is None and math.isnan(result.effect) and result.detail.startswith("not run")


# ---- the tiny chain: one run of each figure's tiny scale, shared by the tests below ----

#: What each conclusion finds on the tiny chain (2.4 mm, rigid plates, Hertz; docs/paper.md, "Measured"):
#: True where the chain agrees with the paper, False where it does not (the cause is in docs/paper.md).
TINY_VERDICTS = {
    ("fig16_17", "embedment_falls_with_modulus"): True,
    ("fig16_17", "embedment_flattens_above_5_gpa"): True,
    ("fig16_17", "layers_keep_conductivity"): True,
    ("fig12_13", "long_soaking_costs_conductivity"): True,
    ("fig12_13", "rough_faces_keep_monolayer"): True,
    # Hertz on rigid plates is self-similar in the grain size: 40/70 loses the same share of its width
    ("fig18_19", "large_grains_more_sensitive"): False,
    ("fig18_19", "small_grains_keep_width"): False,
    # 14 grains: the pack's arrangement, not the modulus, sets the gap between the distributions
    ("fig20_21", "distribution_matters_less_on_stiff_rock"): False,
    # with the paper's Eq. 5 (one strength: weibull_modulus 1000 in cases/paper/fig23.yaml); the default spread
    # m = 3 breaks the weakest large grain at 6.9 MPa already (docs/paper.md)
    ("fig23", "crushing_onset"): True,
    ("fig23", "layers_keep_conductivity"): True,
}


@pytest.fixture(scope="module")
def tiny_tables(tmp_path_factory):
    """Each figure of TINY_VERDICTS at its tiny scale through the real chain (LIGGGHTS, lbmpy; 20 points of a
    2.4 mm pack between rigid plates, 1 pressure, fig23 two with crushing: about 5 min on 2 cores):
    (root, figure -> its SI records). ``PWF_PAPER_TINY_DIR`` keeps the runs in a folder of one's own (a rerun
    is then served from its cache)."""
    if shutil.which("liggghts") is None:
        pytest.fail("LIGGGHTS is not installed: run scripts/install.sh (the tests need the real solver)")
    given = os.environ.get("PWF_PAPER_TINY_DIR")
    root = Path(given) if given else tmp_path_factory.mktemp("paper")
    tables = {}
    for name in sorted({f for f, _ in TINY_VERDICTS}):
        run = paper.run_figure(name, "tiny", out=root / name)
        assert not run.failed, f"{name}: failed points {run.failed}; see {root / name}/points/*/task.log"
        assert (root / name / f"{name}.png").stat().st_size > 0 and (root / name / f"{name}.csv").exists()
        tables[name] = run.table
    return root, tables


@pytest.mark.solver
@pytest.mark.slow
@pytest.mark.parametrize("name, check_name", sorted(TINY_VERDICTS))
def test_each_conclusion_on_the_tiny_chain_and_reversed(tiny_tables, name, check_name):
    """The chain's verdict on each conclusion is the one documented; reversing the trend flips it."""
    table = tiny_tables[1][name]
    (check,) = [c for c in checks.run_checks(name, table) if c.name == check_name]
    assert check.passed is TINY_VERDICTS[name, check_name], check
    assert math.isfinite(check.effect)
    (reversed_check,) = [c for c in checks.run_checks(name, REVERSALS[name][check_name](table))
                         if c.name == check_name]
    assert reversed_check.passed is (not TINY_VERDICTS[name, check_name]), reversed_check


@pytest.mark.solver
@pytest.mark.slow
def test_under_hertz_the_width_loss_does_not_depend_on_the_grain_size(tiny_tables):
    """Why conclusion 5 fails here: a Hertz grain indents delta ~ (F/E*)^(2/3) R^(-1/3) with F ~ p d^2 per grain,
    so delta/d does not depend on d; 40/70 and 20/40 lose the same share of their width (within pack noise)."""
    rows = tiny_tables[1]["fig18_19"]
    for modulus in {r.rock_modulus for r in rows}:
        small, large = (next(r for r in rows if r.series == s and r.rock_modulus == modulus)
                        for s in ("mesh_40_70", "mesh_20_40"))
        assert small.width_reduction == pytest.approx(large.width_reduction, rel=0.1)
        assert small.width < 0.6 * large.width  # the grains do differ in size


def test_the_crushing_checks_read_onset_and_layers_and_their_reverse():
    rows = [_record("sand_20_40", 1, p, crushed_fraction=f, conductivity=k)
            for p, f, k in ((6.9, 0.0, 5e-13), (27.6, 0.2, 2e-13), (41.4, 0.7, 5e-14))]
    rows += [_record("two_layers", 1, p, conductivity=3 * k, width_reduction=0.1)
             for p, k in ((6.9, 5e-13), (41.4, 5e-14))]
    onset, layers = checks.run_checks("fig23", rows)
    assert onset.passed and onset.effect == pytest.approx(0.7) and layers.passed
    for name in ("crushing_onset", "layers_keep_conductivity"):
        (again,) = [c for c in checks.run_checks("fig23", REVERSALS["fig23"][name](rows)) if c.name == name]
        assert again.passed is False, again


@pytest.mark.solver
@pytest.mark.slow
def test_the_tiny_chain_embedment_is_physical_and_a_rerun_is_cached(tiny_tables):
    root, tables = tiny_tables
    mono = sorted((r for r in tables["fig16_17"] if r.series == "monolayer"), key=lambda r: r.rock_modulus)
    assert all(0 < r.embedment_depth < r.width for r in mono)
    assert all(r.conductivity > 0 for r in mono)
    # a monolayer's embedment is its width loss (paper, "Effect of Proppant Layer Number"): same order
    assert all(0.3 < r.embedment_ratio / r.width_reduction < 3 for r in mono)
    again = paper.run_figure("fig16_17", "tiny", out=root / "fig16_17", check=True)
    assert again.submitted == "" and again.done == again.points  # nothing ran: drawn from the cache
    assert again.table == tables["fig16_17"]
    assert (root / "fig16_17" / "fig16_17.checks.json").exists()
