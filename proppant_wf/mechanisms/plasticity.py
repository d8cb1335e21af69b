"""``plasticity``: Mohr–Coulomb yield of the rock under the grains.

Unconfined strength UCS = 2 c cos(phi) / (1 - sin(phi)) (c = ``cohesion``, phi the rock's friction angle),
indentation hardness H = ``constraint`` * UCS (~3 for a spherical indenter). A fully plastic spherical
indentation carries F = H pi a^2 with a^2 = 2 R delta, so delta_p = F / (2 pi R H); the embedment is
the larger of the elastic (Hertz) and plastic depths.
"""

from __future__ import annotations

import math

import numpy as np

from proppant_wf.mechanisms import Mechanism, Parameter


class Plasticity(Mechanism):
    name = "plasticity"
    parameters = (
        Parameter("cohesion", "MPa", (0.5e6, 500e6), 30e6, "log-uniform", "pressure",
                  doc="Mohr–Coulomb cohesion of the rock face"),
        Parameter("constraint", "", (1.0, 6.0), 3.0, "uniform", None, fit=False,
                  doc="hardness over unconfined strength"),
    )
    doc = "Mohr–Coulomb yield of the rock: plastic indentation beyond the elastic one."

    def hardness(self, params, friction_angle_deg: float) -> float:
        phi = math.radians(friction_angle_deg)
        ucs = 2.0 * params["cohesion"] * math.cos(phi) / (1.0 - math.sin(phi))
        return params["constraint"] * ucs

    def fast_embedment(self, state, params):
        h = self.hardness(params, state.friction_angle)
        plastic = state.force / (2.0 * math.pi * state.radius * h)
        state.embedment = np.maximum(state.embedment, plastic)


MECHANISM = Plasticity
