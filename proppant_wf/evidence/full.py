"""``--fidelity full``: the evidence loop through the solver chain (``pipeline.run`` and its run cache).

For a small study only: each series' case - with its overrides, its conditions and the study's current model
(mechanisms and free scales, as the fast path builds them) - is run through the chain with its closure
pressures set to the series' measured ones, in a run directory per series (default ``<study dir>/runs/<series>``;
every stage is content-hashed there, so a rerun is served from the cache and a model variant that leaves a
series' case unchanged reuses its stages). The run's SI summary (:func:`proppant_wf.results.summary.summarize`:
the aperture and the lattice-Boltzmann conductivity at each closure step) gives a
:class:`~proppant_wf.models.prediction.Prediction` of fidelity ``full`` that takes the place of the fast model's;
the residual and failure analysis is the same.

What the chain represents (:func:`proppant_wf.mechanisms.in_solver_chain`): ``embedment`` intrinsically (Hertz
contacts with the rock's modulus, the FE plates when coupled) and every mechanism that declares chain hooks
(``softening``: the rock modulus at the series' soak time), which ``pipeline.run`` applies at their call
sites; the free scale ``rock_modulus_scale`` multiplies the rock's modulus. Every other mechanism in the
model is left out of the chain's case and
reported as "not in the solver chain yet - fast model only"; ``conductivity_scale`` (a factor on the fast
model's Kozeny-Carman) is not applied to the lattice-Boltzmann flow, and says so.

Cost: one *solver run* is one DEM step of one series' case (coupled to the FE plates when the case says so,
and its flow solve): one per closure pressure, and, where a mechanism of the model acts on time at pressure in
the chain (creep) and the series has measured times at pressure (the case's ``hold:``), one more per closure
pressure and time. A request that needs more than ``max_runs`` of them (``DEFAULT_MAX_RUNS``;
``--max-solver-runs``) is refused before anything runs.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from proppant_wf import case as case_mod
from proppant_wf import mechanisms as mech_mod
from proppant_wf.case import Case, CaseError, materials, units
from proppant_wf.evidence.calibrate import model_state, series_mechanisms, series_residuals
from proppant_wf.evidence.diagnose import BIC_THRESHOLD
from proppant_wf.evidence.measurements import Series, Study, StudyError
from proppant_wf.mechanisms import hooks
from proppant_wf.models.prediction import Prediction
from proppant_wf.results.summary import RunSummary, summarize
from proppant_wf.workflow import pipeline

DEFAULT_MAX_RUNS = 12
MAX_RUNS_LIMIT = 10_000
#: A model as the chain gets it: ``(mechanisms {name: params}, free scales {name: value})``.
Model = tuple[dict[str, dict[str, float]], dict[str, float]]

# why a built-in is not in the chain yet (a plugin without chain hooks gets the generic line)
NOT_IN_CHAIN_WHY: dict[str, str] = {}  # every built-in is in the chain now
FAST_ONLY_SCALES = {
    "conductivity_scale": "a factor on the fast model's Kozeny-Carman; the lattice-Boltzmann flow is not scaled",
}


def not_in_chain_line(name: str) -> str:
    """The one line that says a mechanism is in the fast model only (and why, for a built-in)."""
    why = NOT_IN_CHAIN_WHY.get(name)
    return f"{name}: not in the solver chain yet — fast model only" + (f" ({why})" if why else "")


def run_pressures(series: Series) -> list[float]:
    """The distinct measured closure pressures of a series (Pa, increasing): the chain's closure steps."""
    return sorted({float(p) for p in series.data.pressure})


def series_steps(series: Series, model: Model, index: int = 0) -> tuple[int, int]:
    """(closure pressures, DEM steps at each) the chain runs for ``series`` under ``model``: each pressure is
    loaded, then held again at each of the series' times at pressure when a mechanism in the chain acts on
    them (``hold_material``: creep), as ``pipeline.run`` does (``dem-<p>-t<k>``)."""
    case, info = chain_case(series, *model, index)
    held = case.hold and mech_mod.chain_plan(case, "refuse", info["mechanisms"]).at(hooks.HOLD)
    return len(case.closure_pressures), 1 + len(case.hold) if held else 1


