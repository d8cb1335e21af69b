"""One prediction type for both fidelities: the fast model (:func:`proppant_wf.models.fast.predict`) and the
solver chain (:class:`proppant_wf.evidence.full.ChainPredictor`, from the run's SI summary).

Arrays over the points (one entry per closure pressure, or per measurement point), SI. A quantity that a
fidelity does not compute is NaN there, never a stand-in value:

- ``embedment`` (the rock's indentation per face) and ``crushed`` come from the fast model only;
- ``embedment_depth`` is the indentation of both faces: the chain measures it as the paper defines it (the
  width reduction, less the rigid-plate one for a multilayer), the fast model gives twice its per-face
  Hertz indentation of the rock;
- ``plate_compression`` is the plates' own compression (it moves a transducer, not the aperture): fast
  2 p h / E, chain the far-face distance less the aperture (0 between rigid plates);
- ``width_covariance`` and ``log_conductivity_covariance`` are the model's own uncertainty, a covariance over
  the points (None: zero, the fast and the full model; the chain-corrected model's discrepancy term,
  evidence/corrected.py), added to the measurements' in the residuals.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

FIDELITIES = ("fast", "full", "corrected")


@dataclass(kw_only=True)
class Prediction:
    """Width, conductivity and the diagnostics of a case at its points, at one fidelity (SI)."""

    fidelity: str  # "fast" (the fast model) or "full" (the solver chain)
    pressure: np.ndarray  # Pa, closure pressure
    time: np.ndarray  # s at pressure
    width: np.ndarray  # m, the aperture (face to face, the width that flow sees)
    initial_width: float  # m, before the first closure pressure (the chain's: after its seating step)
    conductivity: np.ndarray  # m^3 (k w); NaN where the chain ran no flow stage
    permeability: np.ndarray  # m^2 (the chain's: over its flow domain between the faces, paper Eq. 7)
    porosity: np.ndarray  # 1, of the pack between the faces
    embedment: np.ndarray  # m, rock indentation per face (fast model; NaN from the chain)
    embedment_depth: np.ndarray  # m, both faces (module docstring)
    crushed: np.ndarray  # 1, fraction of grains crushed (fast model; NaN from the chain)
    plate_compression: np.ndarray  # m, both plates
    run: dict[str, Any] = field(default_factory=dict)  # what the chain ran (empty for the fast model)
    width_covariance: np.ndarray | None = None  # m^2, points x points, the model's own (None: zero)
    log_conductivity_covariance: np.ndarray | None = None  # 1, of ln K (None: zero)

    def __post_init__(self) -> None:
        if self.fidelity not in FIDELITIES:
            raise ValueError(f"fidelity: {self.fidelity!r} is not one of {', '.join(FIDELITIES)}")
        n = np.shape(self.pressure)
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name.endswith("_covariance"):
                if value is not None and value.shape != n * 2:
                    raise ValueError(f"{f.name}: {value.shape} for {n} points")
            elif isinstance(value, np.ndarray) and value.shape != n:
                raise ValueError(f"{f.name}: {value.shape} values for {n} points")

    @property
    def embedment_ratio(self) -> np.ndarray:
        """Embedment depth (both faces) over the initial width."""
        return self.embedment_depth / self.initial_width
