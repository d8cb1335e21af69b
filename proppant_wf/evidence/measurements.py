"""Studies and measurement files.

A study (YAML) names measured series, each a case (or overrides of the study's base case) and a CSV of
closure pressure against width and/or conductivity with uncertainties::

    name: my_study
    base: ../quick_monolayer.yaml        # relative to the study file
    free: [conductivity_scale]           # optional study-wide free parameters (see FREE_PARAMETERS)
    model: {mechanisms: {}}              # mechanisms the model already has (beyond each case's own)
    ledger: my_study.ledger.json         # optional; default <study>.ledger.json next to the study
    series:
      - name: ceramic_21d
        overrides: {rock: sandstone_2h, proppant: {type: ceramic}}
        conditions: {soak_time: 21 d}
        data: ceramic_21d.csv

CSV columns carry their units: ``closure_pressure_MPa`` or ``closure_pressure_psi``; ``width_mm`` or
``width_um`` with ``sigma_width_…``; ``conductivity_mD_ft`` or ``conductivity_um2_cm`` with
``sigma_conductivity_…``; optional ``time_h`` (hours at that closure pressure). Laboratory and data-sheet tables
are read as they come (``Closure Stress (psi)``, ``Conductivity (md-ft)``, ``Permeability (Darcy)`` with a
width, ``Temperature (°F)``, ``Fluid``, ``# Hold time per stress: 50 h``; :data:`COLUMN_NAMES`,
:data:`COLUMN_UNITS`), their uncertainty from a series' ``uncertainty:`` when they give none. Every problem is
one line naming the file, column and row (:class:`StudyError`, a :class:`proppant_wf.case.CaseError`).
"""

from __future__ import annotations

import copy
import csv
import json
import math
import re
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from proppant_wf import case as case_mod
from proppant_wf.case import CaseError, loading, materials, units
from proppant_wf.case.base import load_base
from proppant_wf.case.loading import show
from proppant_wf.errors import StudyError  # defined in the one error tree, exported here

FREE_PARAMETERS = {
    # name: (bounds, default, log) - multipliers shared by all series of a study
    "conductivity_scale": ((0.1, 10.0), 1.0, True),
    "rock_modulus_scale": ((0.1, 10.0), 1.0, True),
}
#: The free scales' plausible ranges and their reasons (engineering judgement, stated): a fit beyond them gets
#: the same ``implausible: ...`` flag as a mechanism parameter outside its range.
FREE_PLAUSIBLE = {
    "conductivity_scale": (0.5, 2.0, "conductivities of one proppant measured to API RP 19D in different "
                                     "laboratories differ by up to about a factor of two"),
    "rock_modulus_scale": (1.0 / 3.0, 3.0, "a rock's static and dynamic Young's moduli, and moduli measured on "
                                           "different cores, differ by up to about a factor of three"),
}
CONDITIONS = {"soak_time": "time"}

_MDFT = units.UNITS["conductivity"]["mD*ft"]
#: Header words a column may use (lower case, separators as ``_``) -> the quantity it measures. The first
#: spellings are this project's (``closure_pressure_MPa``); the others are how laboratory and data sheets write
#: them (``Closure Stress (psi)``, ``Conductivity (md-ft)``, ``Permeability (Darcy)``, ``Temperature (°F)``).
COLUMN_NAMES = {
    "closure_pressure": "pressure", "closure_stress": "pressure", "closure": "pressure", "stress": "pressure",
    "effective_closure_stress": "pressure",
    "width": "width", "pack_width": "width", "fracture_width": "width",
    "conductivity": "conductivity", "fracture_conductivity": "conductivity",
    "permeability": "permeability", "pack_permeability": "permeability",
    "time": "time", "hold_time": "time", "time_at_stress": "time", "time_at_pressure": "time",
    "temperature": "temperature", "temp": "temperature", "test_temperature": "temperature",
    "fluid": "fluid", "test_fluid": "fluid",
}
#: Units of each quantity, written case-insensitively and without separators (``md-ft``, ``mD·ft``, ``mD_ft`` and
#: ``md*ft`` are all ``mdft``), -> factor to SI (to hours for time). Temperatures are recorded, not converted.
COLUMN_UNITS: dict[str, dict[str, float]] = {
    "pressure": {"mpa": 1e6, "psi": units.PSI, "kpa": 1e3},
    "width": {"mm": 1e-3, "um": 1e-6, "micron": 1e-6, "in": units.INCH, "inch": units.INCH},
    "conductivity": {"mdft": _MDFT, "dft": 1e3 * _MDFT, "darcyft": 1e3 * _MDFT,
                     "um2cm": units.UNITS["conductivity"]["um2*cm"]},
    "permeability": {"darcy": units.DARCY, "d": units.DARCY, "md": 1e-3 * units.DARCY, "um2": 1e-12},
    "time": {"h": 1.0, "hr": 1.0, "hrs": 1.0, "hour": 1.0, "hours": 1.0, "min": 1 / 60, "d": 24.0, "day": 24.0,
             "days": 24.0},
    "temperature": {"f": 1.0, "c": 1.0, "k": 1.0},
    "fluid": {"": 1.0},
}
_UNIT_SHOWN = {"pressure": "MPa, psi, kPa", "width": "mm, um, in", "conductivity": "mD_ft (md-ft, mD·ft), D_ft, um2_cm",
               "permeability": "darcy, mD, um2", "time": "h, min, d", "temperature": "°F, °C, K", "fluid": "none"}
