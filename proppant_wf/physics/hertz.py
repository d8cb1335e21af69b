"""Hertz contact of elastic spheres (pure numpy): the one place of these formulas for the chain and the fast model.

Notation (Johnson, *Contact Mechanics*, ch. 4): a sphere of radius ``R`` pressed with force ``F`` on a
half-space (or on another sphere, ``R`` the effective radius ``R1 R2 / (R1 + R2)``); ``E*`` the contact modulus
of the two materials, ``1/E* = (1 - nu1^2)/E1 + (1 - nu2^2)/E2``;

* approach (the centres' mutual approach measured from far away) ``delta = (9 F^2 / (16 R E*^2))^(1/3)``,
  equivalently ``delta = c(R) E*^(-2/3) F^(2/3)`` with ``c(R) = (9 / (16 R))^(1/3)``;
* force at a given approach ``F = 4/3 E* sqrt(R) delta^(3/2)``;
* contact radius ``a = (3 F R / (4 E*))^(1/3)``;
* each body takes the share ``(1 - nu_i^2)/E_i * E*`` of the approach (its own compliance over the sum).

Callers: ``chain/coupling.py`` (the plate's share of each grain's Hertz approach), ``chain/pore_space/faces.py``
(the crater radius), ``models/fast.py`` (every contact of the fast model).
"""

from __future__ import annotations

import numpy as np


def compliance(youngs_modulus, poisson_ratio):
    """One body's contact compliance ``(1 - nu^2) / E`` (1/Pa); floats or arrays."""
    return (1.0 - poisson_ratio**2) / youngs_modulus


def effective_modulus(e1: float, nu1: float, e2: float, nu2: float) -> float:
    """Hertz contact modulus ``E* = 1 / ((1 - nu1^2)/E1 + (1 - nu2^2)/E2)``."""
    return 1.0 / (compliance(e1, nu1) + compliance(e2, nu2))


def pair_modulus(youngs_modulus, poisson_ratio):
    """Contact modulus ``E / (2 (1 - nu^2))`` of two bodies of the same material (grain on grain)."""
    return youngs_modulus / (2.0 * (1.0 - poisson_ratio**2))


def plate_share(e_grain: float, nu_grain: float, e_plate: float, nu_plate: float) -> float:
    """Fraction of the Hertz approach that is indentation of the plate (the rest deforms the grain)."""
    plate = compliance(e_plate, nu_plate)
    return plate / (plate + compliance(e_grain, nu_grain))


def hertz_approach(force: np.ndarray, radius: np.ndarray, e_star: float) -> np.ndarray:
    """Approach of a sphere pressed on a half-space, ``(9 F^2 / (16 R E*^2))^(1/3)`` (m); no tension (F < 0: 0)."""
    force = np.maximum(np.asarray(force, float), 0.0)
    return (9.0 * force**2 / (16.0 * np.asarray(radius, float) * e_star**2)) ** (1.0 / 3.0)


def approach_coefficient(radius):
    """``c(R) = (9 / (16 R))^(1/3)``: the Hertz approach is ``c(R) E*^(-2/3) F^(2/3)`` (m^(1/3))."""
    return (9.0 / (16.0 * radius)) ** (1.0 / 3.0)


def hertz_force(approach, radius, e_star):
    """Force ``4/3 E* sqrt(R) delta^(3/2)`` (N) of a Hertz contact compressed by ``approach`` (>= 0)."""
    return 4.0 / 3.0 * e_star * np.sqrt(radius) * approach**1.5


def hertz_radius(force: np.ndarray, radius: np.ndarray, e_star: float) -> np.ndarray:
    """Hertz contact radius ``(3 F R / (4 E*))^(1/3)`` (m); no tension (F < 0: 0)."""
    force = np.maximum(np.asarray(force, float), 0.0)
    return (3.0 * force * np.asarray(radius, float) / (4.0 * e_star)) ** (1.0 / 3.0)
