"""Mohr–Coulomb strength of the rock and the Drucker–Prager cone matched to it (pure Python): the one place of these
formulas for the solver chain's plastic plates (``chain/rock_plastic.py``) and the fast model's plastic hardness
(``mechanisms/plasticity.py``).

Mohr–Coulomb with cohesion ``c`` and friction angle ``phi``: ``tau = c + sigma_n tan(phi)``; its unconfined
(uniaxial) compressive strength is ``UCS = 2 c cos(phi) / (1 - sin(phi))``.

The Drucker–Prager cone ``q + alpha sigma_m = k`` (``q = sqrt(3 J2)``, ``sigma_m = tr(sigma)/3``, tension positive)
matched to it on the compression meridian (the circumscribed, "compression cone": it meets the Mohr–Coulomb
pyramid on its triaxial-compression edges, sigma_1 > sigma_2 = sigma_3 in magnitude of compression)::

    alpha = 6 sin(phi) / (3 - sin(phi)),   k = 6 c cos(phi) / (3 - sin(phi)).

It has the Mohr–Coulomb UCS exactly (``k / (1 - alpha/3) = UCS``); for ``phi = 0`` it is von Mises with
``q = 2c`` (Tresca's uniaxial strength).
"""

from __future__ import annotations

import math


def unconfined_strength(cohesion: float, friction_angle_deg: float) -> float:
    """Uniaxial compressive strength (Pa) of the Mohr–Coulomb rock: ``2 c cos(phi) / (1 - sin(phi))``."""
    phi = math.radians(friction_angle_deg)
    return 2.0 * cohesion * math.cos(phi) / (1.0 - math.sin(phi))


def compression_cone(cohesion: float, friction_angle_deg: float) -> tuple[float, float]:
    """``(alpha, k)`` of the Drucker–Prager cone ``q + alpha sigma_m <= k`` through Mohr–Coulomb's compression
    meridian (k in Pa)."""
    phi = math.radians(friction_angle_deg)
    s = math.sin(phi)
    return 6.0 * s / (3.0 - s), 6.0 * cohesion * math.cos(phi) / (3.0 - s)


def indentation_hardness(cohesion: float, friction_angle_deg: float, constraint: float) -> float:
    """Indentation hardness (Pa): the constraint factor (about 3 for a sphere) times the unconfined strength."""
    return constraint * unconfined_strength(cohesion, friction_angle_deg)