#: Sheet lines ``# Hold time per stress: 50 h`` (API RP 19D holds each stress 50 h): the time at pressure of
#: every row when the sheet has no time column.
HOLD_KEYS = ("hold_time", "hold_time_per_stress", "time_at_stress", "hold")
MAX_METADATA = 40  # '# key: value' lines recorded per sheet


@dataclass(frozen=True)
class _Column:
    """A column header as read: what it measures, whether it is an uncertainty, its unit's factor."""

    name: str  # as written
    quantity: str | None  # a value of COLUMN_NAMES, None when the words are not known
    sigma: bool
    scale: float | None  # to SI (hours for time); None: a unit the quantity does not have; nan: percent
    unit: str  # as written, for messages
    index: int = -1  # in the header


def _unit_key(text: str) -> str:
    """A unit as :data:`COLUMN_UNITS` keys it: lower case, µ as u, no separators, no degree sign."""
    text = text.lower().replace("µ", "u").replace("μ", "u").replace("²", "2").replace("°", "")
    text = "".join(c for c in text if c.isalnum() or c in "%/")  # md/ft is not md·ft: keep the slash
    return text.removeprefix("deg") if text not in ("d", "day", "days") else text


def _header(name: str) -> _Column:
    """Read one column header: ``closure_pressure_psi``, ``Closure Stress (psi)``, ``sigma_width_um``,
    ``± Conductivity (%)``."""
    text = name.strip()
    unit = None
    if text.endswith((")", "]")) and ("(" in text or "[" in text):
        cut = max(text.rfind("("), text.rfind("["))
        text, unit = text[:cut], text[cut + 1:-1].strip()
    lowered = text.lower().replace("µ", "u").replace("μ", "u").replace("²", "2")
    words = re.sub(r"[^a-z0-9%]+", "_", lowered.replace("±", "sigma_").replace("σ", "sigma_")).strip("_")
    sigma = words.startswith(("sigma_", "uncertainty_"))
    words = words.removeprefix("sigma_").removeprefix("uncertainty_")
    tokens = words.split("_")
    as_written = [t for t in re.split(r"[_\s,]+", text.strip()) if t]
    candidates = [(words, unit)] if unit is not None else []
    if unit is None:  # the unit is the last word(s): closure_pressure_psi, conductivity_mD_ft
        for k in range(len(tokens) - 1, 0, -1):
            shown = as_written[-(len(tokens) - k):] if len(as_written) == len(tokens) else tokens[k:]
            candidates.append(("_".join(tokens[:k]), " ".join(shown)))
        candidates.append((words, ""))
    for quantity_words, unit_text in candidates:
        quantity = COLUMN_NAMES.get(quantity_words)
        if quantity is None:
            continue
        key = _unit_key(unit_text)
        scale = math.nan if sigma and key == "%" else COLUMN_UNITS[quantity].get(key)
        if scale is not None or unit is not None or unit_text:
            return _Column(name, quantity, sigma, scale, unit_text)
    return _Column(name, None, sigma, None, unit or "")


@dataclass
class Data:
    """One measurement file, SI inside; NaN where a quantity is not measured."""

    pressure: np.ndarray
    time_h: np.ndarray
    width: np.ndarray
    sigma_width: np.ndarray
    conductivity: np.ndarray
    sigma_conductivity: np.ndarray
    path: str = ""
    metadata: dict[str, str] = field(default_factory=dict)
    """What the sheet states beyond the numbers (``# key: value`` lines, temperature and fluid columns): recorded
    and shown in the report; the model does not use it (the time at pressure excepted)."""

    @property
    def has_width(self) -> bool:
        return bool(np.isfinite(self.width).any())

    @property
    def has_conductivity(self) -> bool:
        return bool(np.isfinite(self.conductivity).any())


@dataclass
class Series:
    name: str
    case: Any
    conditions: dict[str, float]
    data: Data
    overrides: dict[str, Any] = field(default_factory=dict)

    def covariates(self) -> dict[str, float]:
        c = self.case
        return {"rock_modulus_GPa": c.rock.youngs_modulus / 1e9,
                "soak_time_d": self.conditions.get("soak_time", 0.0) / 86400.0,
                "layers": float(c.concentration.layers or 0.0),
                "proppant": {"ceramic": 0.0, "sand": 1.0}.get(c.proppant.name, 2.0)}


@dataclass
class Study:
    name: str
    path: Path
    series: list[Series]
    free: list[str]
    model: dict[str, dict[str, float]]  # mechanism name -> SI params (the study's model, before the ledger)
    ledger_path: Path
    source: dict[str, Any] = field(default_factory=dict)
    inputs: tuple[Path, ...] = ()
    """Every file the study was read from (study, base and series case files, CSVs) and its ledger: what no
    output of ``pwf`` may overwrite."""

    @property
    def n_points(self) -> int:
        return sum(int(np.isfinite(s.data.width).sum() + np.isfinite(s.data.conductivity).sum()) for s in self.series)


