"""The HTML report of ``pwf compare``: self-contained (PNG plots inlined as data URIs)."""

from __future__ import annotations

import base64
import html
import io
from pathlib import Path
from typing import Any

import numpy as np

from proppant_wf.case import units
from proppant_wf.evidence.measurements import HOLD_KEYS

MDFT = units.UNITS["conductivity"]["mD*ft"]


def _png(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=80, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(fig)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()


def _pressure_axes(ax) -> None:
    """Closure pressure in MPa below and in psi above (data sheets state psi)."""
    ax.set_xlabel("closure pressure (MPa)")
    top = ax.secondary_xaxis("top", functions=(lambda mpa: mpa * 1e6 / units.PSI, lambda psi: psi * units.PSI / 1e6))
    top.set_xlabel("closure pressure (psi)", fontsize=8)
    top.tick_params(labelsize=7)


def _curves(study, result, ledger) -> list[list[tuple[str, str, Any]]]:
    """Per series, the model curves to draw: (label, line style, prediction). With a ledger, the fast model of
    every ledger step (before and after each added mechanism; the last is the current model); the solver
    chain's predictions besides, at full fidelity."""
    from proppant_wf.evidence.calibrate import predict_series

    full = result.get("fidelity") in ("full", "corrected")
    label = {"full": "full model (solver chain)", "corrected": "corrected model (fast + chain correction)"}
    out = []
    for row, s in zip(result["series"], study.series, strict=True):
        curves = []
        if full or not ledger:
            curves.append((label.get(result.get("fidelity"), "fast model"), "s-" if full else "-",
                           row["prediction"]))
        for i, entry in enumerate(ledger):
            style = "--" if full or i < len(ledger) - 1 else "-"
            curves.append((f"{i}: {entry['version']}" + (" (fast model)" if full else ""), style,
                           predict_series(s, entry["mechanisms"], entry["scales"])))
        out.append(curves)
    return out


def _series_plot(s, curves) -> str:
    """One series: a panel per measured quantity (none for what the series did not measure)."""
    import matplotlib.pyplot as plt

    d = s.data
    panels = [q for q, has in (("width", d.has_width), ("conductivity", d.has_conductivity)) if has]
    fig, axes = plt.subplots(1, len(panels), figsize=(4.6 * len(panels), 3.4), squeeze=False)
    order = np.lexsort((d.time_h, d.pressure))
    p = d.pressure[order] / 1e6
    for ax, q in zip(axes[0], panels, strict=True):
        scale, ylabel = (1e-3, "width (mm)") if q == "width" else (MDFT, "conductivity (mD·ft)")
        value, sigma = getattr(d, q)[order], getattr(d, "sigma_" + q)[order]
        ax.errorbar(p, value / scale, yerr=sigma / scale, fmt="o", ms=3, color="k", label="measured")
        for label, style, pred in curves:
            ax.plot(p, getattr(pred, q)[order] / scale, style, ms=4, lw=1.2, label=label)
        ax.set(ylabel=ylabel, title=f"{s.name}: {q}", yscale="log" if q == "conductivity" else "linear")
        _pressure_axes(ax)
    axes[0][-1].legend(fontsize=7)
    return _png(fig)


def _plots(study, result, ledger=()) -> list[tuple[str, str]]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = [(f"{s.name}: model against measurement", _series_plot(s, curves))
           for s, curves in zip(study.series, _curves(study, result, list(ledger)), strict=True)]
    kinds = [(k, lab) for k, lab, has in (("residual_width", "width", any(s.data.has_width for s in study.series)),
             ("residual_conductivity", "log conductivity", any(s.data.has_conductivity for s in study.series)))
             if has]
    fig, ax = plt.subplots(1, len(kinds), figsize=(4.6 * len(kinds), 3.4), squeeze=False)
    for a, (k, lab) in zip(ax[0], kinds, strict=True):
        for row, s in zip(result["series"], study.series, strict=True):
            a.plot(s.data.pressure / 1e6, row[k], "o", ms=3, label=s.name)
        a.axhspan(-2, 2, color="0.9")
        a.set(ylabel=f"standardized residual, {lab}")
        _pressure_axes(a)
    ax[0][0].legend(fontsize=7)
    out.append(("residuals against closure pressure", _png(fig)))
    keys = [k for k in result["series"][0]["covariates"]
            if np.ptp([r["covariates"][k] for r in result["series"]]) > 0]
    if keys:
        fig, axes = plt.subplots(1, len(keys), figsize=(3 * len(keys), 3), squeeze=False)
        for a, k in zip(axes[0], keys, strict=True):
            for row in result["series"]:
                r = np.concatenate([row["residual_width"], row["residual_conductivity"]])
                r = r[np.isfinite(r)]
                a.plot(np.full(r.size, row["covariates"][k]), r, "o", ms=3, alpha=0.6)
            a.axhspan(-2, 2, color="0.9")
            a.set(xlabel=k, ylabel="standardized residual")
        out.append(("residuals against the covariates that vary between series", _png(fig)))
    return out


def _sheet_metadata(study) -> list[str]:
    """What the data sheets state beyond the numbers: shown, and said plainly that the model does not use it."""
    e = html.escape
    rows = [(s.name, k, v) for s in study.series for k, v in s.data.metadata.items()]
    if not rows:
        return []
    used = {"conductivity": "yes (converted)", **{k: "yes: time at pressure" for k in HOLD_KEYS},
            "concentration": "checked against the case", "mesh": "checked against the case",
            "sieve": "checked against the case"}
    parts = ["<h2>What the data sheets state</h2><p>Recorded from the measurement files. The fast model does not"
             " use temperature, fluid or any other entry marked <i>no</i>: it has no temperature or fluid"
             " dependence.</p><table><tr><th>series</th><th>entry</th><th>value</th><th>used by the model</th></tr>"]
    parts.extend(f"<tr><td>{e(n)}</td><td>{e(k)}</td><td>{e(v)}</td><td>{e(used.get(k, 'no'))}</td></tr>"
                 for n, k, v in rows)
    parts.append("</table>")
    return parts


def _ledger_plot(ledger) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3))
    x = np.arange(len(ledger))
    ax.semilogy(x, [e["reduced_chi2"] for e in ledger], "o-")
    ax.axhspan(0.5, 2.0, color="0.9", label="reduced chi2 in [0.5, 2]")
    ax.set_xticks(x, [e["version"] for e in ledger], rotation=20, fontsize=7)
    ax.set(ylabel="reduced chi2", title="misfit model by model")
    ax.legend(fontsize=7)
    return _png(fig)


