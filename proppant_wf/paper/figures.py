"""The paper's numerical figures: which sweep file each draws, its axes and series, its table and picture.

A figure reads the collected rows of its sweep (:func:`proppant_wf.hpc.executors.collect`, display units as
in ``results.csv``), turns them into SI :class:`~proppant_wf.paper.checks.Record` rows (:func:`records`),
and draws them as the paper does: closure pressure in MPa with psi on the top axis, or the rock's Young's
modulus in GPa (log scale) with one line per series and closure pressure (legend in MPa and psi).
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from proppant_wf.case import units
from proppant_wf.paper.checks import Record
from proppant_wf.workflow.workspace import atomic_write_text

#: The sweep files of the figures (``cases/paper/<figure>.yaml`` of the source tree).
PAPER_CASES = Path(__file__).resolve().parents[2] / "cases" / "paper"

# quantity -> (Record field, axis label, display unit, dimension, log axis)
QUANTITIES: dict[str, tuple[str, str, str | None, str | None, bool]] = {
    "width": ("width", "fracture width (mm)", "mm", "length", False),
    "width_reduction": ("width_reduction", "fracture width reduction (%)", None, None, False),
    "embedment_depth": ("embedment_depth", "embedment depth (mm)", "mm", "length", False),
    "embedment_ratio": ("embedment_ratio", "proppant embedment ratio (%)", None, None, False),
    "conductivity": ("conductivity", "fracture conductivity (mD·ft)", "mD*ft", "conductivity", True),
}


@dataclass(frozen=True)
class Figure:
    """One numerical figure of the paper."""

    name: str
    title: str
    x: str  # "pressure" (closure pressure) or "modulus" (rock Young's modulus)
    panels: tuple[str, ...]  # keys of QUANTITIES, one panel each

    @property
    def sweep_file(self) -> Path:
        return PAPER_CASES / f"{self.name}.yaml"


FIGURES: dict[str, Figure] = {f.name: f for f in (
    Figure("fig11", "Fig. 11: ceramic 20/40, 2 lb/ft², steel plates", "pressure", ("width", "conductivity")),
    Figure("fig12_13", "Figs. 12-13: monolayers on sandstone (2 h, 21 d) and shale", "pressure",
           ("width", "conductivity")),
    Figure("fig16_17", "Figs. 16-17: one to three layers of ceramic 20/40", "modulus",
           ("embedment_depth", "width_reduction", "conductivity")),
    Figure("fig18_19", "Figs. 18-19: 20/40, 40/70 and 100 mesh monolayers", "modulus",
           ("width_reduction", "conductivity")),
    Figure("fig20_21", "Figs. 20-21: homogeneous 0.63 mm against the ceramic distribution", "modulus",
           ("width_reduction", "conductivity")),
    Figure("fig23", "Fig. 23: crushing sand on 1 and 20 GPa rock", "pressure",
           ("embedment_ratio", "conductivity")),
)}


def _float(value: Any) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


def records(rows: Sequence[dict[str, Any]]) -> list[Record]:
    """The collected rows (display units) as SI records; the rock modulus from the swept field, else NaN; a
    conductivity that is not positive as NaN."""
    out = []
    for row in rows:
        given = row.get("rock.youngs_modulus")
        modulus = units.parse(given, "pressure", "rock.youngs_modulus") if isinstance(given, str) else math.nan
        grains, crushed = _float(row.get("grains")), _float(row.get("crushed_grains"))
        # a k*w that is not positive is no permeability (an unresolved gap): NaN, so no check can pass on it
        conductivity = _float(row.get("conductivity_um2_cm")) * units.UNITS["conductivity"]["um2*cm"]
        out.append(Record(
            series=str(row.get("series", "")),
            rock_modulus=modulus,
            closure_pressure=_float(row.get("closure_pressure_MPa")) * 1e6,
            width=_float(row.get("width_mm")) * 1e-3,
            width_reduction=_float(row.get("width_reduction")),
            embedment_depth=_float(row.get("embedment_depth_mm")) * 1e-3,
            embedment_ratio=_float(row.get("embedment_ratio")),
            conductivity=conductivity if conductivity > 0 else math.nan,
            crushed_fraction=crushed / grains if grains > 0 else math.nan,
        ))
    return out


CSV_COLUMNS = ("series", "rock_modulus_GPa", "closure_pressure_MPa", "closure_pressure_psi", "width_mm",
               "width_reduction", "embedment_depth_mm", "embedment_ratio", "conductivity_mD_ft",
               "conductivity_um2_cm", "crushed_fraction")


def write_csv(path: Path, table: Sequence[Record]) -> None:
    """The figure's numbers, one row per series, modulus and pressure, in the paper's units."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(CSV_COLUMNS)
    for r in sorted(table, key=lambda r: (r.series, r.rock_modulus, r.closure_pressure)):
        writer.writerow([r.series, f"{r.rock_modulus / 1e9:.6g}", f"{r.closure_pressure / 1e6:.6g}",
                         f"{units.convert(r.closure_pressure, 'psi', 'pressure'):.0f}", f"{r.width * 1e3:.6g}",
                         f"{r.width_reduction:.6g}", f"{r.embedment_depth * 1e3:.6g}", f"{r.embedment_ratio:.6g}",
                         f"{units.convert(r.conductivity, 'mD*ft', 'conductivity'):.6g}",
                         f"{units.convert(r.conductivity, 'um2*cm', 'conductivity'):.6g}",
                         f"{r.crushed_fraction:.6g}"])
    atomic_write_text(path, buf.getvalue())