def _models(study: Study, variants: int | list[Model]) -> list[Model]:
    """The models of a request: given, or ``variants`` times the study's current one."""
    if isinstance(variants, int):
        mechs, scales, _ = model_state(study)
        return [(mechs, scales)] * variants
    return list(variants)


def _steps(study: Study, models: list[Model]) -> list[list[tuple[int, int]]]:
    """:func:`series_steps` of every series (inner) under every model (outer)."""
    return [[series_steps(s, m, i) for i, s in enumerate(study.series)] for m in models]


def count_runs(study: Study, variants: int | list[Model] = 1) -> int:
    """Solver runs (DEM steps, holds included, x series x models) a full-fidelity request needs; ``variants``:
    the models (default: the study's current one), or how many times the current one."""
    return sum(p * k for per_model in _steps(study, _models(study, variants)) for p, k in per_model)


def check_max_runs(max_runs: int) -> None:
    """Refuse (one line) a ``--max-solver-runs`` that is not an integer from 1 to ``MAX_RUNS_LIMIT``."""
    if isinstance(max_runs, bool) or not isinstance(max_runs, int) or not 1 <= max_runs <= MAX_RUNS_LIMIT:
        raise StudyError(f"--max-solver-runs: {max_runs!r} is out of range; allowed integers 1 to {MAX_RUNS_LIMIT}")


def check_budget(study: Study, variants: int | list[Model], max_runs: int, command: str) -> int:
    """Refuse (one line, :class:`StudyError`) a request of more than ``max_runs`` solver runs; return the count
    (``variants`` as :func:`count_runs` takes it)."""
    check_max_runs(max_runs)
    steps = _steps(study, _models(study, variants))
    need = sum(p * k for per_model in steps for p, k in per_model)
    if need > max_runs:
        terms = [" + ".join(f"{p}x{k}" if k > 1 else f"{p}" for p, k in per_model) for per_model in steps]
        if len(steps) == 1:
            what = terms[0]
        elif len(set(terms)) == 1:
            what = f"{len(steps)} model variants x ({terms[0]})"
        else:  # a variant that holds (creep) runs more steps than one that does not
            what = f"{len(steps)} model variants: " + " + ".join(f"({t})" for t in terms)
        held = any(k > 1 for per_model in steps for _, k in per_model)
        unit = "closure steps (PxK: P pressures, each loaded and then held at K-1 times)" if held else \
            "closure pressures"
        raise StudyError(f"--fidelity full: {command} needs {need} solver runs ({what} {unit} of "
                         f"{len(study.series)} series); the limit is {max_runs} (raise it with --max-solver-runs, "
                         f"up to {MAX_RUNS_LIMIT})")
    return need


def _rock_source(rock: materials.Rock) -> dict[str, Any]:
    """The ``rock:`` section that reproduces ``rock`` (its preset, if any, and every property, in SI)."""
    out: dict[str, Any] = {}
    if rock.name in materials.ROCKS:
        out["preset"] = rock.name
    out |= {"youngs_modulus": f"{rock.youngs_modulus!r} Pa", "poisson_ratio": rock.poisson_ratio,
            "cohesion": f"{rock.cohesion!r} Pa", "friction_angle": f"{rock.friction_angle!r} deg",
            "tensile_strength": f"{rock.tensile_strength!r} Pa"}
    return out


def _measured_case(series: Series, where: str) -> Case:
    """The series' case, as the study loaded it, at the series' distinct measured closure pressures.

    The pressures get the case's own checks of ``closure_pressures`` (range, order) and of the seating
    pressure below the first one; the case is not rebuilt from its YAML.
    """
    given = [f"{p!r} Pa" for p in run_pressures(series)]
    try:
        pressures = case_mod._pressures(given)
        if series.case.dem.seating_pressure >= pressures[0]:
            raise CaseError(f"dem.seating_pressure: {series.case.dem.seating_pressure / 1e6:g} MPa must be below "
                            f"the first closure pressure ({pressures[0] / 1e6:g} MPa)")
        # the measured times at pressure become the case's hold: (creep re-holds the DEM at each)
        hold = case_mod._hold([f"{t!r} h" for t in sorted({float(t) for t in series.data.time_h if t > 0})])
    except CaseError as exc:
        raise StudyError(f"{where}: --fidelity full runs the measured closure pressures: {exc}") from None
    return dataclasses.replace(series.case, name=series.name, closure_pressures=pressures, mechanisms={}, hold=hold)


