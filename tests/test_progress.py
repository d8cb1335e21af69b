"""Live progress of a long flow solve: the newest progress line of the backend's log reaches the terminal
every few seconds while the solver runs, and nothing when nobody listens."""

from __future__ import annotations

import threading
import time

from proppant_wf.chain import watch
from proppant_wf.chain.flow import backend


def test_the_watch_forwards_the_newest_progress_line(tmp_path, monkeypatch):
    monkeypatch.setattr(watch, "PROGRESS_SECONDS", 0.05)
    log = tmp_path / "flow_lbm.log"
    log.write_text("")
    shown: list[str] = []

    def solver() -> None:  # writes like the LB does, one check after another
        for step in range(1, 6):
            with open(log, "a") as fh:
                fh.write(f"2026-12-15 10:00:0{step} INFO x step {step * 1000:7d}  <u> 1.0e-05  k 7.1e-10 m2  "
                         f"rel. change {10.0 ** -step:.3e} (tolerance 1.0e-05)  50.0 MLUPS\n")
                fh.write("2026-12-15 10:00:00 INFO something else\n")
            time.sleep(0.08)

    with watch.LogWatch(log, shown.append, backend.flow_progress("lbm")):
        worker = threading.Thread(target=solver)
        worker.start()
        worker.join()
        time.sleep(0.15)
    assert shown and all(line.startswith("lbm: x step") and "rel. change" in line for line in shown)
    assert "step    5000" in shown[-1] and "k 7.1e-10 m2" in shown[-1]
    assert len(shown) == len(set(shown))  # a line is shown once


def test_the_dem_hold_progress_reads_the_servo_history():
    from proppant_wf.chain import dem

    pick = dem.hold_progress(0.01)
    assert pick("# step force_N plate_z_m kinetic_J force_error kinetic_ratio") is None
    message = pick("124000 78.9 0.000708228 1.2e-09 0.0031 2.5e-05")
    assert message == "dem: step 124000, force error 3.10e-03 (tolerance 1e-02), kinetic ratio 2.50e-05, " \
                      "plate at 0.7082 mm"


def test_live_lines_are_redrawn_on_a_terminal_and_kept_in_a_log():
    import io

    from proppant_wf.workflow.pipeline import Progress

    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    tty = Terminal()
    progress = Progress(stream=tty)
    progress.live("lbm: x step 100")
    progress.live("lbm: x step 200")
    progress.note("done")
    text = tty.getvalue()
    assert text.count("\r\033[K") == 3 and text.endswith("   done\n") and "\n" not in text.split("done")[0]
    log = io.StringIO()
    progress = Progress(stream=log)
    progress.live("lbm: x step 100")
    progress.live("lbm: x step 200")
    assert log.getvalue().count("\n") == 2 and "\r" not in log.getvalue()
    quiet = io.StringIO()
    Progress(quiet=True, stream=quiet).live("lbm: x step 100")
    assert quiet.getvalue() == ""
