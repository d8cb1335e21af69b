"""The paper's linear contact springs (PFC3D, paper Eq. 2): the one place of these formulas for the DEM stage's
``paper_linear`` contact law (chain/dem.py) and the fast model (models/fast.py).

``k_n = A E_a / D`` with the apparent modulus ``E_a`` of paper Tables 1 and 3 (not a Young's modulus):

* grain on grain: ``A = pi min(R1, R2)^2``, ``D = R1 + R2``, so ``k_n = pi min(R1, R2)^2 E_a / (R1 + R2)``
  (``pi R E_a / 2`` for equal grains: two grain halves of ``pi R E_a`` in series);
* grain on a wall: ``A = pi R^2``, ``D = R``, so ``k_n = pi R E_a`` (about 3.3e5 N/m for a 0.3 mm ceramic
  grain, E_a = 0.35 GPa);
* tangential ``k_s = k_n / (k_n/k_s)`` with the tables' stiffness ratio;
* the approach (overlap) of a contact under the normal force ``F`` is ``delta = F / k_n``.

A PFC3D wall is rigid: the whole spring is the grain's own deformation; the rock's is the continuum model's
(docs/dem.md, "Contact laws").
"""

from __future__ import annotations

import math

import numpy as np

HERTZ, PAPER_LINEAR = "hertz", "paper_linear"
CONTACT_MODELS = (HERTZ, PAPER_LINEAR)  # dem.contact_model: the case's choice of contact law


def wall_stiffness(radius, apparent_modulus: float):
    """Normal stiffness ``pi R E_a`` (N/m) of a grain of radius ``R`` on a wall (Eq. 2: A = pi R^2, D = R)."""
    return math.pi * np.asarray(radius, float) * apparent_modulus


def pair_stiffness(radius_1, radius_2, apparent_modulus: float):
    """Normal stiffness ``pi min(R1, R2)^2 E_a / (R1 + R2)`` (N/m) of two grains in contact (Eq. 2)."""
    r1, r2 = np.asarray(radius_1, float), np.asarray(radius_2, float)
    return math.pi * np.minimum(r1, r2) ** 2 * apparent_modulus / (r1 + r2)


def linear_approach(force, stiffness):
    """Approach ``F / k_n`` (m) of a linear contact under the normal force ``F``; no tension (F < 0: 0)."""
    return np.maximum(np.asarray(force, float), 0.0) / np.asarray(stiffness, float)


def series_force(gap, hertz_part, stiffness, iterations: int = 60):
    """Force ``F`` (N) at which a Hertz indentation in series with a linear spring closes by ``gap`` (m):
    ``hertz_part F^(2/3) + F / k = gap`` (``hertz_part``: the Hertz approach coefficient ``c(R) E*^(-2/3)``; the
    fast model's rock under a paper_linear grain). Bisection on arrays (broadcast); ``gap <= 0``: 0."""
    gap = np.maximum(np.asarray(gap, float), 0.0)
    hertz_part, stiffness = np.asarray(hertz_part, float), np.asarray(stiffness, float)
    lo = np.zeros(np.broadcast(gap, hertz_part, stiffness).shape)
    hi = lo + gap * stiffness  # the spring alone: never less compliant than the series
    for _ in range(iterations):  # 2^-60 of the bracket
        mid = 0.5 * (lo + hi)
        short = hertz_part * mid ** (2.0 / 3.0) + mid / stiffness < gap
        lo, hi = np.where(short, mid, lo), np.where(short, hi, mid)
    return 0.5 * (lo + hi)


def wall_contact_indents_plate(contact_model: str) -> bool:
    """Whether the DEM's grain-plate overlap holds the plate's local indentation under the grain: Hertz's does (the
    plate's E and nu are in it, the FE coupling then takes each contact's own FE field off the plate surface and
    draws a Hertz crater); the paper's spring does not (a rigid wall: the FE plate's own field under the contact
    is the face, as the paper's FLAC3D zones under its PFC3D walls)."""
    return contact_model == HERTZ