def _fidelity(result: dict[str, Any]) -> list[str]:
    """The paragraph that says which model produced the predictions (and, for the chain, what it ran)."""
    e = html.escape
    if result.get("fidelity") not in ("full", "corrected"):
        return ["<p class='fidelity'>Fidelity: <b>fast</b> (the reduced-order model, docs/fast_model.md) - a "
                "quick look: the fast model differs from the solver chain by more than a laboratory's noise; "
                "<code>--fidelity corrected</code> corrects it by chain runs.</p>"]
    chain = result["solver_chain"]
    if result["fidelity"] == "corrected":
        head = ("<p class='fidelity'>Fidelity: <b>corrected</b> - the fast model corrected by the solver chain "
                f"at {len(chain['anchors'])} anchor(s) ({e('; '.join(chain['anchors']))}), mean of "
                f"{chain['pack_seeds']} pack draws, with the draws' spread as a model-discrepancy term "
                f"(docs/evidence.md): {chain['solver_runs']} solver runs, {chain['seconds']:.1f} s"
                f"{' (all from the run cache)' if chain['cached'] else ''}.</p>")
    else:
        head = ("<p class='fidelity'>Fidelity: <b>full</b> - predictions from the solver chain (pack, LIGGGHTS DEM"
                " - coupled to the FE rock plates where the case says so - lattice-Boltzmann flow) at the measured"
                f" closure pressures: {chain['solver_runs']} solver runs, {chain['seconds']:.1f} s"
                f"{' (all from the run cache)' if chain['cached'] else ''}.</p>")
    parts = [head,
             "<table><tr><th>series</th><th>run directory</th><th>in the chain</th><th>rock E (GPa)</th>"
             "<th>seconds</th></tr>"]
    for s in chain["series"]:
        parts.append(f"<tr><td>{e(s['series'])}</td><td>{e(s['run_dir'])}</td>"
                     f"<td>{e(', '.join(s['applied']))}{'' if s['coupled'] else ' (rigid plates: coupling off)'}</td>"
                     f"<td>{s['rock_youngs_modulus_GPa']:.4g}</td>"
                     f"<td>{s['seconds']:.1f}{' cached' if s['cached'] else ''}</td></tr>")
    parts.append("</table>")
    if chain["fast_model_only"]:
        parts.append("<p>Left out of the full-model predictions:</p><ul>")
        parts.extend(f"<li>{e(line)}</li>" for line in chain["fast_model_only"])
        parts.append("</ul>")
    return parts


