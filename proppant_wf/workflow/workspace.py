"""Run directories, content hashes and the stage cache.

A stage's directory is named by the hash of its inputs (the case fields it reads and the output
hashes of the stages it reads from): ``stages/<name>-<hash>/``. A stage is done when its
``done.json`` exists and every output it lists still has the recorded hash. A rerun with unchanged
inputs therefore finds every stage done and recomputes nothing; a killed run resumes at the first stage
not done; a changed input gets a new directory and never overwrites what was computed before.
A stage that fails keeps its directory and logs and gets no ``done.json``.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np


def file_hash(path: Path) -> str:
    """SHA-256 of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def data_hash(data: Any) -> str:
    """SHA-256 of a JSON-serializable structure (keys sorted, floats as repr)."""
    return hashlib.sha256(json.dumps(data, sort_keys=True, default=_json_default).encode()).hexdigest()


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not hashable as JSON: {type(value).__name__}")


def atomic_write_text(path: Path, text: str) -> None:
    """Write a file so that a reader never sees half of it."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def atomic_save_npz(path: Path, **arrays: Any) -> None:
    """``numpy.savez`` through a temporary file."""
    _atomic_npz(Path(path), np.savez, arrays)


def atomic_save_npz_compressed(path: Path, **arrays: Any) -> None:
    """``numpy.savez_compressed`` through a temporary file (large fields that compress well)."""
    _atomic_npz(Path(path), np.savez_compressed, arrays)


def _atomic_npz(path: Path, save: Any, arrays: dict[str, Any]) -> None:
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.npz")
    try:
        save(tmp, **arrays)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


@dataclass
class StageRecord:
    """A done stage: where it lives and the hashes of its outputs."""

    name: str
    directory: Path
    outputs: dict[str, str]
    info: dict[str, Any] = field(default_factory=dict)
    cached: bool = False
    seconds: float = 0.0

    def path(self, output: str) -> Path:
        return self.directory / output


class Workspace:
    """A run directory: ``stages/`` with one folder per stage, results at the top level."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self.stages = self.root / "stages"
        self.stages.mkdir(parents=True, exist_ok=True)

    def stage(
        self,
        name: str,
        inputs: dict[str, Any],
        upstream: Iterable[StageRecord],
        run: Callable[[Path], dict[str, Any] | None],
        outputs: Iterable[str],
    ) -> StageRecord:
        """Run ``run(directory)`` unless a stage with the same inputs is already done.

        ``run`` writes ``outputs`` (file names) into the directory and may return extra info (kept in
        ``done.json``). An exception leaves the directory (with the solver's logs) without ``done.json``.
        """
        upstream = list(upstream)
        key = data_hash({"name": name, "inputs": inputs,
                         "upstream": {u.name: u.outputs for u in upstream}})
        directory = self.stages / f"{name}-{key[:12]}"
        done = directory / "done.json"
        if done.exists():
            record = json.loads(done.read_text())
            if all((directory / f).exists() and file_hash(directory / f) == h for f, h in record["outputs"].items()):
                return StageRecord(name, directory, record["outputs"], record.get("info", {}), cached=True,
                                   seconds=record.get("seconds", 0.0))
        if directory.exists():
            shutil.rmtree(directory)  # a partial attempt: killed or failed before it was done
        directory.mkdir(parents=True)
        atomic_write_text(directory / "inputs.json", json.dumps(inputs, indent=1, sort_keys=True,
                                                                 default=_json_default))
        start = time.perf_counter()
        info = run(directory) or {}
        seconds = time.perf_counter() - start
        hashes = {f: file_hash(directory / f) for f in outputs}
        atomic_write_text(done, json.dumps({"outputs": hashes, "info": info, "seconds": seconds,
                                            "finished": time.strftime("%Y-%m-%dT%H:%M:%S")},
                                           indent=1, default=_json_default))
        return StageRecord(name, directory, hashes, info, cached=False, seconds=seconds)
