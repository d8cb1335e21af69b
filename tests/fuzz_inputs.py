"""Malformed pwf inputs for fuzzing: valid cases, studies (with CSVs) and sweeps, mutated at random.

Shared by the property tests (``tests/test_fuzz.py``, driven by hypothesis) and the long seeded run
(``bench/fuzz.py``). Every input is made from a ``random.Random``, so a seed reproduces it exactly. Mutations:

* by **type** (a value becomes a number, NaN, infinity, a boolean, null, a list, a mapping, a huge integer),
* by **unit** (another dimension's unit, none, garbage, a negative or overflowing number),
* of **keys** (unknown, non-string, ``~``, long, with newlines; removed, renamed),
* of **strings** (path traversal, ``.``/``..``, a program's path, newlines, control and RTL characters),
* by **nesting** (a value wrapped a few or hundreds of levels deep) and **size** (long strings and lists),
* of the **text**: YAML features (alias bombs, recursive aliases, merge keys, tags, several documents, deep
  brackets, tabs), broken syntax, and the **encoding** (latin-1, UTF-16 with and without a byte-order mark,
  a UTF-8 byte-order mark, stray bytes, NUL bytes, CRLF);
* of the **files** around a study: its CSV (cells, header, rows, encoding), base case, series case, ledger.

:func:`run_cli` runs ``proppant_wf.cli.main`` in-process and :func:`check_outcome` states the property: exit 0
with the command's output, or exit 2 with exactly one stderr line of at most :data:`MAX_LINE` characters that
names the input file; anything else (another code, a traceback, a multi-line refusal) is a failure.
"""

from __future__ import annotations

import contextlib
import copy
import io
import json
import random
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

MAX_LINE = 300
_DUMPER = getattr(yaml, "CSafeDumper", yaml.SafeDumper)  # libyaml's writer: the inputs are made faster

CASES: list[dict[str, Any]] = [
    {"name": "quick", "proppant": {"type": "ceramic", "sieve": "20/40"}, "concentration": {"layers": 1},
     "rock": "sandstone_2h", "plates": {"length_x": "4 mm", "length_y": "4 mm", "thickness": "5 mm"},
     "closure_pressures": ["6.9 MPa", "13.8 MPa", "27.6 MPa", "41.4 MPa"]},
    {"name": "sand2", "proppant": {"type": "sand", "sieve": "40/70", "friction": 0.4},
     "concentration": {"areal_density": "1 lb/ft2", "coverage": 0.7},
     "rock": {"preset": "shale_smooth", "youngs_modulus": "3 GPa"}, "closure_pressures": ["1000 psi", "6000 psi"],
     "dem": {"restitution": 0.3, "max_steps": 50000, "seed": 4, "seating_pressure": "0.2 MPa"},
     "coupling": {"cells": [10, 10, 6], "support": "free_sides", "tolerance": "0.1 um", "rigid_reference": "auto"},
     "flow": {"backend": "lbm", "voxel": "0.04 mm", "directions": ["x"], "dtype": "float32", "tolerance": 1e-5}},
    {"name": "mech", "proppant": {"type": "custom", "diameter": "0.63 mm", "youngs_modulus": "60 GPa",
                                  "density": "2650 kg/m3"},
     "coupling": False, "mechanisms": {"creep": {"modulus_ratio": 0.5}, "softening": {"modulus_ratio": 0.3}},
     "flow": {"enabled": False}},
    {"name": "dist", "proppant": {"size_distribution": [{"d_min": "0.4 mm", "d_max": "0.6 mm", "mass_fraction": 0.5},
                                                        {"d_min": "0.6 mm", "d_max": "0.8 mm",
                                                         "mass_fraction": 0.5}]},
     "concentration": {"layers": 2}, "plates": {"length_x": "3 mm", "length_y": "3 mm"},
     "flow": {"backend": "openfoam", "voxel": "0.05 mm", "viscosity": "1 cP"}},
]

STUDY: dict[str, Any] = {
    "name": "s", "description": "fuzzed", "base": {"rock": "sandstone_2h", "plates": {"length_x": "3 mm",
                                                                                   "length_y": "3 mm"}},
    "free": ["conductivity_scale"], "model": {"mechanisms": {}},
    "series": [{"name": "a", "overrides": {"proppant": {"type": "ceramic"}}, "conditions": {"soak_time": "2 h"},
                "data": "a.csv"}],
}
CSV_ROWS = [["closure_pressure_MPa", "time_h", "width_mm", "sigma_width_mm", "conductivity_mD_ft",
             "sigma_conductivity_mD_ft"],
            ["6.9", "0", "0.78", "0.002", "2300", "90"], ["13.8", "0", "0.76", "0.002", "2050", "80"],
            ["27.6", "1", "0.73", "0.002", "1700", "70"]]
