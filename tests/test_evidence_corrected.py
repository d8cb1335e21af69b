"""``--fidelity corrected``: the fast model corrected by solver-chain runs, with the pack-draw spread as a
model-discrepancy term (evidence/corrected.py).

The logic is tested on a stand-in for the chain that differs from the fast model as the real chain was measured
to (widths a few per cent lower, a slope with pressure, conductivities 30 % higher) and whose pack draws shift
each curve by a seeded amount: the fast model alone then misfits a study that the stand-in made, and names an
effect that is not there; the corrected model does not. One test runs the real chain (LIGGGHTS and the
lattice-Boltzmann flow) on a tiny chain-made study.
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from proppant_wf import cli
from proppant_wf.evidence import calibrate, corrected, diagnose, full, synth
from proppant_wf.models import fast
from proppant_wf.models.prediction import Prediction
from proppant_wf.results.summary import RunSummary

MPA = 1e6
DRAW_WIDTH = 8e-6  # m, the stand-in's pack-draw shift of a curve
DRAW_LOG_K = 0.12
SANDSTONE_E = 20e9  # Pa, the sandstone_2h preset's modulus


def _chain_like(case, softening_power: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(pressures, widths, conductivities) of the stand-in on a chain case: the fast model with the case's
    own hooks (softening's modulus, its factor raised to ``softening_power``), biased as the chain is, shifted
    by the case's pack draw."""
    if softening_power != 1.0:
        factor = case.rock.youngs_modulus / SANDSTONE_E
        rock = dataclasses.replace(case.rock, youngs_modulus=SANDSTONE_E * factor ** softening_power)
        case = dataclasses.replace(case, rock=rock)
    pred = fast.predict(case, case.closure_pressures)
    p = pred.pressure
    draw = np.random.default_rng([case.dem.seed, len(case.proppant.name)]).standard_normal(2)  # a pack per grain
    width = pred.width * 0.97 - 12e-6 * p / (40 * MPA) + DRAW_WIDTH * draw[0]
    cond = pred.conductivity * 1.3 * np.exp(DRAW_LOG_K * draw[1])
    return p, width, cond


class StandInChain(full.ChainPredictor):
    """The stand-in chain of this module (counts its runs)."""

    runs_made: list[int] = []
    softening_power = 1.0  # > 1: the stand-in softens more than the fast model for the same modulus ratio

    def run_case(self, case, out, mechanisms=None):
        p, width, cond = _chain_like(case, self.softening_power)
        n = p.size
        self.runs_made.append(n)
        summary = RunSummary.filled(case.name, p, coupled=False, has_flow=True, aperture=width,
                                    initial_aperture=np.full(n, width[0] + 20e-6), conductivity=cond,
                                    quasi_static=np.ones(n, dtype=bool), coupling_converged=np.ones(n, dtype=bool))
        return summary, False


@pytest.fixture
def stand_in(monkeypatch):
    """The stand-in chain for chain-made studies and for the corrected model."""
    StandInChain.runs_made = []
    monkeypatch.setattr(corrected, "ChainPredictor", StandInChain)
    monkeypatch.setattr(synth, "_chain_predictor", lambda out, progress: StandInChain(None, out / "chain_runs"))
    return StandInChain


def test_the_pooled_draw_spread_recovers_an_offset_and_a_scatter():
    rng = np.random.default_rng(5)
    spread = corrected.DrawSpread()
    for _ in range(60):  # 60 series, 4 draws of 5 points: shift sd 10, scatter sd 3
        spread.add(100.0 + 10.0 * rng.standard_normal((4, 1)) + 3.0 * rng.standard_normal((4, 5)))
    offset, point = spread.variances()
    assert math.sqrt(offset) == pytest.approx(10.0, rel=0.15) and math.sqrt(point) == pytest.approx(3.0, rel=0.1)
    cov = spread.covariance(3, 4)
    f_off, f_pt = corrected.t_factor(spread.offset_dof), corrected.t_factor(spread.point_dof)
    assert spread.offset_dof == 180 and spread.point_dof == 720 and 1.0 < f_pt < f_off < 1.02
    assert cov.shape == (3, 3) and cov[0, 1] == pytest.approx(1.25 * f_off * offset)
    assert cov[0, 0] == pytest.approx(1.25 * (f_off * offset + f_pt * point))
    assert corrected.t_factor(3) == 3.0 and corrected.t_factor(6) == 1.5 and corrected.t_factor(1) == 3.0
    one = corrected.DrawSpread()
    one.add(np.ones((1, 4)))  # one draw: no spread to measure
    assert not one.covariance(4, 1).any()


