"""Fitting the fast model to a study, and ``pwf calibrate --add NAME`` with the error ledger.

The misfit is chi^2 of the standardized residuals: width (model - measured)/sigma and log-conductivity
(ln K_model - ln K_measured)/(sigma_K/K_measured). Fits are bounded least squares (scipy's trust-region
reflective) in each parameter's prior scale (log for log-uniform priors), from a few starts; parameter
uncertainties come from the Jacobian, cov = (J^T J)^-1, reported as 2-sigma intervals.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import least_squares

from proppant_wf import mechanisms as mech_mod
from proppant_wf.evidence.measurements import FREE_PARAMETERS, Series, Study
from proppant_wf.models import fast

START_FRACTIONS = (0.25, 0.75)


@dataclass
class FitResult:
    mechanisms: dict[str, dict[str, float]]
    scales: dict[str, float]
    chi2: float
    n: int
    k: int
    intervals: dict[str, tuple[float, float, float]] = field(default_factory=dict)  # key -> (value, lo, hi)
    sigmas: dict[str, float] = field(default_factory=dict)

    @property
    def dof(self) -> int:
        return max(1, self.n - self.k)

    @property
    def reduced_chi2(self) -> float:
        return self.chi2 / self.dof

    @property
    def rmse(self) -> float:
        """RMS of the standardized residuals."""
        return math.sqrt(self.chi2 / max(1, self.n))


def series_mechanisms(series: Series, mechs: dict[str, dict[str, float]]):
    base = {m.name: (m, p) for m, p in mech_mod.resolve(series.case)}
    for name, params in mechs.items():
        m = mech_mod.get(name)
        merged = dict(base[name][1]) if name in base else m.defaults(series.case)
        merged.update(params)
        base[name] = (m, merged)
    return list(base.values())


def predict_series(series: Series, mechs: dict[str, dict[str, float]], scales: dict[str, float] | None = None,
                   pressure=None, time_h=None, conditions=None):
    d = series.data
    return fast.predict(series.case, d.pressure if pressure is None else pressure,
                        d.time_h if time_h is None else time_h, series_mechanisms(series, mechs),
                        series.conditions if conditions is None else conditions, scales or {})


def series_residuals(series: Series, pred) -> tuple[np.ndarray, np.ndarray]:
    """Standardized residuals (width, log conductivity), NaN where not measured."""
    d = series.data
    rw = (pred.width - d.width) / d.sigma_width
    rk = (np.log(pred.conductivity) - np.log(d.conductivity)) / (d.sigma_conductivity / d.conductivity)
    return rw, rk


def residuals(study: Study, mechs, scales) -> np.ndarray:
    out = []
    for s in study.series:
        rw, rk = series_residuals(s, predict_series(s, mechs, scales))
        out.append(rw[np.isfinite(rw)])
        out.append(rk[np.isfinite(rk)])
    r = np.concatenate(out)
    return np.where(np.isfinite(r), r, 1e6)


def model_state(study: Study) -> tuple[dict[str, dict[str, float]], dict[str, float], list[dict[str, Any]]]:
    """The study's current model: its mechanisms and scales after the ledger's latest entry."""
    ledger = read_ledger(study)
    mechs = {k: dict(v) for k, v in study.model.items()}
    scales = {name: FREE_PARAMETERS[name][1] for name in study.free}
    if ledger:
        last = ledger[-1]
        mechs = {k: dict(v) for k, v in last["mechanisms"].items()}
        scales.update(last.get("scales", {}))
    return mechs, scales, ledger


def _spaces(study: Study, mechs, fit_names):
    """Fitted coordinates: (key, lo, hi, log, setter-info)."""
    coords = []
    for name in fit_names:
        m = mech_mod.get(name)
        for p in m.fitted:
            lo, hi = p.bounds
            if p.log:
                lo = max(lo, 1e-12 * max(hi, 1.0))
            coords.append((f"{name}.{p.name}", name, p.name, lo, hi, p.log))
    for f in study.free:
        (lo, hi), _, log = FREE_PARAMETERS[f]
        coords.append((f, None, f, lo, hi, log))
    return coords


def fit(study: Study, mechs: dict[str, dict[str, float]], scales: dict[str, float], fit_names: list[str],
        starts=START_FRACTIONS, max_nfev: int = 60) -> FitResult:
    """Fit the fitted parameters of ``fit_names`` and the study's free parameters."""
    mechs = {k: dict(v) for k, v in mechs.items()}
    for name in fit_names:
        if name not in mechs:
            mechs[name] = mech_mod.get(name).defaults()
    scales = dict(scales)
    coords = _spaces(study, mechs, fit_names)
    n = study.n_points
    if not coords:
        r = residuals(study, mechs, scales)
        return FitResult(mechs, scales, float(r @ r), r.size, 0)

    lo = np.array([math.log(c[3]) if c[5] else c[3] for c in coords])
    hi = np.array([math.log(c[4]) if c[5] else c[4] for c in coords])

    def apply(x):
        for (_key, name, pname, *_rest), xv, log in zip(coords, x, [c[5] for c in coords], strict=True):
            v = math.exp(xv) if log else float(xv)
            if name is None:
                scales[pname] = v
            else:
                mechs[name][pname] = v

    def fun(x):
        apply(x)
        return residuals(study, mechs, scales)

    best = None
    free_start = np.array([math.log(FREE_PARAMETERS[c[2]][1]) if c[5] else FREE_PARAMETERS[c[2]][1]
                           for c in coords if c[1] is None])
    for frac in starts:
        x0 = lo + frac * (hi - lo)
        nf = free_start.size
        if nf:
            x0[-nf:] = free_start
        res = least_squares(fun, x0, bounds=(lo, hi), method="trf", x_scale="jac", max_nfev=max_nfev)
        if best is None or res.cost < best.cost:
            best = res
    apply(best.x)
    r = residuals(study, mechs, scales)
    result = FitResult(mechs, scales, float(r @ r), n, len(coords))
    J = best.jac
    try:
        cov = np.linalg.inv(J.T @ J)
        sig = np.sqrt(np.clip(np.diag(cov), 0, None))
    except np.linalg.LinAlgError:
        sig = np.full(len(coords), np.inf)
    for (key, *_r, log), xv, sv in zip(coords, best.x, sig, strict=True):
        if log:
            result.intervals[key] = (math.exp(xv), math.exp(xv - 2 * sv), math.exp(min(700.0, xv + 2 * sv)))
        else:
            result.intervals[key] = (float(xv), float(xv - 2 * sv), float(xv + 2 * sv))
        result.sigmas[key] = float(sv)
    return result


