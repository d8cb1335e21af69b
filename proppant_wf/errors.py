"""The errors ``pwf`` reports without a traceback: one tree.

::

    PwfError
    ├── CaseError (ValueError)          bad input: exit 2, one line naming the field
    │   └── StudyError                  a study or measurement file
    ├── InputError (ValueError)         a solver stage's own input file (raised inside the stage's process)
    │   ├── RockInputError
    │   └── FlowInputError
    └── SolverError (RuntimeError)      a solver that failed: exit 1, names its log and shows the log's tail
        ├── DemError                    LIGGGHTS
        ├── RockError                   the dolfinx rock-plate stage
        └── FlowError                   a flow backend (lbmpy, OpenFOAM)
            └── OpenFOAMNotFoundError

The old names (``RockStageError``, ``FlowStageError``) are aliases, re-exported by their old modules.
This module imports nothing of the package at import time, so every module can import it.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["PwfError", "CaseError", "StudyError", "InputError", "RockInputError", "FlowInputError", "SolverError",
           "DemError", "RockError", "FlowError", "OpenFOAMNotFoundError", "RockStageError", "FlowStageError",
           "TAIL_LINES", "log_tail"]

TAIL_LINES = 15
"""How many of a failed solver's last log lines its error shows."""


class PwfError(Exception):
    """Base of every error that ``pwf`` reports as a message rather than a traceback."""


class CaseError(PwfError, ValueError):
    """An invalid case: the message is one line naming the field, the value and what is allowed."""


class StudyError(CaseError):
    """An invalid study or measurement file (one line naming the field)."""


class InputError(PwfError, ValueError):
    """A solver stage's input file is missing a key or holds a value the stage cannot use.

    Raised inside the stage's own process, which then exits with status 2; the parent sees a
    :class:`SolverError` naming the stage's log.
    """


class RockInputError(InputError):
    """``rock_input.npz`` is missing a key or holds a value the stage cannot use."""


class FlowInputError(InputError):
    """A stage input (``mask.npy``, ``flow_input.json``) is missing or wrong; the message names the key."""


class SolverError(PwfError, RuntimeError):
    """A solver run that failed.

    With a ``log``, the message's first line names the solver and its log (``<solver> failed: see <log>
    (<why>)``) and the log's last lines follow, read when the error is made (a rerun may overwrite the log).
    Without one, the message is ``message`` as given; it then names the solver itself.
    """

    solver = "solver"
    """The solver's name in the first line; subclasses name theirs, ``solver=`` overrides it."""

    def __init__(self, message: str, log: str | Path | None = None, *, solver: str | None = None,
                 lines: int = TAIL_LINES) -> None:
        self.reason = message
        self.log: Path | None = None if log is None else Path(log)
        if solver is not None:
            self.solver = solver
        self.tail = _tail(self.log, lines) if self.log is not None else ""
        super().__init__(self._format())

    @property
    def first_line(self) -> str:
        """The message's first line (the solver, its log and why it failed)."""
        return str(self).splitlines()[0] if str(self) else ""

    def _format(self) -> str:
        if self.log is None:
            return self.reason
        why = f" ({self.reason})" if self.reason else ""
        head = f"{self.solver} failed: see {self.log}{why}"
        return head + "".join(f"\n    {line}" for line in self.tail.splitlines())


class DemError(SolverError):
    """LIGGGHTS failed (the DEM stage); the log is its screen output ``liggghts.out``."""

    solver = "LIGGGHTS"


class RockError(SolverError):
    """The rock-plate stage (dolfinx, ``python -m proppant_wf.chain.rock``) failed; the log is ``rock.log``."""

    solver = "rock stage (dolfinx)"


class FlowError(SolverError):
    """A flow backend (``python -m proppant_wf.chain.flow.<backend>``) failed; the log is the backend's log."""

    solver = "flow stage"


class OpenFOAMNotFoundError(FlowError):
    """An OpenFOAM executable (simpleFoam, blockMesh, ...) is not installed."""


# the names of the modules' own error classes before this tree; tests and callers still use them
RockStageError = RockError
FlowStageError = FlowError


def log_tail(path: str | Path, lines: int = TAIL_LINES) -> str:
    """The last ``lines`` lines of the text file ``path`` ("" when it does not exist): what an error shows."""
    try:
        text = Path(path).read_text(errors="replace")
    except (FileNotFoundError, IsADirectoryError):
        return ""
    return "\n".join(text.rstrip().splitlines()[-lines:])


def _tail(log: Path, lines: int) -> str:
    return log_tail(log, lines)
