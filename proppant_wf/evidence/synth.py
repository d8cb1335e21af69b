"""Studies with a hidden effect: data made by the fast model - or by the solver chain (``made_by="chain"``) -
with one mechanism switched on at chosen parameters, plus seeded measurement noise, written as a study that
a model without it is handed.

The default design has six series that make every catalogue effect identifiable:
ceramic and sand monolayers on sandstone soaked 2 h and 21 d (softening needs two soak times,
crushing a crush-resistant ceramic reference), a two-layer ceramic pack, and a ceramic monolayer
held 0, 10 and 50 h at each of two closure pressures (creep needs time at constant pressure).
Widths carry sigma = ``SIGMA_WIDTH``, conductivities a relative sigma ``SIGMA_COND``.

The ``chain`` design is made by the solver chain (``pipeline.run``: pack, LIGGGHTS between rigid plates,
lattice-Boltzmann flow) on 4 x 4 mm plates at 0.06 mm voxels, k to an estimated 1 % (6 % noise on it), about
20 s a curve on 2 cores: ceramic and sand
monolayers on sandstone soaked 2 h and 21 d, and a ceramic monolayer held 0, 10 and 50 h at 20.7 and
41.4 MPa. Its pack is drawn with ``dem.seed`` = ``CHAIN_PACK_SEED + seed``, never one the corrected model
draws (the case's seed and the next ones), as a laboratory's specimen is not the model's pack; a crushing
truth draws its grains' strengths with ``seed``. Noise as the issue measured the loop's shortfall with:
sigma_w = ``CHAIN_SIGMA_WIDTH``, sigma_K = ``CHAIN_SIGMA_COND``. The chain's runs stay in
``<out>/chain_runs`` (a rerun is served from the cache). Plasticity needs coupled FE plates and is not in this
design.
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

CHAIN_SIGMA_WIDTH = 4e-6  # m
CHAIN_SIGMA_COND = 0.06  # relative
CHAIN_PACK_SEED = 1000
CHAIN_BASE = {"proppant": {"type": "ceramic", "sieve": "20/40"}, "concentration": {"layers": 1},
              "rock": "sandstone_2h", "plates": {"length_x": "4 mm", "length_y": "4 mm", "thickness": "5 mm"},
              "closure_pressures": ["6.9 MPa", "13.8 MPa", "27.6 MPa", "41.4 MPa"],
              "coupling": {"enabled": False}, "flow": {"voxel": "0.06 mm", "error_tolerance": 0.01}}

BASE_CASE = {"proppant": {"type": "ceramic", "sieve": "20/40"}, "concentration": {"layers": 1},
             "rock": "sandstone_2h", "plates": {"length_x": "10 mm", "length_y": "10 mm", "thickness": "5 mm"},
             "closure_pressures": ["6.9 MPa", "13.8 MPa", "27.6 MPa", "41.4 MPa"]}


def design(kind: str = "default") -> list[dict[str, Any]]:
    """Series of a design: name, overrides, conditions, pressures (MPa), time_h, measured quantities."""
    p, zeros = PRESSURES_MPA, [0.0] * len(PRESSURES_MPA)
    if kind == "chain":
        p, zeros = [6.9, 13.8, 27.6, 41.4], [0.0] * 4
        sand = {"proppant": {"type": "sand", "sieve": "20/40"}}
        return [{"name": f"{grain}_{soak}", "overrides": sand if grain == "sand" else {},
                 "conditions": {"soak_time": soak.replace("d", " d").replace("h", " h")}, "pressures": p,
                 "time_h": zeros} for grain in ("ceramic", "sand") for soak in ("2h", "21d")] + [
            {"name": "ceramic_hold_2h", "overrides": {}, "conditions": {"soak_time": "2 h"},
             "pressures": [20.7] * 3 + [41.4] * 3, "time_h": [0.0, 10.0, 50.0] * 2}]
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
               kind: str = "default", name: str | None = None, made_by: str = "fast", progress=None):
    """Write a study with ``hidden`` switched on (None: no hidden effect) and return it loaded; ``made_by``:
    ``fast`` (the fast model) or ``chain`` (the solver chain, design ``chain`` by default)."""
    from proppant_wf import case as case_mod
    from proppant_wf.case import units
    from proppant_wf.evidence.measurements import Series, _merge

    if made_by not in ("fast", "chain"):
        raise ValueError(f"made_by: {made_by!r}; allowed: fast, chain")
    chain = made_by == "chain"
    kind = "chain" if chain and kind == "default" else kind
    base = CHAIN_BASE if chain else BASE_CASE
    sigma_w, sigma_k = (CHAIN_SIGMA_WIDTH, CHAIN_SIGMA_COND) if chain else (SIGMA_WIDTH, SIGMA_COND)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    truth: dict[str, dict[str, float]] = {}
    if hidden:
        mech = mech_mod.get(hidden)
        draws = {"seed": float(seed)} if chain and any(p.name == "seed" for p in mech.parameters) else {}
        truth[hidden] = {**mech.defaults(), **TRUE_PARAMETERS.get(hidden, {}), **draws, **(params or {})}
    name = name or f"hidden_{hidden or 'none'}_{seed}" + ("_chain" if chain else "")
    predictor = _chain_predictor(out, progress) if chain else None
    blank = []
    for s in design(kind):
        case = case_mod.from_dict({**_merge(base, s["overrides"]), "name": s["name"]})
        cond = {k: units.parse(v, "time", k) for k, v in s["conditions"].items()}
        p = np.array(s["pressures"]) * 1e6
        t = np.array(s["time_h"], dtype=float)
        blank.append((s, Series(s["name"], case, cond, Data(p, t, *(np.full(p.size, np.nan),) * 4))))
    if chain:
        _refuse_what_the_chain_leaves_out(blank, truth)
    series_yaml = []
    for i, (s, series) in enumerate(blank):
        p, t = series.data.pressure, series.data.time_h
        pred = predictor.predict(series, i, truth, {}, seed=CHAIN_PACK_SEED + seed) if chain else \
            _fast_prediction(series, truth)
        measure = s.get("measure", ("width", "conductivity"))
        w = pred.width + sigma_w * rng.standard_normal(p.size)
        k = pred.conductivity * np.exp(sigma_k * rng.standard_normal(p.size))
        nan = np.full(p.size, np.nan)
        data = Data(p, t, w if "width" in measure else nan, np.full(p.size, sigma_w) if "width" in measure else nan,
                    k if "conductivity" in measure else nan, sigma_k * k if "conductivity" in measure else nan)
        write_csv(out / f"{s['name']}.csv", data)
        series_yaml.append({"name": s["name"], "overrides": s["overrides"], "conditions": s["conditions"],
                            "data": f"{s['name']}.csv"})
    study = {"name": name, "description": f"synthetic ({made_by}-made): hidden {hidden or 'none'} (seed {seed})",
             "base": base, "free": [], "model": {"mechanisms": {}}, "series": series_yaml}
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


def _refuse_what_the_chain_leaves_out(blank: list, truth: dict[str, dict[str, float]]) -> None:
    """Refuse (one line, before any run) a hidden effect that the chain would leave out of a series of the
    design (plasticity between rigid plates): the data would silently lack it."""
    from proppant_wf.evidence.full import chain_case
    from proppant_wf.evidence.measurements import StudyError

    for i, (_s, series) in enumerate(blank):
        left = chain_case(series, truth, {}, i)[1]["not_in_chain"]
        if left:
            raise StudyError(f"--hidden: the chain cannot make this design's series {series.name} with it: {left[0]}")


def _fast_prediction(series, truth):
    """The fast model's prediction of a series under the true model."""
    from proppant_wf.evidence.calibrate import predict_series

    return predict_series(series, truth, {})


def _chain_predictor(out: Path, progress):
    """The solver chain of a chain-made study, its runs in ``<out>/chain_runs``."""
    from proppant_wf.evidence.full import ChainPredictor

    return ChainPredictor(None, out / "chain_runs", progress)
