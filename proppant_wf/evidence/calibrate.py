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
from scipy.linalg import solve_triangular
from scipy.optimize import least_squares

from proppant_wf import mechanisms as mech_mod
from proppant_wf.evidence.measurements import FREE_PARAMETERS, FREE_PLAUSIBLE, Series, Study
from proppant_wf.models import fast

START_FRACTIONS = (0.25, 0.75)
#: A fitted value within this fraction of its prior range (log-range for log priors) of a bound is "at its bound".
BOUND_FRACTION = 0.01
#: A parameter whose 2-sigma interval (4 sigma wide) would span more than this fraction of its prior range, or
#: over whose whole range the linearised misfit changes by less than FLAT_CHI**2, is "not identified".
UNIDENTIFIED_FRACTION = 0.5
FLAT_CHI = 1.0


@dataclass
class FitResult:
    mechanisms: dict[str, dict[str, float]]
    scales: dict[str, float]
    chi2: float
    n: int
    k: int
    intervals: dict[str, tuple[float, float, float]] = field(default_factory=dict)  # key -> (value, lo, hi)
    sigmas: dict[str, float] = field(default_factory=dict)
    # key -> "at its upper bound", "not identified: ...", "implausible: ..." (after a bound flag: "...; implausible")
    flags: dict[str, str] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)  # what the corrected model's refreshes did (evidence/corrected.py)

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
    """Standardized residuals (width, log conductivity), NaN where not measured.

    With the prediction's own covariance (the corrected model's discrepancy term, correlated over the points)
    they are decorrelated: ``L^-1 e`` with ``L L^T`` = the measurements' variances + the model's covariance,
    in the points' order (each residual is then the one-step-ahead innovation of its point); the sum of their
    squares is the Gaussian misfit ``e^T C^-1 e``. Without one, ``e / sigma`` point by point."""
    d = series.data
    rw = _decorrelated(pred.width - d.width, d.sigma_width, pred.width_covariance)
    rk = _decorrelated(np.log(pred.conductivity) - np.log(d.conductivity), d.sigma_conductivity / d.conductivity,
                       pred.log_conductivity_covariance)
    return rw, rk


def _decorrelated(error: np.ndarray, sigma: np.ndarray, covariance: np.ndarray | None) -> np.ndarray:
    """``error / sigma``, or ``L^-1 error`` over the finite points when the model has a covariance."""
    if covariance is None:
        return error / sigma
    out = np.full(error.shape, np.nan)
    ok = np.isfinite(error) & np.isfinite(sigma)
    if ok.any():
        c = np.diag(sigma[ok] ** 2) + covariance[np.ix_(ok, ok)]
        out[ok] = solve_triangular(np.linalg.cholesky(c), error[ok], lower=True)
    return out


def residuals(study: Study, mechs, scales, predict=None) -> np.ndarray:
    """The standardized residuals of every measured point; ``predict(series, mechs, scales)`` gives the
    predictions (default the fast model, :func:`predict_series`)."""
    predict = predict or predict_series
    out = []
    for s in study.series:
        rw, rk = series_residuals(s, predict(s, mechs, scales))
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


def fit_spaces(study: Study, mechs, fit_names):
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
        starts=START_FRACTIONS, max_nfev: int = 60, predict=None) -> FitResult:
    """Fit the fitted parameters of ``fit_names`` and the study's free parameters; ``predict`` as
    :func:`residuals` takes it."""
    mechs = {k: dict(v) for k, v in mechs.items()}
    for name in fit_names:
        if name not in mechs:
            mechs[name] = mech_mod.get(name).defaults()
    scales = dict(scales)
    coords = fit_spaces(study, mechs, fit_names)
    n = study.n_points
    if not coords:
        r = residuals(study, mechs, scales, predict)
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
        return residuals(study, mechs, scales, predict)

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
    r = residuals(study, mechs, scales, predict)
    result = FitResult(mechs, scales, float(r @ r), n, len(coords))
    _intervals(result, coords, best.x, best.jac, lo, hi)
    _plausibility(result, study)
    return result


def _plausibility(result: FitResult, study: Study) -> None:
    """Add each fitted parameter's ``implausible: ...`` flag (a mechanism's plausible range for the study's
    specimens; a free scale's :data:`FREE_PLAUSIBLE`) after its identification flag; a parameter the data
    leave free has no value to judge."""
    cases = [s.case for s in study.series]
    for key, (value, _lo, _hi) in result.intervals.items():
        name, _, pname = key.partition(".")
        known = result.flags.get(key, "")
        if known.startswith("not identified"):
            continue
        flag = mech_mod.get(name).implausibility(pname, value, cases) if pname else \
            mech_mod.implausible_flag(key, value, FREE_PLAUSIBLE[key])
        if flag:
            result.flags[key] = f"{known}; {flag}" if known else flag


def split_flag(flag: str) -> tuple[str, str]:
    """A parameter's flag as (identification part, plausibility part): ``("at its upper bound",
    "implausible: ...")``; either may be ``""``."""
    if flag.startswith(mech_mod.IMPLAUSIBLE):
        return "", flag
    head, sep, tail = flag.partition("; " + mech_mod.IMPLAUSIBLE)
    return head, (mech_mod.IMPLAUSIBLE + tail) if sep else ""