def test_series_on_the_same_packs_pool_as_one_draw(tmp_path, stand_in):
    """Series that differ only in the rock (a soak) or a hold time are the same specimens: their pack draws
    shift them together, one offset per draw, not one per series (stop 21 pooled them as independent)."""
    study = synth.make_study(tmp_path / "s", None, seed=2, made_by="chain")
    keys = {s.name: corrected.pack_key(s.case) for s in study.series}
    by_key: dict[str, list[str]] = {}
    for name, key in keys.items():
        by_key.setdefault(key, []).append(name)
    assert len(by_key) < len(study.series)  # the design's soaks and holds share their packs
    model = corrected.CorrectedModel(study, tmp_path / "runs", max_runs=400, pack_seeds=3)
    model.anchor(({}, {}))
    width, _ = model.spreads[-1]
    assert width.series == len(by_key) and width.offset_dof == 2 * len(by_key)
    other = dataclasses.replace(study.series[0].case, dem=dataclasses.replace(study.series[0].case.dem, seed=99))
    assert corrected.pack_key(other) != keys[study.series[0].name]


def test_residuals_with_a_model_covariance_are_the_gaussian_misfit(tmp_path):
    study = synth.make_study(tmp_path, None, seed=1)
    s = study.series[0]
    pred = calibrate.predict_series(s, {}, {})
    plain = calibrate.series_residuals(s, pred)[0]
    assert np.allclose(plain, (pred.width - s.data.width) / s.data.sigma_width)
    n = pred.pressure.size
    model_cov = (5e-6) ** 2 * np.ones((n, n)) + (1e-6) ** 2 * np.eye(n)
    pred.width_covariance = model_cov
    r = calibrate.series_residuals(s, pred)[0]
    e = pred.width - s.data.width
    c = np.diag(s.data.sigma_width ** 2) + model_cov
    assert r @ r == pytest.approx(e @ np.linalg.solve(c, e), rel=1e-10)
    assert r[0] == pytest.approx(e[0] / math.sqrt(c[0, 0]), rel=1e-12)  # the first point: plainly standardized
    with pytest.raises(ValueError, match="width_covariance"):
        Prediction(**{**pred.__dict__, "width_covariance": np.zeros((n, n - 1))})


def test_the_anchor_snaps_to_the_lattice_and_nearby_fits_share_it(tmp_path):
    study = synth.make_study(tmp_path, None, seed=1)
    key_a, (mechs, _) = corrected.snap(study, ({"softening": {"modulus_ratio": 0.050}}, {}))
    key_b, _ = corrected.snap(study, ({"softening": {"modulus_ratio": 0.052}}, {}))
    key_c, _ = corrected.snap(study, ({"softening": {"modulus_ratio": 0.08}}, {}))
    assert key_a == key_b != key_c
    cell = corrected.TRUST_CELL * math.log(1.0 / 0.005)  # of the prior's log-range
    assert abs(math.log(mechs["softening"]["modulus_ratio"] / 0.05)) <= cell / 2 + 1e-12
    assert mechs["softening"]["modulus_ratio"] != 0.05  # on the lattice, not the value given