# --- the ledger ---------------------------------------------------------------------------------------

def read_ledger(study: Study) -> list[dict[str, Any]]:
    if not study.ledger_path.exists():
        return []
    return json.loads(study.ledger_path.read_text())


def _entry(label: str, res: FitResult, seconds: float) -> dict[str, Any]:
    params = {}
    for key, (v, lo, hi) in res.intervals.items():
        name, _, pname = key.partition(".")
        if pname:
            p = mech_mod.get(name).parameter(pname)
            params[key] = {"value": v, "low": lo, "high": hi, "unit": p.unit, "display": p.format(v),
                           "interval": f"{p.format(lo)} to {p.format(hi)}"}
        else:
            params[key] = {"value": v, "low": lo, "high": hi, "unit": "", "display": f"{v:.4g}",
                           "interval": f"{lo:.4g} to {hi:.4g}"}
    return {"version": label, "mechanisms": res.mechanisms, "scales": res.scales, "parameters": params,
            "chi2": res.chi2, "n": res.n, "k": res.k, "dof": res.dof, "reduced_chi2": res.reduced_chi2,
            "rmse": res.rmse, "fit_seconds": round(seconds, 3), "time": time.strftime("%Y-%m-%dT%H:%M:%S")}


def baseline_entry(study: Study) -> dict[str, Any]:
    mechs = {k: dict(v) for k, v in study.model.items()}
    scales = {name: FREE_PARAMETERS[name][1] for name in study.free}
    t0 = time.perf_counter()
    res = fit(study, mechs, scales, [])
    return _entry("baseline: " + ("+".join(["embedment", *mechs]) or "embedment"), res, time.perf_counter() - t0)


def calibrate(study: Study, add: str, write: bool = True) -> tuple[FitResult, list[dict[str, Any]]]:
    """Add mechanism ``add`` to the study's model, refit all its fitted parameters, append to the ledger."""
    mech = mech_mod.get(add)
    if mech.always_on:
        from proppant_wf.case import CaseError

        raise CaseError(f"--add: {add!r} is always on; add one of {', '.join(mech_mod.catalogue())}")
    mechs, scales, ledger = model_state(study)
    if not ledger:
        ledger = [baseline_entry(study)]
    fit_names = [n for n in mechs if mech_mod.get(n).fitted] + ([add] if add not in mechs else [])
    t0 = time.perf_counter()
    res = fit(study, mechs, scales, fit_names)
    ledger.append(_entry("+".join(["embedment", *res.mechanisms]), res, time.perf_counter() - t0))
    if write:
        study.ledger_path.write_text(json.dumps(ledger, indent=1, default=float))
    return res, ledger
