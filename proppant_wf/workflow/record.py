"""The record of a finished run: its case, its run directory and the stage records in pipeline order.

Written by :func:`proppant_wf.workflow.pipeline.run`, read by :mod:`proppant_wf.results` (which turns it into
the SI :class:`~proppant_wf.results.summary.RunSummary`); it lives apart from the pipeline so that the results
can read it without importing the pipeline that writes them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from proppant_wf.case import Case
from proppant_wf.workflow.workspace import StageRecord, Workspace

if TYPE_CHECKING:
    from proppant_wf.results.summary import RunSummary


@dataclass
class RunResult:
    """The records of a finished run, in pipeline order."""

    case: Case
    workspace: Workspace
    pack: StageRecord
    seating: StageRecord
    steps: list[StageRecord]
    reference: list[StageRecord] = field(default_factory=list)  # seating + steps between rigid plates, or []
    flow: list[StageRecord] = field(default_factory=list)  # one permeability stage per closure pressure, or []
    # the mechanisms the run applied through their chain hooks and the fast-only ones it left out on request
    # (mechanisms.ChainPlan.record: {"applied": {name: {hooks, parameters}}, "left_out": [names]})
    mechanisms: dict = field(default_factory=dict)

    @property
    def coupled(self) -> bool:
        """Whether the closure steps ran the DEM coupled to the FE rock plates."""
        return self.case.coupling.enabled

    @property
    def summary(self) -> RunSummary:
        """The SI summary of the run, one entry per closure pressure (read from the stages' files each time)."""
        from proppant_wf.results.summary import summarize  # the results import this module

        return summarize(self)

    @property
    def records(self) -> list[StageRecord]:
        """Every stage record of the run (pack, seating, steps, rigid reference, flow)."""
        return [self.pack, self.seating, *self.steps, *self.reference, *self.flow]