#: Most data rows of one measurement file (a conductivity test gives tens) and most series of one study.
MAX_ROWS = 10_000
MAX_SERIES = 200
#: What a measured value may be (SI, inclusive; ``0`` exclusive where the fits take a logarithm or divide by it):
#: beyond these a number is a typo or a unit mix-up, and it would overflow the fits' chi^2 or trend tests.
VALUE_RANGES = {"pressure": (0.0, 200e6), "width": (0.0, 0.1), "conductivity": (0.0, 1e8 * _MDFT),
                "permeability": (0.0, 1e5 * units.DARCY), "time": (0.0, 1e5), "temperature": (-500.0, 3000.0),
                "percent": (0.0, 100.0)}
#: Smallest uncertainty, relative to its value: a standardized residual divides by it.
MIN_RELATIVE_SIGMA = 1e-6
#: Longest soak a study's conditions may state (s): ten years.
MAX_SOAK_TIME = 3650 * 86400.0
_PRESSURE_COLUMNS = "closure_pressure_MPa, closure_pressure_psi, closure_pressure_kPa (or 'Closure stress (psi)')"
_KNOWN_COLUMNS = {"closure_pressure_MPa", "closure_pressure_psi", "closure_pressure_kPa", "width_mm", "width_um",
                  "width_in", "conductivity_mD_ft", "conductivity_um2_cm", "conductivity_D_ft", "permeability_darcy",
                  "time_h", "temperature_F", "temperature_C", "fluid"}


def read_csv(path: str | Path, name: str | None = None,
             uncertainty: dict[str, tuple[str, float]] | None = None) -> Data:
    """A measurement file or a laboratory/data-sheet table (UTF-8 CSV, units in the column names), SI inside.

    ``uncertainty`` (the series' ``uncertainty:``): quantity -> ``("relative", r)`` or ``("absolute", SI)``,
    for the columns that come without a ``sigma_…`` column (data sheets give none). Permeability becomes
    conductivity through the sheet's width column. :class:`StudyError` names the file (as ``name``, else its
    path), column and row of the first problem."""
    path = Path(path)
    where = loading.path_text(name if name is not None else path)  # a path from a study may be anything
    header, body, metadata = _csv_rows(path, where)
    cols = _columns(header, where)
    p = _values(body, cols["pressure"], where)
    if np.isnan(p).any():
        i = int(np.argmax(np.isnan(p)))
        raise StudyError(f"{where}: column {cols['pressure'].name!r} row {i + 2}: missing closure pressure")
    uncertainty = uncertainty or {}
    perm, sk = _measured(body, cols, "permeability", where, uncertainty)
    # a width without an uncertainty may still convert permeability to conductivity (it is then not compared)
    width, sw = _measured(body, cols, "width", where, uncertainty, optional_sigma=np.isfinite(perm).any())
    cond, sc = _measured(body, cols, "conductivity", where, uncertainty)
    if np.isfinite(perm).any():
        cond, sc = _from_permeability(body, cols, perm, sk, cond, sw, where, metadata)
        if np.isnan(sw).all():
            width = np.full(len(body), np.nan)
    if np.isnan(width).all() and np.isnan(cond).all():
        raise StudyError(f"{where}: no width_… or conductivity_… column; at least one is needed")
    time_h = _time(body, cols, metadata, where)
    for key in ("temperature", "fluid"):
        if key in cols:
            metadata[key] = _summary(body, cols[key], where)
    return Data(p, time_h, width, sw, cond, sc, str(path), metadata)


def _columns(header: list[str], where: str) -> dict[str, _Column]:
    """The header's columns by role (``pressure``, ``width``, ``sigma_width``, ...): each known, with a known
    unit, and given once."""
    parsed = [_header(h) for h in header]
    pressure = [c for c in parsed if c.quantity == "pressure" and not c.sigma]
    if not any(c.scale is not None for c in pressure):
        what = f"column {show(pressure[0].name)} has an unknown unit" if pressure else "no closure pressure column"
        raise StudyError(f"{where}: {what}; use one of {_PRESSURE_COLUMNS}")
    out: dict[str, _Column] = {}
    for j, c in enumerate(parsed):
        if c.name in header[:j]:
            raise StudyError(f"{where}: column {c.name!r} is given twice")
        if c.quantity is None or (c.sigma and c.quantity in ("time", "temperature", "fluid", "pressure")):
            raise StudyError(f"{where}: column {show(c.name)} is not known; allowed: "
                             f"{loading.allowed_text(_KNOWN_COLUMNS, c.name)} (data-sheet spellings: docs/evidence.md)")
        if c.scale is None:
            raise StudyError(f"{where}: column {show(c.name)} has an unknown unit {show(c.unit)}; "
                             f"{c.quantity} units: {_UNIT_SHOWN[c.quantity]}")
        role = ("sigma_" if c.sigma else "") + c.quantity
        if role in out:
            kind = {"pressure": "closure pressure"}.get(role, role.replace("_", " of "))
            raise StudyError(f"{where}: two {kind} columns ({out[role].name}, {c.name}); give one")
        out[role] = replace(c, index=j)
    return out


