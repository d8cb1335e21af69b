"""``embedment`` (always on): elastic indentation of the rock faces under the grains.

Solver chain: the rock stage's elastic plates under the DEM contact forces. Fast model: Hertz contact of
a sphere on a half-space (done in :mod:`proppant_wf.fast`); this module has no parameters.
"""

from __future__ import annotations

from . import Mechanism


class Embedment(Mechanism):
    name = "embedment"
    always_on = True
    parameters = ()
    doc = "Elastic (Hertz) indentation of the rock under each grain; always on."


MECHANISM = Embedment
