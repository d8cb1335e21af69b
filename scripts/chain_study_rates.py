"""Rates over seeds of the evidence loop on studies made by the solver chain (issue 15's bars).

For each hidden effect (``none`` and the mechanisms given) and each seed: ``synth`` makes the study with the
solver chain (design ``chain``: 5 series on 4 x 4 mm rigid plates, its own pack draw), then the corrected
model diagnoses it and, with a hidden effect, ``calibrate --add`` adds the true mechanism. One JSON line per
study goes to ``OUT/rates.jsonl`` (a study already there is skipped, so the script resumes, and two drivers can share
one OUT); the table of rates
is printed at the end. Every study shares one run cache for the corrected model (``OUT/model_runs``): the
model's own pack draws of a given anchor are run once for all seeds.

    python scripts/chain_study_rates.py OUT --hidden none softening --seeds 0-9 [--pack-seeds 3]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from mpi4py import MPI  # noqa: F401  (dolfinx wants MPI initialised first)

from proppant_wf.evidence import corrected, synth
from proppant_wf.workflow import pipeline


def seeds(text: str) -> list[int]:
    """``0-9`` or ``0,3,5``."""
    if "-" in text:
        a, b = text.split("-")
        return list(range(int(a), int(b) + 1))
    return [int(x) for x in text.split(",")]


def one(out: Path, hidden: str | None, seed: int, pack_seeds: int) -> dict:
    """Make, diagnose and (with a hidden effect) calibrate one chain-made study; what came out."""
    t0 = time.perf_counter()
    progress = pipeline.Progress(quiet=True)
    study = synth.make_study(out / f"{hidden or 'none'}_{seed}", hidden, seed=seed, made_by="chain",
                             progress=progress)
    t_made = time.perf_counter() - t0
    model = corrected.CorrectedModel(study, out / "model_runs", progress, max_runs=5000, pack_seeds=pack_seeds)
    result = corrected.diagnose(study, model)
    names = [r["mechanism"] for r in result["ranking"]]
    row = {"hidden": hidden or "none", "seed": seed, "verdict": result["verdict"],
           "ambiguous": (result["ambiguous"] or {}).get("candidates"), "ranking": names,
           "delta_bic": {r["mechanism"]: round(r["delta_bic"], 2) for r in result["ranking"]},
           "reduced_chi2_before": result["reduced_chi2_before"], "seconds_made": round(t_made, 1)}
    if hidden:
        row["rank_of_hidden"] = names.index(hidden) + 1
        fitted, _ledger = corrected.calibrate_study(study, hidden, model, write=False)
        key = next(k for k in fitted.intervals if k.startswith(hidden + "."))
        value, lo, hi = fitted.intervals[key]
        truth = synth.TRUE_PARAMETERS[hidden][key.split(".", 1)[1]]
        row |= {"reduced_chi2_after": fitted.reduced_chi2, "fitted": value, "interval": [lo, hi], "truth": truth,
                "truth_inside": bool(lo <= truth <= hi), "fit_notes": fitted.notes, "flags": fitted.flags}
    rep = model.report()
    row |= {"solver_runs_counted": rep["solver_runs_counted"], "anchors": rep["anchors"],
            "pack_draw_spread": rep["pack_draw_spread"], "seconds": round(time.perf_counter() - t0, 1)}
    return row


def read(log: Path) -> list[dict]:
    """The studies done so far, one per (hidden, seed) (the first, should two drivers have made one)."""
    rows = [json.loads(line) for line in log.read_text().splitlines()] if log.exists() else []
    return list({(r["hidden"], r["seed"]): r for r in reversed(rows)}.values())[::-1]


def table(rows: list[dict]) -> str:
    """The rates per hidden effect, in markdown."""
    lines = ["| hidden | seeds | null verdict | hidden ranked first | verdict = hidden | reduced chi2 after in "
             "[0.5, 2] | truth inside interval |", "|---|---|---|---|---|---|---|"]
    for hidden in dict.fromkeys(r["hidden"] for r in rows):
        rs = [r for r in rows if r["hidden"] == hidden]
        n = len(rs)
        if hidden == "none":
            nulls = sum(r["verdict"] is None and not r["ambiguous"] for r in rs)
            lines.append(f"| none | {n} | {nulls}/{n} | - | - | - | - |")
            continue
        first = sum(r["rank_of_hidden"] == 1 for r in rs)
        verdict = sum(r["verdict"] == hidden for r in rs)
        chi = sum(0.5 <= r["reduced_chi2_after"] <= 2.0 for r in rs)
        inside = sum(r["truth_inside"] for r in rs)
        lines.append(f"| {hidden} | {n} | - | {first}/{n} | {verdict}/{n} | {chi}/{n} | {inside}/{n} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--hidden", nargs="+", default=["none"])
    ap.add_argument("--seeds", type=seeds, default=list(range(10)))
    ap.add_argument("--pack-seeds", type=int, default=corrected.DEFAULT_PACK_SEEDS)
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    log = args.out / "rates.jsonl"
    for seed in args.seeds:  # seed-major: every effect gets its first seeds early
        for hidden in args.hidden:
            if (hidden, seed) in {(r["hidden"], r["seed"]) for r in read(log)}:  # (another driver's too)
                continue
            row = one(args.out, None if hidden == "none" else hidden, seed, args.pack_seeds)
            with log.open("a") as fh:
                fh.write(json.dumps(row, default=float) + "\n")
            print(json.dumps({k: row[k] for k in ("hidden", "seed", "verdict", "seconds")}), flush=True)
    print(table(read(log)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
