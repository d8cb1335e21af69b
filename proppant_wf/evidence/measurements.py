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
``sigma_conductivity_…``; optional ``time_h`` (hours at that closure pressure). Every problem is one line
naming the file, column and row (:class:`StudyError`, a :class:`proppant_wf.case.CaseError`).
"""

from __future__ import annotations

import copy
import csv
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from proppant_wf import case as case_mod
from proppant_wf.case import CaseError, units
from proppant_wf.case.base import load_base
from proppant_wf.errors import StudyError  # defined in the one error tree, exported here

FREE_PARAMETERS = {
    # name: (bounds, default, log) - multipliers shared by all series of a study
    "conductivity_scale": ((0.1, 10.0), 1.0, True),
    "rock_modulus_scale": ((0.1, 10.0), 1.0, True),
}
CONDITIONS = {"soak_time": "time"}

_PRESSURE = {"closure_pressure_MPa": 1e6, "closure_pressure_psi": units.PSI, "closure_pressure_kPa": 1e3}
_WIDTH = {"width_mm": 1e-3, "width_um": 1e-6, "width_in": units.INCH}
_COND = {"conductivity_mD_ft": units.UNITS["conductivity"]["mD*ft"],
         "conductivity_um2_cm": units.UNITS["conductivity"]["um2*cm"],
         "conductivity_D_ft": units.UNITS["conductivity"]["D*ft"]}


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

    @property
    def n_points(self) -> int:
        return sum(int(np.isfinite(s.data.width).sum() + np.isfinite(s.data.conductivity).sum()) for s in self.series)


def read_csv(path: str | Path) -> Data:
    path = Path(path)
    where = str(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise StudyError(f"{where}: cannot be read ({exc.strerror})") from None
    rows = list(csv.reader([line for line in text.splitlines() if line.strip() and not line.startswith("#")]))
    if not rows:
        raise StudyError(f"{where}: empty; expected a header such as closure_pressure_MPa,width_mm,sigma_width_mm")
    header = [h.strip() for h in rows[0]]
    body = rows[1:]
    if not body:
        raise StudyError(f"{where}: no data rows")
    pcol = [h for h in header if h in _PRESSURE]
    if len(pcol) != 1:
        bad = [h for h in header if h.startswith("closure_pressure")]
        what = f"column {bad[0]!r} has an unknown unit" if bad else "no closure pressure column"
        raise StudyError(f"{where}: {what}; use one of {', '.join(_PRESSURE)}")
    known = set(_PRESSURE) | set(_WIDTH) | set(_COND) | {"time_h"}
    known |= {f"sigma_{k}" for k in (*_WIDTH, *_COND)}
    for h in header:
        if h not in known:
            raise StudyError(f"{where}: column {h!r} is not known; allowed: {', '.join(sorted(known))}")

    def column(name: str, scale: float) -> np.ndarray:
        j = header.index(name)
        out = np.empty(len(body))
        for i, row in enumerate(body):
            cell = row[j].strip() if j < len(row) else ""
            if cell == "":
                out[i] = np.nan
                continue
            try:
                out[i] = float(cell) * scale
            except ValueError:
                raise StudyError(f"{where}: column {name!r} row {i + 2}: {cell!r} is not a number") from None
            if out[i] < 0 or not np.isfinite(out[i]):
                raise StudyError(f"{where}: column {name!r} row {i + 2}: {cell!r} must be a finite number >= 0")
        return out

    def pair(table: dict[str, float], label: str) -> tuple[np.ndarray, np.ndarray]:
        cols = [h for h in header if h in table]
        if not cols:
            return np.full(len(body), np.nan), np.full(len(body), np.nan)
        name = cols[0]
        sig = f"sigma_{name}"
        if sig not in header:
            raise StudyError(f"{where}: column {name!r} needs its uncertainty column {sig!r}")
        value, sigma = column(name, table[name]), column(sig, table[name])
        bad = np.isfinite(value) & ~(sigma > 0)
        if bad.any():
            i = int(np.argmax(bad))
            raise StudyError(f"{where}: column {sig!r} row {i + 2}: the uncertainty must be > 0")
        return value, sigma

    p = column(pcol[0], _PRESSURE[pcol[0]])
    if np.isnan(p).any():
        i = int(np.argmax(np.isnan(p)))
        raise StudyError(f"{where}: column {pcol[0]!r} row {i + 2}: missing closure pressure")
    width, sw = pair(_WIDTH, "width")
    cond, sc = pair(_COND, "conductivity")
    if np.isnan(width).all() and np.isnan(cond).all():
        raise StudyError(f"{where}: no width_… or conductivity_… column; at least one is needed")
    time_h = column("time_h", 1.0) if "time_h" in header else np.zeros(len(body))
    time_h = np.nan_to_num(time_h)
    return Data(p, time_h, width, sw, cond, sc, where)


def write_csv(path: str | Path, data: Data) -> None:
    """Write a measurement file in MPa, um, mD·ft."""
    mdft = _COND["conductivity_mD_ft"]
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


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def load_study(path: str | Path) -> Study:
    from proppant_wf import mechanisms as mech_mod

    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise StudyError(f"study file {str(path)!r}: cannot be read ({exc.strerror})") from None
    except yaml.YAMLError:
        raise StudyError(f"study file {str(path)!r}: not valid YAML") from None
    if not isinstance(data, dict):
        raise StudyError(f"study file {str(path)!r}: must be a mapping with a 'series' list")
    allowed = {"name", "base", "free", "model", "ledger", "series", "description"}
    for key in data:
        if key not in allowed:
            raise StudyError(f"{key}: unknown study field; allowed: {', '.join(sorted(allowed))}")
    root = path.parent
    base = load_base(data.get("base"), root, StudyError)
    free = data.get("free", []) or []
    if not isinstance(free, list):
        raise StudyError(f"free: must be a list; allowed entries: {', '.join(FREE_PARAMETERS)}")
    for i, f in enumerate(free):
        if f not in FREE_PARAMETERS:
            raise StudyError(f"free[{i}]: {f!r} is not known; allowed: {', '.join(FREE_PARAMETERS)}")
    model_sec = data.get("model", {}) or {}
    if not isinstance(model_sec, dict) or set(model_sec) - {"mechanisms"}:
        raise StudyError("model: must be a mapping with 'mechanisms'")
    model: dict[str, dict[str, float]] = {}
    for name, raw in (model_sec.get("mechanisms") or {}).items():
        try:
            model[name] = mech_mod.parse_params(mech_mod.get(str(name)), raw, f"model.mechanisms.{name}")
        except StudyError:
            raise
        except CaseError as exc:
            raise StudyError(str(exc).replace(f"mechanisms.{name}:", f"model.mechanisms.{name}:", 1)) from None
    series_sec = data.get("series")
    if not isinstance(series_sec, list) or not series_sec:
        raise StudyError("series: must be a non-empty list of {name, overrides, conditions, data}")
    series = []
    names = set()
    for i, item in enumerate(series_sec):
        f = f"series[{i}]"
        if not isinstance(item, dict):
            raise StudyError(f"{f}: must be a mapping with name and data")
        for key in item:
            if key not in {"name", "case", "overrides", "conditions", "data"}:
                raise StudyError(f"{f}.{key}: unknown field; allowed: case, conditions, data, name, overrides")
        name = str(item.get("name", f"series{i}"))
        if name in names:
            raise StudyError(f"{f}.name: {name!r} is used twice")
        names.add(name)
        case_data = base
        if "case" in item:
            try:
                case_data = yaml.safe_load((root / str(item["case"])).read_text()) or {}
            except OSError:
                raise StudyError(f"{f}.case: {item['case']!r} cannot be read") from None
        case_data = _merge(case_data, item.get("overrides") or {})
        case_data["name"] = name
        try:
            c = case_mod.from_dict(case_data)
        except CaseError as exc:
            raise StudyError(f"{f}: {exc}") from None
        conditions = {}
        for key, value in (item.get("conditions") or {}).items():
            if key not in CONDITIONS:
                raise StudyError(f"{f}.conditions.{key}: unknown condition; allowed: {', '.join(CONDITIONS)}")
            try:
                conditions[key] = units.parse(value, CONDITIONS[key], f"{f}.conditions.{key}")
            except units.UnitError as exc:
                raise StudyError(str(exc)) from None
        if "data" not in item:
            raise StudyError(f"{f}.data: required (a CSV of closure pressure against width and/or conductivity)")
        series.append(Series(name, c, conditions, read_csv(root / str(item["data"])), item.get("overrides") or {}))
    ledger = root / str(data.get("ledger", f"{path.stem}.ledger.json"))
    return Study(str(data.get("name", path.stem)), path, series, list(free), model, ledger, data)
