"""``pwf diagnose study.yaml --design``: which candidates can the study's design tell apart at all?

Before any data are judged: the study's own measurement points (series, closure pressures, times at pressure,
measured quantities) and uncertainties, the fast model only (no solver starts, a few seconds).

1. Each candidate ``A`` (the catalogue mechanisms not yet in the model, as :func:`diagnose.diagnose` takes them)
   makes noise-free data at the study's points, at a *reference* value: its parameter's default, moved into
   the mechanism's plausible range (``Parameter.plausible``).
2. *Seen*: the model without ``A`` (its own fitted parameters and the study's free ones refitted) misses
   those data by chi2_none; diagnose could warrant ``A`` on noise-free data only when chi2_none exceeds
   k ln n - ``BIC_THRESHOLD`` (:func:`warrant_chi2`). When the reference is not seen, the strongest plausible
   value (either end of the plausible range) is tried; a candidate seen at neither is *not seen*: its effect
   at plausible values stays within the noise of this design.
3. *Mimicry*: each other candidate ``B`` is fitted (``calibrate.fit``, with the same refitted parameters,
   anywhere in its prior bounds) to the data of a seen ``A``; its best misfit chi2(A -> B), plus
   (k_B - k_A) ln n, is the Delta BIC by which diagnose would prefer the truth ``A`` over ``B``. Below
   ``AMBIGUITY`` - the margin under which diagnose calls two warranted candidates ambiguous - the design
   cannot tell ``A`` from ``B`` (when ``B``'s imitation needs an implausible value, the pair says so: the
   plausibility flags of diagnose would still tell them apart).
4. For each pair it cannot tell apart, :func:`diagnose.discriminating_measurement` names the series, closure
   pressure, time at pressure and quantity where ``A`` and ``B``'s best imitation of it differ most.

The fits start once, from the middle of each prior scale (``STARTS``): on noise-free data the two starts of
diagnose gave the same table on the shipped and synthetic designs, in half the time.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from proppant_wf import mechanisms as mech_mod
from proppant_wf.evidence.calibrate import FitResult, fit, model_state, predict_series, residuals, split_flag
from proppant_wf.evidence.diagnose import AMBIGUITY, BIC_THRESHOLD, discriminating_measurement
from proppant_wf.evidence.measurements import Study

STARTS = (0.5,)



def warrant_chi2(k: int, n: int) -> float:
    """The chi2 drop diagnose needs to warrant a candidate of ``k`` parameters on ``n`` points."""
    return k * math.log(n) - BIC_THRESHOLD


def noise_free(study: Study, mechs: dict[str, dict[str, float]], scales: dict[str, float]) -> Study:
    """The study with each series' measured values replaced by the fast model's at ``mechs``: the same points,
    the same quantities, the same uncertainties (relative ones for conductivity)."""
    series = []
    for s in study.series:
        pred, d = predict_series(s, mechs, scales), s.data
        k = np.where(np.isfinite(d.conductivity), pred.conductivity, np.nan)
        data = dataclasses.replace(d, width=np.where(np.isfinite(d.width), pred.width, np.nan), conductivity=k,
                                   sigma_conductivity=d.sigma_conductivity / d.conductivity * k)
        series.append(dataclasses.replace(s, data=data))
    return dataclasses.replace(study, series=series)


def reference_values(name: str, study: Study) -> list[dict[str, float]]:
    """The values of a candidate's fitted parameters to make data with: the reference (defaults moved into the
    plausible range) first, then each end of the plausible ranges (the strongest plausible effect is one)."""
    mech, cases = mech_mod.get(name), [s.case for s in study.series]
    ranges = {p.name: mech.plausible_range(p.name, cases) or (*p.bounds, "") for p in mech.fitted}
    base = mech.defaults(cases[0] if cases else None)
    ref = {k: min(max(base[k], lo), hi) for k, (lo, hi, _r) in ranges.items()}
    ends = [{**ref, k: end} for k, (lo, hi, _r) in ranges.items() for end in (lo, hi)]
    return [ref, *ends]


def design(study: Study, candidates: list[str] | None = None) -> dict[str, Any]:
    """The design report of a study (module docstring): each candidate's reference, whether it is seen, the best
    misfit of every other candidate to its data, and the pairs the design cannot tell apart with the
    measurement that separates them most."""
    mechs, scales, _ = model_state(study)
    own = [n for n in mechs if mech_mod.get(n).fitted]
    names = candidates or [c for c in mech_mod.catalogue() if c not in mechs]
    n = study.n_points
    rows = {name: _candidate(study, name, names, mechs, scales, own) for name in names}
    pairs = _pairs(study, rows)
    out = {"study": study.name, "n_points": n, "model": ["embedment", *mechs], "threshold": AMBIGUITY,
           "candidates": [{k: v for k, v in r.items() if k not in ("truth", "fits")} for r in rows.values()],
           "not_seen": [r["mechanism"] for r in rows.values() if not r["seen"]],
           "not_separable": pairs,
           "separable": [r["mechanism"] for r in rows.values()
                         if r["seen"] and not any(r["mechanism"] in p["candidates"] for p in pairs)]}
    return out | {"message": "; ".join(findings(out))}


def _candidate(study: Study, name: str, names: list[str], mechs, scales, own: list[str]) -> dict[str, Any]:
    """One candidate's row: the value its data are made at, how badly the model without it (chi2_none) and
    each other candidate (``mimics``, as Delta BIC; only for a seen candidate) fit those data, whether it is
    seen, and its effect at the most sensitive measured point in that point's sigma (before any refit)."""
    mech, n = mech_mod.get(name), study.n_points
    k = len(mech.fitted)
    values = reference_values(name, study)
    effects = [_effect(study, {**mechs, name: v}, mechs, scales) for v in values]  # cheap: no fit
    strongest = int(np.argmax([e @ e for e in effects]))
    for i in (0,) if effects[0] @ effects[0] >= warrant_chi2(k, n) else (0, strongest):
        truth = {**mechs, name: values[i]}
        data = noise_free(study, truth, scales)
        alone = fit(data, mechs, scales, own, starts=STARTS).chi2
        if alone >= warrant_chi2(k, n):
            break
    seen = bool(alone >= warrant_chi2(k, n))
    fits = {other: fit(data, mechs, scales, [*own, other], starts=STARTS)
            for other in names if other != name and seen}
    mimics = {other: f.chi2 + (len(mech_mod.get(other).fitted) - k) * math.log(n) for other, f in fits.items()}
    return {"mechanism": name, "at": {p: mech.parameter(p).format(v) for p, v in values[i].items()},
            "chi2_none": alone, "seen": seen, "mimics": mimics,
            "max_effect_sigma": float(np.max(np.abs(effects[i]), initial=0.0)),
            "truth": FitResult(truth, scales, 0.0, n, 0), "fits": fits}


