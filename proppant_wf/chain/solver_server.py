"""Solver servers: solver processes kept alive across stages, so that what a stage sets up once is set up once.

A coupling solves the same two rock plates at every iteration and closure pressure, with new contact loads; a
curve solves the LB at every pressure on nearly the same grid. A fresh process per stage imports the solver
stack and sets it up again: for a rock plate (``python -m proppant_wf.chain.rock STAGE_DIR``) the import, mesh,
assembly and factorisation, 3 of the 3.3 s a paper-scale iteration takes; for the LB
(``python -m proppant_wf.chain.flow.lbm STAGE_DIR``) the import and the kernels' symbolic build, 3 to 4 s a
stage. A server (the same command with ``--serve FD``) runs the same stage, folder by folder, with the same
files, log and exit codes, and keeps what it set up: the rock's factorised plates
(:class:`proppant_wf.chain.rock.PlateCache`: the same matrix and factors, so the same solution to the last
bit), the LB's compiled kernels (the same code, so the same k).

The servers are this process's solvers like any other:

* they are counted among the running solvers for as long as they live, so that an interrupted ``pwf`` kills
  them (:func:`proppant_wf.chain.solver_process.stop_all`);
* they get the parent-death signal. They are started from one thread that lives as long as this process,
  because the signal follows the thread that started the child, and a coupling's worker threads end after
  every iteration;
* they end at the end of their input when this process exits.

A failed stage is reported as the one-shot command's would be: one line naming its log, with the log's tail. A
server that will not start or dies without a reply hands the stage to a process of its own, whose error, if it
fails too, says why (a wrong interpreter, a crash); the next stage starts a new server.
``PWF_SOLVER_SERVERS=0`` in the environment runs a fresh process per stage (the former path, kept for
``bench/curve.py``).
"""

from __future__ import annotations

import atexit
import json
import os
import select
import subprocess
import threading
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import IO, Any

from proppant_wf.chain import solver_process
from proppant_wf.errors import SolverError

__all__ = ["ENV", "enabled", "run_stage", "serve", "close_all"]

ENV = "PWF_SOLVER_SERVERS"
_IDLE_PER_KIND = 2  # a coupling runs the two plates side by side
_LOCK = threading.Lock()
_IDLE: dict[tuple, list[SolverServer]] = {}
_STARTER = ThreadPoolExecutor(max_workers=1, thread_name_prefix="pwf-solver-server-starter")


def enabled() -> bool:
    """Whether solver stages run on servers (the default) rather than one process each."""
    return os.environ.get(ENV, "1").strip() not in ("0", "no", "false")


class SolverServer:
    """One server process: a stage folder per request line on its stdin, a JSON reply per line on a pipe of
    its own (what the solver libraries print goes to ``log`` instead)."""

    def __init__(self, cmd: Sequence[str], env: Mapping[str, str], log: Path) -> None:
        read_fd, write_fd = os.pipe()
        try:
            with open(log, "a", encoding="utf-8") as out:
                self.proc = subprocess.Popen([*cmd, "--serve", str(write_fd)], stdin=subprocess.PIPE, stdout=out,
                                             stderr=subprocess.STDOUT, text=True, env=dict(env),
                                             pass_fds=(write_fd,), **solver_process.child_options())
        except BaseException:
            os.close(read_fd)
            raise
        finally:
            os.close(write_fd)
        self.replies: IO[str] = os.fdopen(read_fd, "r", encoding="utf-8")
        self.log = log
        solver_process.track(self.proc)

    def run(self, stage_dir: Path, timeout: float | None) -> dict[str, Any] | None:
        """Run one stage; its reply ``{"code", "line"}``, or ``None`` when the server is gone (it died)."""
        assert self.proc.stdin is not None
        try:
            self.proc.stdin.write(f"{stage_dir.resolve()}\n")
            self.proc.stdin.flush()
            ready, _, _ = select.select([self.replies], [], [], timeout)
        except (BrokenPipeError, OSError, ValueError):
            return None
        except BaseException:  # KeyboardInterrupt: the server must not solve on without its parent
            self.kill()
            raise
        if not ready:
            self.kill()
            return {"code": -1, "line": f"ran past {timeout} s and was killed"}
        line = self.replies.readline()
        return json.loads(line) if line.strip() else None

    def alive(self) -> bool:
        return self.proc.poll() is None

    def close(self) -> None:
        """End the server at the end of its input (a few seconds' grace, then killed)."""
        try:
            if self.proc.stdin is not None:
                self.proc.stdin.close()
            self.proc.wait(timeout=5)
        except (OSError, subprocess.TimeoutExpired):
            self.kill()
        self._forget()

    def kill(self) -> None:
        solver_process.kill_group(self.proc)
        self.proc.wait()
        self._forget()

    def _forget(self) -> None:
        solver_process.untrack(self.proc)
        self.replies.close()


