"""``crushing``: grains break when their characteristic stress exceeds the crushing strength (paper Eqs. 3–5).

Characteristic stress: the octahedral shear stress (Eq. 4) of the grain stress tensor (Eq. 3); for a grain
loaded by two opposing contact forces F along z, sigma_zz = 3F/(2 pi R^2) and sigma_s = sqrt(2)/3 sigma_zz.
A crushed grain is replaced by four fragments, two of 0.5 R and two of 0.33 R, scaled by 1.4559 to keep the
volume (Zheng and Tannant 2019).

The strength is size dependent (Weibull): sigma_c(R) = strength (R / R_ref)^(-3/m), R_ref = 0.3 mm, and spread
over the grains with Weibull modulus m, so the crushed fraction is 1 - exp(-(sigma_s/sigma_c)^m). ``strength`` is
that of frac sand; ceramic proppant is ``CERAMIC_RATIO`` times stronger (API RP 19C crush classes of ISP/LWC
ceramics against Northern White sand are 3–5x; not in the paper), so a ceramic series is the crush-resistant
reference that makes crushing identifiable.
"""

from __future__ import annotations

import math

import numpy as np

from proppant_wf.mechanisms import Mechanism, Parameter

FRAGMENT_RADII = (0.5, 0.5, 0.33, 0.33)
FRAGMENT_SCALE = 1.4559
R_REF = 0.3e-3
CERAMIC_RATIO = 4.0
SAUTER_FRAGMENTS = sum((FRAGMENT_SCALE * f) ** 3 for f in FRAGMENT_RADII) / sum((FRAGMENT_SCALE * f) ** 2
                                                                                 for f in FRAGMENT_RADII)
MAX_CRUSHED = 0.9


def characteristic_stress(force, radius):
    """Octahedral shear stress (Pa) of a grain between two opposing contacts of force ``force``."""
    return math.sqrt(2.0) / 3.0 * 3.0 * force / (2.0 * math.pi * radius**2)


class Crushing(Mechanism):
    name = "crushing"
    parameters = (
        Parameter("strength", "MPa", (5e6, 1e9), 50e6, "log-uniform", "pressure",
                  doc="crushing strength of sand grains of radius R_ref (paper Eq. 5)"),
        Parameter("weibull_modulus", "", (1.0, 30.0), 3.0, "uniform", None, fit=False,
                  doc="spread of strength over the grains and its size dependence"),
    )
    doc = "Grain crushing by the octahedral-shear criterion; fragments 0.5R/0.33R x1.4559."

    def strength_of(self, proppant_name: str, params, radius):
        ratio = CERAMIC_RATIO if proppant_name == "ceramic" else 1.0
        m = params["weibull_modulus"]
        return params["strength"] * ratio * (np.asarray(radius) / R_REF) ** (-3.0 / m)

    # fast model: self-consistent crushed fraction (the fast model iterates load <-> crushing)
    def fast_load(self, state, params):
        sigma = characteristic_stress(state.force, state.radius)
        sc = self.strength_of(state.proppant, params, state.radius)
        state.crushed = np.minimum(MAX_CRUSHED, 1.0 - np.exp(-(sigma / sc) ** params["weibull_modulus"]))

    def fast_pore(self, state, params):
        # fragments lower the Sauter diameter of the pack (more specific surface)
        c = state.crushed
        state.sauter = 1.0 / ((1.0 - c) / state.sauter + c / (SAUTER_FRAGMENTS * state.sauter))

    # the fragment rule, not yet a chain hook (the chain's crushing: issue 11)
    def replace_crushed(self, particles, params):
        centers = np.asarray(particles["centers"], dtype=float)
        radii = np.asarray(particles["radii"], dtype=float)
        stress = np.asarray(particles["stress"], dtype=float)
        proppant = particles.get("proppant", "sand")
        broken = stress > self.strength_of(proppant, params, radii)
        if not broken.any():
            return particles
        keep_c, keep_r = centers[~broken], radii[~broken]
        new_c, new_r = [keep_c], [keep_r]
        # tetrahedral offsets so the fragments sit inside the parent's volume
        offsets = np.array([[1, 1, 1], [-1, -1, 1], [-1, 1, -1], [1, -1, -1]], dtype=float) / math.sqrt(3.0)
        for c, r in zip(centers[broken], radii[broken], strict=True):
            fr = FRAGMENT_SCALE * r * np.array(FRAGMENT_RADII)
            new_c.append(c + offsets * (r - fr)[:, None] * 0.5)
            new_r.append(fr)
        out = dict(particles)
        out["centers"] = np.vstack(new_c)
        out["radii"] = np.concatenate(new_r)
        out["stress"] = np.zeros(out["radii"].size)
        out["crushed"] = int(broken.sum())
        return out


MECHANISM = Crushing