def _effect(study: Study, truth, mechs, scales) -> np.ndarray:
    """The standardized difference, point by point, between the model with ``truth`` and the model ``mechs``."""
    return residuals(noise_free(study, truth, scales), mechs, scales)


def _pairs(study: Study, rows: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """The pairs the design cannot tell apart: a seen truth that the other imitates to within ``AMBIGUITY``
    (either way round), each with the separating measurement - where the closer imitation and its truth
    differ most - and the imitation's plausibility flags."""
    out = []
    names = list(rows)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            close = [(rows[t]["mimics"][o], t, o) for t, o in ((a, b), (b, a)) if o in rows[t]["mimics"]]
            close = [c for c in close if c[0] < AMBIGUITY]
            if not close:
                continue
            _dbic, truth, imitator = min(close)
            imitation = rows[truth]["fits"][imitator]
            test = discriminating_measurement(study, rows[truth]["truth"], imitation)
            flags = [split_flag(f)[1] for f in imitation.flags.values() if split_flag(f)[1]]
            out.append({"candidates": [a, b], "delta_bic": [rows[a]["mimics"].get(b), rows[b]["mimics"].get(a)],
                        "truth": truth, "imitator": imitator, "imitation_implausible": flags, "experiment": test})
    return out


def findings(report: dict[str, Any]) -> list[str]:
    """The design's verdict in words, one finding a line: the candidates not seen, each pair that cannot be
    told apart with the measurement that separates it, or that every candidate is separable."""
    parts = []
    if report["not_seen"]:
        parts.append(f"not seen at any plausible value: {', '.join(report['not_seen'])}")
    for p in report["not_separable"]:
        a, b = p["candidates"]
        why = (f" (though {p['imitator']}'s imitation of {p['truth']} needs an implausible value)"
               if p["imitation_implausible"] else "")
        parts.append(f"{a} and {b} cannot be told apart{why}: to separate them, measure "
                     f"{p['experiment']['describe']}")
    if not parts:
        names = ", ".join(c["mechanism"] for c in report["candidates"])
        parts.append(f"every candidate is seen and separable ({names})")
    return parts


def format_text(report: dict[str, Any]) -> str:
    """The design report as a table: each candidate's reference, misfit without it, whether seen, and the
    Delta BIC by which its truth beats each other candidate (below the threshold: cannot be told apart)."""
    names = [c["mechanism"] for c in report["candidates"]]
    lines = [f"design of study {report['study']}: {report['n_points']} points, model {'+'.join(report['model'])}; "
             f"fast model, noise-free data at plausible values, not separable below Delta BIC "
             f"{report['threshold']:g}",
             f"{'data made with':15s} {'at':24s} {'chi2 none':>10s} {'seen':>5s}  "
             + " ".join(f"{n[:10]:>10s}" for n in names)]
    for c in report["candidates"]:
        at = ", ".join(f"{k}={v}" for k, v in c["at"].items())
        cells = " ".join(f"{c['mimics'][n]:10.3g}" if n in c["mimics"] else f"{'-':>10s}" for n in names)
        lines.append(f"{c['mechanism']:15s} {at:24s} {c['chi2_none']:10.3g} {'yes' if c['seen'] else 'no':>5s}  "
                     + cells)
    lines.append("(columns: Delta BIC by which diagnose would prefer the row's truth to the column's best fit to "
                 "it; - : not fitted, the row's effect is not seen)")
    lines.extend(findings(report))
    return "\n".join(lines)


def to_json(report: dict[str, Any]) -> dict[str, Any]:
    """What ``pwf diagnose --design --json`` prints (one object)."""
    return {"design": report}