def run_stage(stage_dir: Path, cmd: Sequence[str], env: Mapping[str, str], timeout: float | None,
              log_name: str, output_name: str, error: Callable[..., SolverError]) -> bool:
    """Run a stage folder on an idle server of ``cmd`` with ``env`` (started when none is idle): ``True`` when
    the server ran it, ``False`` when no server could (it would not start, or ended without a reply: a wrong
    interpreter, a crash), and the caller runs the stage in a process of its own, whose error then says what
    is wrong. Raises ``error`` naming the stage's log, with its tail, when the stage fails or times out; the
    output must exist after a success. The server's own output goes to ``<log stem>_server.log`` beside
    the stage folder."""
    kind = (tuple(cmd), tuple(sorted(env.items())))
    log = stage_dir / log_name
    try:
        server = _take(kind) or _STARTER.submit(SolverServer, cmd, env,
                                                stage_dir.parent / f"{Path(log_name).stem}_server.log").result()
    except (OSError, subprocess.SubprocessError):  # SubprocessError: the pre-exec step failed
        return False
    reply = server.run(stage_dir, timeout)
    if reply is None:
        server.kill()
        return False
    if reply["code"] == -1:  # a timeout: killed
        raise error(reply["line"], log)
    _give_back(kind, server)
    if reply["code"] != 0:  # as a process of its own: its one line at the end of the log, the status in the error
        with open(log, "a", encoding="utf-8") as out:
            out.write(f"{reply['line']}\n")
        raise error(f"exit status {reply['code']}", log)
    if not (stage_dir / output_name).is_file():
        raise error(f"exit status 0 without writing {output_name}", log)
    return True


def serve(requests: IO[str], replies: IO[str], run_one: Callable[[Path], tuple[int, str]]) -> int:
    """The server's side (``python -m <solver module> --serve FD``): one stage folder per line of ``requests``,
    each run by ``run_one`` as the one-shot command runs it (its own log, output and exit code), one JSON line
    ``{"code": .., "line": ..}`` on ``replies`` each. Ends at the end of ``requests``."""
    for request in requests:
        code, line = run_one(Path(request.rstrip("\n")))
        replies.write(json.dumps({"code": code, "line": line}) + "\n")
        replies.flush()
    return 0


def _take(kind: tuple) -> SolverServer | None:
    with _LOCK:
        idle = _IDLE.get(kind, [])
        while idle:
            server = idle.pop()
            if server.alive():
                return server
            server.kill()
    return None


def _give_back(kind: tuple, server: SolverServer) -> None:
    with _LOCK:
        idle = _IDLE.setdefault(kind, [])
        if len(idle) < _IDLE_PER_KIND:
            idle.append(server)
            return
    server.close()


@atexit.register
def close_all() -> None:
    """End every idle server (at exit; tests call it to start afresh)."""
    with _LOCK:
        servers = [s for idle in _IDLE.values() for s in idle]
        _IDLE.clear()
    for server in servers:
        server.close()