def _intervals(result: FitResult, coords: list, x: np.ndarray, jac: np.ndarray, lo: np.ndarray,
               hi: np.ndarray) -> None:
    """2-sigma intervals from cov = (J^T J)^-1, cut to the prior bounds, and the flags of
    :func:`identification`; a parameter the data do not constrain is left out of the inversion (its interval
    is its whole prior range) so that it does not spoil the others'."""
    width = hi - lo
    flat = np.linalg.norm(jac, axis=0) * width < FLAT_CHI
    sig = np.full(x.size, np.inf)
    keep = np.flatnonzero(~flat)
    if keep.size:
        Jk = jac[:, keep]
        cov = np.linalg.pinv(Jk.T @ Jk)
        sig[keep] = np.sqrt(np.clip(np.diag(cov), 0, None))
    for i, ((key, *_r, log), xv, sv) in enumerate(zip(coords, x, sig, strict=True)):
        flag = identification(float(xv), float(sv), float(lo[i]), float(hi[i]), bool(flat[i]))
        a, b = (lo[i], hi[i]) if flag.startswith("not identified") else \
            (max(lo[i], xv - 2 * sv), min(hi[i], xv + 2 * sv))
        back = math.exp if log else float
        result.intervals[key] = (back(xv), back(a), back(b))
        result.sigmas[key] = float(sv)
        if flag:
            result.flags[key] = flag


def identification(x: float, sigma: float, lo: float, hi: float, flat: bool = False) -> str:
    """What a fit says of one parameter (in its fitted scale, log for log priors): ``""`` when it is
    identified inside its prior; ``"not identified: <reason>"`` when the data do not constrain it (the misfit
    hardly changes over its whole prior range, or its 2-sigma interval spans most of that range); else
    ``"at its lower/upper bound"`` when it ends within :data:`BOUND_FRACTION` of the range from a bound."""
    width = hi - lo
    if flat:
        return "not identified: the misfit changes by less than 1 over its whole prior range (zero curvature)"
    if not math.isfinite(sigma) or 4 * sigma > UNIDENTIFIED_FRACTION * width:
        share = 4 * sigma / width
        share = f"{share:.0%} of its prior range" if share <= 1 else "more than its whole prior range"
        return f"not identified: its 2-sigma interval would span {share}"
    if x - lo <= BOUND_FRACTION * width:
        return "at its lower bound"
    if hi - x <= BOUND_FRACTION * width:
        return "at its upper bound"
    return ""


# --- the ledger ---------------------------------------------------------------------------------------

def read_ledger(study: Study) -> list[dict[str, Any]]:
    if not study.ledger_path.exists():
        return []
    return json.loads(study.ledger_path.read_text())


def _entry(label: str, res: FitResult, seconds: float, fidelity: str = "fast") -> dict[str, Any]:
    params = {}
    for key, (v, lo, hi) in res.intervals.items():
        name, _, pname = key.partition(".")
        p = mech_mod.get(name).parameter(pname) if pname else None
        show = p.format if p is not None else (lambda x: f"{x:.4g}")  # a free scale: a plain number
        flag = res.flags.get(key, "")
        ident, implausible = split_flag(flag)
        # a parameter the data leave free gets its reason, not an interval; one at a bound or outside its
        # plausible range says so by its value
        interval = flag if flag.startswith("not identified") else f"{show(lo)} to {show(hi)}"
        shown = [ident if ident.startswith("at its") else "",
                 mech_mod.IMPLAUSIBLE + ": " + implausible.split(" is ", 1)[1] if implausible else ""]
        display = show(v) + "".join(f" ({part})" for part in shown if part)
        params[key] = {"value": v, "low": lo, "high": hi, "unit": p.unit if p is not None else "",
                       "display": display, "interval": interval, "flag": flag}
    return {"version": label, "mechanisms": res.mechanisms, "scales": res.scales, "parameters": params,
            "chi2": res.chi2, "n": res.n, "k": res.k, "dof": res.dof, "reduced_chi2": res.reduced_chi2,
            "rmse": res.rmse, "fit_seconds": round(seconds, 3), "time": time.strftime("%Y-%m-%dT%H:%M:%S"),
            "fidelity": fidelity, "notes": list(res.notes)}


def baseline_entry(study: Study, fit_fn=fit, fidelity: str = "fast") -> dict[str, Any]:
    """The ledger's first entry: the study's own model as given (``fit_fn`` as :func:`calibrate` takes it)."""
    mechs = {k: dict(v) for k, v in study.model.items()}
    scales = {name: FREE_PARAMETERS[name][1] for name in study.free}
    t0 = time.perf_counter()
    res = fit_fn(study, mechs, scales, [])
    return _entry("baseline: " + ("+".join(["embedment", *mechs]) or "embedment"), res, time.perf_counter() - t0,
                  fidelity)


def calibrate(study: Study, add: str, write: bool = True, fit_fn=fit,
              fidelity: str = "fast") -> tuple[FitResult, list[dict[str, Any]]]:
    """Add mechanism ``add`` to the study's model, refit all its fitted parameters, append to the ledger.

    ``fit_fn(study, mechs, scales, fit_names)`` fits (default the fast model's :func:`fit`; the corrected
    model's moves its chain correction with the fit); ``fidelity`` is recorded in the ledger's entries."""
    mech = mech_mod.get(add)
    if mech.always_on:
        from proppant_wf.case import CaseError

        raise CaseError(f"--add: {add!r} is always on; add one of {', '.join(mech_mod.catalogue())}")
    mechs, scales, ledger = model_state(study)
    if not ledger:
        ledger = [baseline_entry(study, fit_fn, fidelity)]
    fit_names = [n for n in mechs if mech_mod.get(n).fitted] + ([add] if add not in mechs else [])
    t0 = time.perf_counter()
    res = fit_fn(study, mechs, scales, fit_names)
    ledger.append(_entry("+".join(["embedment", *res.mechanisms]), res, time.perf_counter() - t0, fidelity))
    if write:
        study.ledger_path.write_text(json.dumps(ledger, indent=1, default=float))
    return res, ledger
