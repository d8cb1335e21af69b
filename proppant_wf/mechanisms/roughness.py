"""``roughness``: rough fracture faces (asperity amplitude, paper Figs. 9–10).

Fast model: grains on a rough face do not line up: the mismatch of the faces leaves an extra mean aperture of
``amplitude`` (more void in the middle of the fracture, higher permeability), while only a fraction
1/(1 + 2 amplitude/d) of the grains carries the load on asperity tops (more embedment per contact).

Solver chain (hook ``plate_faces``): both faces get an independent seeded self-affine height field of RMS
``amplitude`` (``physics/surfaces.py``, the generator of the case's ``surface: {type: self_affine}``) with the
fixed spectrum below; the DEM's STL plates, the coupled FE plates' contact faces (chain/coupling.py: the FE face
cells are then the plate grid's) and the pore space take them. The plate grid must resolve the short
cutoff: :meth:`Roughness.apply_to_case` raises ``dem.plate_cells`` to what it needs, and refuses a case that
set a coarser grid itself (docs/mechanisms.md, "Rough faces").
"""

from __future__ import annotations

import dataclasses

import numpy as np

from proppant_wf.errors import CaseError
from proppant_wf.mechanisms import Mechanism, Parameter, hooks
from proppant_wf.physics import surfaces

#: The fixed spectrum of the mechanism's faces: a Hurst exponent typical of rock fractures, the short cutoff
#: above a 20/40 grain (shorter waves act inside one contact, which the Hertz contact already carries), the
#: roll-off at half the paper's 10 mm plate.
HURST = 0.8
SHORT_CUTOFF = 1.0e-3  # m
LONG_CUTOFF = 5.0e-3  # m
SEED_BOTTOM, SEED_TOP = 12, 13
#: Plausible face amplitudes: sawn or polished laboratory plates have an RMS of a few to tens of µm; and a face
#: whose RMS exceeds half the grain radius no longer holds a monolayer between flat-lying faces (grains drop
#: into its valleys), so the smallest grain of the study bounds it too (:meth:`Roughness.plausible_range`).
PREPARED_FACE_RMS = 100e-6  # m
PREPARED_FACE_REASON = "sawn or polished laboratory plates have an RMS of a few to tens of um"
GRAIN_RADIUS_SHARE = 0.5  # independent faces (mismatched, as the fast model's extra aperture assumes)


def spectrum(amplitude: float) -> surfaces.SelfAffine:
    """The mechanism's face spectrum at RMS height ``amplitude`` (m)."""
    return surfaces.SelfAffine(amplitude, HURST, SHORT_CUTOFF, LONG_CUTOFF)


class Roughness(Mechanism):
    name = "roughness"
    parameters = (
        Parameter("amplitude", "um", (1e-6, 500e-6), 50e-6, "log-uniform", "length",
                  doc="RMS asperity height of each fracture face",
                  plausible=(1e-6, PREPARED_FACE_RMS), plausible_reason=PREPARED_FACE_REASON),
    )
    doc = "Rough faces: extra aperture from face mismatch, fewer load-bearing contacts."
    chain_hooks = (hooks.PLATE_FACES, hooks.CASE)

    def plausible_range(self, name, cases=()):
        """The amplitude's plausible range: up to the prepared plates' RMS, or the RMS of rough faces that a
        case of the study names (its ``surface:``) where that is larger, and up to half the Sauter radius of
        the study's finest proppant (beyond it the faces would not hold a monolayer between them)."""
        found = super().plausible_range(name, cases)
        radii = [_sauter_radius(c) for c in cases]
        if name != "amplitude" or found is None or not radii:
            return found
        lo, hi, reason = found
        named = [c.surface.rms for c in cases if c.surface.type == "self_affine" and c.surface.rms]
        if named and max(named) > hi:
            hi, reason = max(named), f"the study's own faces (surface:) have an RMS of {max(named) * 1e6:.0f} um"
        grain_limit = GRAIN_RADIUS_SHARE * min(radii)
        if grain_limit >= hi:
            return lo, hi, reason
        return lo, grain_limit, (f"above half the Sauter radius of the study's finest proppant "
                                 f"({min(radii) * 1e6:.0f} um) the faces would not hold a monolayer between them")

    def fast_material(self, state, params):
        a = params["amplitude"]
        state.extra_aperture = state.extra_aperture + a
        state.n_wall = state.n_wall / (1.0 + 2.0 * a / (2.0 * state.radius))

    def apply_to_case(self, case, params):
        """The case on a plate grid that resolves the short cutoff (``dem.plate_cells`` raised if the case left
        it at its default; refused if the case set it coarser)."""
        need = max(surfaces.required_cells(case.plates.length_x, SHORT_CUTOFF),
                   surfaces.required_cells(case.plates.length_y, SHORT_CUTOFF))
        if case.dem.plate_cells >= need:
            return case
        if "plate_cells" in (case.source.get("dem") or {}):
            raise CaseError(f"dem.plate_cells: {case.dem.plate_cells} cannot resolve the roughness mechanism's "
                            f"short cutoff ({SHORT_CUTOFF * 1e3:g} mm); allowed {need} to 200")
        return dataclasses.replace(case, dem=dataclasses.replace(case.dem, plate_cells=need))

    def plate_faces(self, faces, params):
        lx, ly = float(faces.x[-1] - faces.x[0]), float(faces.y[-1] - faces.y[0])
        cells = faces.x.size - 1
        spec = spectrum(params["amplitude"])
        bottom = surfaces.self_affine_face(spec, lx, ly, cells, SEED_BOTTOM)
        top = surfaces.self_affine_face(spec, lx, ly, cells, SEED_TOP)
        return dataclasses.replace(faces, bottom=np.asarray(faces.bottom) + bottom,
                                   top=np.asarray(faces.top) + top)


def _sauter_radius(case) -> float:
    """Half the Sauter diameter (m) of a case's proppant (the fast model's grain size)."""
    from proppant_wf.models.fast import grain_stats  # the fast model imports the mechanisms

    return 0.5 * grain_stats(case.size_distribution)[2]


MECHANISM = Roughness
