"""``--fidelity full``: the evidence loop through the solver chain (``pipeline.run`` and its run cache).

For a small study only: each series' case - with its overrides, its conditions and the study's current model
(mechanisms and free scales, as the fast path builds them) - is run through the chain with its closure
pressures set to the series' measured ones, in a run directory per series (default ``<study dir>/runs/<series>``;
every stage is content-hashed there, so a rerun is served from the cache and a model variant that leaves a
series' case unchanged reuses its stages). The run's aperture (``width_mm``) and lattice-Boltzmann conductivity
take the place of the fast model's predictions; the residual and failure analysis is the same.

What the chain represents (:func:`proppant_wf.mechanisms.in_solver_chain`): ``embedment`` intrinsically (Hertz
contacts with the rock's modulus, the FE plates when coupled) and every mechanism with an ``apply_to_case``
hook (``softening``: the rock modulus at the series' soak time); the free scale ``rock_modulus_scale``
multiplies the rock's modulus. Every other mechanism in the model is left out of the chain's case and
reported as "not in the solver chain yet - fast model only"; ``conductivity_scale`` (a factor on the fast
model's Kozeny-Carman) is not applied to the lattice-Boltzmann flow, and says so.

Cost: one *solver run* is one closure pressure of one series' case (a DEM step, coupled to the FE plates when
the case says so, and its flow solve). A request that needs more than ``max_runs`` of them
(``DEFAULT_MAX_RUNS``; ``--max-solver-runs``) is refused before anything runs.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from proppant_wf import mechanisms as mech_mod
from proppant_wf.case import units
from proppant_wf.evidence.calibrate import series_mechanisms, series_residuals
from proppant_wf.evidence.measurements import Series, Study, StudyError

DEFAULT_MAX_RUNS = 12
MAX_RUNS_LIMIT = 10_000
MDFT = units.UNITS["conductivity"]["mD*ft"]

# why a built-in is not in the chain yet (a plugin without apply_to_case gets the generic line)
NOT_IN_CHAIN_WHY = {
    "crushing": "the DEM does not replace crushed grains between load increments yet",
    "roughness": "the DEM and FE plates have flat faces; plate_geometry is not wired into the chain yet",
    "fines": "the flow stage does not apply fines to the pore space or the permeability yet",
    "plasticity": "the FE rock plates are linear elastic",
    "creep": "the chain has no time at pressure",
}
FAST_ONLY_SCALES = {
    "conductivity_scale": "a factor on the fast model's Kozeny-Carman; the lattice-Boltzmann flow is not scaled",
}


def not_in_chain_line(name: str) -> str:
    why = NOT_IN_CHAIN_WHY.get(name)
    return f"{name}: not in the solver chain yet — fast model only" + (f" ({why})" if why else "")


@dataclass
class ChainPrediction:
    """The chain's width and conductivity at each measurement point (NaN where the chain gives none)."""

    pressure: np.ndarray
    time: np.ndarray
    width: np.ndarray
    conductivity: np.ndarray
    initial_width: float
    embedment_depth: np.ndarray  # m, the paper's: width reduction (less the rigid-plate one for a multilayer)
    porosity: np.ndarray
    run: dict[str, Any] = field(default_factory=dict)


def run_pressures(series: Series) -> list[float]:
    """The distinct measured closure pressures of a series (Pa, increasing): the chain's closure steps."""
    return sorted({float(p) for p in series.data.pressure})


def count_runs(study: Study, variants: int = 1) -> int:
    """Solver runs (closure pressures x series x model variants) a full-fidelity request needs."""
    return variants * sum(len(run_pressures(s)) for s in study.series)


