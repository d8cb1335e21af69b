"""The HTML report of ``pwf compare``: self-contained (PNG plots inlined as data URIs)."""

from __future__ import annotations

import base64
import html
import io
from pathlib import Path
from typing import Any

import numpy as np

from proppant_wf.case import units

MDFT = units.UNITS["conductivity"]["mD*ft"]


def _png(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=80, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(fig)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()


def _plots(study, result) -> list[tuple[str, str]]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = []
    for row, s in zip(result["series"], study.series, strict=True):
        d, pred = s.data, row["prediction"]
        fig, axes = plt.subplots(1, 2, figsize=(9, 3.2))
        order = np.lexsort((d.time_h, d.pressure))
        p = d.pressure[order] / 1e6
        if d.has_width:
            axes[0].errorbar(p, d.width[order] * 1e3, yerr=d.sigma_width[order] * 1e3, fmt="o", ms=3, label="measured")
        label = "full model (solver chain)" if result.get("fidelity") == "full" else "fast model"
        axes[0].plot(p, pred.width[order] * 1e3, "-" if result.get("fidelity") != "full" else "s-", ms=4,
                     label=label)
        axes[0].set(xlabel="closure pressure (MPa)", ylabel="width (mm)", title=s.name)
        if d.has_conductivity:
            axes[1].errorbar(p, d.conductivity[order] / MDFT, yerr=d.sigma_conductivity[order] / MDFT, fmt="o", ms=3)
        axes[1].plot(p, pred.conductivity[order] / MDFT, "-" if result.get("fidelity") != "full" else "s-", ms=4)
        axes[1].set(xlabel="closure pressure (MPa)", ylabel="conductivity (mD·ft)", yscale="log")
        axes[0].legend(fontsize=8)
        out.append((f"{s.name}: model against measurement", _png(fig)))
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.2))
    for row, s in zip(result["series"], study.series, strict=True):
        ax[0].plot(s.data.pressure / 1e6, row["residual_width"], "o", ms=3, label=s.name)
        ax[1].plot(s.data.pressure / 1e6, row["residual_conductivity"], "o", ms=3)
    for a, lab in zip(ax, ("width", "log conductivity"), strict=True):
        a.axhspan(-2, 2, color="0.9")
        a.set(xlabel="closure pressure (MPa)", ylabel=f"standardized residual, {lab}")
    ax[0].legend(fontsize=7)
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
    if result.get("fidelity") != "full":
        return ["<p class='fidelity'>Fidelity: <b>fast</b> (the reduced-order model, docs/fast_model.md).</p>"]
    chain = result["solver_chain"]
    parts = ["<p class='fidelity'>Fidelity: <b>full</b> - predictions from the solver chain (pack, LIGGGHTS DEM"
             " - coupled to the FE rock plates where the case says so - lattice-Boltzmann flow) at the measured"
             " closure pressures: "
             f"{chain['solver_runs']} solver runs, {chain['seconds']:.1f} s"
             f"{' (all from the run cache)' if chain['cached'] else ''}.</p>",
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


def write(study, result: dict[str, Any], ledger: list[dict[str, Any]], path: str | Path) -> Path:
    path = Path(path)
    e = html.escape
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>{e(study.name)}: model vs measurement</title>",
             "<style>body{font-family:sans-serif;max-width:1000px;margin:auto}td,th{padding:2px 8px;"
             "border-bottom:1px solid #ccc}table{border-collapse:collapse}</style></head><body>",
             f"<h1>{e(study.name)}</h1>",
             f"<p>Model: embedment{''.join(' + ' + e(m) for m in result['mechanisms'])}; "
             f"reduced chi2 = {result['reduced_chi2']:.3g} over {result['n']} points.</p>",
             *_fidelity(result),
             "<h2>Where it fails</h2><ul>", *[f"<li>{e(w)}</li>" for w in result["where_it_fails"]], "</ul>",
             "<h2>Fit per series</h2><table><tr><th>series</th><th>points</th><th>chi2/n</th><th>failures</th></tr>"]
    for row in result["series"]:
        parts.append(f"<tr><td>{e(row['series'])}</td><td>{row['n']}</td><td>{row['reduced_chi2']:.3g}</td>"
                     f"<td>{e('; '.join(row['failures']) or 'within uncertainty')}</td></tr>")
    parts.append("</table>")
    for title, uri in _plots(study, result):
        parts.append(f"<h3>{e(title)}</h3><img src='{uri}'>")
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