def _csv_rows(path: Path, where: str) -> tuple[list[str], list[list[str]], dict[str, str]]:
    """The header, the data rows, and the sheet's ``# key: value`` lines (its metadata) of a measurement file."""
    text = loading.read_text(path, where, StudyError, loading.MAX_CSV_BYTES)
    metadata: dict[str, str] = {}
    for line in text.splitlines():
        m = re.match(r"#\s*([A-Za-z][A-Za-z0-9 _/-]{0,40}?)\s*:\s*(\S.*)$", line)
        if m and len(metadata) < MAX_METADATA:
            metadata[re.sub(r"[^a-z0-9]+", "_", m.group(1).lower()).strip("_")] = loading.one_line(m.group(2), 200)
    lines = [line for line in text.splitlines() if line.strip() and not line.startswith("#")]
    reader = csv.reader(lines)
    try:
        rows = list(reader)
    except csv.Error as exc:  # a cell over csv's field limit, a stray quote
        raise StudyError(f"{where}: CSV row {reader.line_num}: {loading.one_line(str(exc), 80)}") from None
    if not rows:
        raise StudyError(f"{where}: empty; expected a header such as closure_pressure_MPa,width_mm,sigma_width_mm")
    header = [h.strip() for h in rows[0]]
    body = rows[1:]
    if not body:
        raise StudyError(f"{where}: no data rows")
    if len(body) > MAX_ROWS:
        raise StudyError(f"{where}: {len(body):,} data rows; at most {MAX_ROWS:,} are read")
    return header, body, metadata


def _cells(body: list[list[str]], col: _Column) -> list[str]:
    return [row[col.index].strip() if col.index < len(row) else "" for row in body]


def _values(body: list[list[str]], col: _Column, where: str, scale: float | None = None,
            quantity: str | None = None) -> np.ndarray:
    """One column in SI (NaN where empty); a cell that is not a number, negative or beyond
    :data:`VALUE_RANGES` (shown in the column's own unit) is refused."""
    quantity = quantity or col.quantity
    scale = col.scale if scale is None else scale
    lo, hi = VALUE_RANGES[quantity]
    strict = quantity in ("width", "conductivity", "permeability")
    out = np.empty(len(body))
    for i, cell in enumerate(_cells(body, col)):
        if cell == "":
            out[i] = np.nan
            continue
        try:
            out[i] = float(cell) * scale
        except ValueError:
            raise StudyError(f"{where}: column {col.name!r} row {i + 2}: {show(cell)} is not a number") from None
        if not np.isfinite(out[i]) or (out[i] < 0 and quantity != "temperature"):
            raise StudyError(f"{where}: column {col.name!r} row {i + 2}: {show(cell)} must be a finite number >= 0")
        if out[i] > hi or out[i] < lo or (out[i] <= lo and strict):
            low = f"above {lo / scale:g}" if strict else f"{lo / scale:g}"
            raise StudyError(f"{where}: column {col.name!r} row {i + 2}: {show(cell)} is out of range; "
                             f"allowed {low} to {hi / scale:g} {col.unit}".rstrip())
    return out


def _sigma(body: list[list[str]], cols: dict[str, _Column], quantity: str, value: np.ndarray, where: str,
           uncertainty: dict[str, tuple[str, float]]) -> np.ndarray | None:
    """The uncertainty of a measured column: its ``sigma_…`` column (in its own unit or ``%``), else the
    series' ``uncertainty``; ``None`` when neither gives one."""
    col = cols.get("sigma_" + quantity)
    if col is not None:
        if math.isnan(col.scale):  # percent of the value
            return value * _values(body, col, where, 1.0, "percent") / 100.0
        return _values(body, col, where, quantity=quantity)
    given = uncertainty.get(quantity)
    if given is None and quantity == "permeability":  # the sheet's conductivity, given as k; its % carries over
        given = uncertainty.get("conductivity")
        if given is not None and given[0] != "relative":
            raise StudyError(f"{where}: column {cols[quantity].name!r}: the series' uncertainty.conductivity must be "
                             "a percentage ('10 %') for a sheet that gives permeability")
    if given is None:
        return None
    kind, amount = given
    return value * amount if kind == "relative" else np.where(np.isfinite(value), amount, np.nan)