def _chain_source(series: Series, case: Case) -> dict[str, Any]:
    """The YAML of the chain's case (provenance in ``results.h5``): the series' case file with the measured
    pressures, no ``mechanisms:`` (their effects are in the inputs) and the changed rock and grain moduli."""
    source = copy.deepcopy(series.case.source)
    source["name"] = case.name
    source["closure_pressures"] = [f"{p!r} Pa" for p in case.closure_pressures]
    source["hold"] = [f"{t!r} s" for t in case.hold]
    source.pop("mechanisms", None)
    if case.rock != series.case.rock:
        source["rock"] = _rock_source(case.rock)
    for attr in ("youngs_modulus", "poisson_ratio"):
        if getattr(case.proppant, attr) != getattr(series.case.proppant, attr):
            prop = source.get("proppant", {})
            prop = {"type": prop} if isinstance(prop, str) else dict(prop)
            prop[attr] = f"{getattr(case.proppant, attr)!r} Pa" if attr == "youngs_modulus" \
                else getattr(case.proppant, attr)
            source["proppant"] = prop
    return source


def chain_case(series: Series, mechs: dict[str, dict[str, float]], scales: dict[str, float] | None = None,
               index: int = 0) -> tuple[Case, dict[str, Any]]:
    """The case the chain runs for ``series`` under the model (``mechs``, ``scales``), and what was done.

    Returns ``(case, info)``: the case with the mechanisms' case and material hooks applied; info:
    ``mechanisms`` (``[(mechanism, params)]`` in the chain, whose other hooks ``pipeline.run`` calls during the
    run), ``applied`` (their names), ``not_in_chain`` (lines for the others), ``notes`` (scales not applied),
    ``rock_youngs_modulus`` (Pa).
    """
    scales = scales or {}
    where = f"series[{index}] ({series.name})"
    case = _measured_case(series, where)
    applied, missing, notes, chained = [], [], [], []
    scale = float(scales.get("rock_modulus_scale", 1.0))
    if scale != 1.0:
        case = mech_mod.case_with_material(case, {"rock_youngs_modulus": case.rock.youngs_modulus * scale})
        applied.append(f"rock_modulus_scale = {scale:.4g}")
    for name, value in scales.items():
        if name in FAST_ONLY_SCALES and float(value) != 1.0:
            notes.append(f"{name} = {float(value):.4g} not applied: {FAST_ONLY_SCALES[name]}")
    for mech, params in series_mechanisms(series, mechs):
        params = dict(params)
        for prm in mech.parameters:
            if prm.condition and prm.name in series.conditions:
                params[prm.name] = series.conditions[prm.name]
        if not mech_mod.in_solver_chain(mech):
            missing.append(not_in_chain_line(mech.name))
            continue
        refusal = _chain_refusal(case, mech, params)
        if refusal is not None:  # in the chain, but not on this series' case (plasticity between rigid plates)
            missing.append(f"{mech.name}: not run through the chain for this series — {refusal}")
            continue
        chained.append((mech, params))
        applied.append(mech.name)
    case = mech_mod.ChainPlan(tuple(chained)).apply_to_case(case)  # their case and material hooks
    if not case.rock.youngs_modulus > 0 or not math.isfinite(case.rock.youngs_modulus):
        raise StudyError(f"{where}: rock.youngs_modulus {case.rock.youngs_modulus!r} Pa after the model's "
                         f"mechanisms; must be a finite number > 0")
    case = dataclasses.replace(case, mechanisms={}, source=_chain_source(series, case))
    return case, {"mechanisms": chained, "applied": applied, "not_in_chain": missing, "notes": notes,
                  "rock_youngs_modulus": case.rock.youngs_modulus}


