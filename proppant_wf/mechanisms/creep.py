"""``creep``: time-dependent embedment under constant closure pressure.

delta(t) = delta_0 [1 + ``rate`` ln(1 + t / t0)], t the time at the current closure pressure (a
measurement's ``time_h``, as in API RP 19D's 50-hour steps), t0 = ``reference_time``. Logarithmic creep
of rock under an indenter; without time at pressure it does nothing.
"""

from __future__ import annotations

import numpy as np

from proppant_wf.mechanisms import Mechanism, Parameter


class Creep(Mechanism):
    name = "creep"
    parameters = (
        Parameter("rate", "", (1e-4, 2.0), 0.1, "log-uniform", None,
                  doc="embedment growth per e-fold of time at pressure"),
        Parameter("reference_time", "h", (60.0, 86400.0), 3600.0, "log-uniform", "time", fit=False,
                  doc="onset time of the logarithmic creep"),
    )
    doc = "Logarithmic creep of the embedment at constant closure pressure."

    def fast_embedment(self, state, params):
        t = np.asarray(state.time, dtype=float)
        state.embedment = state.embedment * (1.0 + params["rate"] * np.log1p(t / params["reference_time"]))


MECHANISM = Creep
