"""Permeability of a granular porous medium (Carman-Kozeny), shared by the fast model and the fines the chain
deposits in the pore space."""

from __future__ import annotations

import numpy as np

KOZENY_CARMAN = 180.0  # Carman's constant: Kozeny constant 5 x 36 for spheres (Carman 1937)


def carman_permeability(diameter: np.ndarray | float, solid_fraction: np.ndarray | float) -> np.ndarray | float:
    """k = d^2 phi^3 / (180 (1 - phi)^2) (m^2) of a pack of spheres of ``diameter`` (m), porosity phi = 1 - solid
    fraction; infinite for no solid."""
    solid = np.asarray(solid_fraction, dtype=float)
    phi = 1.0 - solid
    with np.errstate(divide="ignore"):
        return np.asarray(diameter, dtype=float) ** 2 * phi**3 / (KOZENY_CARMAN * solid**2)