def verdict(result: dict[str, Any], ledger: list[dict[str, Any]]) -> str:
    """The report's verdict in one sentence: does the model fit within the uncertainty, and what the last
    ledger step did."""
    chi = result["reduced_chi2"]
    words = (f"the model fits the measurements within their uncertainty (reduced chi2 {chi:.3g})"
             if 0.5 <= chi <= 2.0 else
             f"the model does not fit (reduced chi2 {chi:.3g}; within uncertainty it would be 0.5 to 2)"
             if chi > 2.0 else f"the model fits better than the stated uncertainty allows (reduced chi2 {chi:.3g}:"
             " the uncertainties may be overstated)")
    if len(ledger) > 1:
        words += (f"; the last ledger step ({ledger[-1]['version']}) took the reduced chi2 from "
                  f"{ledger[-2]['reduced_chi2']:.3g} to {ledger[-1]['reduced_chi2']:.3g}")
    return words[0].upper() + words[1:] + "."


def write(study, result: dict[str, Any], ledger: list[dict[str, Any]], path: str | Path) -> Path:
    """Write the HTML report (verdict, fidelity, where it fails, fit table, plots, sheet metadata, ledger)."""
    path = Path(path)
    e = html.escape
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>{e(study.name)}: model vs measurement</title>",
             "<style>body{font-family:sans-serif;max-width:1000px;margin:auto}td,th{padding:2px 8px;"
             "border-bottom:1px solid #ccc}table{border-collapse:collapse}</style></head><body>",
             f"<h1>{e(study.name)}</h1>",
             f"<p>Model: embedment{''.join(' + ' + e(m) for m in result['mechanisms'])}; "
             f"reduced chi2 = {result['reduced_chi2']:.3g} over {result['n']} points.</p>",
             f"<h2>Verdict</h2><p class='verdict'>{e(verdict(result, ledger))}</p>",
             *_fidelity(result),
             "<h2>Where it fails</h2><ul>", *[f"<li>{e(w)}</li>" for w in result["where_it_fails"]], "</ul>",
             "<h2>Fit per series</h2><table><tr><th>series</th><th>points</th><th>chi2/n</th><th>failures</th></tr>"]
    for row in result["series"]:
        parts.append(f"<tr><td>{e(row['series'])}</td><td>{row['n']}</td><td>{row['reduced_chi2']:.3g}</td>"
                     f"<td>{e('; '.join(row['failures']) or 'within uncertainty')}</td></tr>")
    parts.append("</table>")
    for title, uri in _plots(study, result, ledger):
        parts.append(f"<h3>{e(title)}</h3><img src='{uri}'>")
    parts.extend(_sheet_metadata(study))
    if ledger:
        parts.append("<h2>Error ledger</h2>")
        parts.append(f"<img src='{_ledger_plot(ledger)}'>")
        parts.append("<table><tr><th>model</th><th>reduced chi2</th><th>rmse</th><th>parameters (2 sigma)</th></tr>")
        for entry in ledger:
            params = "; ".join(f"{k} = {v['display']} ({v['interval']})" for k, v in entry["parameters"].items())
            parts.append(f"<tr><td>{e(entry['version'])}</td><td>{entry['reduced_chi2']:.3g}</td>"
                         f"<td>{entry['rmse']:.3g}</td><td>{e(params)}</td></tr>")
        parts.append("</table>")
    parts.append("</body></html>")
    path.write_text("\n".join(parts))
    return path
