"""Property-based fuzzing of every input reader through the CLI (issue 16).

Valid cases, studies (with their CSVs, base and series case files and ledgers) and sweeps are mutated by type,
unit, keys, strings, nesting, size, YAML features and encoding (``tests/fuzz_inputs.py``) and given to
``proppant_wf.cli.main`` in this process: ``pwf check``, ``pwf compare --json``, ``pwf diagnose --json`` and
``pwf sweep --dry-run``, the commands that read an input and start no solver. The property: exit 0 with the
command's output (strict JSON for ``--json``), or exit 2 with exactly one stderr line of at most 300 characters
naming the file; never an uncaught exception. Hypothesis draws the mutations (``derandomize=True``: the same
examples every run, shrunk to the smallest failing one); ``bench/fuzz.py`` is the long seeded run.
"""

from __future__ import annotations

import random
import shutil
import tempfile
from pathlib import Path

import fuzz_inputs
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

# deterministic examples; the generated files are large by design (sizes, nesting), hence no health checks
FUZZ = {"deadline": None, "derandomize": True, "database": None, "suppress_health_check": list(HealthCheck)}
# integer seeds for the generators' own random.Random: hypothesis' st.randoms() draws floats, which it refuses
# once a compiled kernel earlier in the process (pystencils, -ffast-math) has set flush-to-zero
SEEDS = st.integers(min_value=0, max_value=2**32 - 1)


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("fz")


def _holds(kind: str, base: Path, rng, commands: tuple[str, ...] | None = None) -> None:
    """Write one mutated input of ``kind`` and assert the property for the command that reads it."""
    folder = Path(tempfile.mkdtemp(dir=base))
    try:
        argv, subject = fuzz_inputs.one_input(kind, folder, rng, commands)
        fuzz_inputs.check_outcome(fuzz_inputs.run_cli(argv), subject)
    finally:
        shutil.rmtree(folder, ignore_errors=True)


@settings(max_examples=1200, **FUZZ)
@given(seed=SEEDS)
def test_every_case_file_is_valid_or_refused_in_one_line(base, seed):
    _holds("case", base, random.Random(seed))


@settings(max_examples=600, **FUZZ)
@given(seed=SEEDS)
def test_every_sweep_file_expands_or_is_refused_in_one_line(base, seed):
    _holds("sweep", base, random.Random(seed))


@settings(max_examples=300, **FUZZ)
@given(seed=SEEDS)
def test_every_study_is_diagnosed_or_refused_in_one_line(base, seed):
    _holds("study", base, random.Random(seed), ("diagnose",))


@settings(max_examples=100, **FUZZ)
@given(seed=SEEDS)
def test_every_study_is_compared_or_refused_in_one_line(base, seed):
    _holds("study", base, random.Random(seed), ("compare",))  # fewer: a valid study's HTML report takes ~0.4 s


def test_the_generators_are_seeded():
    import random

    one = fuzz_inputs.yaml_bytes(fuzz_inputs.CASES[1], random.Random(7))
    assert one == fuzz_inputs.yaml_bytes(fuzz_inputs.CASES[1], random.Random(7))
