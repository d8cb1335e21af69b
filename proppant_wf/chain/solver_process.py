"""The one runner every solver subprocess of the chain goes through (LIGGGHTS, the rock stage, the flow backends).

:func:`run_solver` starts the command in its own process group (so that a kill reaches what it starts:
mpirun's ranks, a re-executed interpreter), waits up to a timeout, kills the whole group on a timeout or a
``KeyboardInterrupt`` (no orphaned solver keeps a core), checks that the solver wrote what it must, and
raises the caller's :class:`~proppant_wf.errors.SolverError` kind naming the solver's log, with its last lines.

No solver outlives the ``pwf`` that started it, however ``pwf`` ends:

* interrupted (Ctrl-C, ``kill``, a scheduler's SIGTERM): :func:`ending_solvers_on_signals` installs SIGINT and
  SIGTERM handlers that kill the process group of every solver still running (:func:`stop_all`; the runs are
  tracked while they last, from any thread) and then end ``pwf`` (``KeyboardInterrupt``, exit status 143);
* killed outright (``kill -9``, the OOM killer), when no handler runs: on Linux each solver is started with a
  parent-death signal (``prctl(PR_SET_PDEATHSIG, SIGKILL)`` in the child before it executes the solver,
  :func:`child_options`), so the kernel kills it as soon as its parent is gone. The signal follows the thread
  that started the child; each runner waits on its child in that thread, so the child ends first.

The parent-death signal reaches the direct child only: a solver's own children (mpirun's ranks) end with it
when they watch it, as mpirun's daemons do.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from proppant_wf.errors import SolverError, log_tail  # log_tail: re-exported, the runner's callers use it

__all__ = ["SolverRun", "run_solver", "kill_group", "log_tail", "child_options", "tracked", "track", "untrack",
           "stop_all", "ending_solvers_on_signals"]

PR_SET_PDEATHSIG = 1  # <linux/prctl.h>
_LIVE: set[subprocess.Popen] = set()  # the solvers running now, from every thread (stop_all ends them)
_LIVE_LOCK = threading.Lock()


@dataclass(frozen=True)
class SolverRun:
    """A solver process that finished and wrote its outputs."""

    returncode: int
    seconds: float
    output: str
    """Its stdout and stderr (the screen file's text when it had one)."""


@functools.cache
def _prctl() -> Callable[..., int] | None:
    """libc's ``prctl`` (Linux), looked up once in the parent: the child only calls it."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        return ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None


def package_env(env: Mapping[str, str] | None = None) -> dict[str, str]:
    """``env`` (default: this process's environment) with this package's parent folder first on PYTHONPATH, so
    that a ``python -m proppant_wf...`` child runs this very code: the same checkout, whatever is installed
    in its interpreter (a dolfinx Python may have no proppant_wf at all)."""
    out = dict(os.environ if env is None else env)
    package_root = str(Path(__file__).resolve().parents[2])
    out["PYTHONPATH"] = os.pathsep.join(p for p in (package_root, out.get("PYTHONPATH")) if p)
    return out


def child_options() -> dict[str, Any]:
    """``Popen`` keywords for a solver process: its own session and process group, and on Linux a parent-death
    signal (SIGKILL when the thread that started it ends, e.g. ``pwf`` killed with -9).

    If the parent died between the fork and the ``prctl`` (the signal would then never come), the child kills
    itself before it executes the solver.
    """
    prctl = _prctl()
    if prctl is None:
        return {"start_new_session": True}
    parent = os.getpid()

    def die_with_parent() -> None:  # runs in the child between fork and exec: no locks, no imports
        prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL))
        if os.getppid() != parent:
            os.kill(os.getpid(), signal.SIGKILL)

    return {"start_new_session": True, "preexec_fn": die_with_parent}


@contextlib.contextmanager
def tracked(proc: subprocess.Popen) -> Iterator[subprocess.Popen]:
    """Count ``proc`` among the running solvers while the block lasts (:func:`stop_all` kills it)."""
    track(proc)
    try:
        yield proc
    finally:
        untrack(proc)


def track(proc: subprocess.Popen) -> None:
    """Count ``proc`` among the running solvers until :func:`untrack` (a server that outlives one call)."""
    with _LIVE_LOCK:
        _LIVE.add(proc)


def untrack(proc: subprocess.Popen) -> None:
    with _LIVE_LOCK:
        _LIVE.discard(proc)


def stop_all() -> int:
    """Kill the process group of every solver that is running now; return how many there were."""
    with _LIVE_LOCK:
        procs = list(_LIVE)
    for proc in procs:
        kill_group(proc)
    return len(procs)


def _end_on_signal(signum: int, frame: Any) -> None:
    """SIGINT/SIGTERM: kill the running solvers first, then end ``pwf`` as the signal would have."""
    stop_all()
    if signum == signal.SIGINT:
        raise KeyboardInterrupt
    raise SystemExit(128 + signum)


@contextlib.contextmanager
def ending_solvers_on_signals() -> Iterator[None]:
    """While the block runs, SIGINT and SIGTERM kill the running solvers before they end this process.

    Handlers can be set in the main thread only; elsewhere (a worker thread, a notebook's kernel thread) this
    does nothing. The previous handlers come back afterwards, so an in-process caller keeps its own.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {sig: signal.signal(sig, _end_on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def kill_group(proc: subprocess.Popen) -> None:
    """Kill the process group that ``proc`` leads (started with ``start_new_session``): it and its children."""
    if proc.poll() is not None:
        return
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError, AttributeError):
        proc.kill()


def run_solver(cmd: Sequence[str], *, error: type[SolverError], log: Path, solver: str | None = None,
               cwd: Path | None = None, env: Mapping[str, str] | None = None, timeout: float | None = None,
               screen: Path | None = None, outputs: Sequence[Path] = (),
               failure: Callable[[str], str | None] | None = None, hint: str = "") -> SolverRun:
    """Run ``cmd`` to the end and return what it did, or raise ``error`` naming ``log`` with its last lines.

    ``solver`` names the solver in the error (default: ``error``'s own name). ``screen`` receives the
    process's stdout and stderr (LIGGGHTS: ``liggghts.out``, which is also its log); without one they are kept
    in memory and, when the run fails, appended to ``log`` (the stage's own log), so that the one file the
    error names holds everything. ``outputs`` must exist after a zero exit; they are removed before the start,
    so that an old file cannot pass for this run's. ``failure`` reads the output and returns the solver's own
    failure line, if any (a solver may report an error and still exit 0). ``hint`` is added when the process
    cannot start or fails before writing its log (a wrong interpreter, a missing package).
    """
    name = solver or error.solver
    for path in outputs:
        path.unlink(missing_ok=True)
    started, clock = time.time(), time.perf_counter()
    with open(screen, "w") if screen is not None else contextlib.nullcontext() as out:
        try:
            proc = subprocess.Popen(list(cmd), cwd=cwd, env=None if env is None else dict(env), text=True,
                                    stdout=out if out is not None else subprocess.PIPE, stderr=subprocess.STDOUT,
                                    **child_options())
        except (OSError, subprocess.SubprocessError) as exc:  # SubprocessError: the pre-exec step failed
            why = getattr(exc, "strerror", None) or str(exc)
            raise error(f"{name}: cannot start {cmd[0]!r} ({why}){_sep(hint)}", solver=name) from exc
        with tracked(proc):
            captured, timed_out = _wait(proc, timeout)
    seconds = time.perf_counter() - clock
    output = screen.read_text(errors="replace") if screen is not None else captured
    reasons = [f"ran past {timeout} s and was killed"] if timed_out else _failures(proc.returncode, output,
                                                                                    outputs, failure)
    if not reasons:
        return SolverRun(proc.returncode, seconds, output)
    if not _written_since(log, started):
        reasons.append(f"before writing {log.name}{_sep(hint)}")
    if screen is None and output.strip():
        with open(log, "a") as fh:
            fh.write(f"--- output of {' '.join(map(str, cmd))} ---\n{output}")
    raise error("; ".join(reasons), log, solver=name)


def _wait(proc: subprocess.Popen, timeout: float | None) -> tuple[str, bool]:
    """Wait for ``proc``: its captured output ("" with a screen file) and whether it ran past ``timeout``.

    On a timeout, or anything that stops the wait (``KeyboardInterrupt``), the whole process group is killed.
    """
    try:
        captured, _ = proc.communicate(timeout=timeout)
        return captured or "", False
    except subprocess.TimeoutExpired:
        kill_group(proc)
        captured, _ = proc.communicate()
        return captured or "", True
    except BaseException:  # KeyboardInterrupt, SystemExit: the solver must not live on without its parent
        kill_group(proc)
        proc.wait()
        raise


def _failures(returncode: int, output: str, outputs: Sequence[Path],
              failure: Callable[[str], str | None] | None) -> list[str]:
    """Why a finished run failed (empty: it did not)."""
    reasons = [f"exit status {returncode}"] if returncode != 0 else []
    own = failure(output) if failure is not None else None
    if own:
        reasons.append(own)
    missing = [p.name for p in outputs if not p.exists()]
    if returncode == 0 and missing:
        reasons.append(f"exit status 0 without writing {', '.join(missing)}")
    return reasons


def _written_since(log: Path, started: float) -> bool:
    """Whether ``log`` was written by this run (the 1 s slack covers file systems with coarse mtimes)."""
    return log.is_file() and log.stat().st_mtime >= started - 1.0


def _sep(hint: str) -> str:
    return f"; {hint}" if hint else ""
