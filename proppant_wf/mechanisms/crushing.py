"""``crushing``: grains break when their characteristic stress exceeds the crushing strength (paper Eqs. 3–5).

Characteristic stress: the octahedral shear stress (Eq. 4) of the grain stress tensor (Eq. 3); for a grain
loaded by two opposing contact forces F along z, sigma_zz = 3F/(2 pi R^2) and sigma_s = sqrt(2)/3 sigma_zz.
A crushed grain is replaced by four fragments, two of R/2 and two of R/3, scaled to keep the volume
(physics/fragments.py; Zheng and Tannant 2019).

The strength is size dependent (Weibull): sigma_c(R) = strength (R / R_ref)^(-3/m), R_ref = 0.3 mm, and spread
over the grains with Weibull modulus m, so the crushed fraction is 1 - exp(-(sigma_s/sigma_c)^m). ``strength`` is
that of frac sand (paper Table 3: 50 MPa); ceramic proppant is ``CERAMIC_RATIO`` times stronger (API RP 19C
crush classes of ISP/LWC ceramics against Northern White sand are 3–5x; Table 1 gives none), so a ceramic series
is the crush-resistant reference that makes crushing identifiable. 5, the top of that range, is the paper's
observation that no ceramic grain broke up to 41.4 MPa held against the chain: the most loaded grain of a 20/40
ceramic monolayer between rigid 20 GPa plates (Hertz) reaches sigma_s = 213 MPa there, 4.3x the sand strength.

``weibull_modulus`` 3 is a natural sand's spread (single-grain crushing tests of silica sands give 2-4); the
paper's own criterion (Eq. 5: one strength for every grain) is the limit of a large modulus (1000: sizes and
grains within 0.3 % of ``strength``). Ceramic grains, sintered, round and uniform, get their own,
``ceramic_weibull_modulus`` 10 (engineered ceramics 5-20): with the sand's 3 the weakest of the most loaded
ceramic grains broke at 41.4 MPa in the chain (1 of 14) and the fast model broke 28 % of a 10 mm monolayer,
against the paper's observation that none did.

Solver chain (``between_increments``): after each hold every grain's sigma_s from all its contacts is held
against its own strength sigma_c(R) w_i, w_i = (-ln u_i)^(1/m) with u_i uniform, seeded by the grain's id (so a
rerun crushes the same grains and P(crush) = 1 - exp(-(sigma_s/sigma_c)^m), as in the fast model). Crushed
grains become their fragments; the chain holds again at the same closure pressure until none crushes. Grains
whose R/3 fragment would be smaller than ``min_fragment_radius`` do not crush (the comminution limit that ends
a cascade).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from proppant_wf.mechanisms import Mechanism, Parameter, hooks
from proppant_wf.physics.fragments import FRAGMENT_RADII, FRAGMENT_SCALE, SAUTER_RATIO, fragments

R_REF = 0.3e-3
CERAMIC_RATIO = 5.0
SAUTER_FRAGMENTS = SAUTER_RATIO
MAX_CRUSHED = 0.9
__all__ = ["Crushing", "characteristic_stress", "FRAGMENT_RADII", "FRAGMENT_SCALE"]


def characteristic_stress(force, radius):
    """Octahedral shear stress (Pa) of a grain between two opposing contacts of force ``force``."""
    return math.sqrt(2.0) / 3.0 * 3.0 * force / (2.0 * math.pi * radius**2)


def weibull_factors(grain_id: np.ndarray, modulus: float, seed: int) -> np.ndarray:
    """Each grain's strength factor, Weibull distributed with scale 1: (-ln(1 - u))^(1/m), u seeded by (seed, id)."""
    u = np.array([np.random.default_rng([seed, int(g)]).random() for g in grain_id])
    return (-np.log1p(-u)) ** (1.0 / modulus)