def _display(record: Record, quantity: str) -> float:
    field, _, unit, dimension, _ = QUANTITIES[quantity]
    value = float(getattr(record, field))
    if unit is not None and dimension is not None:
        return units.convert(value, unit, dimension)
    return 100.0 * value  # fractions are drawn in per cent, as the paper does


def _pressure_label(pressure: float) -> str:
    return f"{pressure / 1e6:g} MPa ({units.convert(pressure, 'psi', 'pressure'):,.0f} psi)"


def _lines(figure: Figure, table: Sequence[Record]) -> dict[tuple[str, float], list[Record]]:
    """The figure's lines: per series and closure pressure (modulus axis) or rock modulus (pressure axis)."""
    lines: dict[tuple[str, float], list[Record]] = {}
    for r in table:
        other = r.closure_pressure if figure.x == "modulus" else r.rock_modulus
        other = other if math.isfinite(other) else math.inf  # NaN keys would never group
        lines.setdefault((r.series, other), []).append(r)
    for rows in lines.values():
        rows.sort(key=lambda r: r.rock_modulus if figure.x == "modulus" else r.closure_pressure)
    return lines


def draw(figure: Figure, table: Sequence[Record], path: Path) -> None:
    """The figure as a PNG: one panel per quantity, the paper's axes, units, series and legend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(figure.panels)
    fig, axes = plt.subplots(1, n, figsize=(4.6 * n, 4.2), squeeze=False)
    series = sorted({r.series for r in table})
    pressures = sorted({r.closure_pressure for r in table})
    markers = "osD^vPX*"
    lines = _lines(figure, table)
    for ax, quantity in zip(axes[0], figure.panels, strict=True):
        for (name, other), rows in sorted(lines.items()):
            if figure.x == "modulus":
                xs = [r.rock_modulus / 1e9 for r in rows]
                color = plt.cm.viridis(pressures.index(other) / max(1, len(pressures) - 1))
                label = f"{name}, {_pressure_label(other)}"
            else:
                xs = [r.closure_pressure / 1e6 for r in rows]
                color = None
                label = name + (f", {other / 1e9:g} GPa" if math.isfinite(other) else "")
            ys = [_display(r, quantity) for r in rows]
            k = series.index(name)
            ax.plot(xs, ys, marker=markers[k % len(markers)], linestyle=("-", "--", ":", "-.")[k % 4], color=color,
                    label=label)
        _axes(ax, figure, quantity)
    axes[0][-1].legend(fontsize=6, loc="best")
    fig.suptitle(figure.title, fontsize=10)
    fig.tight_layout()
    tmp = path.with_name(f".{path.stem}.tmp.png")
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    tmp.replace(path)


def _axes(ax: Any, figure: Figure, quantity: str) -> None:
    """Labels and scales of one panel (psi on the top axis of a pressure figure)."""
    ax.set_ylabel(QUANTITIES[quantity][1])
    if QUANTITIES[quantity][4]:
        ax.set_yscale("log")
    ax.grid(alpha=0.3, which="both")
    if figure.x == "modulus":
        ax.set_xscale("log")
        ax.set_xticks([0.5, 1, 2, 5, 10, 20, 30], ["0.5", "1", "2", "5", "10", "20", "30"])
        ax.set_xlabel("rock plate Young's modulus (GPa)")
        return
    ax.set_xlabel("closure pressure (MPa)")
    top = ax.secondary_xaxis("top", functions=(lambda x: x * 1e6 / units.PSI, lambda x: x * units.PSI / 1e6))
    top.set_xlabel("closure pressure (psi)")
