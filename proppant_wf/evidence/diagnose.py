"""``pwf diagnose``: which catalogue mechanism is missing from the model?

Each candidate not yet in the model is added, its fitted parameters are fitted together with the
study's free parameters (and the model's own fitted ones), and the candidates are ranked by
Delta BIC = chi2_after - chi2_before + k ln n (k the added parameters, n the data points) with a
likelihood-ratio test, p = P(chi2_k > chi2_before - chi2_after). A candidate is warranted when
Delta BIC < ``BIC_THRESHOLD`` ("very strong" on the Kass-Raftery scale) and p < ``P_THRESHOLD``.
When a second warranted candidate lies within ``AMBIGUITY`` of the best, the verdict is null and the
measurement that would tell them apart is named.

Plausibility (each mechanism's ``plausible`` ranges, flagged by :func:`calibrate.fit`): the ranking stays by
Delta BIC - the data's evidence - and a named candidate whose fit needs an implausible value is named *with
caution*: "missing effect: X (...); the fit needs an implausible ..., so treat X with caution", with the best
plausible warranted candidate, if any, named after it (``implausible`` in the result lists the flags; the
same for either candidate of an ambiguity).
Swapping in a worse-fitting candidate instead would name an effect the data support less; the prior
knowledge is the user's to weigh (their plates may be rougher than sawn ones).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy.stats import chi2 as chi2_dist

from proppant_wf import mechanisms as mech_mod
from proppant_wf.evidence.calibrate import fit, model_state, predict_series, split_flag
from proppant_wf.evidence.measurements import Study

BIC_THRESHOLD = -10.0
P_THRESHOLD = 1e-3
AMBIGUITY = 10.0


def diagnose(study: Study, candidates: list[str] | None = None, fit_fn=fit, refit=None) -> dict[str, Any]:
    """Rank the candidates not yet in the study's model (default: the whole catalogue) and give the verdict.

    ``fit_fn(study, mechs, scales, fit_names)`` fits a model (default the fast model's :func:`fit`);
    ``refit``, when given, refits each candidate warranted under ``fit_fn`` (up to ``REFITTED`` of them, best
    first; a later one only while its first Delta BIC is within ``AMBIGUITY`` of the best refitted one, so
    that it could be that one's rival) before the verdict: the chain-corrected model moves its correction to
    the candidate's own fit there (evidence/corrected.py). A refitted row says so (``refitted``).
    """
    mechs, scales, _ = model_state(study)
    own = [n for n in mechs if mech_mod.get(n).fitted]
    before = (refit or fit_fn)(study, mechs, scales, own)
    names = candidates or [c for c in mech_mod.catalogue() if c not in mechs]
    fits = {name: fit_fn(study, before.mechanisms, before.scales, [*own, name]) for name in names}
    ranking = sorted((rank_row(name, before, fits[name]) for name in names), key=lambda r: r["delta_bic"])
    if refit is not None:
        best = None
        for row in [r for r in ranking if r["warranted"]][:REFITTED]:
            if best is not None and row["delta_bic"] >= best + AMBIGUITY:
                break  # clearly behind the refitted best already: it cannot become its rival
            fits[row["mechanism"]] = refit(study, before.mechanisms, before.scales, [*own, row["mechanism"]])
            row.update(rank_row(row["mechanism"], before, fits[row["mechanism"]]), refitted=True)
            best = row["delta_bic"] if best is None else min(best, row["delta_bic"])
        ranking.sort(key=lambda r: r["delta_bic"])
    return verdict(study, ranking, fits, before)


#: how many warranted candidates ``diagnose(refit=...)`` refits before its verdict
REFITTED = 2


def rank_row(name: str, before: Any, after: Any) -> dict[str, Any]:
    """One candidate's row of the ranking: its fitted parameters (with the fit's flags), the misfit before and
    after, Delta BIC, the likelihood-ratio p and whether it is warranted."""
    k = len(mech_mod.get(name).fitted)
    n = before.n
    drop = max(0.0, before.chi2 - after.chi2)
    dbic = after.chi2 - before.chi2 + k * math.log(n)
    params = {key.split(".", 1)[1]: _shown(mech_mod.get(name).parameter(key.split(".", 1)[1]).format(v),
                                           split_flag(after.flags.get(key, ""))[0])
              for key, (v, _lo, _hi) in after.intervals.items() if key.startswith(name + ".")}
    flags = {key: flag for key, flag in after.flags.items() if key.startswith(name + ".") or "." not in key}
    values = {key.split(".", 1)[1]: v for key, (v, _lo, _hi) in after.intervals.items()
              if key.startswith(name + ".")}
    lrt_p = float(chi2_dist.sf(drop, k)) if k else 1.0
    implausible = [part for part in (split_flag(flag)[1] for flag in flags.values()) if part]
    return {"mechanism": name, "parameters": params, "values": values, "implausible": implausible,
            "rmse_before": before.rmse, "rmse_after": after.rmse,
            "chi2_before": before.chi2, "chi2_after": after.chi2,
            "reduced_chi2_after": after.reduced_chi2, "delta_bic": dbic, "flags": flags, "lrt_p": lrt_p,
            "warranted": bool(dbic < BIC_THRESHOLD and lrt_p < P_THRESHOLD), "notes": list(after.notes)}


def verdict(study: Study, ranking: list[dict[str, Any]], fits: dict[str, Any], before: Any) -> dict[str, Any]:
    """The diagnosis from a ranking (best first): the missing effect, an ambiguity between two (and the
    measurement that would tell them apart), or none."""
    warranted = [r for r in ranking if r["warranted"]]
    out: dict[str, Any] = {"ranking": ranking, "verdict": None, "n_points": before.n,
                           "reduced_chi2_before": before.reduced_chi2, "ambiguous": None, "implausible": {},
                           "before": before, "fits": fits}  # the fits, for --fidelity full (evidence.full)
    if not warranted:
        out["message"] = "no missing effect is warranted (no candidate pays for its parameters)"
        return out
    best = warranted[0]
    rivals = [r for r in warranted[1:] if r["delta_bic"] - best["delta_bic"] < AMBIGUITY]
    if rivals:
        other = rivals[0]
        test = discriminating_measurement(study, fits[best["mechanism"]], fits[other["mechanism"]])
        out["ambiguous"] = {"candidates": [best["mechanism"], other["mechanism"]], "experiment": test}
        out["message"] = (f"{best['mechanism']} and {other['mechanism']} explain the data about equally well "
                          f"(Delta BIC {best['delta_bic']:.1f} vs {other['delta_bic']:.1f}); to tell them apart, "
                          f"measure {test['describe']}")
        out["message"] += "".join(_caution(r, warranted) for r in (best, other))
        out["implausible"] = {r["mechanism"]: r["implausible"] for r in (best, other) if r["implausible"]}
        return out
    out["verdict"] = best["mechanism"]
    out["message"] = (f"missing effect: {best['mechanism']} (Delta BIC {best['delta_bic']:.1f}, "
                      f"LRT p = {best['lrt_p']:.2g}), rmse {best['rmse_before']:.3g} -> {best['rmse_after']:.3g}")
    bounds = {k: split_flag(v)[0] for k, v in best["flags"].items() if split_flag(v)[0]}
    if bounds:  # a fit that ends at a bound, or a parameter the data leave free, weakens the verdict
        out["message"] += "; " + "; ".join(f"{k} {v.split(':')[0]}" for k, v in bounds.items())
    out["message"] += _caution(best, warranted)
    if best["implausible"]:
        out["implausible"] = {best["mechanism"]: best["implausible"]}
    return out


def _caution(row: dict[str, Any], warranted: list[dict[str, Any]]) -> str:
    """What the message adds for a named candidate whose fit needs an implausible value (``""`` otherwise): the
    values, the caution, and the best plausible warranted candidate."""
    if not row["implausible"]:
        return ""
    needs = " and ".join(flag.removeprefix(mech_mod.IMPLAUSIBLE + ": ").replace(" is ", ", ", 1)
                         for flag in row["implausible"])
    text = f"; the fit needs an implausible {needs}, so treat {row['mechanism']} with caution"
    plausible = [r for r in warranted if not r["implausible"]]
    if plausible and plausible[0] is not row:
        text += (f" (the best plausible warranted candidate: {plausible[0]['mechanism']}, "
                 f"Delta BIC {plausible[0]['delta_bic']:.1f})")
    return text


def _shown(value: str, flag: str) -> str:
    """A fitted value as the ranking shows it, with the fit's flag (``at its upper bound``, ``not identified``)."""
    return f"{value} ({flag.split(':')[0]})" if flag else value


def discriminating_measurement(study: Study, fit_a, fit_b) -> dict[str, Any]:
    """The series condition, closure pressure, time at pressure and quantity (of those the series measured)
    where two fitted models differ most, relative to that series' typical uncertainty."""
    best = None
    for s in study.series:
        d = s.data
        p = np.linspace(max(1e6, d.pressure.min() * 0.5), d.pressure.max() * 1.5, 12)
        for t in sorted({0.0, float(d.time_h.max()), 50.0}):
            tt = np.full_like(p, t)
            a = predict_series(s, fit_a.mechanisms, fit_a.scales, p, tt)
            b = predict_series(s, fit_b.mechanisms, fit_b.scales, p, tt)
            scores = {}
            if d.has_width:
                scores["width"] = np.abs(a.width - b.width) / np.nanmedian(d.sigma_width)
            if d.has_conductivity:
                rel = np.nanmedian(d.sigma_conductivity / d.conductivity)
                scores["conductivity"] = np.abs(np.log(a.conductivity / b.conductivity)) / rel
            for quantity, score in scores.items():
                i = int(np.argmax(score))
                if best is None or score[i] > best["separation_sigma"]:
                    best = {"series": s.name, "closure_pressure_MPa": round(float(p[i]) / 1e6, 2), "time_h": t,
                            "quantity": quantity, "separation_sigma": float(score[i])}
    best["describe"] = (f"the {best['quantity']} of series {best['series']} at {best['closure_pressure_MPa']:g} "
                        f"MPa after {best['time_h']:g} h at pressure "
                        f"(predictions differ by {best['separation_sigma']:.1f} sigma)")
    return best


JSON_KEYS = ("mechanism", "parameters", "flags", "rmse_before", "rmse_after", "delta_bic", "lrt_p", "warranted")


def to_json(result: dict[str, Any], fidelity: str = "fast", full: dict[str, Any] | None = None) -> dict[str, Any]:
    """What ``pwf diagnose --json`` prints: the ranking with each candidate's fit flags (``flags``: parameter ->
    ``at its upper bound`` / ``not identified: ...`` / ``implausible: ...``, a bound flag and a plausibility
    flag joined by ``; ``, the words the text shows), the verdict (``implausible``: the named candidates' flags
    of values outside their plausible ranges) and, with ``--fidelity full``, the chain's confirmation
    (``full``)."""
    out = {"fidelity": fidelity, "ranking": [{k: r[k] for k in JSON_KEYS} for r in result["ranking"]],
           "verdict": result["verdict"], "ambiguous": result["ambiguous"],
           "implausible": result.get("implausible", {}), "message": result["message"]}
    if full is not None:
        out["full"] = full
    if "corrected" in result:  # what the corrected model's chain runs were
        out["corrected"] = result["corrected"]
        out["ranking"] = [r | {"refitted": rr.get("refitted", False), "notes": rr["notes"]}
                          for r, rr in zip(out["ranking"], result["ranking"], strict=True)]
    return out


def format_text(result: dict[str, Any]) -> str:
    lines = [f"{'mechanism':12s} {'dBIC':>9s} {'LRT p':>9s} {'rmse before':>12s} {'rmse after':>11s}  parameters"]
    for r in result["ranking"]:
        params = ", ".join(f"{k}={v}" for k, v in r["parameters"].items())
        mark = "*" if r["warranted"] else " "
        lines.append(f"{r['mechanism']:11s}{mark} {r['delta_bic']:9.1f} {r['lrt_p']:9.2g} {r['rmse_before']:12.3g} "
                     f"{r['rmse_after']:11.3g}  {params}")
        lines.extend(f"{'':12s} {key}: {flag}" for key, flag in r.get("flags", {}).items()
                     if flag.startswith("not identified"))  # the reason, once per parameter
        lines.extend(f"{'':12s} {flag}" for flag in r.get("implausible", []))
    lines.append(result["message"])
    return "\n".join(lines)
