"""The Python API behind ``import proppant_wf as pwf`` (docs/python_api.md): what the ``pwf`` commands do, as
functions that return objects instead of printing.

Each function imports what it needs when it is called, so ``import proppant_wf`` stays light (no dolfinx,
lbmpy, scipy or pyvista until a run or a study needs them). ``compare``, ``diagnose`` and ``calibrate`` return
plain dicts with the content of ``pwf compare --json`` / ``pwf diagnose --json`` (and, for calibrate, the
error ledger that ``pwf calibrate`` prints), ready for ``json.dumps``.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from proppant_wf.case import Case
    from proppant_wf.evidence.measurements import Study
    from proppant_wf.models.prediction import Prediction
    from proppant_wf.workflow.record import RunResult



def load_case(source: Case | str | os.PathLike[str] | Mapping[str, Any]) -> Case:
    """A validated case (SI inside) from a case file (YAML) or from a mapping of its sections written as in
    a file (quantities as strings with units: ``{"closure_pressures": ["41.4 MPa"], ...}``); a Case is
    returned as it is. Raises :class:`~proppant_wf.errors.CaseError` naming the bad field."""
    from proppant_wf import case as case_mod

    if isinstance(source, case_mod.Case):
        return source
    if isinstance(source, Mapping):
        return case_mod.from_dict(dict(source))
    return case_mod.load(Path(source))


def run(case: Case | str | os.PathLike[str] | Mapping[str, Any], out: str | os.PathLike[str] | None = None, *,
        quiet: bool = False, stage_store: str | os.PathLike[str] | None = None,
        fast_only_mechanisms: str = "refuse") -> RunResult:
    """Run the case through the solver chain, as ``pwf run`` does: results in ``out`` (default
    ``runs/<case name>``), every stage already done there reused. Progress lines go to stderr unless
    ``quiet``. Returns the :class:`~proppant_wf.workflow.record.RunResult`; its ``summary`` is the SI table.

    Raises CaseError before any solver starts for a bad case (a mechanism the chain does not represent:
    unless ``fast_only_mechanisms="ignore"``), SolverError naming the log of a solver that failed."""
    from proppant_wf import mechanisms
    from proppant_wf.workflow.pipeline import Progress
    from proppant_wf.workflow.pipeline import run as run_chain

    case = load_case(case)
    mechanisms.resolve(case)  # the mechanisms section is validated by the plugins that own it, as pwf run does
    out_dir = Path(out) if out is not None else Path("runs") / case.name
    return run_chain(case, out_dir, Progress(quiet=quiet), stage_store=None if stage_store is None else
                     Path(stage_store), fast_only_mechanisms=fast_only_mechanisms)


def predict(case: Case | str | os.PathLike[str] | Mapping[str, Any],
            pressures: Sequence[float | str] | None = None, *, time_h: float | Sequence[float] | None = None,
            conditions: Mapping[str, float] | None = None) -> Prediction:
    """The fast model's width, embedment and conductivity (:func:`proppant_wf.models.fast.predict`), SI.

    ``pressures``: closure pressures in Pa or as quantities (``"6000 psi"``; default: the case's);
    ``time_h``: hours at each pressure (creep); ``conditions``: experiment conditions given to the mechanisms
    (e.g. ``{"soak_time": 86400.0}``, s)."""
    from proppant_wf.case import units
    from proppant_wf.models import fast

    case = load_case(case)
    p = None
    if pressures is not None:
        p = [units.parse(v, "pressure", f"pressures[{i}]") if isinstance(v, str) else float(v)
             for i, v in enumerate(pressures)]
    return fast.predict(case, p, time_h=time_h, conditions=dict(conditions) if conditions else None)


def load_study(path: str | os.PathLike[str]) -> Study:
    """A study: measured series with the model to test against them (docs/evidence.md)."""
    from proppant_wf.evidence import measurements

    return measurements.load_study(Path(path))


def _study(study: Study | str | os.PathLike[str]) -> Study:
    from proppant_wf.evidence.measurements import Study

    return study if isinstance(study, Study) else load_study(study)


def _chain_options(fidelity: str, runs: str | os.PathLike[str] | None, max_solver_runs: int | None,
                   allowed: tuple[str, ...] = ("fast", "corrected", "full")) -> tuple[Path | None, int]:
    """The run cache and the solver-run budget of the chain's fidelities; refuses them at ``fast`` as pwf
    does."""
    from proppant_wf.errors import CaseError
    from proppant_wf.evidence import corrected, full

    if fidelity not in allowed:
        raise CaseError(f"fidelity: {fidelity!r}; allowed: {', '.join(allowed)}")
    if fidelity == "fast" and (runs is not None or max_solver_runs is not None):
        raise CaseError(f"{'runs' if runs is not None else 'max_solver_runs'}: only with fidelity='corrected' "
                        f"or 'full'")
    default = full.DEFAULT_MAX_RUNS if fidelity == "full" else corrected.DEFAULT_MAX_RUNS
    return (None if runs is None else Path(runs)), (default if max_solver_runs is None else max_solver_runs)


def _corrected(study: Study, runs: Path | None, max_runs: int, pack_seeds: int | None, quiet: bool):
    """The chain-corrected model of ``fidelity="corrected"``."""
    from proppant_wf.evidence import corrected
    from proppant_wf.evidence.full import check_max_runs
    from proppant_wf.workflow.pipeline import Progress

    check_max_runs(max_runs)
    seeds = corrected.DEFAULT_PACK_SEEDS if pack_seeds is None else pack_seeds
    return corrected.CorrectedModel(study, runs, Progress(quiet=quiet), max_runs, seeds)


def compare(study: Study | str | os.PathLike[str], *, fidelity: str = "fast",
            runs: str | os.PathLike[str] | None = None, max_solver_runs: int | None = None,
            report: str | os.PathLike[str] | None = None, quiet: bool = False,
            pack_seeds: int | None = None) -> dict[str, Any]:
    """The model against every measured series: the content of ``pwf compare --json`` (chi2, where it fails,
    per series the predictions in MPa, mm and mD*ft and the residuals in sigma). ``report``: also write the
    HTML report there (then ``"report"`` names it). ``fidelity="full"`` runs the solver chain through the
    run cache ``runs`` (default ``<study dir>/runs``), refused beyond ``max_solver_runs`` (default 12);
    ``fidelity="corrected"`` the fast model corrected by chain runs (``pack_seeds`` draws per correction,
    default 2; budget default 400), as ``pwf compare --fidelity corrected``."""
    from proppant_wf.evidence import calibrate as calibrate_mod
    from proppant_wf.evidence import compare as compare_mod
    from proppant_wf.evidence import report as report_mod

    study = _study(study)
    runs_dir, max_runs = _chain_options(fidelity, runs, max_solver_runs)
    if fidelity == "full":
        from proppant_wf.evidence import full
        from proppant_wf.workflow.pipeline import Progress

        full.check_budget(study, 1, max_runs, "compare")
        result = compare_mod.compare(study, predict=full.ChainPredictor(study, runs_dir, Progress(quiet=quiet)))
    elif fidelity == "corrected":
        from proppant_wf.evidence import corrected

        result = corrected.compare(study, _corrected(study, runs_dir, max_runs, pack_seeds, quiet))
    else:
        result = compare_mod.compare(study)
    if report is not None:
        report_mod.write(study, result, calibrate_mod.read_ledger(study), Path(report))
    return compare_mod.to_json(result, None if report is None else Path(report))


def diagnose(study: Study | str | os.PathLike[str], *, fidelity: str = "fast",
             runs: str | os.PathLike[str] | None = None, max_solver_runs: int | None = None,
             quiet: bool = False, pack_seeds: int | None = None) -> dict[str, Any]:
    """Which mechanism missing from the study's model the data ask for: the content of ``pwf diagnose
    --json`` (the ranking with Delta BIC and likelihood-ratio p, the verdict, an ambiguity with the
    measurement that would settle it, the message; ``"full"``: the solver chain's confirmation)."""
    from proppant_wf.evidence import diagnose as diagnose_mod

    study = _study(study)
    runs_dir, max_runs = _chain_options(fidelity, runs, max_solver_runs)
    if fidelity == "corrected":
        from proppant_wf.evidence import corrected

        result = corrected.diagnose(study, _corrected(study, runs_dir, max_runs, pack_seeds, quiet))
    else:
        result = diagnose_mod.diagnose(study)
    confirmed = None
    if fidelity == "full":
        from proppant_wf.evidence import full
        from proppant_wf.workflow.pipeline import Progress

        confirmed = full.diagnose_full(study, result, max_runs, runs_dir, Progress(quiet=quiet))
    return diagnose_mod.to_json(result, fidelity, confirmed)


def calibrate(study: Study | str | os.PathLike[str], add: str, *, write: bool = True,
              report: str | os.PathLike[str] | None = None, fidelity: str = "fast",
              runs: str | os.PathLike[str] | None = None, max_solver_runs: int | None = None,
              pack_seeds: int | None = None, quiet: bool = False) -> dict[str, Any]:
    """Add mechanism ``add`` to the study's model and refit, as ``pwf calibrate --add`` does: returns
    ``{"added", "entry", "ledger"}``, the new ledger entry (version, fitted parameters with intervals,
    reduced chi2, rmse) and the whole error ledger, which ``write`` appends to the study's ledger file.
    ``report``: also write the HTML report of the refitted model there. ``fidelity="corrected"`` fits the
    chain-corrected model (the options as :func:`compare` takes them)."""
    from proppant_wf.evidence import calibrate as calibrate_mod
    from proppant_wf.evidence import compare as compare_mod
    from proppant_wf.evidence import report as report_mod

    study = _study(study)
    runs_dir, max_runs = _chain_options(fidelity, runs, max_solver_runs, ("fast", "corrected"))
    model = None
    if fidelity == "corrected":
        from proppant_wf.evidence import corrected

        model = _corrected(study, runs_dir, max_runs, pack_seeds, quiet)
        fitted, ledger = corrected.calibrate_study(study, add, model, write=write)
    else:
        fitted, ledger = calibrate_mod.calibrate(study, add, write=write)
    if report is not None:
        result = compare_mod.compare(study, fitted.mechanisms, fitted.scales, predict=model)
        if model is not None:
            result |= {"fidelity": "corrected", "solver_chain": model.report()}
        report_mod.write(study, result, ledger, Path(report))
    return {"added": add, "entry": ledger[-1], "ledger": ledger}


def diagnose_design(study: Study | str | os.PathLike[str]) -> dict[str, Any]:
    """Which candidates the study's design can tell apart at all, and which measurement would separate the rest:
    the content of ``pwf diagnose --design --json`` (``{"design": {"candidates", "not_seen", "not_separable",
    "separable", "message", ...}}``; the fast model only, no solver runs)."""
    from proppant_wf.evidence import design

    return design.to_json(design.design(_study(study)))
