"""Fracture quantities (pure numpy): aperture, width reduction and embedment as the paper defines them.

Face statistics (mean line, Rp/Rv/Ra) are in :mod:`proppant_wf.physics.surfaces`, the Hertz contact in
:mod:`proppant_wf.physics.hertz`. Widths and embedment (all lengths in m; docs/coupling.md):

* aperture (the fracture width that flow sees) = mean gap between the two deformed contact faces;
* transducer width = change of the distance between the plates' far faces, as a conductivity cell measures;
* width reduction ratio = (initial - width) / initial;
* embedment depth: monolayer, the aperture reduction from the seated pack (paper: "the proppant embedment depth
  is equal to the fracture width reduction"); multilayer, the aperture reduction minus the width reduction of
  the same pack between rigid plates; embedment ratio = embedment depth / initial aperture.
"""

from __future__ import annotations


def aperture(transducer_width: float, top_mean_uz: float, bottom_mean_uz: float) -> float:
    """Mean gap between the deformed contact faces from the far-face distance and the faces' mean ``u_z``.

    ``transducer_width`` is the distance between the far faces minus both plate thicknesses; each plate's
    ``mean_uz`` is in its own local frame (negative: the face moved into the plate, away from the other face).
    """
    return float(transducer_width - top_mean_uz - bottom_mean_uz)


def width_reduction_ratio(initial: float, width: float) -> float:
    """(initial - width) / initial."""
    return float((initial - width) / initial)


def embedment_depth(initial_aperture: float, aperture_now: float, rigid_reduction: float | None = None) -> float:
    """Embedment depth as the paper defines it.

    Monolayer (``rigid_reduction`` None): the fracture width reduction. Multilayer: the width reduction minus
    the reduction of the same pack between rigid plates (compaction and rearrangement without embedment).
    """
    reduction = initial_aperture - aperture_now
    return float(reduction if rigid_reduction is None else reduction - rigid_reduction)


def embedment_ratio(depth: float, initial_aperture: float) -> float:
    """Embedment depth over the original fracture width."""
    return float(depth / initial_aperture)