def check_budget(study: Study, variants: int, max_runs: int, command: str) -> int:
    """Refuse (one line, :class:`StudyError`) a request of more than ``max_runs`` solver runs."""
    if isinstance(max_runs, bool) or not isinstance(max_runs, int) or not 1 <= max_runs <= MAX_RUNS_LIMIT:
        raise StudyError(f"--max-solver-runs: {max_runs!r} is out of range; allowed integers 1 to {MAX_RUNS_LIMIT}")
    need = count_runs(study, variants)
    if need > max_runs:
        per = " + ".join(f"{len(run_pressures(s))}" for s in study.series)
        what = f"{variants} model variants x ({per})" if variants > 1 else per
        raise StudyError(f"--fidelity full: {command} needs {need} solver runs ({what} closure pressures of "
                         f"{len(study.series)} series); the limit is {max_runs} (raise it with --max-solver-runs, "
                         f"up to {MAX_RUNS_LIMIT})")
    return need


def _rock_source(rock) -> dict[str, Any]:
    from proppant_wf.case import materials

    out: dict[str, Any] = {}
    if rock.name in materials.ROCKS:
        out["preset"] = rock.name
    out |= {"youngs_modulus": f"{rock.youngs_modulus!r} Pa", "poisson_ratio": rock.poisson_ratio,
            "cohesion": f"{rock.cohesion!r} Pa", "friction_angle": f"{rock.friction_angle!r} deg",
            "tensile_strength": f"{rock.tensile_strength!r} Pa"}
    return out


def chain_case(series: Series, mechs: dict[str, dict[str, float]], scales: dict[str, float] | None = None,
               index: int = 0) -> tuple[Any, dict[str, Any]]:
    """The case the chain runs for ``series`` under the model (``mechs``, ``scales``), and what was done.

    Returns ``(case, info)``, info: ``applied`` (mechanisms in the chain), ``not_in_chain`` (lines for the
    others), ``notes`` (scales not applied), ``rock_youngs_modulus`` (Pa).
    """
    from proppant_wf import case as case_mod

    scales = scales or {}
    where = f"series[{index}] ({series.name})"
    data = copy.deepcopy(series.case.source)
    data["name"] = series.name
    data.pop("mechanisms", None)  # their effects are baked into the inputs below; the chain reads none
    data["closure_pressures"] = [f"{p!r} Pa" for p in run_pressures(series)]
    try:
        case = case_mod.from_dict(data)
    except case_mod.CaseError as exc:
        raise StudyError(f"{where}: --fidelity full runs the measured closure pressures: {exc}") from None
    applied, missing, notes = [], [], []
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
        new = mech.apply_to_case(case, params) if mech_mod.in_solver_chain(mech) else None
        if new is None:
            missing.append(not_in_chain_line(mech.name))
            continue
        case = new
        applied.append(mech.name)
    if not case.rock.youngs_modulus > 0 or not math.isfinite(case.rock.youngs_modulus):
        raise StudyError(f"{where}: rock.youngs_modulus {case.rock.youngs_modulus!r} Pa after the model's "
                         f"mechanisms; must be a finite number > 0")
    source = copy.deepcopy(case.source)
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
    case = dataclasses.replace(case, mechanisms={}, source=source)
    return case, {"applied": applied, "not_in_chain": missing, "notes": notes,
                  "rock_youngs_modulus": case.rock.youngs_modulus}


