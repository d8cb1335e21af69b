"""``roughness``: rough fracture faces (asperity amplitude, paper Figs. 9–10).

Grains on a rough face do not line up: the mismatch of the faces leaves an extra mean aperture of
``amplitude`` (more void in the middle of the fracture, higher permeability), while only a fraction
1/(1 + 2 amplitude/d) of the grains carries the load on asperity tops (more embedment per contact).
"""

from __future__ import annotations

import numpy as np

from proppant_wf.mechanisms import Mechanism, Parameter


class Roughness(Mechanism):
    name = "roughness"
    parameters = (
        Parameter("amplitude", "um", (1e-6, 500e-6), 50e-6, "log-uniform", "length",
                  doc="mean asperity amplitude of the fracture faces"),
    )
    doc = "Rough faces: extra aperture from face mismatch, fewer load-bearing contacts."

    def fast_material(self, state, params):
        a = params["amplitude"]
        state.extra_aperture = state.extra_aperture + a
        state.n_wall = state.n_wall / (1.0 + 2.0 * a / (2.0 * state.radius))

    def rough_heights(self, heights, params, rng=None):
        """Heights with random asperities (not yet a chain hook: rough faces in the chain are issue 12)."""
        rng = rng or np.random.default_rng(0)
        h = np.asarray(heights, dtype=float)
        return h + params["amplitude"] * rng.standard_normal(h.shape)


MECHANISM = Roughness