LEDGER_ENTRY = {"version": "baseline: embedment", "mechanisms": {}, "scales": {"conductivity_scale": 1.0},
                "parameters": {}, "chi2": 3.0, "n": 6, "k": 0, "dof": 6, "reduced_chi2": 0.5, "rmse": 0.7}

SWEEPS: list[dict[str, Any]] = [
    {"name": "sw", "base": "base.yaml", "grid": {"rock.youngs_modulus": ["1 GPa", "20 GPa"],
                                                 "concentration.layers": [1, 2]},
     "slurm": {"partition": "debug", "time": "01:00:00", "memory": "4G", "cpus": 2},
     "pbs": {"queue": "workq", "time": "2:00:00", "memory": "8G"}, "local": {"jobs": 2}},
    {"name": "lhs", "base": {"proppant": {"type": "ceramic", "sieve": "20/40"}},
     "design": {"method": "latin_hypercube", "count": 4, "seed": 1,
                "bounds": {"rock.youngs_modulus": ["0.5 GPa", "30 GPa"], "coupling.patch_cells": [1.0, 3.0]}}},
]

UNITS = ["MPa", "GPa", "psi", "mm", "um", "µm", "in", "lb/ft2", "kg/m3", "d", "h", "cP", "m/s", "deg", "mD",
         "", "banana", "MPa MPa", "mm²", "Pa.s", "%", "K", "1e3"]
NUMBERS = ["-3", "0", "1e400", "-1e400", "nan", "inf", ".5", "1_000", "0x10", "1,5", "٣", "1e-300", "99999999999"]
STRINGS = ["..", ".", "../../etc/passwd", "/bin/rm", "a/b", "a\\b", "a\nb", "8G\n", "2:00:00", "7200", "$(reboot)",
           "'; rm -rf /", "${HOME}", "\t", "\x07", "\u2028", "\u202e", "é", "\U0001f600", "yes", "~", "null", "<<",
           "!!python/object:os.system", "*a", "&a", "-", "", " ", "a" * 300, "%s%n"]
OTHER_VALUES: list[Any] = [0, -1, 1, 1.5, 1e300, -1e-300, float("nan"), float("inf"), True, False, None, "", "x",
                           "1 MPa", [], {}, [1, 2], {"k": "v"}, 2**63 - 1, -(2**63), 10**30]
KEYS: list[Any] = ["warp", "colour", "python", "name", "base", "ledger", "grid", "enabled", 1, 0, None, True, 1.5,
                   "k" * 200, "a\nb", "A", "rock.youngs_modulus", "../x", "closure_pressures.x", "x.y.z", "<<"]


@dataclass
class Outcome:
    """What one ``pwf`` command did: its exit code, stdout and stderr, and the warnings it raised."""

    argv: list[str]
    code: int | None
    out: str
    err: str
    warnings: int = 0


# --- tree mutations --------------------------------------------------------------------------------------------

def _paths(data: Any, prefix: tuple = ()) -> list[tuple]:
    """Every path to a value of a nested structure (dict keys and list indices), the root included."""
    out = [prefix]
    if isinstance(data, dict):
        for k, v in data.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(data, list):
        for i, v in enumerate(data):
            out += _paths(v, (*prefix, i))
    return out


def _get(data: Any, path: tuple) -> Any:
    for p in path:
        data = data[p]
    return data


def _put(data: Any, path: tuple, value: Any) -> Any:
    if not path:
        return value
    _get(data, path[:-1])[path[-1]] = value
    return data


def _mutate_value(value: Any, rng: random.Random) -> Any:
    """One change of a value: its type, unit, nesting, size or string content."""
    kind = rng.choice(["type", "type", "unit", "unit", "nest", "size", "string", "number"])
    if kind == "type":
        return copy.deepcopy(rng.choice(OTHER_VALUES))
    if kind == "unit":
        if isinstance(value, str) and " " in value:
            number, _, unit = value.partition(" ")
            return rng.choice([f"{number} {rng.choice(UNITS)}", f"{rng.choice(NUMBERS)} {unit}", number,
                               f"{number}{unit}", f" {number}  {unit} ", f"{number}\n{unit}"])
        return f"{rng.choice(NUMBERS)} {rng.choice(UNITS)}"
    if kind == "nest":
        depth = rng.choice([1, 2, 5, 40, 400])
        for _ in range(depth):
            value = [value] if rng.random() < 0.5 else {"k": value}
        return value
    if kind == "size":
        n = rng.choice([100, 5000, 140_000])
        return rng.choice(["9" * n, "a" * n, [value] * min(n, 20_000), {f"k{i}": 1 for i in range(min(n, 5000))}])
    if kind == "number":
        return rng.choice([float(rng.choice(["1e300", "-1e300", "1e-300", "nan", "inf"])), rng.randint(-10**6, 10**6),
                           rng.random() * 10 ** rng.randint(-20, 20)])
    return rng.choice(STRINGS)


