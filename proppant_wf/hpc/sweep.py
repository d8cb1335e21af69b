"""Sweep files: a base case and the parameters to vary, expanded into one case per point.

```yaml
name: modulus_sweep
base: ../quick_monolayer.yaml          # relative to this file
grid:                                  # every combination of the lists ...
  rock.youngs_modulus: [0.5 GPa, 1 GPa, 5 GPa, 20 GPa]
  concentration.layers: [1, 2]
design:                                # ... or a seeded Latin hypercube within bounds
  method: latin_hypercube
  count: 20
  seed: 1
  bounds:
    rock.youngs_modulus: [0.5 GPa, 30 GPa]
```

Each point is a full case (validated like any case file: an invalid value names the sweep field and
the point) with a stable, readable name and a content hash.

Two optional sections serve studies of several configurations at several sizes (the paper's figures,
``cases/paper/``):

```yaml
series:                                # named overrides of the base, each crossed with the grid
  monolayer: {concentration.layers: 1}
  rough: {mechanisms: {roughness: {amplitude: 50 um}}}
scale: reduced                         # the scale used when none is asked for
scales:                                # named sizes of the same design
  reduced: {set: {plates.length_x: 4 mm, flow.voxel: 0.04 mm}}
  tiny: {set: {...}, grid: {rock.youngs_modulus: [1 GPa, 20 GPa]}, series: [monolayer]}
```

A file with series needs no grid (one point per series). A scale ``set``s fields first, then the series'
fields, then the grid's; its ``grid`` replaces the value lists of grid fields and its ``series`` keeps only
the series named. A field without a dot (``proppant: {...}``) replaces the whole section. A sweep with
scales runs in ``runs/<name>-<scale>``, so the scales of one file never share point folders.
"""

from __future__ import annotations

import copy
import itertools
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from proppant_wf.case import MAX_NAME_CHARS, CaseError, from_dict, loading, units
from proppant_wf.case.base import load_base
from proppant_wf.case.loading import show
from proppant_wf.hpc import batch
from proppant_wf.workflow.workspace import data_hash

_SAFE = re.compile(r"[A-Za-z0-9_.-]{1,60}")  # matched whole: one folder name under runs/
_FIELD = re.compile(r"[a-z_]+(\.[a-z_]+)*")  # matched whole: no newline after the field path
_SECTIONS = {"name", "base", "grid", "design", "slurm", "pbs", "local", "series", "scale", "scales"}
_SCALE_KEYS = {"set", "grid", "series"}
#: Most points a sweep may expand to: each is a full solver run, and each is validated before any starts.
MAX_POINTS = 10_000


@dataclass(frozen=True)
class Point:
    """One case of a sweep."""

    index: int
    name: str
    values: dict[str, Any]  # swept field -> value as written (with units)
    case_data: dict[str, Any]  # the full case mapping
    digest: str  # content hash of case_data


@dataclass(frozen=True)
class Sweep:
    name: str
    path: Path
    points: tuple[Point, ...]
    settings: dict[str, Any]  # executor sections (slurm, pbs, local), checked (proppant_wf.hpc.batch)
    scale: str | None = None  # the scale expanded (None: the file has no scales)