def _measured(body: list[list[str]], cols: dict[str, _Column], quantity: str, where: str,
              uncertainty: dict[str, tuple[str, float]], optional_sigma: bool = False
              ) -> tuple[np.ndarray, np.ndarray]:
    """A measured quantity and its uncertainty (NaN throughout when the file does not measure it)."""
    if quantity not in cols:
        if "sigma_" + quantity in cols:
            raise StudyError(f"{where}: column {cols['sigma_' + quantity].name!r} has no {quantity} column")
        return np.full(len(body), np.nan), np.full(len(body), np.nan)
    col = cols[quantity]
    value = _values(body, col, where)
    sigma = _sigma(body, cols, quantity, value, where, uncertainty)
    if sigma is None:
        if optional_sigma:
            return value, np.full(len(body), np.nan)
        sig = f"sigma_{col.name}" if "(" not in col.name else f"sigma {col.name}"
        raise StudyError(f"{where}: column {col.name!r} needs its uncertainty column {sig!r} "
                         f"(or the series' uncertainty.{quantity}, e.g. '10 %')")
    name = cols["sigma_" + quantity].name if "sigma_" + quantity in cols else f"uncertainty.{quantity}"
    bad = np.isfinite(value) & ~(sigma > 0)
    if bad.any():
        i = int(np.argmax(bad))
        raise StudyError(f"{where}: column {name!r} row {i + 2}: the uncertainty must be > 0")
    tiny = np.isfinite(value) & (sigma < MIN_RELATIVE_SIGMA * value)
    if tiny.any():
        i = int(np.argmax(tiny))
        raise StudyError(f"{where}: column {name!r} row {i + 2}: the uncertainty must be at least "
                         f"{MIN_RELATIVE_SIGMA:g} of the value")
    return value, sigma


def _from_permeability(body: list[list[str]], cols: dict[str, _Column], perm: np.ndarray, sigma: np.ndarray,
                       cond: np.ndarray, sigma_width: np.ndarray, where: str,
                       metadata: dict[str, str]) -> tuple[np.ndarray, np.ndarray]:
    """Conductivity k·w from a sheet's permeability and its width column (the width's relative uncertainty,
    when it has one, adds in quadrature)."""
    if np.isfinite(cond).any():
        raise StudyError(f"{where}: both a permeability and a conductivity column; give one")
    if "width" not in cols:
        raise StudyError(f"{where}: column {cols['permeability'].name!r}: permeability without a width column "
                         "cannot be compared (conductivity = permeability × width); give the sheet's conductivity "
                         "(md-ft) or its pack width")
    width = _values(body, cols["width"], where)
    missing = np.isfinite(perm) & np.isnan(width)
    if missing.any():
        i = int(np.argmax(missing))
        raise StudyError(f"{where}: column {cols['width'].name!r} row {i + 2}: a width is needed to turn the "
                         "permeability into a conductivity")
    rel = np.hypot(sigma / perm, np.nan_to_num(sigma_width / width))  # no width uncertainty: k's alone
    metadata["conductivity"] = f"from {cols['permeability'].name} × {cols['width'].name}"
    return perm * width, perm * width * rel


def _time(body: list[list[str]], cols: dict[str, _Column], metadata: dict[str, str], where: str) -> np.ndarray:
    """Hours at each row's closure pressure: the time column, else the sheet's ``# hold time per stress``,
    else 0."""
    if "time" in cols:
        return np.nan_to_num(_values(body, cols["time"], where))
    for key in HOLD_KEYS:
        if key in metadata:
            try:
                hours = units.parse(metadata[key], "time", f"{where}: # {key}") / 3600.0
            except units.UnitError as exc:
                raise StudyError(str(exc)) from None
            if not 0 <= hours <= VALUE_RANGES["time"][1]:
                raise StudyError(f"{where}: # {key}: {show(metadata[key])} is out of range; allowed 0 to 1e+05 h")
            return np.full(len(body), hours)
    return np.zeros(len(body))


def _summary(body: list[list[str]], col: _Column, where: str) -> str:
    """A metadata column in words: its distinct values (a temperature checked as a number) and its unit."""
    if col.quantity == "temperature":
        v = _values(body, col, where)
        v = v[np.isfinite(v)]
        lo, hi = (float(v.min()), float(v.max())) if v.size else (math.nan, math.nan)
        unit = "°" + col.unit.upper().replace("°", "").removeprefix("DEG") if col.unit else ""
        return f"{lo:g} {unit}" if lo == hi else f"{lo:g} to {hi:g} {unit}"
    values = list(dict.fromkeys(c for c in _cells(body, col) if c))
    return loading.one_line(", ".join(values), 200)


def write_csv(path: str | Path, data: Data) -> None:
    """Write a measurement file in MPa, um, mD·ft."""
    mdft = _MDFT
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["closure_pressure_MPa", "time_h", "width_um", "sigma_width_um", "conductivity_mD_ft",
                    "sigma_conductivity_mD_ft"])
        for i in range(data.pressure.size):
            def f(x, s):
                return "" if not np.isfinite(x) else f"{x / s:.6g}"
            w.writerow([f"{data.pressure[i] / 1e6:.6g}", f"{data.time_h[i]:.6g}", f(data.width[i], 1e-6),
                        f(data.sigma_width[i], 1e-6), f(data.conductivity[i], mdft),
                        f(data.sigma_conductivity[i], mdft)])


#: Keys of a case section of which a case names one: a series override naming one replaces the base's.
EXCLUSIVE_KEYS = {"proppant": ("sieve", "diameter", "size_distribution"),
                  "concentration": ("layers", "areal_density")}


