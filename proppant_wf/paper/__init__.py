"""``pwf paper FIG``: one of the paper's numerical figures, reproduced by the solver chain (docs/paper.md).

The figure's sweep file (``cases/paper/<figure>.yaml``) is expanded at the asked scale (``reduced`` by
default, ``paper`` for a cluster, ``tiny`` for CI) and run through the sweep executors: the points run
``pwf run`` with one shared stage store, so a rerun draws from the cache and a resubmission redoes only what
failed. When every point is done the figure is drawn (``<figure>.png``) and its numbers written
(``<figure>.csv``) in ``runs/<figure>-<scale>[-<contact law>]/``; ``check=True`` adds the paper's
conclusions as trend checks (:mod:`proppant_wf.paper.checks`, ``<figure>.checks.json``).

``contact_model`` runs the figure with another DEM contact law (``dem.contact_model`` of every point; the
default is the case's, Hertz); a law the case section does not offer is refused before anything runs. The
paper's linear springs (``paper_linear``) meet the plates as rigid PFC3D walls, so the rock's modulus reaches
the grains only through the FE plates: with that law every point has its plates coupled (docs/paper.md).
"""

from __future__ import annotations

import copy
import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path

from proppant_wf.case import from_dict
from proppant_wf.errors import CaseError
from proppant_wf.hpc import executors, sweep
from proppant_wf.paper import checks, figures
from proppant_wf.paper.checks import Check, Record
from proppant_wf.workflow.workspace import atomic_write_text, data_hash

SCALES = ("reduced", "paper", "tiny")
DEFAULT_CONTACT_MODEL = "hertz"
LINEAR_CONTACT_MODEL = "paper_linear"


@dataclass
class FigureRun:
    """What one ``pwf paper`` call did and found."""

    figure: str
    root: Path
    points: int
    done: int
    failed: list[str] = field(default_factory=list)
    submitted: str = ""  # "" | "local" | a Slurm job id | the PBS script's path
    table: list[Record] = field(default_factory=list)
    files: list[Path] = field(default_factory=list)
    checks: list[Check] = field(default_factory=list)


def figure(name: str) -> figures.Figure:
    """The figure called ``name`` (``fig16_17``; ``fig16`` and ``fig17`` name the same one)."""
    for key, fig in figures.FIGURES.items():
        if name == key or name in {f"fig{n}" for n in key[3:].split("_")}:
            return fig
    raise CaseError(f"figure: {name!r} is not known; allowed: {', '.join(figures.FIGURES)}")


def load_sweep(fig: figures.Figure, scale: str = "reduced", contact_model: str | None = None) -> sweep.Sweep:
    """The figure's sweep at ``scale``, every point with ``dem.contact_model`` set when one is given."""
    if scale not in SCALES:
        raise CaseError(f"--scale: {scale!r} is not known; allowed: {', '.join(SCALES)}")
    s = sweep.load(fig.sweep_file, scale)
    if contact_model is None or contact_model == DEFAULT_CONTACT_MODEL:
        return s
    points = []
    for p in s.points:
        data = copy.deepcopy(p.case_data)
        data["dem"] = {**(data.get("dem") or {}), "contact_model": contact_model}
        if contact_model == LINEAR_CONTACT_MODEL:  # rigid walls: without FE plates no rock at all
            coupling = data.get("coupling")
            data["coupling"] = {**(coupling if isinstance(coupling, dict) else {}), "enabled": True}
        data["name"] = f"{p.name}-{contact_model}"[:200]
        from_dict(copy.deepcopy(data))  # the case section refuses a law it does not offer (one line)
        points.append(dataclasses.replace(p, name=data["name"], case_data=data, digest=data_hash(data)[:12]))
    return dataclasses.replace(s, name=f"{s.name}-{contact_model}", points=tuple(points))


def run_figure(name: str, scale: str = "reduced", executor: str = "local", jobs: int = 1,
               out: Path | None = None, contact_model: str | None = None, check: bool = False) -> FigureRun:
    """Run (or resume) the figure's sweep, then draw it and write its table once every point is done."""
    fig = figure(name)
    s = load_sweep(fig, scale, contact_model)
    root = out or Path("runs") / s.name
    dirs = executors.prepare(s, root)
    view = executors.SlurmExecutor.point_states(root)
    states = [executors.combined_state(d, view.get(d.name)) for d in dirs]
    # a point whose case changed (an edited scale) runs again; its old result goes to previous/ (hpc/task.py)
    todo = [d for d, st in zip(dirs, states, strict=True) if st.state in executors.AGAIN | {"pending"}]
    run = FigureRun(fig.name, root, len(dirs), len(dirs) - len(todo))
    if todo and executor == "slurm":
        run.submitted = executors.SlurmExecutor(s.settings.get("slurm")).submit(root, todo)
        return run
    if todo and executor == "pbs":
        run.submitted = str(executors.PbsScript(s.settings.get("pbs")).render(root, todo))
        return run
    if todo:
        run.submitted = "local"
        executors.LocalExecutor(jobs).submit(todo)
    states = [executors.state(d) for d in dirs]
    run.done = sum(st.state == "done" for st in states)
    run.failed = [st.name for st in states if st.state == "failed"]
    run.table = figures.records(executors.collect(root))
    if run.done:  # draw what is there; a failed point is named, not hidden
        csv_path, png_path = root / f"{fig.name}.csv", root / f"{fig.name}.png"
        figures.write_csv(csv_path, run.table)
        figures.draw(fig, run.table, png_path)
        run.files = [csv_path, png_path]
    if check:
        run.checks = checks.run_checks(fig.name, run.table)
        checks_path = root / f"{fig.name}.checks.json"
        atomic_write_text(checks_path, json.dumps([_check_json(c) for c in run.checks], indent=1))
        run.files.append(checks_path)
    return run


def _check_json(c: Check) -> dict[str, object]:
    effect = c.effect if c.effect == c.effect else None  # strict JSON: NaN is null
    return {"name": c.name, "conclusion": c.conclusion, "passed": c.passed, "effect": effect,
            "effect_meaning": c.effect_meaning, "detail": c.detail}


def report(run: FigureRun) -> str:
    """What ``pwf paper`` prints: the points, the files, each check's verdict and effect."""
    lines = [f"{run.figure}: {run.done} of {run.points} points done in {run.root}"]
    if run.submitted and run.submitted != "local":
        lines.append(f"submitted: {run.submitted} (rerun the same command when the jobs are done to draw)")
    if run.failed:
        lines.append("failed: " + ", ".join(run.failed) + " (pwf status shows their logs)")
    lines += [f"wrote {p}" for p in run.files]
    for c in run.checks:
        verdict = {True: "PASS", False: "FAIL", None: "NOT RUN"}[c.passed]
        lines.append(f"{verdict:7s} {c.name}: {c.conclusion}; effect {c.effect:.4g} ({c.effect_meaning}); "
                     f"{c.detail}")
    return "\n".join(lines)
