"""Live progress of a solver that runs as a child process: while it runs, every ``PROGRESS_SECONDS`` the newest
line of its log that a ``pick`` turns into a message is shown (a long lattice-Boltzmann solve, a DEM hold)."""

from __future__ import annotations

import threading
from collections.abc import Callable
from pathlib import Path

PROGRESS_SECONDS = 5.0  # how often a long solve's progress reaches the terminal


class LogWatch:
    """A context manager: a thread that reads what the solver appended to ``log`` and calls ``show`` with the
    newest message ``pick`` makes of it (each message once), until the context ends."""

    def __init__(self, log: Path, show: Callable[[str], None], pick: Callable[[str], str | None]) -> None:
        self.log, self.show, self.pick = log, show, pick
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._watch, daemon=True)

    def __enter__(self) -> LogWatch:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.thread.join(timeout=2 * PROGRESS_SECONDS)

    def _watch(self) -> None:
        offset, shown = 0, ""
        while not self.stop.wait(PROGRESS_SECONDS):
            try:
                with open(self.log, errors="replace") as fh:
                    fh.seek(offset)
                    new = fh.read()
                    offset = fh.tell()
            except OSError:
                continue
            messages = [m for m in map(self.pick, new.splitlines()) if m]
            if messages and messages[-1] != shown:
                shown = messages[-1]
                self.show(shown)