def _mutate_keys(node: dict[Any, Any], rng: random.Random) -> None:
    """One change of a mapping's keys: add an unknown or non-string key, delete, rename or re-type one."""
    kind = rng.choice(["add", "delete", "rename"])
    if kind == "add" or not node:
        node[rng.choice(KEYS)] = copy.deepcopy(rng.choice(OTHER_VALUES + STRINGS))
        return
    key = rng.choice(list(node))
    value = node.pop(key)
    if kind == "rename":
        new = rng.choice(KEYS + [f"{key}s", str(key).upper(), str(key)[:-1]])
        node[new] = value


def mutate_tree(data: Any, rng: random.Random, rounds: int = 2) -> Any:
    """``data`` (a copy) with ``rounds`` random changes at random places: values and mapping keys."""
    data = copy.deepcopy(data)
    for _ in range(rounds):
        paths = _paths(data)
        path = rng.choice(paths)
        target = _get(data, path)
        if isinstance(target, dict) and rng.random() < 0.4:
            _mutate_keys(target, rng)
        elif isinstance(target, list) and target and rng.random() < 0.3:
            change = rng.choice(["clear", "reverse", "repeat"])
            if change == "repeat":
                target.append(copy.deepcopy(target[0]))
            else:
                getattr(target, change)()
        else:
            data = _put(data, path, _mutate_value(target, rng))
    return data


# --- text and encoding mutations -------------------------------------------------------------------------------

def dump(data: Any, rng: random.Random) -> str:
    """YAML text of ``data`` in a random style (block, flow, JSON); JSON when PyYAML cannot write it."""
    try:
        style = rng.choice([False, None, True])
        return yaml.dump(data, Dumper=_DUMPER, default_flow_style=style, allow_unicode=rng.random() < 0.5,
                         sort_keys=False)
    except (yaml.YAMLError, UnicodeError, TypeError, ValueError, RecursionError):
        return json.dumps(data, default=str)


def _bomb(rng: random.Random) -> str:
    levels, width = rng.choice([(3, 5), (6, 9), (9, 9), (12, 4)])
    lines = ['a0: &a0 ["lol", "lol", "lol", "lol", "lol"]']
    for i in range(1, levels):
        lines.append(f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * width) + "]")
    return "\n".join(lines) + "\n"


def _brackets(n: int) -> str:
    return "[" * n + "1" + "]" * n


_YAML_FEATURES = [
    lambda text, rng: _bomb(rng) + text,
    lambda text, rng: "r: &r [1, *r]\n" + text,
    lambda text, rng: "m: &m {plates: {length_x: 3 mm}}\n<<: *m\n" + text,
    lambda text, rng: text.replace(": ", f": {rng.choice(['!!binary ', '!!set ', '!!omap ', '!foo ', '!!float ',
                                                        '!!python/object:os.system ', '!!timestamp ', '!!int '])}", 1),
    lambda text, rng: text + "\n---\nname: second\n",
    lambda text, rng: text.replace(": ", ": " + _brackets(rng.choice([30, 33, 200, 2000])) + "\n_: ", 1),
    lambda text, rng: text.replace("  ", "\t", 1),
    lambda text, rng: text + text.splitlines()[0] + "\n" if text.strip() else text,
    lambda text, rng: "? [a, b]\n: 1\n" + text,
    lambda text, rng: "x: *undefined\n" + text,
    lambda text, rng: "%YAML 1.1\n---\n" + text,
    lambda text, rng: text.replace(": ", ": 2001-12-14\n_x: ", 1),
    lambda text, rng: text.replace(": ", ': "\\ud800"\n_y: ', 1),
]


def mutate_text(text: str, rng: random.Random) -> str:
    """A YAML feature added, or the syntax broken at a random place."""
    if rng.random() < 0.6:
        return rng.choice(_YAML_FEATURES)(text, rng)
    i = rng.randrange(len(text) + 1)
    return rng.choice([
        text[:i],
        text[:i] + rng.choice(list(":[]{}-&*!|>%@`'\"\t#,?") + ["\n  -", ": :", "\n\t"]) + text[i:],
        text[:i] + text[i + 1:],
        text[:i] + '"' + text[i:],
    ])


