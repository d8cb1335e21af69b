"""``softening``: rock/fluid interaction lowers the rock's Young's modulus with soak time.

E(t) = E0 [r + (1 - r) exp(-t / tau)], E0 the rock's modulus as given in the case, r = ``modulus_ratio`` the
long-soak limit, tau = ``time_constant``. ``soak_time`` is a condition of the experiment (a study series
gives it); the paper's Berea sandstone goes from 20 GPa (2 h) to 1 GPa (21 d), r ~ 0.05.

Solver chain: the ``material`` hook - the chain runs with the softened rock modulus E(t), which
its Hertz contacts and FE plates already use.
"""

from __future__ import annotations

import math

import numpy as np

from proppant_wf.mechanisms import Mechanism, Parameter, hooks


class Softening(Mechanism):
    name = "softening"
    parameters = (
        Parameter("modulus_ratio", "", (0.005, 1.0), 0.3, "log-uniform", None,
                  doc="long-soak rock modulus over the unsoaked one",
                  plausible=(0.02, 1.0),
                  plausible_reason="a soaked sandstone or shale keeps a few per cent of its modulus or more, the "
                                   "paper's Berea 0.05 (20 GPa to 1 GPa in 21 d), below 2 % it would be a mud"),
        Parameter("time_constant", "d", (3600.0, 1e7), 3 * 86400.0, "log-uniform", "time", fit=False,
                  doc="e-folding time of the softening"),
        Parameter("soak_time", "d", (0.0, 1e8), 0.0, "uniform", "time", condition=True,
                  doc="time the plates soaked in the fluid before the test"),
    )
    doc = "Rock modulus falls with soak time (rock/fluid interaction)."
    chain_hooks = (hooks.MATERIAL,)

    def factor(self, params) -> float:
        r, tau, t = params["modulus_ratio"], params["time_constant"], params["soak_time"]
        return r + (1.0 - r) * math.exp(-t / tau)

    def material(self, props, params):
        out = dict(props)
        out["rock_youngs_modulus"] = props["rock_youngs_modulus"] * self.factor(params)
        return out

    def fast_material(self, state, params):
        state.rock_E = state.rock_E * self.factor(params)
        state.rock_E = np.asarray(state.rock_E)


MECHANISM = Softening
