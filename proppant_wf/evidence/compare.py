"""``pwf compare``: the model against every measured series, and where it fails, in words.

Per series: standardized residuals of width and log-conductivity; the points and pressure ranges outside
+-2 sigma; a weighted slope of the residuals against closure pressure (t-test) and a runs test on their
signs (Wald-Wolfowitz, normal approximation); where both width and conductivity are measured, whether the
failure lies in the mechanics (width chi^2 test fails) or in the flow (conductivity fails at a width that
passes), at the ``SIGNIFICANCE`` level.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy import stats

from proppant_wf.evidence.calibrate import model_state, predict_series, series_residuals
from proppant_wf.evidence.measurements import Study

SIGNIFICANCE = 0.01


def _runs_p(signs: np.ndarray) -> float:
    """Two-sided p of the Wald-Wolfowitz runs test (too few runs = systematic)."""
    s = signs[signs != 0]
    n1, n2 = int((s > 0).sum()), int((s < 0).sum())
    if n1 == 0 or n2 == 0:
        return 2.0 * 0.5 ** max(1, s.size - 1) if s.size > 1 else 1.0
    runs = 1 + int((s[1:] != s[:-1]).sum())
    n = n1 + n2
    mu = 2.0 * n1 * n2 / n + 1.0
    var = 2.0 * n1 * n2 * (2.0 * n1 * n2 - n) / (n**2 * (n - 1.0))
    if var <= 0:
        return 1.0
    return float(stats.norm.cdf((runs - mu) / math.sqrt(var)))


def _slope(p: np.ndarray, r: np.ndarray) -> tuple[float, float]:
    """Slope of standardized residual per 10 MPa and its p-value (unit-variance residuals)."""
    if p.size < 3 or np.ptp(p) == 0:
        return 0.0, 1.0
    x = (p - p.mean()) / 1e7
    b = float(x @ (r - r.mean()) / (x @ x))
    se = 1.0 / math.sqrt(x @ x)
    return b, float(2.0 * stats.norm.sf(abs(b) / se))


def _ranges(p: np.ndarray, bad: np.ndarray) -> list[str]:
    order = np.argsort(p)
    p, bad = p[order], bad[order]
    out, start = [], None
    for i in range(p.size + 1):
        if i < p.size and bad[i]:
            start = i if start is None else start
        elif start is not None:
            lo, hi = p[start] / 1e6, p[i - 1] / 1e6
            out.append(f"{lo:g} MPa" if lo == hi else f"{lo:g}-{hi:g} MPa")
            start = None
    return out


def compare(study: Study, mechs=None, scales=None, predict=None) -> dict[str, Any]:
    """The model (default: the study's current one) against every series.

    ``predict(series, mechs, scales)``: the predictions (``.width``, ``.conductivity`` at the measurement
    points); default the fast model. A predictor with a ``log`` (:class:`.full.ChainPredictor`) makes this a
    full-fidelity comparison: the result's ``fidelity`` is ``"full"`` and ``solver_chain`` says what the chain
    ran and which effects it left to the fast model.
    """
    if mechs is None:
        mechs, scales, _ = model_state(study)
    predict = predict or predict_series
    full = hasattr(predict, "log")
    rows, words = [], []
    chi2_total, n_total = 0.0, 0
    for s in study.series:
        pred = predict(s, mechs, scales)
        rw, rk = series_residuals(s, pred)
        entry: dict[str, Any] = {"series": s.name, "covariates": s.covariates(), "prediction": pred,
                                 "residual_width": rw, "residual_conductivity": rk, "failures": []}
        chi2 = 0.0
        n = 0
        bad_of = {}
        for label, r in (("width", rw), ("conductivity", rk)):
            ok = np.isfinite(r)
            if not ok.any():
                continue
            rr, pp = r[ok], s.data.pressure[ok]
            chi2 += float(rr @ rr)
            n += rr.size
            bad = np.abs(rr) > 2.0
            bad_of[label] = float(stats.chi2.sf(float(rr @ rr), rr.size))  # chi2 test of this quantity
            if bad.any():
                entry["failures"].append(f"{label} outside +-2 sigma at {', '.join(_ranges(pp, bad))} "
                                         f"({int(bad.sum())} of {rr.size} points)")
            slope, p_slope = _slope(pp, rr)
            if p_slope < SIGNIFICANCE:
                way = "over" if slope > 0 else "under"
                entry["failures"].append(f"{label} residual trend {slope:+.2f} sigma per 10 MPa (p = {p_slope:.1g}): "
                                         f"the model {way}-predicts increasingly with closure pressure")
            runs_p = _runs_p(np.sign(rr[np.argsort(pp)]))
            if runs_p < SIGNIFICANCE:
                entry["failures"].append(f"{label} residuals keep one sign in long runs (runs test p = {runs_p:.1g})")
        if "width" in bad_of and "conductivity" in bad_of:
            if bad_of["width"] < SIGNIFICANCE:
                entry["failures"].append("the failure lies in the mechanics: the width is wrong")
            elif bad_of["conductivity"] < SIGNIFICANCE:
                entry["failures"].append("the failure lies in the flow: conductivity is wrong at the right width")
        entry["chi2"], entry["n"] = chi2, n
        entry["reduced_chi2"] = chi2 / max(1, n)
        chi2_total += chi2
        n_total += n
        rows.append(entry)
        if entry["failures"]:
            words.append(f"{s.name}: " + "; ".join(entry["failures"]))
    # trends of the residual means against covariates that vary between series
    covariate_trends = []
    for key in rows[0]["covariates"] if rows else []:
        xs = np.array([r["covariates"][key] for r in rows])
        if np.ptp(xs) == 0:
            continue
        means = np.array([np.nanmean(np.concatenate([r["residual_width"], r["residual_conductivity"]]))
                          for r in rows])
        if xs.size >= 3:
            rho, p = stats.spearmanr(xs, means)
            if np.isfinite(p) and p < 0.05:
                covariate_trends.append(f"mean residual correlates with {key} (Spearman rho = {rho:+.2f}, p = {p:.2g})")
    words.extend(covariate_trends)
    if not words:
        words.append("the model agrees with every series within the measurement uncertainty")
    out = {"series": rows, "where_it_fails": words, "chi2": chi2_total, "n": n_total,
           "reduced_chi2": chi2_total / max(1, n_total), "mechanisms": mechs, "scales": scales,
           "fidelity": "full" if full else "fast"}
    if full:
        from proppant_wf.evidence.full import summary

        out["solver_chain"] = summary(predict.log)
    return out


def to_json(result: dict[str, Any], report_path=None) -> dict[str, Any]:
    """The comparison as plain data (``pwf compare --json``): the units named in the keys."""
    from proppant_wf.case import units

    mdft = units.UNITS["conductivity"]["mD*ft"]

    def num(x):
        return [None if not np.isfinite(v) else float(v) for v in np.asarray(x, dtype=float)]

    series = []
    for row in result["series"]:
        pred = row["prediction"]
        series.append({"series": row["series"], "chi2": row["chi2"], "n": row["n"],
                       "reduced_chi2": row["reduced_chi2"], "failures": row["failures"],
                       "closure_pressure_MPa": num(np.asarray(pred.pressure) / 1e6),
                       "width_mm": num(np.asarray(pred.width) * 1e3),
                       "conductivity_mD_ft": num(np.asarray(pred.conductivity) / mdft),
                       "residual_width": num(row["residual_width"]),
                       "residual_conductivity": num(row["residual_conductivity"])})
    out = {"fidelity": result["fidelity"], "model": ["embedment", *result["mechanisms"]],
           "chi2": result["chi2"], "n": result["n"], "reduced_chi2": result["reduced_chi2"],
           "where_it_fails": result["where_it_fails"], "series": series}
    if "solver_chain" in result:
        out["solver_chain"] = result["solver_chain"]
    if report_path is not None:
        out["report"] = str(report_path)
    return out
