"""proppant_wf: proppant embedment in narrow fractures.

The Python API (docs/python_api.md)::

    import proppant_wf as pwf

    case = pwf.load_case("cases/quick_monolayer.yaml")   # or a dict of sections
    result = pwf.run(case, "runs/quick")                 # the solver chain, as `pwf run`
    result.summary.records()                             # SI, one dict per closure pressure
    pwf.predict(case).width                              # the fast model, m
    study = pwf.load_study("cases/studies/hidden_softening/hidden_softening.yaml")
    pwf.compare(study); pwf.diagnose(study); pwf.calibrate(study, "softening")   # as --json

Nothing heavy is imported here: the functions import the chain, the fast model or the evidence loop when
called, and the classes below are imported on first use.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from proppant_wf._version import __version__
from proppant_wf.api import calibrate, compare, diagnose, diagnose_design, load_case, load_study, predict, run
from proppant_wf.errors import (
    CaseError,
    DemError,
    FlowError,
    InputError,
    PwfError,
    RockError,
    SolverError,
    StudyError,
)

if TYPE_CHECKING:
    from proppant_wf.case import Case
    from proppant_wf.evidence.measurements import Study
    from proppant_wf.mechanisms import Mechanism, Parameter
    from proppant_wf.models.prediction import Prediction
    from proppant_wf.results.summary import RunSummary
    from proppant_wf.workflow.record import RunResult

__all__ = ["Case", "CaseError", "DemError", "FlowError", "InputError", "Mechanism", "Parameter", "Prediction",
           "PwfError", "RockError", "RunResult", "RunSummary", "SolverError", "Study", "StudyError", "__version__",
           "calibrate", "compare", "diagnose", "diagnose_design", "load_case", "load_study", "predict", "run"]

# name -> module of the classes imported on first use (each pulls in numpy, scipy or the chain)
_LAZY = {"Case": "proppant_wf.case", "Mechanism": "proppant_wf.mechanisms", "Parameter": "proppant_wf.mechanisms",
         "Prediction": "proppant_wf.models.prediction", "RunSummary": "proppant_wf.results.summary",
         "RunResult": "proppant_wf.workflow.record", "Study": "proppant_wf.evidence.measurements"}


def __getattr__(name: str) -> Any:
    """The classes of :data:`_LAZY`, imported when first asked for."""
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'proppant_wf' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