def test_fast_alone_misfits_a_chain_made_study_and_the_corrected_model_does_not(tmp_path, stand_in):
    study = synth.make_study(tmp_path, None, seed=2, made_by="chain")
    fast_chi = calibrate.fit(study, {}, {}, []).reduced_chi2
    model = corrected.CorrectedModel(study, tmp_path / "runs")
    result = corrected.compare(study, model)
    assert fast_chi > 4.0 and 0.3 < result["reduced_chi2"] < 2.0, (fast_chi, result["reduced_chi2"])
    assert result["fidelity"] == "corrected" and result["solver_chain"]["pack_seeds"] == 3
    # every series' chain ran at three pack draws, none of them the study's own (the data's) pack
    seeds = {e["pack_seed"] for e in model.chain.log}
    assert seeds == {1, 2, 3} and synth.CHAIN_PACK_SEED + 2 not in seeds
    spread = result["solver_chain"]["pack_draw_spread"][0]
    # two packs, two dof each: the ceramic (its two soaks and the holds) and the sand (its two soaks)
    assert spread["offset_dof"] == 2 * 2
    assert DRAW_WIDTH * 0.3 < spread["width_offset_um"] * 1e-6 < DRAW_WIDTH * 2.5
    # the corrected prediction at the anchor is the mean of the chain's draws
    s = study.series[0]
    pred = model(s, {}, {})
    draws = [model.chain(s, {}, {}, seed=k) for k in (1, 2, 3)]
    assert np.allclose(pred.width, np.mean([d.width for d in draws], axis=0), rtol=1e-12)


def test_a_chain_made_null_study_gets_a_null_verdict_on_the_corrected_model(tmp_path, stand_in):
    study = synth.make_study(tmp_path, None, seed=4, made_by="chain")
    fast_result = diagnose.diagnose(study, candidates=["softening", "crushing", "fines"])
    model = corrected.CorrectedModel(study, tmp_path / "runs")
    result = corrected.diagnose(study, model, candidates=["softening", "crushing", "fines"])
    assert fast_result["verdict"] is not None or fast_result["ambiguous"]  # the fast model sees an effect
    assert result["verdict"] is None and not result["ambiguous"], result["message"]


def test_a_hidden_softening_is_found_and_its_fit_moves_the_anchor(tmp_path, stand_in):
    study = synth.make_study(tmp_path, "softening", seed=3, made_by="chain")
    model = corrected.CorrectedModel(study, tmp_path / "runs")
    result = corrected.diagnose(study, model, candidates=["softening", "crushing", "fines"])
    assert result["verdict"] == "softening", result["message"]
    top = result["ranking"][0]
    assert top["refitted"] and top["notes"][0].startswith("corrected at embedment+softening")
    fitted, ledger = corrected.calibrate_study(study, "softening", model, write=False)
    assert 0.5 <= fitted.reduced_chi2 <= 2.0, fitted.reduced_chi2
    value, lo, hi = fitted.intervals["softening.modulus_ratio"]
    assert lo <= synth.TRUE_PARAMETERS["softening"]["modulus_ratio"] <= hi, (value, lo, hi)
    assert ledger[-1]["fidelity"] == "corrected" and len(model.anchors) >= 2
    assert model.runs_used <= model.max_runs


def test_where_the_chain_softens_more_than_the_fast_model_the_moving_anchor_finds_the_chains_value(
        tmp_path, stand_in, monkeypatch):
    # the stand-in softens as (its factor)**1.15 where the fast model softens as its factor: the fit on the
    # fast model corrected at the model without softening lands far from the truth (0.031 for 0.05); the
    # anchor's moves, and the first-order term between two anchors, bring it to the chain's value
    monkeypatch.setattr(StandInChain, "softening_power", 1.15)
    study = synth.make_study(tmp_path, "softening", seed=5, made_by="chain")
    model = corrected.CorrectedModel(study, tmp_path / "runs")
    first = model.fixed_fit(study, {}, {}, ["softening"]).intervals["softening.modulus_ratio"]
    assert not first[1] <= 0.05 <= first[2], first
    fitted = model.fit(study, {}, {}, ["softening"])
    value, lo, hi = fitted.intervals["softening.modulus_ratio"]
    assert len(model.anchors) >= 3 and 0.5 <= fitted.reduced_chi2 <= 2.0, (fitted.reduced_chi2, fitted.notes)
    assert lo <= 0.05 <= hi, (value, lo, hi)
    assert model.secant((fitted.mechanisms, fitted.scales)) is not None  # first order at the end


def test_the_budget_stops_the_anchor_moving_and_says_so(tmp_path, stand_in):
    study = synth.make_study(tmp_path, "softening", seed=3, made_by="chain")
    per_anchor = corrected.CorrectedModel(study, tmp_path / "runs").cost(({}, {}))
    model = corrected.CorrectedModel(study, tmp_path / "runs", max_runs=per_anchor)
    fitted = model.fit(study, {}, {}, ["softening"])
    assert model.runs_used == per_anchor and len(model.anchors) == 1
    assert any("the correction stayed at embedment" in n for n in fitted.notes), fitted.notes
    with pytest.raises(corrected.StudyError, match="the first correction needs"):
        corrected.CorrectedModel(study, tmp_path / "runs", max_runs=per_anchor - 1).anchor(({}, {}))