class Crushing(Mechanism):
    name = "crushing"
    parameters = (
        Parameter("strength", "MPa", (5e6, 1e9), 50e6, "log-uniform", "pressure",
                  doc="crushing strength of sand grains of radius R_ref (paper Eq. 5)",
                  plausible=(10e6, 1e9),  # stronger grains just do not crush at a laboratory's stresses
                  plausible_reason="frac sands have characteristic strengths of tens to a few hundred MPa (API RP "
                                   "19C sand crush classes 4K-6K psi, paper Table 3 50 MPa, a ceramic 5 times "
                                   "the sand's), a weaker sand would fail every crush class"),
        Parameter("weibull_modulus", "", (1.0, 1000.0), 3.0, "uniform", None, fit=False,
                  doc="spread of strength over the sand grains and its size dependence"),
        Parameter("ceramic_weibull_modulus", "", (1.0, 1000.0), 10.0, "uniform", None, fit=False,
                  doc="the same for ceramic grains: sintered, round and uniform, a narrower spread than sand's"),
        Parameter("min_fragment_radius", "mm", (1e-6, 1e-3), 0.05e-3, "log-uniform", "length", fit=False,
                  doc="comminution limit: no fragment smaller than this (the chain's cascade ends there)"),
        Parameter("seed", "", (0.0, 1e9), 0.0, fit=False, doc="seed of the grains' strengths"),
    )
    doc = "Grain crushing by the octahedral-shear criterion; fragments R/2, R/3 scaled to keep the volume."
    chain_hooks = (hooks.BETWEEN_INCREMENTS,)

    @staticmethod
    def modulus_of(proppant_name: str, params) -> float:
        """The Weibull modulus of the proppant's grains."""
        return params["ceramic_weibull_modulus" if proppant_name == "ceramic" else "weibull_modulus"]

    def strength_of(self, proppant_name: str, params, radius):
        ratio = CERAMIC_RATIO if proppant_name == "ceramic" else 1.0
        m = self.modulus_of(proppant_name, params)
        return params["strength"] * ratio * (np.asarray(radius) / R_REF) ** (-3.0 / m)

    # fast model: self-consistent crushed fraction (the fast model iterates load <-> crushing)
    def fast_load(self, state, params):
        """P(crush) = 1 - exp(-(sigma_s / sigma_c(R))^m) on the mean grain load; on a polydisperse monolayer grain
        by grain (``grain_force``): its tallest grains carry the load and break first, as in the chain."""
        if state.grain_force is not None:
            state.grain_crushed = self._probability(state, params, state.grain_force, state.grain_radius[None, :])
            state.crushed = state.grain_crushed.mean(axis=1)
        else:
            state.crushed = self._probability(state, params, state.force, state.radius)

    def _probability(self, state, params, force, radius):
        sigma = characteristic_stress(force, radius)
        sc = self.strength_of(state.proppant, params, radius)
        with np.errstate(over="ignore"):  # a large modulus (a sharp strength, Eq. 5 itself) overflows to P = 1
            return np.minimum(MAX_CRUSHED, 1.0 - np.exp(-(sigma / sc) ** self.modulus_of(state.proppant, params)))

    def fast_pore(self, state, params):
        # fragments lower the Sauter diameter of the pack (more specific surface)
        c = state.crushed
        state.sauter = 1.0 / ((1.0 - c) / state.sauter + c / (SAUTER_FRAGMENTS * state.sauter))

    # solver chain
    def crushed(self, grains: hooks.GrainSet, params) -> np.ndarray:
        """Which grains of the set break (Eq. 5 with each grain's own Weibull strength)."""
        strength = self.strength_of(grains.proppant, params, grains.radius)
        modulus = self.modulus_of(grains.proppant, params)
        strength = strength * weibull_factors(grains.grain_id, modulus, int(params["seed"]))
        breakable = grains.radius * FRAGMENT_SCALE * min(FRAGMENT_RADII) >= params["min_fragment_radius"]
        return (grains.octahedral_shear_stress > strength) & breakable & (grains.grain_id >= 0)

    def between_increments(self, grains: hooks.GrainSet, params) -> hooks.GrainSet:
        broken = self.crushed(grains, params)
        if not broken.any():
            return grains
        parts = [fragments(grains.position[i], grains.radius[i], grains.stress[i]) for i in np.flatnonzero(broken)]
        keep = ~broken
        n_new = 4 * len(parts)
        return dataclasses.replace(
            grains,
            grain_id=np.concatenate([grains.grain_id[keep], np.full(n_new, hooks.GrainSet.NEW_GRAIN)]),
            position=np.vstack([grains.position[keep], *[p for p, _ in parts]]),
            radius=np.concatenate([grains.radius[keep], *[r for _, r in parts]]),
            stress=np.concatenate([grains.stress[keep], np.zeros((n_new, 3, 3))]),
            octahedral_shear_stress=np.concatenate([grains.octahedral_shear_stress[keep], np.zeros(n_new)]),
        )


MECHANISM = Crushing
