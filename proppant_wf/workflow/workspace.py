"""Run directories, content hashes and the stage cache.

A stage's directory is named by the hash of its inputs (the case fields it reads and the output
hashes of the stages it reads from): ``stages/<name>-<hash>/``. A stage is done when its
``done.json`` exists and every output it lists still has the recorded hash. A rerun with unchanged
inputs therefore finds every stage done and recomputes nothing; a killed run resumes at the first stage
not done; a changed input gets a new directory and never overwrites what was computed before.
A stage that fails keeps its directory and logs and gets no ``done.json``.

The stage folders live in a *store*: by default the run's own ``stages/``; several runs (the points of a
sweep) may share one, e.g. ``<sweep>/stages/``. A run then keeps a relative symlink
``<run>/stages/<name>-<hash>`` to each stage it used, so its folder reads as before. A stage is computed
under an exclusive ``flock`` on ``.<name>-<hash>.lock`` next to its folder: a second process asking for
the same stage waits and then finds it done; the kernel drops the lock when its holder dies (kill -9
included), and the waiter then redoes the partial attempt.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import shutil
import time
import uuid
from collections.abc import Callable, Iterable, Iterator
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
    """``numpy.savez`` through a temporary file (the one .npz writer of the package; the rock subprocess uses it
    too, so this module needs only the standard library and numpy)."""
    _atomic_npz(Path(path), np.savez, arrays)


def atomic_save_npz_compressed(path: Path, **arrays: Any) -> None:
    """``numpy.savez_compressed`` through a temporary file (large fields that compress well)."""
    _atomic_npz(Path(path), np.savez_compressed, arrays)


def _atomic_npz(path: Path, save: Any, arrays: dict[str, Any]) -> None:
    """Write under a unique temporary name next to ``path`` (safe for threads of one process too), then rename
    it into place (atomic on POSIX); the folder is created if missing."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.{uuid.uuid4().hex[:12]}.tmp.npz")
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
    """A run directory: ``stages/`` with one folder (or link into a shared store) per stage, results at the
    top level.

    ``store`` is where the stage folders live; ``None`` (the default) or the run's own ``stages/`` keeps
    them in the run directory, as a single ``pwf run`` always has.
    """

    def __init__(self, root: Path, store: Path | None = None) -> None:
        self.root = Path(root)
        self.stages = self.root / "stages"
        self.stages.mkdir(parents=True, exist_ok=True)
        self.store = self.stages if store is None else Path(store)
        self.store.mkdir(parents=True, exist_ok=True)
        self.shared = self.store.resolve() != self.stages.resolve()

    def nested_store(self, name: str) -> Path | None:
        """The store for a workspace nested in this run at ``<root>/<name>`` (e.g. the coupling's): its own
        ``<root>/<name>/stages`` (None) for a run of its own, ``<store>/<name>`` with a shared store."""
        return self.store / name if self.shared else None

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
        The record's directory is the run's view of the stage (``<run>/stages/<name>-<hash>``); ``run``
        gets the folder in the store.
        """
        upstream = list(upstream)
        key = data_hash({"name": name, "inputs": inputs,
                         "upstream": {u.name: u.outputs for u in upstream}})
        folder = f"{name}-{key[:12]}"
        directory = self.store / folder
        with stage_lock(self.store / f".{folder}.lock"):
            view = self._link(folder)
            record = done_record(name, directory)
            if record is not None:
                record.directory = view
                return record
            if directory.exists():
                shutil.rmtree(directory)  # a partial attempt: killed or failed before it was done
            directory.mkdir(parents=True)
            record = _compute(name, directory, inputs, run, outputs)
        record.directory = view
        return record

    def _link(self, folder: str) -> Path:
        """The run's path of a stage folder: the folder itself, or a relative symlink to it in a shared
        store (a real folder of the same name, from a run made without the store, is left alone)."""
        target = self.store / folder
        view = self.stages / folder
        if not self.shared:
            return target
        if view.exists() and not view.is_symlink():
            return target
        relative = os.path.relpath(target.resolve(), self.stages.resolve())
        if not view.is_symlink() or os.readlink(view) != relative:
            tmp = self.stages / f".{folder}.{os.getpid()}.link"
            tmp.unlink(missing_ok=True)
            tmp.symlink_to(relative, target_is_directory=True)
            os.replace(tmp, view)
        return view


@contextlib.contextmanager
def stage_lock(path: Path) -> Iterator[None]:
    """Hold an exclusive ``flock`` on ``path`` (created if missing, never removed): other processes
    wait; the lock ends with the block or with the holder's death."""
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)  # not inherited by solver subprocesses
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # closing drops the lock


def done_record(name: str, directory: Path) -> StageRecord | None:
    """The record of a done stage folder (``done.json`` present, every output with its hash), else None."""
    done = directory / "done.json"
    if not done.exists():
        return None
    record = json.loads(done.read_text())
    if not all((directory / f).exists() and file_hash(directory / f) == h for f, h in record["outputs"].items()):
        return None
    return StageRecord(name, directory, record["outputs"], record.get("info", {}), cached=True,
                       seconds=record.get("seconds", 0.0))


def _compute(name: str, directory: Path, inputs: dict[str, Any], run: Callable[[Path], dict[str, Any] | None],
             outputs: Iterable[str]) -> StageRecord:
    """Run a stage in its fresh folder and write ``done.json`` last."""
    atomic_write_text(directory / "inputs.json", json.dumps(inputs, indent=1, sort_keys=True,
                                                             default=_json_default))
    start = time.perf_counter()
    info = run(directory) or {}
    seconds = time.perf_counter() - start
    hashes = {f: file_hash(directory / f) for f in outputs}
    atomic_write_text(directory / "done.json", json.dumps({"outputs": hashes, "info": info, "seconds": seconds,
                                                           "finished": time.strftime("%Y-%m-%dT%H:%M:%S")},
                                                          indent=1, default=_json_default))
    return StageRecord(name, directory, hashes, info, cached=False, seconds=seconds)
