"""Studies with a hidden effect: data made by the fast model with one mechanism switched on at chosen
parameters, plus seeded measurement noise, written as a study that a model without it is handed.

The default design has six series that make every catalogue effect identifiable:
ceramic and sand monolayers on sandstone soaked 2 h and 21 d (softening needs two soak times,
crushing a crush-resistant ceramic reference), a two-layer ceramic pack, and a ceramic monolayer
held 0, 10 and 50 h at each of two closure pressures (creep needs time at constant pressure).
Widths carry sigma = ``SIGMA_WIDTH``, conductivities a relative sigma ``SIGMA_COND``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import yaml

from proppant_wf import mechanisms as mech_mod
from proppant_wf.evidence.measurements import Data, load_study, write_csv

SIGMA_WIDTH = 2e-6  # m
SIGMA_COND = 0.04  # relative
PRESSURES_MPA = [3.4, 6.9, 13.8, 20.7, 27.6, 34.5, 41.4]

TRUE_PARAMETERS = {  # a hidden effect's parameters when none are given (SI)
    "crushing": {"strength": 50e6},
    "softening": {"modulus_ratio": 0.05},
    "roughness": {"amplitude": 40e-6},
    "fines": {"fines_yield": 0.02},
    "plasticity": {"cohesion": 20e6},
    "creep": {"modulus_ratio": 0.5},
}

BASE_CASE = {"proppant": {"type": "ceramic", "sieve": "20/40"}, "concentration": {"layers": 1},
             "rock": "sandstone_2h", "plates": {"length_x": "10 mm", "length_y": "10 mm", "thickness": "5 mm"},
             "closure_pressures": ["6.9 MPa", "13.8 MPa", "27.6 MPa", "41.4 MPa"]}


def design(kind: str = "default") -> list[dict[str, Any]]:
    """Series of a design: name, overrides, conditions, pressures (MPa), time_h, measured quantities."""
    p, zeros = PRESSURES_MPA, [0.0] * len(PRESSURES_MPA)
    if kind == "ambiguous":
        # one soak time, one closure pressure, every point after 50 h: softening and creep look alike
        return [{"name": "ceramic_21d_50h", "overrides": {}, "conditions": {"soak_time": "21 d"},
                 "pressures": [27.6, 41.4, 27.6, 41.4], "time_h": [50.0] * 4, "measure": ("conductivity",)}]
    hold_p = [20.7, 20.7, 20.7, 41.4, 41.4, 41.4]
    return [
        {"name": "ceramic_2h", "overrides": {}, "conditions": {"soak_time": "2 h"}, "pressures": p, "time_h": zeros},
        {"name": "ceramic_21d", "overrides": {}, "conditions": {"soak_time": "21 d"}, "pressures": p,
         "time_h": zeros},
        {"name": "sand_2h", "overrides": {"proppant": {"type": "sand", "sieve": "20/40"}},
         "conditions": {"soak_time": "2 h"}, "pressures": p, "time_h": zeros},
        {"name": "sand_21d", "overrides": {"proppant": {"type": "sand", "sieve": "20/40"}},
         "conditions": {"soak_time": "21 d"}, "pressures": p, "time_h": zeros},
        {"name": "ceramic_2layer_2h", "overrides": {"concentration": {"layers": 2}},
         "conditions": {"soak_time": "2 h"}, "pressures": p, "time_h": zeros},
        {"name": "ceramic_hold_2h", "overrides": {}, "conditions": {"soak_time": "2 h"}, "pressures": hold_p,
         "time_h": [0.0, 10.0, 50.0] * 2},
    ]


def make_study(out_dir: str | Path, hidden: str | None, params: dict[str, float] | None = None, seed: int = 0,
               kind: str = "default", name: str | None = None):
    """Write a study with ``hidden`` switched on (None: no hidden effect) and return it loaded."""
    from proppant_wf.evidence.calibrate import predict_series
    from proppant_wf.evidence.measurements import Series

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    truth: dict[str, dict[str, float]] = {}
    if hidden:
        mech = mech_mod.get(hidden)
        truth[hidden] = {**mech.defaults(), **TRUE_PARAMETERS.get(hidden, {}), **(params or {})}
    name = name or f"hidden_{hidden or 'none'}_{seed}"
    series_yaml = []
    from proppant_wf import case as case_mod
    from proppant_wf.case import units
    from proppant_wf.evidence.measurements import _merge

    for s in design(kind):
        case = case_mod.from_dict({**_merge(BASE_CASE, s["overrides"]), "name": s["name"]})
        cond = {k: units.parse(v, "time", k) for k, v in s["conditions"].items()}
        p = np.array(s["pressures"]) * 1e6
        t = np.array(s["time_h"], dtype=float)
        blank = Data(p, t, *(np.full(p.size, np.nan),) * 4)
        pred = predict_series(Series(s["name"], case, cond, blank), truth, {})
        measure = s.get("measure", ("width", "conductivity"))
        w = pred.width + SIGMA_WIDTH * rng.standard_normal(p.size)
        k = pred.conductivity * np.exp(SIGMA_COND * rng.standard_normal(p.size))
        nan = np.full(p.size, np.nan)
        data = Data(p, t, w if "width" in measure else nan, np.full(p.size, SIGMA_WIDTH) if "width" in measure else nan,
                    k if "conductivity" in measure else nan, SIGMA_COND * k if "conductivity" in measure else nan)
        write_csv(out / f"{s['name']}.csv", data)
        series_yaml.append({"name": s["name"], "overrides": s["overrides"], "conditions": s["conditions"],
                            "data": f"{s['name']}.csv"})
    study = {"name": name, "description": f"synthetic: hidden {hidden or 'none'} (seed {seed})",
             "base": BASE_CASE, "free": [], "model": {"mechanisms": {}}, "series": series_yaml}
    if hidden:
        m = mech_mod.get(hidden)
        study["description"] += "; true " + ", ".join(f"{k}={m.parameter(k).format(v)}"
                                                      for k, v in truth[hidden].items() if not m.parameter(k).condition)
    path = out / f"{name}.yaml"
    path.write_text(yaml.safe_dump(study, sort_keys=False))
    ledger = out / f"{name}.ledger.json"
    if ledger.exists():
        ledger.unlink()
    return load_study(path)