def _merge(base: dict[str, Any], over: dict[str, Any], top: bool = True) -> dict[str, Any]:
    """``over`` laid onto ``base``, section by section. A series override of the size specification (or the
    concentration) replaces the base's: ``proppant: {diameter: 0.6 mm}`` drops the base's ``sieve``, instead of
    the case refusing two of them (which one case file still does)."""
    out = copy.deepcopy(base)
    for k, v in over.items():
        if top and k in EXCLUSIVE_KEYS and isinstance(v, dict):
            old = out.get(k)
            if isinstance(old, str) and k == "proppant":  # `proppant: sand` is `{type: sand}`
                old = {"type": old}
            if isinstance(old, dict) and any(key in v for key in EXCLUSIVE_KEYS[k]):
                old = {key: val for key, val in old.items() if key not in EXCLUSIVE_KEYS[k]}
            out[k] = old
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v, top=False)
        else:
            out[k] = copy.deepcopy(v)
    return out


_STUDY_FIELDS = {"name", "base", "free", "model", "ledger", "series", "description"}
_SERIES_FIELDS = {"name", "case", "overrides", "conditions", "data", "uncertainty"}


def load_study(path: str | Path) -> Study:
    """Read and validate a study: every section's type, each series' case (validated as a whole case), its
    conditions and measurement file, and the ledger (confined to the study's folder); :class:`StudyError` (one
    line naming the field or file) for the first problem. ``Study.inputs`` lists every file it read."""
    path = Path(path)
    data = loading.load_yaml(path, f"study file {show(str(path), 200)}", StudyError)
    if not isinstance(data, dict):
        raise StudyError(f"study file {show(str(path), 200)}: must be a mapping with a 'series' list")
    key = loading.unknown_key(data, _STUDY_FIELDS)
    if key is not None:
        raise StudyError(f"{key}: unknown study field; allowed: {', '.join(sorted(_STUDY_FIELDS))}")
    name = data.get("name", path.stem)
    if not isinstance(name, (str, int, float)) or isinstance(name, bool):
        raise StudyError(f"name: {show(name)} must be a text")
    root = path.parent
    inputs = [path]
    if isinstance(data.get("base"), str):
        inputs.append(root / data["base"])
    base = load_base(data.get("base"), root, StudyError)
    free = _free(data.get("free"))
    model = _model(data.get("model"))
    series_sec = data.get("series")
    if not isinstance(series_sec, list) or not series_sec:
        raise StudyError("series: must be a non-empty list of {name, overrides, conditions, data}")
    if len(series_sec) > MAX_SERIES:
        raise StudyError(f"series: {len(series_sec)} series; at most {MAX_SERIES} are read")
    series, names = [], set()
    for i, item in enumerate(series_sec):
        one = _series(item, i, base, root, inputs)
        if one.name in names:
            raise StudyError(f"series[{i}].name: {show(one.name)} is used twice")
        names.add(one.name)
        series.append(one)
    ledger = ledger_path(data.get("ledger"), path, inputs)
    read_ledger_file(ledger)  # a ledger that calibrate/compare could not read is refused now, in one line
    return Study(str(name), path, series, list(free), model, ledger, data, tuple([*inputs, ledger]))


def _free(value: Any) -> list[str]:
    """The study-wide free parameters: a list of distinct names of :data:`FREE_PARAMETERS`."""
    free = value or []
    if not isinstance(free, list):
        raise StudyError(f"free: must be a list; allowed entries: {', '.join(FREE_PARAMETERS)}")
    for i, f in enumerate(free):
        if not isinstance(f, str) or f not in FREE_PARAMETERS:
            raise StudyError(f"free[{i}]: {show(f)} is not known; allowed: {', '.join(FREE_PARAMETERS)}")
        if f in free[:i]:
            raise StudyError(f"free[{i}]: {f!r} is listed twice")
    return free


def _model(value: Any) -> dict[str, dict[str, float]]:
    """The study's model: ``{mechanisms: {name: params}}``, each validated by the mechanism that owns it."""
    from proppant_wf import mechanisms as mech_mod

    model_sec = value or {}
    if not isinstance(model_sec, dict) or loading.unknown_key(model_sec, {"mechanisms"}) is not None:
        raise StudyError("model: must be a mapping with 'mechanisms'")
    section = model_sec.get("mechanisms") or {}
    if not isinstance(section, dict):
        raise StudyError(f"model.mechanisms: must be a mapping of mechanism names to parameters, got {show(section)}")
    case_mod.check_mechanism_shapes(section, "model.mechanisms", StudyError)
    model: dict[str, dict[str, float]] = {}
    for name, raw in section.items():
        try:
            model[name] = mech_mod.parse_params(mech_mod.get(name), {} if raw is None else raw,
                                                f"model.mechanisms.{name}")
        except StudyError:
            raise
        except CaseError as exc:
            raise StudyError(str(exc).replace(f"mechanisms.{name}:", f"model.mechanisms.{name}:", 1)) from None
    return model


