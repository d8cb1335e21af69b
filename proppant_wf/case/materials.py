"""Named proppants and rocks (paper Tables 1–3) and sieve-mesh size distributions (paper Fig. 3).

Where the paper gives a number it is used as given; where a solver needs a number the paper does not
give, the value is marked ``# not in the paper`` with its source, so that nobody mistakes it for a
calibrated one.

Contact stiffness.  The paper's PFC3D contacts are linear springs, k_n = A·E_a/D (Eq. 2), with the
apparent modulus E_a of Tables 1 and 3 (0.35 GPa ceramic, 0.2 GPa sand) — not a Young's modulus; the
DEM uses them (``apparent_modulus``, ``stiffness_ratio``) with ``dem.contact_model: paper_linear``
(physics/contact.py, docs/dem.md). The DEM stage's default Hertz contact needs the grains' real Young's
modulus instead; those moduli are textbook values for sintered ceramic and quartz, not calibrated
against the paper's data.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

GPA = 1e9
MPA = 1e6


@dataclass(frozen=True)
class Proppant:
    """Grain properties of a proppant (SI units)."""

    name: str
    youngs_modulus: float  # Pa, for the Hertz contact
    poisson_ratio: float
    apparent_modulus: float  # Pa, E_a of paper Eq. 2 (the paper_linear contact law)
    stiffness_ratio: float  # k_n/k_s (paper_linear)
    friction: float  # grain-grain and grain-wall Coulomb coefficient
    density: float  # kg/m^3, grain density
    crushing_strength: float | None = None  # Pa, characteristic stress of paper Eq. 5


@dataclass(frozen=True)
class Rock:
    """Mechanical properties of a fracture-face plate (SI units, paper Table 2)."""

    name: str
    youngs_modulus: float
    poisson_ratio: float
    cohesion: float
    friction_angle: float  # degrees
    tensile_strength: float


PROPPANTS: dict[str, Proppant] = {
    # Table 1. The stiffness ratio did not survive in our copy of the table; 1.0 is PFC's usual choice.
    "ceramic": Proppant(
        name="ceramic",
        youngs_modulus=60 * GPA,  # not in the paper: sintered intermediate-density ceramic, ~50-100 GPa
        poisson_ratio=0.25,  # not in the paper
        apparent_modulus=0.35 * GPA,
        stiffness_ratio=1.0,
        friction=0.5,
        density=2650.0,
    ),
    # Table 3.
    "sand": Proppant(
        name="sand",
        youngs_modulus=70 * GPA,  # not in the paper: quartz grains, ~70-95 GPa
        poisson_ratio=0.17,  # not in the paper: quartz
        apparent_modulus=0.2 * GPA,
        stiffness_ratio=1.0,
        friction=0.5,
        density=1540.0,
        crushing_strength=50 * MPA,
    ),
}

ROCKS: dict[str, Rock] = {
    # Table 2: Berea sandstone soaked in DI water 2 h and 21 d, Eagle Ford shale with smooth faces.
    "sandstone_2h": Rock("sandstone_2h", 20 * GPA, 0.25, 30 * MPA, 30.0, 25 * MPA),
    "sandstone_21d": Rock("sandstone_21d", 1 * GPA, 0.25, 30 * MPA, 30.0, 25 * MPA),
    "shale_smooth": Rock("shale_smooth", 2 * GPA, 0.25, 30 * MPA, 30.0, 25 * MPA),
    # The paper's no-embedment reference (calibration of the ceramic on steel plates, Fig. 11).
    "steel": Rock("steel", 200 * GPA, 0.30, 250 * MPA, 0.0, 400 * MPA),  # structural steel, not in the paper
}

# US sieve openings in metres (ASTM E11), the classic values the paper's "0.42 to 0.84 mm" uses.
SIEVE_OPENING: dict[int, float] = {
    12: 1.68e-3, 14: 1.41e-3, 16: 1.19e-3, 18: 1.00e-3, 20: 0.841e-3, 30: 0.595e-3, 40: 0.420e-3,
    50: 0.297e-3, 60: 0.250e-3, 70: 0.210e-3, 80: 0.177e-3, 100: 0.149e-3, 140: 0.105e-3,
}

# Sieve designations a case may name: coarse mesh / fine mesh, and the sieve that splits the range.
# The splitting sieve is the one of SIEVE_OPENING nearest the geometric mean of the range's two openings
# (20/40 -> 30, 30/50 -> 40, 40/70 -> 50 as before; 12/18 -> 14, 16/20 -> 18, 16/30 -> 20, 40/80 -> 50).
SIEVES: dict[str, tuple[int, int, int]] = {
    "12/18": (12, 18, 14),
    "16/20": (16, 20, 18),
    "16/30": (16, 30, 20),
    "20/40": (20, 40, 30),
    "30/50": (30, 50, 40),
    "40/70": (40, 70, 50),
    "40/80": (40, 80, 50),
    "100": (70, 140, 100),  # "100 mesh" sand is sold as 70/140
}


@dataclass(frozen=True)
class SizeBin:
    """Diameters spread with uniform mass density over [d_min, d_max] carrying ``mass_fraction``."""

    d_min: float
    d_max: float
    mass_fraction: float


@dataclass(frozen=True)
class SizeDistribution:
    """A grain-size distribution by mass, as sieve analyses report it."""

    bins: tuple[SizeBin, ...] = field(default_factory=tuple)

    @property
    def d_min(self) -> float:
        return min(b.d_min for b in self.bins)

    @property
    def d_max(self) -> float:
        return max(b.d_max for b in self.bins)

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """Draw ``n`` diameters (number-weighted, so that the mass follows the bins)."""
        fractions = np.array([b.mass_fraction for b in self.bins], dtype=float)
        # number per unit mass in a bin with uniform mass density in d is proportional to <d^-3>
        per_mass = np.array([_mean_inverse_cube(b.d_min, b.d_max) for b in self.bins])
        number = fractions * per_mass
        which = rng.choice(len(self.bins), size=n, p=number / number.sum())
        u = rng.random(n)
        d = np.empty(n)
        for k, b in enumerate(self.bins):
            sel = which == k
            d[sel] = _sample_inverse_cube_mass(b.d_min, b.d_max, u[sel])
        return d

    def mean_grain_volume(self) -> float:
        """Mean volume of one grain (m^3): the mass-weighted mean of d^3 over the number distribution."""
        fractions = np.array([b.mass_fraction for b in self.bins], dtype=float)
        per_mass = np.array([_mean_inverse_cube(b.d_min, b.d_max) for b in self.bins])
        # by mass: volume V_tot splits by fraction; number in bin = f * <d^-3> * V_tot * 6/pi
        return float(fractions.sum() / (fractions * per_mass).sum() * np.pi / 6.0)


def _mean_inverse_cube(a: float, b: float) -> float:
    """<d^-3> weighted by mass uniform in d over [a, b]."""
    if b - a < 1e-15:
        return a**-3
    return (a**-2 - b**-2) / (2.0 * (b - a))


def _sample_inverse_cube_mass(a: float, b: float, u: np.ndarray) -> np.ndarray:
    """Inverse CDF of the number density proportional to d^-3 on [a, b] (mass uniform in d)."""
    if b - a < 1e-15:
        return np.full_like(u, a)
    return (a**-2 - u * (a**-2 - b**-2)) ** -0.5


def sieve_distribution(sieve: str, proppant: str) -> SizeDistribution:
    """The paper's Fig. 3 shapes for a sieve range.

    Ceramic: most of the mass (80 %) between the coarse sieve and the splitting sieve (mesh 20-30
    for 20/40). Sand: mass spread evenly over the whole range.
    """
    coarse, fine, split = SIEVES[sieve]
    d_hi, d_lo, d_mid = SIEVE_OPENING[coarse], SIEVE_OPENING[fine], SIEVE_OPENING[split]
    if proppant == "sand":
        return SizeDistribution((SizeBin(d_lo, d_hi, 1.0),))
    return SizeDistribution((SizeBin(d_mid, d_hi, 0.8), SizeBin(d_lo, d_mid, 0.2)))


def single_size(diameter: float) -> SizeDistribution:
    """All grains of one diameter (the paper's 'homogeneous' 0.63 mm case)."""
    return SizeDistribution((SizeBin(diameter, diameter, 1.0),))