def load(path: str | Path, scale: str | None = None) -> Sweep:
    """Read, expand and validate a sweep file: every section, then every point as a whole case.

    ``scale`` picks one of the file's ``scales`` (default: its ``scale:``, else its first); a file without
    scales refuses any.
    """
    path = Path(path)
    data = loading.load_yaml(path, f"sweep file {show(str(path), 200)}") or {}
    if not isinstance(data, dict):
        raise CaseError(f"sweep file {show(str(path), 200)}: must be a mapping")
    key = loading.unknown_key(data, _SECTIONS)
    if key is not None:
        raise CaseError(f"{key}: unknown sweep section; allowed: {', '.join(sorted(_SECTIONS))}")
    name = _name(data.get("name", path.stem))
    scale, chosen = _scale(data, scale)
    if scale is not None:
        name = _name(f"{name}-{scale}")
    settings = {"slurm": batch.check_batch("slurm", data.get("slurm")),
                "pbs": batch.check_batch("pbs", data.get("pbs")), "local": batch.check_local(data.get("local"))}
    base = load_base(data.get("base"), path.parent)
    if ("grid" in data) == ("design" in data) and not ("series" in data and "grid" not in data):
        raise CaseError("grid: give exactly one of grid or design (or only series)")
    for field_path, value in _overrides(chosen.get("set"), f"scales.{scale}.set").items():
        _set(base, field_path, value)
    series = _series(data.get("series"), chosen.get("series"), scale)
    if "grid" in chosen:  # a scale's grid replaces lists of the file's grid, and only those
        lists = chosen["grid"]
        if not isinstance(lists, dict) or not isinstance(data.get("grid"), dict):
            raise CaseError(f"scales.{scale}.grid: must map fields of the sweep's grid to lists of values")
        unknown = [k for k in lists if k not in data["grid"]]
        if unknown:
            raise CaseError(f"scales.{scale}.grid.{loading.key_text(unknown[0])}: not a field of grid")
    if "grid" in data:
        grid = data["grid"]
        if isinstance(grid, dict) and "grid" in chosen:
            grid = {**grid, **chosen["grid"]}
        assignments = _grid(grid)
    else:
        assignments = _design(data["design"]) if "design" in data else [{}]
    if len(series) * len(assignments) > MAX_POINTS:
        raise CaseError(f"series: {len(series) * len(assignments):,} points; a sweep may have at most "
                        f"{MAX_POINTS:,}")
    points = []
    for index, (series_name, overrides, values) in enumerate(
            (n, o, v) for n, o in series.items() for v in assignments):
        case_data = copy.deepcopy(base)
        for field_path, value in {**overrides, **values}.items():
            _set(case_data, field_path, value)
        if series_name:  # the series is a value of the point: it is a column of the collected table
            values = {"series": series_name, **values}
        label = "-".join(str(v) if f == "series" else _short(f, v) for f, v in values.items())
        # cut to the longest case name: it names the point's folder (names of before stay as they were)
        point_name = (f"{name}-{index:03d}" + (f"-{label}" if label else ""))[:MAX_NAME_CHARS]
        case_data["name"] = point_name
        try:
            from_dict(copy.deepcopy(case_data))
        except CaseError as exc:
            raise CaseError(f"point {index} ({describe(values, 50)}): {exc}") from None
        points.append(Point(index, point_name, values, case_data, data_hash(case_data)[:12]))
    return Sweep(name, path, tuple(points), settings, scale)


def _scale(data: dict[str, Any], asked: str | None) -> tuple[str | None, dict[str, Any]]:
    """The scale to expand and its entry (``{}`` for a file without scales)."""
    scales = data.get("scales")
    if scales is None:
        if asked is not None or "scale" in data:
            raise CaseError(f"--scale: {show(asked or data.get('scale'))}: this sweep file has no scales")
        return None, {}
    if not isinstance(scales, dict) or not scales:
        raise CaseError("scales: must map scale names to {set, grid, series}")
    bad = next((k for k in scales if not isinstance(k, str) or not _SAFE.fullmatch(k) or len(k) > 30), None)
    if bad is not None:
        raise CaseError(f"scales.{loading.key_text(bad)}: a scale name is letters, digits, '_', '-', '.'")
    scale = asked if asked is not None else data.get("scale", next(iter(scales)))
    if not isinstance(scale, str) or scale not in scales:
        raise CaseError(f"--scale: {show(scale)} is not a scale of this sweep; allowed: {', '.join(scales)}")
    entry = scales[scale] if scales[scale] is not None else {}
    if not isinstance(entry, dict):
        raise CaseError(f"scales.{scale}: must be a mapping with set, grid or series")
    key = loading.unknown_key(entry, _SCALE_KEYS)
    if key is not None:
        raise CaseError(f"scales.{scale}.{key}: unknown field; allowed: grid, series, set")
    return scale, entry


