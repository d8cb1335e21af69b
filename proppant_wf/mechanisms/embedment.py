"""``embedment`` (always on): elastic indentation of the rock faces under the grains.

Solver chain: intrinsic - the DEM's Hertz contacts with the rock's modulus and, with ``coupling.enabled``,
the rock stage's elastic FE plates under the DEM contact forces (``chain_hooks = (INTRINSIC,)``: nothing to
call). Fast model: Hertz contact of a sphere on a half-space (done in :mod:`proppant_wf.models.fast`); this
module has no parameters.
"""

from __future__ import annotations

from proppant_wf.mechanisms import Mechanism, hooks


class Embedment(Mechanism):
    name = "embedment"
    always_on = True
    parameters = ()
    doc = "Elastic (Hertz) indentation of the rock under each grain; always on."
    chain_hooks = (hooks.INTRINSIC,)  # the chain's Hertz wall contacts and FE rock plates are this effect


MECHANISM = Embedment
