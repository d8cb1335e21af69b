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
"""

from __future__ import annotations

import copy
import itertools
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from proppant_wf.case import CaseError, from_dict, units
from proppant_wf.case.base import load_base
from proppant_wf.workflow.workspace import data_hash

_SAFE = re.compile(r"^[A-Za-z0-9_.-]+$")
_FIELD = re.compile(r"^[a-z_]+(\.[a-z_]+)*$")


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
    settings: dict[str, Any]  # executor sections (slurm, pbs, local) as written


def load(path: str | Path) -> Sweep:
    """Read, expand and validate a sweep file."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise CaseError(f"sweep file {str(path)!r}: cannot be read ({exc})") from None
    if not isinstance(data, dict):
        raise CaseError(f"sweep file {str(path)!r}: must be a mapping")
    unknown = set(data) - {"name", "base", "grid", "design", "slurm", "pbs", "local"}
    if unknown:
        raise CaseError(f"{sorted(unknown)[0]}: unknown sweep section; "
                        "allowed: name, base, grid, design, slurm, pbs, local")
    name = str(data.get("name", path.stem))
    if not _SAFE.match(name):
        raise CaseError(f"name: {name!r} may contain only letters, digits, '_', '-' and '.'")
    base = load_base(data.get("base"), path.parent)
    if ("grid" in data) == ("design" in data):
        raise CaseError("grid: give exactly one of grid or design")
    assignments = _grid(data["grid"]) if "grid" in data else _design(data["design"])
    points = []
    for index, values in enumerate(assignments):
        case_data = copy.deepcopy(base)
        for field_path, value in values.items():
            _set(case_data, field_path, value)
        label = "-".join(_short(f, v) for f, v in values.items())
        point_name = f"{name}-{index:03d}" + (f"-{label}" if label else "")
        case_data["name"] = point_name
        try:
            from_dict(copy.deepcopy(case_data))
        except CaseError as exc:
            raise CaseError(f"point {index} ({', '.join(f'{k}={v}' for k, v in values.items())}): {exc}") from None
        points.append(Point(index, point_name, values, case_data, data_hash(case_data)[:12]))
    return Sweep(name, path, tuple(points), {k: data.get(k, {}) or {} for k in ("slurm", "pbs", "local")})


def _grid(grid: Any) -> list[dict[str, Any]]:
    if not isinstance(grid, dict) or not grid:
        raise CaseError("grid: must map case fields (e.g. rock.youngs_modulus) to lists of values")
    for key, values in grid.items():
        _check_field(f"grid.{key}", key)
        if not isinstance(values, list) or not values:
            raise CaseError(f"grid.{key}: must be a non-empty list of values")
    keys = list(grid)
    return [dict(zip(keys, combo, strict=True)) for combo in itertools.product(*(grid[k] for k in keys))]


def _design(design: Any) -> list[dict[str, Any]]:
    if not isinstance(design, dict):
        raise CaseError("design: must be a mapping with method, count, seed and bounds")
    method = design.get("method", "latin_hypercube")
    if method != "latin_hypercube":
        raise CaseError(f"design.method: {method!r} is not known; allowed: latin_hypercube")
    count = design.get("count")
    if isinstance(count, bool) or not isinstance(count, int) or not 1 <= count <= 100_000:
        raise CaseError(f"design.count: {count!r} is out of range; allowed integers 1 to 100000")
    seed = design.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise CaseError(f"design.seed: {seed!r} must be a non-negative integer")
    bounds = design.get("bounds")
    if not isinstance(bounds, dict) or not bounds:
        raise CaseError("design.bounds: must map case fields to [low, high] with units")
    ranges = []
    for key, pair in bounds.items():
        _check_field(f"design.bounds.{key}", key)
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
    if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in pair):
        lo, hi, unit, dim = float(pair[0]), float(pair[1]), None, None
    else:
        unit = str(pair[0]).split(maxsplit=1)[-1].strip()
        dim = next((d for d, table in units.UNITS.items() if unit in table), None)
        if dim is None:
            raise CaseError(f"{field_name}: unit {unit!r} is not known")
        try:
            lo, hi = (units.parse(v, dim, field_name) for v in pair)
        except units.UnitError as exc:
            raise CaseError(str(exc)) from None
    if not lo < hi:
        raise CaseError(f"{field_name}: low {pair[0]!r} must be below high {pair[1]!r}")
    return lo, hi, unit, dim


def _check_field(label: str, key: str) -> None:
    if not _FIELD.match(key):
        raise CaseError(f"{label}: not a case field path (lower-case names joined by '.')")


def _set(data: dict[str, Any], dotted: str, value: Any) -> None:
    *parents, leaf = dotted.split(".")
    node = data
    for part in parents:
        child = node.get(part)
        if isinstance(child, str):  # a preset written as a string: turn it into a mapping
            child = {"preset": child} if part == "rock" else {"type": child}
        node[part] = child = dict(child or {})
        node = child
    node[leaf] = value


def _short(field_path: str, value: Any) -> str:
    leaf = field_path.split(".")[-1]
    text = re.sub(r"[^A-Za-z0-9.]+", "", str(value))
    return f"{leaf}{text}"[:40]