def _series(item: Any, i: int, base: dict[str, Any], root: Path, inputs: list[Path]) -> Series:
    """One entry of ``series:``: its case (base or ``case:``, then ``overrides:``), conditions and data."""
    f = f"series[{i}]"
    if not isinstance(item, dict):
        raise StudyError(f"{f}: must be a mapping with name and data")
    key = loading.unknown_key(item, _SERIES_FIELDS)
    if key is not None:
        raise StudyError(f"{f}.{key}: unknown field; allowed: {', '.join(sorted(_SERIES_FIELDS))}")
    name = item.get("name", f"series{i}")
    if not isinstance(name, (str, int)) or isinstance(name, bool):
        raise StudyError(f"{f}.name: {show(name)} must be a name (letters, digits, '_', '-' and '.')")
    name = str(name)
    case_data = base
    if "case" in item:
        if isinstance(item["case"], str):
            inputs.append(root / item["case"])
        case_data = load_base(item["case"], root, StudyError, field=f"{f}.case")
    overrides = item.get("overrides") or {}
    if not isinstance(overrides, dict):
        raise StudyError(f"{f}.overrides: must be a mapping of case sections, got {show(overrides)}")
    case_data = _merge(case_data, overrides)
    case_data["name"] = name
    try:
        c = case_mod.from_dict(case_data)
    except CaseError as exc:
        raise StudyError(f"{f}: {exc}") from None
    conditions = _conditions(item.get("conditions"), f)
    if "data" not in item:
        raise StudyError(f"{f}.data: required (a CSV of closure pressure against width and/or conductivity)")
    if not isinstance(item["data"], str) or not item["data"].strip():
        raise StudyError(f"{f}.data: {show(item['data'])} must be the path of a CSV file")
    inputs.append(root / item["data"])
    # named as the study writes it: the refusal already names the study's own path
    data = read_csv(root / item["data"], str(item["data"]), _uncertainty(item.get("uncertainty"), f))
    _check_sheet(data, c, f)
    return Series(name, c, conditions, data, overrides)


#: What a series' ``uncertainty:`` may say of a column without a ``sigma_…`` column: a percentage of the value
#: (0 to 100 %) or an amount in the quantity's unit.
_UNCERTAINTY = {"width": ("length", 1e-3, "mm"), "conductivity": ("conductivity", _MDFT, "mD*ft"),
                "permeability": ("permeability", units.DARCY, "darcy")}


def _uncertainty(value: Any, f: str) -> dict[str, tuple[str, float]]:
    """A series' ``uncertainty: {conductivity: 10 %, width: 20 um}``: quantity -> (relative|absolute, amount SI)."""
    section = value or {}
    if not isinstance(section, dict):
        raise StudyError(f"{f}.uncertainty: must be a mapping such as {{conductivity: 10 %}}, got {show(section)}")
    out = {}
    for key, raw in section.items():
        field_name = f"{f}.uncertainty.{loading.key_text(key)}"
        if key not in _UNCERTAINTY:
            raise StudyError(f"{field_name}: unknown quantity; allowed: {', '.join(_UNCERTAINTY)}")
        m = re.fullmatch(r"\s*(\d+\.?\d*(?:[eE][-+]?\d+)?)\s*%\s*", raw) if isinstance(raw, str) else None
        if m:
            pct = float(m.group(1))
            if not 0 < pct <= 100:
                raise StudyError(f"{field_name}: {show(raw)} is out of range; allowed above 0 to 100 %")
            out[key] = ("relative", pct / 100.0)
            continue
        dim, scale, unit = _UNCERTAINTY[key]
        try:
            si = units.parse(raw, dim, field_name)
            out[key] = ("absolute", case_mod.check_range(si, field_name, 1e-9 * scale, 1e6 * scale, unit, dim,
                                                         given=raw))
        except (CaseError, units.UnitError) as exc:
            raise StudyError(f"{exc} (or a percentage such as '10 %')") from None
    return out


def _check_sheet(data: Data, c: Any, f: str) -> None:
    """A sheet that states its proppant's concentration or mesh must agree with the series' case: the model
    would otherwise be compared with a different pack than the one measured."""
    stated = data.metadata.get("concentration")
    if stated is not None:
        try:
            rho = units.parse(stated, "areal_density", f"{f}: the sheet's # concentration")
        except units.UnitError as exc:
            raise StudyError(str(exc)) from None
        have = c.concentration.areal_density
        if have is None or abs(have - rho) > 0.01 * rho:
            has = f"{have / units.UNITS['areal_density']['lb/ft2']:.3g} lb/ft2" if have else \
                f"{c.concentration.layers} layer(s)"
            raise StudyError(f"{f}: the sheet states concentration {show(stated)} but the case has {has}; "
                             f"set overrides.concentration.areal_density: {stated}")
    mesh = data.metadata.get("mesh") or data.metadata.get("sieve")
    if mesh is not None and mesh.strip() in materials.SIEVES and c.size_label in materials.SIEVES \
            and c.size_label != mesh.strip():
        raise StudyError(f"{f}: the sheet states mesh {show(mesh)} but the case has sieve {c.size_label!r}; "
                         f"set overrides.proppant.sieve: {mesh.strip()}")