class ChainPredictor:
    """Predictions of the solver chain for the series of a study, each run in ``runs/<series>``."""

    def __init__(self, study: Study, runs: Path | None = None, progress=None) -> None:
        self.study = study
        self.runs = Path(runs) if runs is not None else study.path.parent / "runs"
        self.progress = progress
        self.log: list[dict[str, Any]] = []

    def run_case(self, case, out: Path) -> tuple[list[dict[str, Any]], bool, bool, bool]:
        """Run ``case`` in ``out`` through ``pipeline.run``: (results rows, all cached, coupled, flow ran)."""
        from proppant_wf import results
        from proppant_wf.workflow import pipeline

        progress = self.progress or pipeline.Progress(quiet=True)
        progress.note(f"{case.name}: {len(case.closure_pressures)} closure pressures through the solver chain "
                      f"in {out}")
        run = pipeline.run(case, out, progress)
        records = [run.pack, run.seating, *run.steps, *run.reference, *run.flow]
        return results.rows(run), all(r.cached for r in records), run.coupled, bool(run.flow)

    def __call__(self, series: Series, mechs, scales=None) -> ChainPrediction:
        index = self.study.series.index(series)
        case, info = chain_case(series, mechs, scales, index)
        out = self.runs / series.name
        t0 = time.perf_counter()
        rows, cached, coupled, has_flow = self.run_case(case, out)
        seconds = time.perf_counter() - t0
        step_p = np.array([r["closure_pressure_MPa"] * 1e6 for r in rows])
        width_s = np.array([r["width_mm"] * 1e-3 for r in rows])
        cond_s = np.array([float(r["conductivity_mD_ft"]) * MDFT for r in rows])
        emb_s = np.array([r["embedment_depth_mm"] * 1e-3 for r in rows])
        por_s = np.array([float(r["porosity"]) for r in rows])
        d = series.data
        idx = np.array([int(np.argmin(np.abs(step_p - p))) for p in d.pressure])
        warnings = []
        for r in rows:
            if not r["quasi_static"]:
                warnings.append(f"{series.name} at {r['closure_pressure_MPa']:g} MPa: the DEM step did not hold "
                                f"quasi-statically within dem.max_steps")
            if coupled and not r["coupling_converged"]:
                warnings.append(f"{series.name} at {r['closure_pressure_MPa']:g} MPa: the rock-plate coupling "
                                f"did not converge")
        if d.has_conductivity and not has_flow:
            warnings.append(f"{series.name}: the case's flow stage is off (flow.enabled: false); "
                            f"its conductivity is not compared")
        entry = {"series": series.name, "run_dir": str(out), "solver_runs": len(rows), "seconds": round(seconds, 2),
                 "cached": cached, "rock_youngs_modulus_GPa": case.rock.youngs_modulus / 1e9, "coupled": coupled,
                 "applied": info["applied"], "not_in_chain": info["not_in_chain"],
                 "notes": info["notes"] + warnings,
                 "steps": [{"closure_pressure_MPa": r["closure_pressure_MPa"], "width_mm": r["width_mm"],
                            "conductivity_mD_ft": r["conductivity_mD_ft"], "quasi_static": r["quasi_static"]}
                           for r in rows]}
        self.log.append(entry)
        return ChainPrediction(pressure=d.pressure, time=d.time_h * 3600.0, width=width_s[idx],
                               conductivity=cond_s[idx] if has_flow else np.full(d.pressure.size, np.nan),
                               initial_width=float(rows[0]["initial_width_mm"]) * 1e-3 if rows else float("nan"),
                               embedment_depth=emb_s[idx], porosity=por_s[idx], run=entry)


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


def evaluate(study: Study, mechs, scales, predictor: ChainPredictor) -> dict[str, Any]:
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


def diagnose_full(study: Study, fast_result: dict[str, Any], max_runs: int = DEFAULT_MAX_RUNS, runs=None,
                  progress=None) -> dict[str, Any]:
    """Confirm the fast model's diagnosis on the full model.

    Candidates: the verdict, or both candidates of an ambiguity, or - with a null verdict - the best-ranked
    one. The fast-fit model without and with each candidate (at the fast fit's parameters) goes through the
    chain; a candidate is confirmed when it is warranted on the full model too
    (Delta BIC_full = chi2_full_after - chi2_full_before + k ln n < ``BIC_THRESHOLD``); a null verdict is
    confirmed when the best-ranked candidate is not. Candidates the chain cannot represent are reported so.
    """
    from proppant_wf.evidence.diagnose import BIC_THRESHOLD

    fits = fast_result["fits"]
    before = fast_result["before"]
    if fast_result["verdict"]:
        chosen = [fast_result["verdict"]]
    elif fast_result["ambiguous"]:
        chosen = list(fast_result["ambiguous"]["candidates"])
    else:
        chosen = [fast_result["ranking"][0]["mechanism"]] if fast_result["ranking"] else []
    in_chain = [c for c in chosen if mech_mod.in_solver_chain(mech_mod.get(c))]
    need = check_budget(study, 1 + len(in_chain), max_runs, "diagnose")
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
