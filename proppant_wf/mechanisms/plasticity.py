"""``plasticity``: Mohr–Coulomb yield of the rock under the grains.

Parameters: ``cohesion`` (default: the case's rock, paper Table 2); the friction angle and the tensile strength
are the case's rock material's (``rock.friction_angle``, ``rock.tensile_strength``).

Fast model: unconfined strength UCS = 2 c cos(phi) / (1 - sin(phi)), indentation hardness H = ``constraint`` *
UCS (~3 for a spherical indenter; ``physics/mohr_coulomb.py``). A fully plastic spherical indentation carries
F = H pi a^2 with a^2 = 2 R delta, so delta_p = F / (2 pi R H); the embedment is the larger of the elastic
(Hertz) and plastic depths.

Solver chain (``apply_to_case``): the coupled FE plates become plastic (``chain/rock_plastic.py``): the
Drucker–Prager compression cone through the same c and phi (the same UCS) with a Rankine cut-off at the tensile
strength, plastic strain carried from one closure pressure to the next. Between rigid plates
(``coupling.enabled: false``) the rock cannot yield: such a case is refused.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from proppant_wf.chain.rock_plastic import DruckerPrager
from proppant_wf.errors import CaseError
from proppant_wf.mechanisms import Mechanism, Parameter, hooks
from proppant_wf.physics.mohr_coulomb import indentation_hardness


class Plasticity(Mechanism):
    name = "plasticity"
    parameters = (
        Parameter("cohesion", "MPa", (0.5e6, 500e6), 30e6, "log-uniform", "pressure",
                  doc="Mohr–Coulomb cohesion of the rock face (default: the case's rock)",
                  plausible=(1e6, 500e6),  # a stronger rock just does not yield under the grains
                  plausible_reason="reservoir sandstones and shales have UCS of about 5-300 MPa and c = 0.2-0.35 "
                                   "UCS at phi = 20-40 deg, a weaker rock would not stand as a laboratory plate"),
        Parameter("constraint", "", (1.0, 6.0), 3.0, "uniform", None, fit=False,
                  doc="hardness over unconfined strength (fast model)"),
    )
    doc = "Mohr–Coulomb yield of the rock: plastic indentation beyond the elastic one."
    chain_hooks = (hooks.CASE,)

    def defaults(self, case=None) -> dict[str, float]:
        """The defaults, with the case's rock cohesion (Table 2) where it lies in the parameter's bounds."""
        out = super().defaults(case)
        lo, hi = self.parameter("cohesion").bounds
        if case is not None and lo <= case.rock.cohesion <= hi:
            out["cohesion"] = float(case.rock.cohesion)
        return out

    def hardness(self, params, friction_angle_deg: float) -> float:
        return indentation_hardness(params["cohesion"], friction_angle_deg, params["constraint"])

    def rock(self, case, params) -> DruckerPrager:
        """The plastic rock of the chain's FE plates: the parameter's cohesion, the rock's friction angle and
        tensile strength."""
        return DruckerPrager(float(params["cohesion"]), float(case.rock.friction_angle),
                             float(case.rock.tensile_strength))

    def apply_to_case(self, case, params):
        if not case.coupling.enabled:
            raise CaseError("coupling.enabled: false is not allowed with mechanisms.plasticity; allowed: true "
                            "(the rock yields in the FE plates; between rigid plates it cannot)")
        coupling = dataclasses.replace(case.coupling, plasticity=self.rock(case, params))
        return dataclasses.replace(case, coupling=coupling)

    def fast_embedment(self, state, params):
        h = self.hardness(params, state.friction_angle)
        plastic = state.force / (2.0 * math.pi * state.radius * h)
        state.embedment = np.maximum(state.embedment, plastic)


MECHANISM = Plasticity