def encode(text: str, rng: random.Random) -> bytes:
    """The bytes of ``text``: UTF-8 mostly; sometimes another encoding, a byte-order mark or stray bytes."""
    kind = rng.choice(["utf8"] * 6 + ["latin1", "utf16", "utf16le", "bom", "byte", "nul", "crlf"])
    if kind == "latin1":
        return ("# café\n" + text).encode("latin-1", "replace")
    if kind == "utf16":
        return text.encode("utf-16")
    if kind == "utf16le":
        return text.encode("utf-16-le")
    if kind == "bom":
        return b"\xef\xbb\xbf" + text.encode("utf-8", "surrogatepass")
    raw = text.encode("utf-8", "surrogatepass")
    i = rng.randrange(len(raw) + 1)
    if kind == "byte":
        return raw[:i] + bytes([rng.randrange(0x80, 0x100)]) + raw[i:]
    if kind == "nul":
        return raw[:i] + b"\x00" + raw[i:]
    if kind == "crlf":
        return raw.replace(b"\n", b"\r\n")
    return raw


def yaml_bytes(data: Any, rng: random.Random, mutate: bool = True) -> bytes:
    """``data`` as the bytes of a YAML file: its tree mutated, then (sometimes) its text and its encoding."""
    if mutate and rng.random() < 0.8:
        data = mutate_tree(data, rng, rng.choice([1, 1, 2, 3]))
    text = dump(data, rng)
    if mutate and rng.random() < 0.35:
        text = mutate_text(text, rng)
    return encode(text, rng) if mutate else text.encode()


# --- the files of one input ------------------------------------------------------------------------------------

def write_case(folder: Path, rng: random.Random) -> Path:
    """A mutated case file in ``folder``."""
    path = folder / "case.yaml"
    path.write_bytes(yaml_bytes(rng.choice(CASES), rng))
    return path


def write_sweep(folder: Path, rng: random.Random) -> Path:
    """A mutated sweep file and its base case file in ``folder``."""
    (folder / "base.yaml").write_bytes(yaml_bytes(CASES[0], rng, mutate=rng.random() < 0.15))
    path = folder / "sweep.yaml"
    path.write_bytes(yaml_bytes(rng.choice(SWEEPS), rng))
    return path


def csv_bytes(rng: random.Random, mutate: bool = True) -> bytes:
    """A measurement file: the valid rows, with (sometimes) a cell, the header or the rows changed."""
    rows = copy.deepcopy(CSV_ROWS)
    kind = rng.choice(["cell", "cell", "cell", "header", "rows", "none"]) if mutate else "none"
    if kind == "cell":
        i, j = rng.randrange(1, len(rows)), rng.randrange(len(rows[0]))
        rows[i][j] = rng.choice(["", "abc", "nan", "inf", "-1", "1e300", "1e-300", "0", "1e6", "1,5", '"q"', "٣",
                                 "1" * 140_000, " 6.9 ", "0x10", "1e-9", "200.1", "1e5"])
    elif kind == "header":
        j = rng.randrange(len(rows[0]))
        rows[0][j] = rng.choice(["closure_pressure_bar", "width_mm", "sigma_width_mm", "pressure", "", "Width_mm",
                                 "closure_pressure_psi", "time_h", "x" * 500, "\ufeffclosure_pressure_MPa"])
    elif kind == "rows":
        rows = rng.choice([rows[:1], rows + rows[1:] * rng.choice([2, 4000]), [r[:3] for r in rows],
                           rows + [["6.9"] * 12], rows[:2] + [['"6.9', "1"]]])
    text = "\n".join(",".join(r) for r in rows) + "\n"
    if mutate and rng.random() < 0.1:
        return encode(text, rng)
    return text.encode()


def _ledger_bytes(rng: random.Random) -> bytes | None:
    """A ledger file (or ``None``: a folder of that name): valid, not JSON, the wrong shape, or deep."""
    entry = copy.deepcopy(LEDGER_ENTRY)
    kind = rng.choice(["valid", "text", "object", "entry", "deep", "dir", "nan"])
    if kind == "dir":
        return None
    if kind == "text":
        return rng.choice([b"nope", b"", b"\xff\xfe[", b"[1, 2"])
    if kind == "object":
        return b'{"version": 1}'
    if kind == "entry":
        entry = mutate_tree(entry, rng, 1)
    if kind == "deep":
        return b"[" * 100_000 + b"]" * 100_000
    if kind == "nan":
        entry["reduced_chi2"] = float("nan")
    return json.dumps([entry], default=str).encode()


