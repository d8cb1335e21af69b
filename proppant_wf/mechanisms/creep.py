"""``creep``: time-dependent embedment under constant closure pressure, the rock as a standard linear solid.

The rock's creep compliance (``physics/viscoelastic.py``, the one place of the formulas):
J(t) = 1/E_inf - (1/E_inf - 1/E0) exp(-t/tau), E0 the rock's modulus of the case (instantaneous), r = E_inf/E0 =
``modulus_ratio``, tau = ``retardation_time``; embedment grows from the elastic one at t = 0+ toward that of the
relaxed modulus r E0. Without time at pressure it does nothing.

Solver chain (correspondence principle, ``hold_material`` hook): every DEM step of a case with ``hold:`` runs with
the rock modulus that carries the closure pressure after its load history, p / sum_j dp_j J(t - t_j) - the Hertz
wall contacts' modulus between rigid plates, the FE plates' and the contacts' in a coupled run. Exact at fixed
contact loads; ``chain/rock_creep.py`` (a time-stepped SLS plate in dolfinx) verifies it.

Fast model (``fast_material``): each point's rock modulus is 1/J(t), t its time at pressure (``time_h``), so the
Hertz approach of a rigid grain grows as (J(t)/J(0))^(2/3) (Lee–Radok) and an elastic grain's as Hertz with
E -> 1/J(t); the earlier pressures' holds are not part of a point (the chain's history is).
"""

from __future__ import annotations

import numpy as np

from proppant_wf.mechanisms import Mechanism, Parameter, hooks
from proppant_wf.physics import viscoelastic


class Creep(Mechanism):
    name = "creep"
    parameters = (
        Parameter("modulus_ratio", "", (0.05, 1.0), 0.5, "log-uniform", None,
                  doc="relaxed (long-time) over instantaneous rock modulus, E_inf/E0 of the standard linear solid",
                  plausible=(0.2, 1.0),
                  plausible_reason="standard-linear-solid fits of creep tests on shales and sandstones give relaxed "
                                   "over instantaneous moduli of about 0.3-0.9"),
        Parameter("retardation_time", "h", (60.0, 1e7), 20 * 3600.0, "log-uniform", "time", fit=False,
                  doc="retardation time tau of the creep compliance J(t) at constant stress"),
    )
    doc = "The rock creeps as a standard linear solid at constant closure pressure (time at pressure: hold)."
    chain_hooks = (hooks.HOLD,)

    def hold_material(self, props, params, history: hooks.LoadHistory):
        out = dict(props)
        out["rock_youngs_modulus"] = viscoelastic.hereditary_modulus(
            history.pressures, history.starts, history.time, props["rock_youngs_modulus"], params["modulus_ratio"],
            params["retardation_time"])
        return out

    def fast_material(self, state, params):
        phi = viscoelastic.creep_function(state.time, params["modulus_ratio"], params["retardation_time"])
        state.rock_E = np.asarray(state.rock_E / phi)


MECHANISM = Creep