def _chain_refusal(case: Case, mech: mech_mod.Mechanism, params: dict[str, float]) -> str | None:
    """Why the chain cannot run ``mech`` on ``case`` (:func:`proppant_wf.mechanisms.chain_plan`'s one line,
    without its field prefix), or None."""
    try:
        mech_mod.chain_plan(case, "refuse", [(mech, params)])
        mech.apply_to_case(case, params)  # plasticity refuses rigid plates there
    except CaseError as exc:
        return str(exc).split(": ", 1)[-1]
    return None


def chain_prediction(series: Series, summary: RunSummary, run: dict[str, Any] | None = None) -> Prediction:
    """The chain's prediction at the series' measurement points, from the run's SI summary: each point takes
    the closure step at its pressure and, of those, at its time at pressure (NaN conductivity where the run had
    no flow stage)."""
    d = series.data
    hold = np.asarray(getattr(summary, "hold_time", np.zeros(len(summary))), dtype=float)
    idx = np.zeros(len(d.pressure), dtype=int)
    for i, (p, t) in enumerate(zip(d.pressure, d.time_h * 3600.0, strict=True)):
        gap = np.abs(summary.closure_pressure - p)
        steps = np.flatnonzero(gap == gap.min())
        idx[i] = steps[int(np.argmin(np.abs(hold[steps] - t)))]

    def at(values: np.ndarray) -> np.ndarray:
        """The values of the closure steps at the measurement points."""
        return np.asarray(values, dtype=float)[idx]

    none = np.full(idx.size, np.nan)  # what the chain does not compute
    return Prediction(fidelity="full", pressure=d.pressure, time=d.time_h * 3600.0, width=at(summary.aperture),
                      initial_width=float(summary.initial_aperture[0]) if len(summary) else float("nan"),
                      conductivity=at(summary.conductivity), permeability=at(summary.permeability),
                      porosity=at(summary.porosity), embedment=none, embedment_depth=at(summary.embedment_depth),
                      crushed=none.copy(), plate_compression=at(summary.transducer_width - summary.aperture),
                      run=run or {})


def _chain_warnings(series: Series, summary: RunSummary) -> list[str]:
    """What the run did not achieve: DEM steps that did not hold, a coupling that did not converge, a flow
    stage that did not run where the series has measured conductivities."""
    out = []
    pressures = units.convert(summary.closure_pressure, "MPa", "pressure").tolist()
    for p, held, converged in zip(pressures, summary.quasi_static, summary.coupling_converged, strict=True):
        if not held:
            out.append(f"{series.name} at {p:g} MPa: the DEM step did not hold quasi-statically within "
                       f"dem.max_steps")
        if summary.coupled and not converged:
            out.append(f"{series.name} at {p:g} MPa: the rock-plate coupling did not converge")
    if series.data.has_conductivity and not summary.has_flow:
        out.append(f"{series.name}: the case's flow stage is off (flow.enabled: false); "
                   f"its conductivity is not compared")
    return out


def _steps_log(summary: RunSummary) -> list[dict[str, Any]]:
    """The run's closure steps for the JSON log, in the units of the report (MPa, mm, mD*ft)."""
    columns = zip(units.convert(summary.closure_pressure, "MPa", "pressure").tolist(),
                  units.convert(summary.aperture, "mm", "length").tolist(),
                  units.convert(summary.conductivity, "mD*ft", "conductivity").tolist(),
                  np.asarray(summary.quasi_static, dtype=bool).tolist(), strict=True)
    return [{"closure_pressure_MPa": p, "width_mm": w, "conductivity_mD_ft": k, "quasi_static": q}
            for p, w, k, q in columns]


