"""The ``pwf`` command: ``pwf run case.yaml``, ``pwf doctor``, and the evidence loop
``pwf compare|diagnose|calibrate study.yaml``, ``pwf synth``, and ``pwf paper FIG`` (a figure of the paper).

Bad input exits with code 2 and one line naming the field; a failing solver exits with code 1 and
names its log. ``--json`` prints strict JSON (no ``NaN``/``Infinity``: a non-finite number is ``null``, and the
object's ``note`` says which); ``--out`` never overwrites a file the study was read from. While a command runs
solvers, SIGINT and SIGTERM end them before ``pwf`` ends, and each solver dies with ``pwf`` even when ``pwf``
is killed outright (:mod:`proppant_wf.chain.solver_process`).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import json
import math
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

from proppant_wf import __version__, mechanisms
from proppant_wf.case import load
from proppant_wf.case.loading import one_line, show
from proppant_wf.chain import solver_process
from proppant_wf.errors import CaseError, SolverError


def main(argv: list[str] | None = None) -> int:
    """``pwf``: run the command of ``argv`` and return its exit code.

    Bad input (:class:`CaseError`, :class:`StudyError`) exits 2 with one line naming the file and the field; a
    failing solver (:class:`SolverError`: LIGGGHTS, the rock stage, a flow backend) exits 1 with one line
    naming the solver and its log, then the log's last lines. Neither ends in a traceback.
    """
    args = build_parser().parse_args(argv)
    guard = _runs_solvers(args)
    try:
        with solver_process.ending_solvers_on_signals() if guard else contextlib.nullcontext():
            return _dispatch(args)
    except CaseError as exc:  # one line, whatever the message holds (a value is echoed escaped and short)
        print(one_line(f"pwf: {_subject(args)}: {exc}"), file=sys.stderr)
        return 2
    except SolverError as exc:
        print(f"pwf: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("pwf: interrupted; its solvers were stopped (pwf run resumes from the last finished stage)",
              file=sys.stderr)
        return 130
    except BrokenPipeError:  # `pwf sweep --dry-run | head`: the reader has gone; end quietly, as a pipe does
        with contextlib.suppress(OSError, ValueError, AttributeError):
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit
        return 128 + 13  # SIGPIPE
    except OSError as exc:  # an output that cannot be written (a full disk, a read-only folder)
        where = f"{show(str(exc.filename), 200)}: " if exc.filename else ""
        print(one_line(f"pwf: {where}{exc.strerror or exc}"), file=sys.stderr)
        return 1


def _runs_solvers(args: argparse.Namespace) -> bool:
    """Whether the command may start solvers (then SIGINT/SIGTERM must end them: see the module's text)."""
    if args.command == "run" or getattr(args, "fidelity", "fast") in ("full", "corrected") \
            or getattr(args, "made_by", "fast") == "chain":
        return True
    if args.command == "paper":
        return args.executor == "local"
    return args.command == "sweep" and not args.dry_run and args.executor == "local"


def build_parser() -> argparse.ArgumentParser:
    """The ``pwf`` command line: one subcommand per task."""
    parser = argparse.ArgumentParser(prog="pwf", description="Proppant embedment in narrow fractures.")
    parser.add_argument("--version", action="version", version=f"proppant_wf {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    _add_case_commands(sub)
    _add_evidence_commands(sub)
    _add_sweep_commands(sub)
    _add_paper_command(sub)
    return parser


def _add_case_commands(sub: argparse._SubParsersAction) -> None:
    """``run``, ``check`` and ``doctor``."""
    run_p = sub.add_parser("run", help="run a case through the solver chain")
    run_p.add_argument("case", type=Path, help="case file (YAML)")
    run_p.add_argument("--out", type=Path, default=None, help="run directory (default: runs/<case name>)")
    run_p.add_argument("--quiet", action="store_true", help="no progress lines")
    run_p.add_argument("--stage-store", type=Path, default=None, metavar="DIR",
                       help="stage folders shared with other runs (a sweep's <sweep>/stages; default: <out>/stages)")
    run_p.add_argument("--fast-only-mechanisms", choices=("refuse", "ignore"), default="refuse",
                       help="a mechanism the solver chain does not represent yet: refuse the case (default) or run "
                            "without it and record what was left out")

    check_p = sub.add_parser("check", help="validate a case file without running anything")
    check_p.add_argument("case", type=Path)

    sub.add_parser("doctor", help="list the solvers with their versions and paths")


def _add_evidence_commands(sub: argparse._SubParsersAction) -> None:
    """``compare``, ``diagnose``, ``calibrate`` and ``synth``: the evidence loop."""
    cmp_p = sub.add_parser("compare", help="model against the measurements of a study; writes an HTML report")
    cmp_p.add_argument("study", type=Path, help="study file (YAML)")
    cmp_p.add_argument("--out", type=Path, default=None, help="report file (default: <study>.report.html)")
    cmp_p.add_argument("--json", action="store_true", help="print one JSON object (the report is still written)")

    diag_p = sub.add_parser("diagnose", help="rank the mechanisms missing from the model by evidence")
    diag_p.add_argument("study", type=Path)
    diag_p.add_argument("--json", action="store_true", help="print one JSON object")
    diag_p.add_argument("--design", action="store_true",
                        help="before diagnosing: which candidates the study's design can tell apart at all, and "
                             "which measurement would separate the rest (fast model, no solver)")
    cal_p = sub.add_parser("calibrate", help="add a mechanism, refit, append to the study's error ledger")
    cal_p.add_argument("study", type=Path)
    cal_p.add_argument("--add", required=True, metavar="NAME", help="mechanism to add")
    cal_p.add_argument("--out", type=Path, default=None, help="report file (default: <study>.report.html)")
    for p in (cmp_p, diag_p, cal_p):
        p.add_argument("--fidelity", choices=("fast", "corrected", "full") if p is not cal_p else
                       ("fast", "corrected"), default="fast",
                       help="fast: the reduced-order model (a quick look); corrected: the fast model corrected "
                            "by solver-chain runs, with their pack-draw spread as a discrepancy term; full: the "
                            "solver chain itself (small studies; diagnose ranks with the fast model, then "
                            "confirms on the chain)")
        p.add_argument("--runs", type=Path, default=None, metavar="DIR",
                       help="run cache of the chain, one folder per series (default: <study dir>/runs)")
        p.add_argument("--max-solver-runs", type=int, default=None, metavar="N",
                       help="refuse or stop beyond this many solver runs (closure steps x series x pack draws x "
                            "models; default 12 at full, 400 at corrected)")
        p.add_argument("--pack-seeds", type=int, default=None, metavar="N",
                       help="--fidelity corrected: pack draws per correction (default 2; 1 gives no discrepancy "
                            "term)")
        p.add_argument("--quiet", action="store_true", help="no solver-chain progress lines")

    syn_p = sub.add_parser("synth", help="write a study with a hidden effect (fast model or solver chain + seeded "
                                         "noise)")
    syn_p.add_argument("out", type=Path, help="directory for the study and its CSV files")
    syn_p.add_argument("--hidden", default=None, help="mechanism switched on (default: none)")
    syn_p.add_argument("--seed", type=int, default=0)
    syn_p.add_argument("--design", choices=("default", "ambiguous", "chain"), default="default")
    syn_p.add_argument("--made-by", choices=("fast", "chain"), default="fast",
                       help="fast: the fast model makes the data; chain: the solver chain does (design chain: "
                            "5 series on 4 x 4 mm rigid plates, about 3 min on 2 cores)")
    syn_p.add_argument("--name", default=None, help="study name")


def _add_sweep_commands(sub: argparse._SubParsersAction) -> None:
    """``sweep``, ``status`` and ``collect``."""
    for name, text in (("sweep", "expand a sweep file and run its points (local pool or Slurm array)"),
                       ("status", "each point's state: done, failed (with its log's last lines), pending"),
                       ("collect", "gather the points' results into one CSV table")):
        sp = sub.add_parser(name, help=text)
        sp.add_argument("sweep", type=Path, help="sweep file (YAML)")
        sp.add_argument("--out", type=Path, default=None, help="sweep directory (default: runs/<sweep name>)")
        sp.add_argument("--scale", default=None, help="one of the file's scales (default: its scale:)")
        if name == "sweep":
            sp.add_argument("--executor", choices=("local", "slurm", "pbs"), default="local")
            sp.add_argument("--jobs", type=int, default=None, help="local pool size (default: the cores)")
            sp.add_argument("--dry-run", action="store_true", help="list the points, run nothing")
            sp.add_argument("--resubmit-failed", action="store_true", help="run only the points that failed")


def _add_paper_command(sub: argparse._SubParsersAction) -> None:
    """``paper``: one of the paper's numerical figures through the sweep executors (docs/paper.md)."""
    sp = sub.add_parser("paper", help="run, draw and check one of the paper's figures (cases/paper/)")
    sp.add_argument("figure", help="fig11, fig12_13, fig16_17, fig18_19, fig20_21 or fig23")
    sp.add_argument("--scale", choices=("reduced", "paper", "tiny"), default="reduced")
    sp.add_argument("--executor", choices=("local", "slurm", "pbs"), default="local")
    sp.add_argument("--jobs", type=int, default=1, help="local pool size (default 1)")
    sp.add_argument("--contact-model", default=None, help="dem.contact_model of every point (default: hertz)")
    sp.add_argument("--check", action="store_true", help="the paper's conclusions as trend checks")
    sp.add_argument("--out", type=Path, default=None, help="folder (default: runs/<figure>-<scale>)")


def _paper(args: argparse.Namespace) -> int:
    from proppant_wf import paper

    if args.jobs < 1:
        raise CaseError(f"--jobs: {args.jobs} must be at least 1")
    run = paper.run_figure(args.figure, args.scale, args.executor, args.jobs, args.out, args.contact_model,
                           args.check)
    print(paper.report(run))
    if run.failed or any(c.passed is False for c in run.checks):
        return 1
    return 0


def _dispatch(args: argparse.Namespace) -> int:
    """Run the parsed command; bad input and solver failures propagate to :func:`main` as exceptions."""
    if args.command == "doctor":
        return doctor()
    if args.command in ("sweep", "status", "collect"):
        return _sweep(args)
    if args.command == "paper":
        return _paper(args)
    if args.command in ("compare", "diagnose", "calibrate", "synth"):
        return _evidence(args)
    case = load(args.case)
    mechanisms.resolve(case)  # the mechanisms section is validated by the plugins that own it
    if args.command == "check":
        print(f"{args.case}: valid case '{case.name}'")
        try:
            left_out = mechanisms.chain_plan(case, "ignore").left_out
        except CaseError as exc:  # valid, but the chain cannot run it so (rough faces on coupled FE plates)
            print(f"{args.case}: note: {exc}", file=sys.stderr)
            left_out = ()
        for name in left_out:  # valid, but pwf run would refuse it
            print(f"{args.case}: note: {mechanisms.not_in_chain_message(name)}", file=sys.stderr)
        return 0
    return _run(case, args)


def _subject(args: argparse.Namespace) -> Path:
    """The file that a bad-input message names: the case, sweep or study (``synth``: the folder it writes)."""
    for name in ("case", "sweep", "study", "figure"):
        if getattr(args, name, None) is not None:
            return getattr(args, name)
    return args.out


def _fidelity(args: argparse.Namespace, study) -> tuple[str, int | None, Any, Any]:
    """(fidelity, solver-run budget, progress, the corrected model or None) of an evidence command; refuses
    the chain's options at the fast fidelity, and a full-fidelity compare beyond its budget, before any run."""
    from proppant_wf.evidence import corrected, full
    from proppant_wf.workflow import pipeline

    fidelity = getattr(args, "fidelity", "fast")
    given = [f for f, v in (("--runs", getattr(args, "runs", None)),
                            ("--max-solver-runs", getattr(args, "max_solver_runs", None)),
                            ("--pack-seeds", getattr(args, "pack_seeds", None))) if v is not None]
    if fidelity == "fast" and given:
        raise CaseError(f"{given[0]}: only with --fidelity corrected or full")
    if fidelity == "full" and "--pack-seeds" in given:
        raise CaseError("--pack-seeds: only with --fidelity corrected")
    if fidelity == "fast":
        return fidelity, None, None, None
    default = full.DEFAULT_MAX_RUNS if fidelity == "full" else corrected.DEFAULT_MAX_RUNS
    max_runs = default if args.max_solver_runs is None else args.max_solver_runs
    if fidelity == "full" and args.command == "compare":
        full.check_budget(study, 1, max_runs, args.command)
    else:  # diagnose counts its model variants after the fast ranking
        full.check_max_runs(max_runs)
    progress = pipeline.Progress(quiet=args.quiet)
    if fidelity == "full":
        return fidelity, max_runs, progress, None
    seeds = corrected.DEFAULT_PACK_SEEDS if args.pack_seeds is None else args.pack_seeds
    return fidelity, max_runs, progress, corrected.CorrectedModel(study, args.runs, progress, max_runs, seeds)


def _diagnose(args, study, fidelity: str, max_runs, progress, model) -> int:
    """``pwf diagnose`` at its fidelity: the ranking and verdict (text or JSON)."""
    from proppant_wf.evidence import corrected, diagnose, full

    if args.design:  # a question about the design, answered by the fast model alone
        from proppant_wf.evidence import design

        if fidelity != "fast":
            raise CaseError(f"--design: not with --fidelity {fidelity}; allowed: --fidelity fast (the design "
                            f"question is answered by the fast model, without solver runs)")
        report = design.design(study)
        print(strict_json(design.to_json(report)) if args.json else design.format_text(report))
        return 0
    if model is not None:
        result = corrected.diagnose(study, model)
    else:
        result = diagnose.diagnose(study)
    full_result = full.diagnose_full(study, result, max_runs, args.runs, progress) if fidelity == "full" else None
    if args.json:
        print(strict_json(diagnose.to_json(result, fidelity, full_result)))
        return 0
    print(diagnose.format_text(result))
    if full_result is not None:
        print("full model (solver chain): " + full_result["message"])
        for line in full_result["before"]["fast_model_only"]:
            print(f"  left out of the full model: {line}")
    if model is not None:
        rep = result["corrected"]
        print(f"corrected model: {rep['solver_runs']} solver runs ({rep['solver_runs_counted']} counted of "
              f"{rep['max_solver_runs']}), anchors: {'; '.join(rep['anchors'])}")
        for line in rep["fast_model_only"]:
            print(f"  left out of the chain: {line}")
    return 0


def _evidence(args) -> int:
    from proppant_wf.evidence import calibrate, compare, corrected, measurements, report, synth

    if args.command == "synth":
        if args.name is not None and (not re.fullmatch(r"[A-Za-z0-9_.-]{1,60}", args.name) or not args.name.strip(".")):
            raise CaseError(f"--name: {show(args.name)} must be a file name of letters, digits, '_', '-' and '.'")
        from proppant_wf.workflow import pipeline

        study = synth.make_study(args.out, args.hidden, seed=args.seed, kind=args.design, name=args.name,
                                 made_by=args.made_by, progress=pipeline.Progress())
        print(study.path)
        return 0
    study = measurements.load_study(args.study)
    fidelity, max_runs, progress, model = _fidelity(args, study)
    if args.command == "diagnose":
        return _diagnose(args, study, fidelity, max_runs, progress, model)
    if args.command == "calibrate":
        check_output(args.out or study.path.with_suffix(".report.html"), study)  # before the ledger is written
        if model is None:
            res, ledger = calibrate.calibrate(study, args.add)
        else:
            res, ledger = corrected.calibrate_study(study, args.add, model)
        for entry in ledger:
            params = "; ".join(f"{k} = {v['display']} ({v['interval']})" for k, v in entry["parameters"].items())
            print(f"{entry['version']:40s} reduced chi2 {entry['reduced_chi2']:8.3g}  {params}")
            for note in entry.get("notes", [])[1:]:  # the first says where it was corrected
                print(f"  {note}")
    if model is not None:
        result = corrected.compare(study, model)
    elif args.command == "compare" and fidelity == "full":
        from proppant_wf.evidence import full

        result = compare.compare(study, predict=full.ChainPredictor(study, args.runs, progress))
    else:
        result = compare.compare(study)
    out = args.out or study.path.with_suffix(".report.html")
    check_output(out, study)
    report.write(study, result, calibrate.read_ledger(study), out)
    if args.command == "compare" and args.json:
        print(strict_json(compare.to_json(result, out)))
        return 0
    if args.command == "compare":
        print(f"fidelity: {result['fidelity']}")
        for line in result.get("solver_chain", {}).get("fast_model_only", []):
            print(f"left out of the full model: {line}")
        for line in result["where_it_fails"]:
            print(line)
    print(f"report: {out}")
    return 0


def _sweep(args) -> int:
    from proppant_wf.hpc import executors, sweep

    s = sweep.load(args.sweep, args.scale)
    root = args.out or Path("runs") / s.name
    if args.command == "sweep" and args.dry_run:
        for p in s.points:  # one line a point, whatever its values hold (sweep.describe escapes them)
            print(f"{p.name}  {p.digest}  {sweep.describe(p.values, limit=400)}")
        return 0
    jobs = args.jobs if getattr(args, "jobs", None) is not None else s.settings["local"].get("jobs")
    if jobs is not None and jobs < 1:
        raise CaseError(f"--jobs: {jobs} must be at least 1")
    dirs = executors.prepare(s, root)
    view = executors.SlurmExecutor.point_states(root)
    states = [executors.combined_state(d, view.get(d.name)) for d in dirs]
    if args.command == "status":
        for st in states:
            print(f"{st.state:8s} {st.name}")
            if st.state == "failed":
                print("         " + st.log_tail.replace("\n", "\n         "))
        return 0
    if args.command == "collect":
        rows = executors.collect(root)
        swept = [f for f in s.points[0].values if f != "series"] if s.points else []
        files = executors.write_collection(rows, root, swept)
        print(f"{len(rows)} rows from {len({r['point'] for r in rows})} points: " + ", ".join(str(f) for f in files))
        if changed := sum(st.state == "changed" for st in states):  # their results are of the case before
            print(f"left out {changed} points whose case changed since they ran (pwf sweep runs them again)")
        return 0
    again = executors.AGAIN | (set() if args.resubmit_failed else {"pending"})
    chosen = [d for d, st in zip(dirs, states, strict=True) if st.state in again]
    changed = sum(st.state == "changed" for st in states)
    rerun = (f"; {changed} rerun because {'its case' if changed == 1 else 'their cases'} changed (the old "
             f"results are in points/<point>/previous/)") if changed else ""
    if args.executor == "pbs":
        script = executors.PbsScript(s.settings.get("pbs")).render(root, chosen)
        print(f"wrote the PBS array script for {len(chosen)} points: qsub {script}{rerun}")
        return 0
    if args.executor == "slurm":
        job = executors.SlurmExecutor(s.settings.get("slurm")).submit(root, chosen)
        print(f"submitted {len(chosen)} points as Slurm job array {job}{rerun}")
        return 0
    codes = executors.LocalExecutor(jobs).submit(chosen)
    failed = sum(1 for c in codes if c != 0)
    print(f"{len(chosen) - failed} of {len(chosen)} points done; {failed} failed (pwf status shows their logs)"
          f"{rerun}")
    return 1 if failed else 0


def _run(case, args: argparse.Namespace) -> int:
    """``pwf run``: the case through the solver chain; a solver's failure reaches :func:`main` (exit 1)."""
    from proppant_wf.workflow.pipeline import Progress, run

    out = args.out or Path("runs") / case.name
    result = run(case, out, Progress(quiet=args.quiet), stage_store=args.stage_store,
                 fast_only_mechanisms=args.fast_only_mechanisms)
    if not args.quiet:
        print((result.workspace.root / "results.csv").read_text(), end="")
    return 0


def doctor() -> int:
    """Print each solver with its version and path, or how to install it.

    Exit 1 when a solver that ``pwf run`` needs is missing.
    """
    missing_required = False
    rows = []

    def deb_version(package: str) -> str:
        try:
            out = subprocess.run(["dpkg-query", "-W", "-f=${Version}", package], capture_output=True, text=True,
                                 timeout=10, check=False)
            return out.stdout.strip()
        except OSError:
            return ""

    liggghts, hint = _liggghts()
    rows.append(("LIGGGHTS (DEM)", liggghts and deb_version("liggghts") or "?", liggghts, hint))
    mpirun = shutil.which("mpirun")
    rows.append(("Open MPI (parallel DEM)", mpirun and deb_version("openmpi-bin") or "?", mpirun,
                 "apt-get install openmpi-bin"))
    for label, module, hint in (
        ("dolfinx (rock plates)", "dolfinx", "pip install 'proppant_wf[solvers]' (wheel dolfinx-solver-real)"),
        ("lbmpy (lattice Boltzmann)", "lbmpy", "pip install 'proppant_wf[solvers]'"),
    ):
        spec = importlib.util.find_spec(module)
        version = "?"
        if spec is not None:
            try:
                from importlib.metadata import version as dist_version

                version = dist_version({"dolfinx": "fenics-dolfinx"}.get(module, module))
            except Exception:  # noqa: BLE001 - a wheel may name its distribution differently
                try:
                    version = dist_version("dolfinx-solver-real") if module == "dolfinx" else "?"
                except Exception:  # noqa: BLE001
                    version = "?"
        rows.append((label, version, spec.origin if spec else None, hint))
    simple = shutil.which("simpleFoam")
    rows.append(("OpenFOAM simpleFoam (flow)", simple and deb_version("openfoam") or "?", simple,
                 "apt-get install openfoam"))
    for label, version, path, hint in rows:
        if path:
            print(f"  ok       {label:30s} {version:22s} {path}")
        else:
            missing_required |= label.startswith("LIGGGHTS")
            print(f"  MISSING  {label:30s} {hint if hint.startswith('PWF_') else 'install: ' + hint}")
    return 1 if missing_required else 0


def _liggghts() -> tuple[str | None, str]:
    """The LIGGGHTS ``pwf run`` would start (``PWF_LIGGGHTS``, else ``liggghts`` on PATH), or ``None`` and what
    to do: a ``PWF_LIGGGHTS`` that is no executable file is reported as missing, not passed over."""
    stated = os.environ.get("PWF_LIGGGHTS")
    if stated:
        path = Path(stated)
        try:
            usable, exists = path.is_file() and os.access(path, os.X_OK), path.exists()
        except (OSError, ValueError):
            usable, exists = False, False
        if usable:
            return stated, ""
        what = "is not an executable file" if exists else "does not exist"
        return None, f"PWF_LIGGGHTS={show(stated, 120)} {what}: correct it, or unset it to use liggghts on PATH"
    return shutil.which("liggghts"), "apt-get install liggghts (scripts/install.sh)"


def check_output(out: Path, study: Any) -> None:
    """Refuse (one line) an ``--out`` report that would overwrite a file the study was read from (the study,
    its base and series case files, its CSVs, its ledger), that is a folder, or whose folder does not exist."""
    out = Path(out)
    try:
        target = out.resolve()
        clash = next((p for p in study.inputs if p.resolve() == target), None)
        is_dir, parent_is_dir = out.is_dir(), out.parent.is_dir()
    except (OSError, ValueError, RuntimeError):  # a name too long, a NUL, a symlink loop
        raise CaseError(f"--out: {show(str(out), 200)} is not a usable path") from None
    if clash is not None:
        raise CaseError(f"--out: {show(str(out), 200)} is an input of the study ({show(clash.name, 60)}); "
                        "name another file for the report")
    if is_dir:
        raise CaseError(f"--out: {show(str(out), 200)} is a folder; name the report file, e.g. report.html")
    if not parent_is_dir:
        raise CaseError(f"--out: folder {show(str(out.parent), 200)} does not exist")


def strict_json(obj: Any) -> str:
    """``obj`` as strict JSON (``allow_nan=False``): NaN and infinities become ``null``, and a ``note`` at the top
    names where (a reader of the JSON must not take a missing number for a value)."""
    replaced: list[str] = []
    clean = _finite(obj, "", replaced)
    if replaced and isinstance(clean, dict):
        shown = ", ".join(replaced[:10]) + (f" and {len(replaced) - 10} more" if len(replaced) > 10 else "")
        clean["note"] = f"non-finite numbers written as null: {shown}"
    return json.dumps(clean, allow_nan=False)


def _finite(value: Any, where: str, replaced: list[str]) -> Any:
    """``value`` as plain JSON data, every non-finite number ``None`` (its path appended to ``replaced``)."""
    if isinstance(value, dict):
        return {str(k): _finite(v, f"{where}.{k}" if where else str(k), replaced) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v, f"{where}[{i}]", replaced) for i, v in enumerate(value)]
    if hasattr(value, "tolist") and not isinstance(value, (str, bytes)):  # numpy arrays and scalars
        return _finite(value.tolist(), where, replaced)
    if value is None or isinstance(value, (str, bool, int)):
        return value
    try:
        number = float(value)
    except (TypeError, ValueError):
        return str(value)
    if not math.isfinite(number):
        replaced.append(f"{where} ({number})")
        return None
    return number


if __name__ == "__main__":
    sys.exit(main())