def _conditions(value: Any, f: str) -> dict[str, float]:
    """A series' conditions (SI): each a quantity of its :data:`CONDITIONS` dimension, within range."""
    section = value or {}
    if not isinstance(section, dict):
        raise StudyError(f"{f}.conditions: must be a mapping such as {{soak_time: 21 d}}, got {show(section)}")
    conditions = {}
    for key, raw in section.items():
        if key not in CONDITIONS:
            raise StudyError(f"{f}.conditions.{loading.key_text(key)}: unknown condition; "
                             f"allowed: {', '.join(CONDITIONS)}")
        field_name = f"{f}.conditions.{key}"
        try:
            si = units.parse(raw, CONDITIONS[key], field_name)
            conditions[key] = case_mod.check_range(si, field_name, 0.0, MAX_SOAK_TIME, "d", "time", given=raw)
        except (units.UnitError, CaseError) as exc:
            raise StudyError(str(exc)) from None
    return conditions


def ledger_path(value: Any, study_path: Path, inputs: list[Path]) -> Path:
    """The study's error ledger: a ``.json`` file inside the study's folder (``calibrate`` writes it), by default
    ``<study>.ledger.json``; a path that leaves the folder, or names an input of the study, is refused."""
    root = study_path.parent
    if value is None:
        return root / f"{study_path.stem}.ledger.json"
    if not isinstance(value, str) or not value.endswith(".json") or Path(value).is_absolute():
        raise StudyError(f"ledger: {show(value)} must be a .json file named relative to the study's folder")
    path = root / value
    try:
        inside = path.resolve().is_relative_to(root.resolve())
        clash = any(path.resolve() == p.resolve() for p in inputs)
    except (OSError, ValueError, RuntimeError):  # a NUL in the name, a symlink loop
        inside, clash = False, False
    if not inside:
        raise StudyError(f"ledger: {show(value)} leaves the study's folder; calibrate writes it there")
    if clash:
        raise StudyError(f"ledger: {show(value)} is an input of the study; calibrate would overwrite it")
    return path


def read_ledger_file(path: Path) -> list[dict[str, Any]]:
    """The ledger's entries (``[]`` when there is none yet), each checked for what ``calibrate``, ``compare`` and
    the report read from it; :class:`StudyError` (one line naming the ledger and the entry) otherwise."""
    label = f"ledger {show(path.name)}"
    try:
        if not path.exists() and not path.is_symlink():
            return []
    except OSError as exc:  # a name too long for the file system
        raise StudyError(f"{label}: cannot be read ({exc.strerror})") from None
    text = loading.read_text(path, label, StudyError, loading.MAX_CSV_BYTES)
    try:
        entries = json.loads(text)
    except (ValueError, RecursionError) as exc:  # not JSON, nested too deeply, an integer repr() refuses
        where = f" at line {exc.lineno}" if isinstance(exc, json.JSONDecodeError) else ""
        raise StudyError(f"{label}: not JSON{where}; it is written by pwf calibrate (delete it to start anew)") \
            from None
    if not isinstance(entries, list):
        raise StudyError(f"{label}: must be a JSON list of entries, got a {type(entries).__name__}")
    for i, entry in enumerate(entries):
        problem = _ledger_entry_problem(entry)
        if problem:
            raise StudyError(f"{label}: entry {i}: {problem}; it is written by pwf calibrate")
    return entries


def _ledger_entry_problem(entry: Any) -> str | None:
    """What is wrong with one ledger entry, or ``None``: its version, numbers, mechanisms and scales."""
    from proppant_wf import mechanisms as mech_mod

    def number(x: Any) -> bool:
        return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)

    if not isinstance(entry, dict):
        return f"must be a mapping, got {show(entry, 40)}"
    if not isinstance(entry.get("version"), str):
        return "'version' must be a text"
    for key in ("reduced_chi2", "rmse"):
        if not number(entry.get(key)):
            return f"{key!r} must be a finite number"
    mechs, scales, params = entry.get("mechanisms"), entry.get("scales", {}), entry.get("parameters")
    if not isinstance(mechs, dict) or not isinstance(scales, dict) or not isinstance(params, dict):
        return "'mechanisms', 'scales' and 'parameters' must be mappings"
    registry = mech_mod.registry()
    for name, values in mechs.items():
        if name not in registry or not isinstance(values, dict):
            return f"mechanism {show(name, 40)} is not known or has no parameter mapping"
        known = {p.name for p in registry[name].parameters}
        if any(k not in known or not number(v) for k, v in values.items()):
            return f"mechanism {name!r} has a parameter that is not known or not a finite number"
    if any(k not in FREE_PARAMETERS or not number(v) or v <= 0 for k, v in scales.items()):
        return "'scales' must map free parameters to positive numbers"
    if any(not isinstance(v, dict) or not all(isinstance(v.get(k), str) for k in ("display", "interval"))
           for v in params.values()):
        return "each of 'parameters' must have a 'display' and an 'interval' text"
    return None