def test_the_cli_refuses_pack_seeds_out_of_range_and_at_the_fast_fidelity(tmp_path, capsys):
    study = synth.make_study(tmp_path, None, seed=1)
    assert cli.main(["compare", str(study.path), "--pack-seeds", "2"]) == 2
    assert "--pack-seeds: only with --fidelity corrected or full" in capsys.readouterr().err
    assert cli.main(["compare", str(study.path), "--fidelity", "corrected", "--pack-seeds", "0"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--pack-seeds: 0 is out of range; allowed integers 1 to 16" in err
    assert not (tmp_path / "runs").exists()


# --- the real chain ---------------------------------------------------------------------------------------

@pytest.mark.slow
@pytest.mark.solver
def test_a_tiny_chain_made_study_through_the_corrected_model(tmp_path, needs_liggghts, monkeypatch, capsys):
    # two series on 2.4 x 2.4 mm plates at two pressures: the chain makes the data on one pack, the corrected
    # model draws two others
    tiny = dict(synth.CHAIN_BASE, plates={"length_x": "2.4 mm", "length_y": "2.4 mm", "thickness": "5 mm"},
                closure_pressures=["13.8 MPa", "41.4 MPa"])
    monkeypatch.setattr(synth, "CHAIN_BASE", tiny)
    design = [s for s in synth.design("chain") if s["name"] in ("ceramic_2h", "sand_2h")]
    for s in design:
        s["pressures"], s["time_h"] = [13.8, 41.4], [0.0, 0.0]
    monkeypatch.setattr(synth, "design", lambda kind: design)
    study = synth.make_study(tmp_path, None, seed=0, made_by="chain")
    assert cli.main(["compare", str(study.path), "--fidelity", "corrected", "--pack-seeds", "2", "--json",
                     "--quiet"]) == 0
    res = json.loads(capsys.readouterr().out)
    chain = res["solver_chain"]
    assert res["fidelity"] == "corrected" and chain["pack_seeds"] == 2 and chain["solver_runs_counted"] == 8
    assert {e["pack_seed"] for e in chain["series"]} == {1, 2}
    assert chain["pack_draw_spread"][0]["offset_dof"] == 2
    assert res["reduced_chi2"] < 3.0, res["reduced_chi2"]  # the fast model alone: see the next lines
    fast_chi = calibrate.fit(study, {}, {}, []).reduced_chi2
    print(f"tiny chain-made study: reduced chi2 fast {fast_chi:.3g}, corrected {res['reduced_chi2']:.3g}")
    html = study.path.with_suffix(".report.html").read_text()
    assert "Fidelity: <b>corrected</b>" in html


def test_the_python_api_offers_the_corrected_fidelity(tmp_path, stand_in):
    import proppant_wf as pwf

    study = synth.make_study(tmp_path, None, seed=2, made_by="chain")
    res = pwf.compare(study.path, fidelity="corrected", pack_seeds=2, runs=tmp_path / "runs")
    assert res["fidelity"] == "corrected" and res["solver_chain"]["pack_seeds"] == 2
    out = pwf.calibrate(study.path, "fines", fidelity="corrected", runs=tmp_path / "runs", write=False)
    assert out["entry"]["fidelity"] == "corrected" and out["entry"]["notes"][0].startswith("corrected at")
    with pytest.raises(pwf.CaseError, match="fidelity: 'full'; allowed: fast, corrected"):
        pwf.calibrate(study.path, "fines", fidelity="full")


def test_a_hidden_effect_the_chain_design_cannot_run_is_refused_before_any_run(tmp_path, stand_in, capsys):
    # plasticity needs coupled FE plates; the chain design's are rigid: the data would silently lack it
    assert cli.main(["synth", str(tmp_path / "s"), "--made-by", "chain", "--hidden", "plasticity"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--hidden: the chain cannot make this design's series" in err
    assert StandInChain.runs_made == [] and not list((tmp_path / "s").glob("*.csv"))