def write_study(folder: Path, rng: random.Random) -> Path:
    """A mutated study in ``folder``: its YAML, its CSV, and sometimes a base file, a series case file and a
    ledger."""
    study = copy.deepcopy(STUDY)
    if rng.random() < 0.25:
        (folder / "base.yaml").write_bytes(yaml_bytes(study["base"], rng, mutate=rng.random() < 0.5))
        study["base"] = "base.yaml"
    if rng.random() < 0.15:
        (folder / "c.yaml").write_bytes(yaml_bytes(CASES[0], rng, mutate=rng.random() < 0.5))
        study["series"][0]["case"] = "c.yaml"
    if rng.random() < 0.2:
        study["ledger"] = "s.ledger.json"
        content = _ledger_bytes(rng)
        if content is None:
            (folder / "s.ledger.json").mkdir()
        else:
            (folder / "s.ledger.json").write_bytes(content)
    (folder / "a.csv").write_bytes(csv_bytes(rng, mutate=rng.random() < 0.4))
    path = folder / "s.yaml"
    path.write_bytes(yaml_bytes(study, rng) if rng.random() < 0.7 else yaml_bytes(study, rng, mutate=False))
    return path


# --- running and judging ---------------------------------------------------------------------------------------

def run_cli(argv: list[str]) -> Outcome:
    """``pwf ARGV`` in this process (``proppant_wf.cli.main``), its output captured; an uncaught exception
    propagates (that is a failure of the property, with its traceback)."""
    from proppant_wf import cli

    out, err = io.StringIO(), io.StringIO()
    with warnings.catch_warnings(record=True) as caught, contextlib.redirect_stdout(out), \
            contextlib.redirect_stderr(err):
        warnings.simplefilter("always")
        try:
            code = cli.main(argv)
        except SystemExit as exc:  # argparse; never a file's content
            code = exc.code if isinstance(exc.code, int) else 2
    return Outcome(argv, code, out.getvalue(), err.getvalue(), len(caught))


def check_outcome(outcome: Outcome, subject: Path) -> str:
    """``"ok"`` or ``"refused"`` when the property holds, else :class:`AssertionError` saying how it failed."""
    err_lines = outcome.err.splitlines()
    if outcome.code == 2:
        assert len(err_lines) == 1, f"{outcome.argv}: a refusal of {len(err_lines)} lines: {outcome.err[:2000]!r}"
        line = err_lines[0]
        assert len(line) <= MAX_LINE, f"{outcome.argv}: a refusal of {len(line)} characters: {line[:400]!r}"
        assert line.startswith(f"pwf: {subject}: "), f"{outcome.argv}: the refusal names no file: {line!r}"
        assert line.isprintable(), f"{outcome.argv}: unprintable characters: {line!r}"
        return "refused"
    assert outcome.code == 0, f"{outcome.argv}: exit {outcome.code}: {outcome.err[:2000]!r}"
    assert "Traceback" not in outcome.err, outcome.err[:2000]
    command = outcome.argv[0]
    if command in ("compare", "diagnose"):
        def refuse(constant: str) -> None:
            raise AssertionError(f"{outcome.argv}: {constant} in the JSON")

        assert isinstance(json.loads(outcome.out, parse_constant=refuse), dict)
    elif command == "check":
        assert outcome.out.strip().endswith("'") and "valid case" in outcome.out, outcome.out
    else:
        assert all(line.isprintable() and len(line.split("  ", 2)) == 3 for line in outcome.out.splitlines()), \
            outcome.out[:2000]
    return "ok"


def one_input(kind: str, folder: Path, rng: random.Random,
              commands: tuple[str, ...] | None = None) -> tuple[list[str], Path]:
    """Write one mutated input of ``kind`` (``case``, ``study``, ``sweep``) into ``folder``: the ``pwf``
    arguments that read it, and the file a refusal must name. A study is read by ``compare`` or ``diagnose``
    (one of ``commands``)."""
    if kind == "case":
        path = write_case(folder, rng)
        return ["check", str(path)], path
    if kind == "sweep":
        path = write_sweep(folder, rng)
        return ["sweep", "--dry-run", str(path)], path
    path = write_study(folder, rng)
    return [rng.choice(commands or ("compare", "diagnose")), str(path), "--json"], path
