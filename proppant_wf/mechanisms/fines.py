"""``fines``: fines shed by the grains (and crushed fragments) lodge in the flow channels.

A volume fraction x = ``fines_yield`` * sigma_s / 100 MPa of the solid turns into fines of diameter
``size_ratio`` * d (sigma_s the grains' characteristic stress, see ``crushing``), plus the crushed fraction's
share; the fines raise the specific surface in Kozeny–Carman: 1/d_s -> (1 - x)/d_s + x/(size_ratio d_s).
Acts on the flow only: the width is unchanged.
"""

from __future__ import annotations

import numpy as np

from proppant_wf.mechanisms import Mechanism, Parameter
from proppant_wf.mechanisms.crushing import characteristic_stress

STRESS_REF = 100e6


class Fines(Mechanism):
    name = "fines"
    parameters = (
        Parameter("fines_yield", "", (1e-5, 0.3), 0.01, "log-uniform", None,
                  doc="solid volume fraction turned to fines per 100 MPa of grain characteristic stress"),
        Parameter("size_ratio", "", (0.005, 0.5), 0.05, "log-uniform", None, fit=False,
                  doc="fines diameter over grain diameter"),
    )
    doc = "Fines block flow channels (permeability only)."

    def fast_pore(self, state, params):
        sigma = characteristic_stress(state.force, state.radius)
        x = np.clip(params["fines_yield"] * sigma / STRESS_REF + 0.1 * state.crushed, 0.0, 0.5)
        state.fines = x
        state.sauter = 1.0 / ((1.0 - x) / state.sauter + x / (params["size_ratio"] * state.sauter))

    def blocked_permeability(self, k, params, state):
        """k with fines in the channels (not yet a chain hook: gray-LB fines in the chain are issue 11)."""
        sigma = state.get("grain_stress", 0.0)
        x = min(0.5, params["fines_yield"] * sigma / STRESS_REF)
        return k * ((1.0 - x) + x / params["size_ratio"]) ** -2


MECHANISM = Fines