def _overrides(value: Any, label: str) -> dict[str, Any]:
    """A mapping of case field paths to values (``{}`` for none)."""
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise CaseError(f"{label}: must map case fields (e.g. plates.length_x) to values")
    for key in value:
        _check_field(f"{label}.{loading.key_text(key)}", key)
    return dict(value)


def _series(value: Any, kept: Any, scale: str | None) -> dict[str, dict[str, Any]]:
    """The named series (``{"": {}}`` for none), only those a scale keeps."""
    if value is None:
        return {"": {}}
    if not isinstance(value, dict) or not value:
        raise CaseError("series: must map series names to overrides of the base")
    for key in value:
        if not isinstance(key, str) or not _SAFE.fullmatch(key) or len(key) > 30:
            raise CaseError(f"series.{loading.key_text(key)}: a series name is letters, digits, '_', '-', '.'")
    series = {k: _overrides(v, f"series.{k}") for k, v in value.items()}
    if kept is None:
        return series
    if not isinstance(kept, list) or not kept or any(not isinstance(k, str) or k not in series for k in kept):
        raise CaseError(f"scales.{scale}.series: {show(kept)} must list series of this sweep "
                        f"({', '.join(series)})")
    return {k: series[k] for k in kept}


def describe(values: dict[str, Any], limit: int = 100) -> str:
    """A point's values as one short line: ``rock.youngs_modulus=1 GPa, concentration.layers=2``.

    A value that is not a short printable string is shown as :func:`~proppant_wf.case.loading.show` does
    (quoted, newlines escaped), so a value can never split a point's line or a message in two.
    """
    text = ", ".join(f"{k}={_value_text(v)}" for k, v in values.items())  # keys: checked field paths
    return text if len(text) <= limit else text[:limit - 3] + "..."


def _value_text(value: Any) -> str:
    if isinstance(value, str) and value.isprintable() and len(value) <= 30:
        return value
    return show(value, 24)  # a long value is echoed at more length by the refusal that follows


def _name(value: Any) -> str:
    """The sweep's name: one folder name under ``runs/`` (letters, digits, _ - .), never ``.`` or ``..``."""
    name = str(value) if isinstance(value, (str, int)) and not isinstance(value, bool) else ""
    if not _SAFE.fullmatch(name):
        raise CaseError(f"name: {show(value)} may contain only letters, digits, '_', '-' and '.' "
                        "(at most 60 characters)")
    if not name.strip("."):  # '.' and '..' name the current and the parent folder, not a sweep folder
        raise CaseError(f"name: {name!r} is not a folder of its own; name the sweep with letters or digits")
    return name


def _grid(grid: Any) -> list[dict[str, Any]]:
    """Every combination of the grid's value lists (at most :data:`MAX_POINTS`)."""
    if not isinstance(grid, dict) or not grid:
        raise CaseError("grid: must map case fields (e.g. rock.youngs_modulus) to lists of values")
    for key, values in grid.items():
        _check_field(f"grid.{loading.key_text(key)}", key)
        if not isinstance(values, list) or not values:
            raise CaseError(f"grid.{key}: must be a non-empty list of values")
    count = math.prod(len(v) for v in grid.values())
    if count > MAX_POINTS:
        raise CaseError(f"grid: {count:,} combinations; a sweep may have at most {MAX_POINTS:,} points")
    keys = list(grid)
    return [dict(zip(keys, combo, strict=True)) for combo in itertools.product(*(grid[k] for k in keys))]