class ChainPredictor:
    """Predictions of the solver chain for the series of a study, each run in ``runs/<series>``."""

    def __init__(self, study: Study | None, runs: Path | None = None,
                 progress: pipeline.Progress | None = None) -> None:
        self.study = study  # None: only predict() (then runs must be given)
        self.runs = Path(runs) if runs is not None else study.path.parent / "runs"
        self.progress = progress
        self.log: list[dict[str, Any]] = []

    def run_case(self, case: Case, out: Path, mechanisms: list | None = None) -> tuple[RunSummary, bool]:
        """Run ``case`` in ``out`` through ``pipeline.run`` with ``mechanisms`` (``[(mechanism, params)]``, whose
        case and material hooks are already in ``case``): (the run's SI summary, every stage cached)."""
        progress = self.progress or pipeline.Progress(quiet=True)
        progress.note(f"{case.name}: {len(case.closure_pressures)} closure pressures through the solver chain "
                      f"in {out}")
        # one stage store for every series: series whose cases agree (two soak times of a model without
        # softening) share their stages
        run = pipeline.run(case, out, progress, stage_store=self.runs / ".stages", views=False,
                           mechanisms=list(mechanisms or []), case_hooks_applied=True)
        return summarize(run), all(r.cached for r in run.records)

    def __call__(self, series: Series, mechs: dict[str, dict[str, float]],
                 scales: dict[str, float] | None = None, seed: int | None = None) -> Prediction:
        """The chain's prediction of ``series`` under the model; ``seed``: the pack's (``dem.seed``) instead of
        the case's, for another draw of the same pack (the corrected model's pack-draw uncertainty)."""
        return self.predict(series, self.study.series.index(series), mechs, scales, seed)

    def predict(self, series: Series, index: int, mechs: dict[str, dict[str, float]],
                scales: dict[str, float] | None = None, seed: int | None = None) -> Prediction:
        """:meth:`__call__` for a series that need not belong to the predictor's study (``index`` names it in
        messages): a chain-made study's series before its data exist (evidence/synth.py)."""
        case, info = chain_case(series, mechs, scales, index)
        out = self.runs / series.name
        mechanisms = info["mechanisms"]
        if seed is not None and seed != case.dem.seed:  # another draw: its own run folder (results.csv)
            mechanisms = redrawn(mechanisms, seed - case.dem.seed)
            source = dict(case.source, dem={**case.source.get("dem", {}), "seed": seed})
            case = dataclasses.replace(case, dem=dataclasses.replace(case.dem, seed=seed), source=source)
            out = self.runs / f"{series.name}.seed{seed}"
        t0 = time.perf_counter()
        summary, cached = self.run_case(case, out, mechanisms)
        seconds = time.perf_counter() - t0
        entry = {"series": series.name, "run_dir": str(out), "pack_seed": case.dem.seed, "solver_runs": len(summary),
                 "seconds": round(seconds, 2), "cached": cached,
                 "rock_youngs_modulus_GPa": units.convert(case.rock.youngs_modulus, "GPa", "pressure"),
                 "coupled": summary.coupled, "applied": info["applied"], "not_in_chain": info["not_in_chain"],
                 "notes": info["notes"] + _chain_warnings(series, summary), "steps": _steps_log(summary)}
        self.log.append(entry)
        return chain_prediction(series, summary, entry)


def redrawn(mechanisms: list, offset: int) -> list:
    """The mechanisms of another draw of the specimen, ``offset`` pack seeds on: a random realisation that a
    mechanism owns (its ``seed``: the crushing strengths of the grains) is drawn anew with the pack, so that the
    pack-draw spread holds the strengths' spread too; the draw of offset 0 is the case's own."""
    return [(m, params | {"seed": float((int(params["seed"]) + offset) % 10**9)}) if "seed" in params and offset
            else (m, params) for m, params in mechanisms]


def summary(log: list[dict[str, Any]]) -> dict[str, Any]:
    """What the chain did for one model, from a predictor's log: per series and the union of the notes."""
    lines: list[str] = []
    for e in log:
        for line in [*e["not_in_chain"], *e["notes"]]:
            if line not in lines:
                lines.append(line)
    return {"series": log, "solver_runs": sum(e["solver_runs"] for e in log),
            "seconds": round(sum(e["seconds"] for e in log), 2), "cached": all(e["cached"] for e in log),
            "fast_model_only": lines}


