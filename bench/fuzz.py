"""The long, seeded fuzz run of pwf's input readers (issue 16): malformed cases, studies and sweeps.

    .venv/bin/python bench/fuzz.py [--count 10000] [--seed 16] [--kinds case,study,sweep] [--keep DIR]
    .venv/bin/python bench/fuzz.py --seed 16 --only 1234      # replay one input, with its traceback

Each input is written from its own ``random.Random(seed, index)`` by ``tests/fuzz_inputs.py`` (the generators the
suite's property tests use) and goes through ``proppant_wf.cli.main`` in this process: ``pwf check`` (cases),
``pwf compare --json`` or ``pwf diagnose --json`` (studies), ``pwf sweep --dry-run`` (sweeps). No solver runs.
The property: exit 0 with the command's output, or exit 2 with one stderr line of at most 300 characters naming
the file; an uncaught exception, another exit code or a multi-line refusal is a failure. Prints the count of
each outcome, the failures (with the index that replays them) and the time; exits 1 on any failure.
"""

from __future__ import annotations

import argparse
import collections
import random
import shutil
import sys
import tempfile
import time
import traceback
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

import fuzz_inputs  # noqa: E402  (tests/ holds the generators the suite shares)


def one(kind: str, seed: int, index: int, base: Path) -> tuple[str, str]:
    """Run input ``index`` of ``kind``: its outcome (``ok``, ``refused``, ``failed``) and, failed, why."""
    rng = random.Random(f"{seed}:{kind}:{index}")
    folder = Path(tempfile.mkdtemp(prefix=f"{index}-", dir=base))
    try:
        argv, subject = fuzz_inputs.one_input(kind, folder, rng)
        try:
            outcome = fuzz_inputs.run_cli(argv)
            return fuzz_inputs.check_outcome(outcome, subject), ""
        except AssertionError as exc:
            return "failed", str(exc)[:600]
        except Exception:  # noqa: BLE001 - an uncaught exception is what this run looks for
            return "failed", traceback.format_exc(limit=-6)
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def main(argv: list[str] | None = None) -> int:
    """Run ``--count`` inputs (kinds in turn) and report; exit 1 if the property failed for any."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=10_000)
    parser.add_argument("--seed", type=int, default=16)
    parser.add_argument("--kinds", default="case,case,study,sweep", help="kinds in turn (repeat one to weight it)")
    parser.add_argument("--only", type=int, default=None, help="replay one index and print its failure in full")
    args = parser.parse_args(argv)
    kinds = args.kinds.split(",")
    base = Path(tempfile.mkdtemp(prefix="pwf-fuzz-"))
    counts: collections.Counter[tuple[str, str]] = collections.Counter()
    failures: list[str] = []
    indices = [args.only] if args.only is not None else range(args.count)
    start = time.perf_counter()
    try:
        for i in indices:
            kind = kinds[i % len(kinds)]
            result, why = one(kind, args.seed, i, base)
            counts[kind, result] += 1
            if result == "failed":
                failures.append(f"[{kind} #{i}] {why}")
                if args.only is not None:
                    print(why)
    finally:
        shutil.rmtree(base, ignore_errors=True)
    seconds = time.perf_counter() - start
    total = sum(counts.values())
    for kind in sorted({k for k, _ in counts}):
        print(f"{kind:6s} " + "  ".join(f"{r} {counts[kind, r]:6d}" for r in ("ok", "refused", "failed")))
    print(f"{total} inputs in {seconds:.1f} s ({total / seconds:.0f}/s), seed {args.seed}: "
          f"{len(failures)} failures")
    for line in failures[:20]:
        print(line.replace("\n", "\n    "))
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