def _design(design: Any) -> list[dict[str, Any]]:
    """A seeded Latin hypercube of ``count`` points within ``bounds``."""
    if not isinstance(design, dict):
        raise CaseError("design: must be a mapping with method, count, seed and bounds")
    key = loading.unknown_key(design, {"method", "count", "seed", "bounds"})
    if key is not None:
        raise CaseError(f"design.{key}: unknown field; allowed: bounds, count, method, seed")
    method = design.get("method", "latin_hypercube")
    if method != "latin_hypercube":
        raise CaseError(f"design.method: {show(method)} is not known; allowed: latin_hypercube")
    count = design.get("count")
    if isinstance(count, bool) or not isinstance(count, int) or not 1 <= count <= MAX_POINTS:
        raise CaseError(f"design.count: {show(count)} is out of range; allowed integers 1 to {MAX_POINTS}")
    seed = design.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise CaseError(f"design.seed: {show(seed)} must be a non-negative integer")
    bounds = design.get("bounds")
    if not isinstance(bounds, dict) or not bounds:
        raise CaseError("design.bounds: must map case fields to [low, high] with units")
    ranges = []
    for key, pair in bounds.items():
        _check_field(f"design.bounds.{loading.key_text(key)}", key)
        if not isinstance(pair, list) or len(pair) != 2:
            raise CaseError(f"design.bounds.{key}: must be [low, high]")
        ranges.append((key, *_bound_pair(f"design.bounds.{key}", pair)))
    rng = np.random.default_rng(seed)
    # Latin hypercube: one sample in each of `count` equal strata per dimension, strata shuffled
    strata = np.stack([rng.permutation(count) for _ in ranges], axis=1)
    u = (strata + rng.random((count, len(ranges)))) / count
    out = []
    for row in u:
        values = {}
        for (key, lo, hi, unit, dim), x in zip(ranges, row, strict=True):
            v = lo + x * (hi - lo)
            values[key] = f"{units.convert(v, unit, dim):.6g} {unit}" if unit else float(f"{v:.6g}")
        out.append(values)
    return out


def _bound_pair(field_name: str, pair: list[Any]) -> tuple[float, float, str | None, str | None]:
    """``[low, high]``: two numbers, or two quantities of one dimension; finite, low below high."""
    if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in pair):
        lo, hi, unit, dim = float(pair[0]), float(pair[1]), None, None
    else:
        words = str(pair[0]).split(maxsplit=1) if isinstance(pair[0], str) else []
        unit = words[-1].strip() if words else ""
        dim = next((d for d, table in units.UNITS.items() if unit in table), None)
        if dim is None:
            raise CaseError(f"{field_name}: unit {show(unit)} is not known")
        try:
            lo, hi = (units.parse(v, dim, field_name) for v in pair)
        except units.UnitError as exc:
            raise CaseError(str(exc)) from None
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise CaseError(f"{field_name}: {show(pair)} must be finite")
    if not lo < hi:
        raise CaseError(f"{field_name}: low {show(pair[0])} must be below high {show(pair[1])}")
    return lo, hi, unit, dim


def _check_field(label: str, key: Any) -> None:
    """A swept field: a case field path, lower-case names joined by dots (at most 60 characters)."""
    if not isinstance(key, str) or len(key) > 60 or not _FIELD.fullmatch(key):
        raise CaseError(f"{label}: not a case field path (lower-case names joined by '.')")


def _set(data: dict[str, Any], dotted: str, value: Any) -> None:
    """Set the field ``dotted`` (``rock.youngs_modulus``) of a case mapping, making its sections as needed.

    A section written as a preset (``rock: sandstone_2h``, ``proppant: ceramic``) or a switch (``coupling:
    false``) becomes the mapping it stands for; one that is a list or any other value has no fields to set.
    """
    *parents, leaf = dotted.split(".")
    node = data
    for depth, part in enumerate(parents):
        child = node.get(part)
        if isinstance(child, str) and part in ("rock", "proppant") and depth == 0:
            child = {"preset": child} if part == "rock" else {"type": child}
        elif isinstance(child, bool) and part == "coupling" and depth == 0:
            child = {"enabled": child}
        elif child is not None and not isinstance(child, dict):
            where = ".".join(parents[:depth + 1])
            raise CaseError(f"grid.{dotted}: {where} is {show(child, 40)}, not a section with fields")
        node[part] = child = dict(child or {})
        node = child
    node[leaf] = value


def _short(field_path: str, value: Any) -> str:
    leaf = field_path.split(".")[-1]
    text = re.sub(r"[^A-Za-z0-9.]+", "", show(value, 200) if not isinstance(value, str) else value[:200])
    return f"{leaf}{text}"[:40]
