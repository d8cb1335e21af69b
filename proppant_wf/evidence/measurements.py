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
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from proppant_wf import case as case_mod
from proppant_wf.case import CaseError, loading, units
from proppant_wf.case.base import load_base
from proppant_wf.case.loading import show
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
VALUE_RANGES = {"pressure": (0.0, 200e6), "width": (0.0, 0.1), "conductivity": (0.0, 1e8 * _COND["conductivity_mD_ft"]),
                "time_h": (0.0, 1e5)}
#: Smallest uncertainty, relative to its value: a standardized residual divides by it.
MIN_RELATIVE_SIGMA = 1e-6
#: Longest soak a study's conditions may state (s): ten years.
MAX_SOAK_TIME = 3650 * 86400.0


def read_csv(path: str | Path, name: str | None = None) -> Data:
    """A measurement file (UTF-8 CSV, units in the column names), SI inside; :class:`StudyError` names the
    file (as ``name``, e.g. relative to its study, else its path), column and row of the first problem."""
    path = Path(path)
    # how the messages name the file (a path from a study may be anything)
    where = loading.path_text(name if name is not None else path)
    header, body = _csv_rows(path, where)
    pcol = [h for h in header if h in _PRESSURE]
    if len(pcol) != 1:
        bad = [h for h in header if h.startswith("closure_pressure")]
        what = f"column {show(bad[0])} has an unknown unit" if bad else "no closure pressure column"
        if len(pcol) > 1:
            what = f"two closure pressure columns ({pcol[0]}, {pcol[1]})"
        raise StudyError(f"{where}: {what}; use one of {', '.join(_PRESSURE)}")
    known = set(_PRESSURE) | set(_WIDTH) | set(_COND) | {"time_h"}
    known |= {f"sigma_{k}" for k in (*_WIDTH, *_COND)}
    for j, h in enumerate(header):
        if h not in known:
            raise StudyError(f"{where}: column {show(h)} is not known; allowed: {loading.allowed_text(known, h)}")
        if h in header[:j]:
            raise StudyError(f"{where}: column {h!r} is given twice")
    p = _column(header, body, pcol[0], _PRESSURE[pcol[0]], "pressure", where)
    if np.isnan(p).any():
        i = int(np.argmax(np.isnan(p)))
        raise StudyError(f"{where}: column {pcol[0]!r} row {i + 2}: missing closure pressure")
    width, sw = _pair(header, body, _WIDTH, "width", where)
    cond, sc = _pair(header, body, _COND, "conductivity", where)
    if np.isnan(width).all() and np.isnan(cond).all():
        raise StudyError(f"{where}: no width_… or conductivity_… column; at least one is needed")
    time_h = _column(header, body, "time_h", 1.0, "time_h", where) if "time_h" in header else np.zeros(len(body))
    time_h = np.nan_to_num(time_h)
    return Data(p, time_h, width, sw, cond, sc, str(path))


def _csv_rows(path: Path, where: str) -> tuple[list[str], list[list[str]]]:
    """The header (known, distinct column names) and the data rows of a measurement file."""
    text = loading.read_text(path, where, StudyError, loading.MAX_CSV_BYTES)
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
    return header, body


def _column(header: list[str], body: list[list[str]], name: str, scale: float, quantity: str,
            where: str) -> np.ndarray:
    """One column in SI (NaN where empty); a cell that is not a number, negative or beyond
    :data:`VALUE_RANGES` (shown in the column's own unit) is refused."""
    lo, hi = VALUE_RANGES[quantity.removeprefix("sigma_")]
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
            raise StudyError(f"{where}: column {name!r} row {i + 2}: {show(cell)} is not a number") from None
        if out[i] < 0 or not np.isfinite(out[i]):
            raise StudyError(f"{where}: column {name!r} row {i + 2}: {show(cell)} must be a finite number >= 0")
        if out[i] > hi or (out[i] <= lo and quantity in ("width", "conductivity")):
            low = f"above {lo / scale:g}" if quantity in ("width", "conductivity") else f"{lo / scale:g}"
            raise StudyError(f"{where}: column {name!r} row {i + 2}: {show(cell)} is out of range; "
                             f"allowed {low} to {hi / scale:g} {_unit_of(name)}")
    return out


def _unit_of(column: str) -> str:
    """The unit a column name carries: ``closure_pressure_psi`` -> ``psi``, ``sigma_conductivity_mD_ft`` ->
    ``mD ft``."""
    base = column.removeprefix("sigma_")
    for prefix in ("closure_pressure_", "width_", "conductivity_", "time_"):
        if base.startswith(prefix):
            return base[len(prefix):].replace("_", " ")
    return ""


def _pair(header: list[str], body: list[list[str]], table: dict[str, float], quantity: str,
          where: str) -> tuple[np.ndarray, np.ndarray]:
    """A measured quantity and its uncertainty (NaN throughout when the file does not measure it)."""
    cols = [h for h in header if h in table]
    if not cols:
        return np.full(len(body), np.nan), np.full(len(body), np.nan)
    if len(cols) > 1:
        raise StudyError(f"{where}: two {quantity} columns ({cols[0]}, {cols[1]}); give one")
    name = cols[0]
    sig = f"sigma_{name}"
    if sig not in header:
        raise StudyError(f"{where}: column {name!r} needs its uncertainty column {sig!r}")
    value = _column(header, body, name, table[name], quantity, where)
    sigma = _column(header, body, sig, table[name], "sigma_" + quantity, where)
    bad = np.isfinite(value) & ~(sigma > 0)
    if bad.any():
        i = int(np.argmax(bad))
        raise StudyError(f"{where}: column {sig!r} row {i + 2}: the uncertainty must be > 0")
    tiny = np.isfinite(value) & (sigma < MIN_RELATIVE_SIGMA * value)
    if tiny.any():
        i = int(np.argmax(tiny))
        raise StudyError(f"{where}: column {sig!r} row {i + 2}: the uncertainty must be at least "
                         f"{MIN_RELATIVE_SIGMA:g} of the value")
    return value, sigma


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


_STUDY_FIELDS = {"name", "base", "free", "model", "ledger", "series", "description"}
_SERIES_FIELDS = {"name", "case", "overrides", "conditions", "data"}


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
    return Series(name, c, conditions, read_csv(root / item["data"], str(item["data"])), overrides)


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