def evaluate(study: Study, mechs: dict[str, dict[str, float]], scales: dict[str, float] | None,
             predictor: ChainPredictor) -> dict[str, Any]:
    """chi^2, points and rmse of one model through the chain (points the chain predicts)."""
    start = len(predictor.log)
    chi2, n = 0.0, 0
    for s in study.series:
        rw, rk = series_residuals(s, predictor(s, mechs, scales))
        for r in (rw, rk):
            r = r[np.isfinite(r)]
            chi2 += float(r @ r)
            n += r.size
    return {"chi2": chi2, "n": n, "rmse": math.sqrt(chi2 / max(1, n)), **summary(predictor.log[start:])}


def diagnose_full(study: Study, fast_result: dict[str, Any], max_runs: int = DEFAULT_MAX_RUNS,
                  runs: Path | None = None, progress: pipeline.Progress | None = None) -> dict[str, Any]:
    """Confirm the fast model's diagnosis on the full model.

    Candidates: the verdict, or both candidates of an ambiguity, or - with a null verdict - the best-ranked
    one. The fast-fit model without and with each candidate (at the fast fit's parameters) goes through the
    chain; a candidate is confirmed when it is warranted on the full model too
    (Delta BIC_full = chi2_full_after - chi2_full_before + k ln n < ``BIC_THRESHOLD``); a null verdict is
    confirmed when the best-ranked candidate is not. Candidates the chain cannot represent are reported so.
    """
    fits = fast_result["fits"]
    before = fast_result["before"]
    if fast_result["verdict"]:
        chosen = [fast_result["verdict"]]
    elif fast_result["ambiguous"]:
        chosen = list(fast_result["ambiguous"]["candidates"])
    else:
        chosen = [fast_result["ranking"][0]["mechanism"]] if fast_result["ranking"] else []
    in_chain = [c for c in chosen if mech_mod.in_solver_chain(mech_mod.get(c))]
    models = [(before.mechanisms, before.scales)] + [(fits[c].mechanisms, fits[c].scales) for c in in_chain]
    need = check_budget(study, models, max_runs, "diagnose")
    predictor = ChainPredictor(study, runs, progress)
    base = evaluate(study, before.mechanisms, before.scales, predictor)
    candidates = []
    for name in chosen:
        row = next(r for r in fast_result["ranking"] if r["mechanism"] == name)
        entry: dict[str, Any] = {"mechanism": name, "fast_delta_bic": row["delta_bic"],
                                 "fast_warranted": row["warranted"], "parameters": row["parameters"]}
        if name not in in_chain:
            entry |= {"in_solver_chain": False, "confirmed": None, "message": not_in_chain_line(name)}
            candidates.append(entry)
            continue
        after = evaluate(study, fits[name].mechanisms, fits[name].scales, predictor)
        k = len(mech_mod.get(name).fitted)
        dbic = after["chi2"] - base["chi2"] + k * math.log(max(1, after["n"]))
        warranted = bool(dbic < BIC_THRESHOLD)
        confirmed = warranted if fast_result["verdict"] or fast_result["ambiguous"] else not warranted
        entry |= {"in_solver_chain": True, "rmse_before": base["rmse"], "rmse_after": after["rmse"],
                  "chi2_before": base["chi2"], "chi2_after": after["chi2"], "n": after["n"],
                  "delta_bic": dbic, "warranted": warranted, "confirmed": confirmed, "chain": after,
                  "message": (f"{name}: full-model rmse {base['rmse']:.3g} -> {after['rmse']:.3g}, chi2 "
                              f"{base['chi2']:.4g} -> {after['chi2']:.4g} over {after['n']} points "
                              f"(Delta BIC {dbic:.1f}): "
                              + ("confirms" if confirmed else "does not confirm") + " the fast model's "
                              + (f"verdict ({fast_result['verdict']})" if fast_result["verdict"] else
                                 "null verdict" if not fast_result["ambiguous"] else "candidate"))}
        candidates.append(entry)
    if not chosen:
        message = "no candidate to confirm"
    else:
        message = "; ".join(c["message"] for c in candidates)
    return {"fidelity": "full", "solver_runs_planned": need, "before": base, "candidates": candidates,
            "confirmed": (all(c["confirmed"] for c in candidates if c["confirmed"] is not None)
                          if any(c["confirmed"] is not None for c in candidates) else None),
            "message": message}
