"""Units at the edges: quantities in case files and reports carry units, everything inside is SI.

A quantity in a file is a string ``"<number> <unit>"`` (``"41.4 MPa"``, ``"6000 psi"``, ``"2 lb/ft2"``).
:func:`parse` turns it into an SI float for a given dimension and names the field when it cannot;
:func:`convert` turns an SI value back into a display unit.
"""

from __future__ import annotations

import math
import re

from proppant_wf.case.loading import show

PSI = 6894.757293168361  # Pa
LBM = 0.45359237  # kg
FOOT = 0.3048  # m
INCH = 0.0254  # m
DARCY = 9.869233e-13  # m^2

# dimension -> {unit spelling: factor to SI}
UNITS: dict[str, dict[str, float]] = {
    "pressure": {
        "Pa": 1.0, "kPa": 1e3, "MPa": 1e6, "GPa": 1e9, "bar": 1e5,
        "psi": PSI, "ksi": 1e3 * PSI,
    },
    "length": {
        "m": 1.0, "cm": 1e-2, "mm": 1e-3, "um": 1e-6, "µm": 1e-6, "micron": 1e-6,
        "in": INCH, "ft": FOOT,
    },
    "areal_density": {  # proppant concentration: mass per fracture-face area
        "kg/m2": 1.0, "kg/m^2": 1.0, "g/cm2": 10.0,
        "lb/ft2": LBM / FOOT**2, "lb/ft^2": LBM / FOOT**2, "lbm/ft2": LBM / FOOT**2,
    },
    "density": {"kg/m3": 1.0, "kg/m^3": 1.0, "g/cm3": 1e3, "g/cc": 1e3},
    "time": {"s": 1.0, "min": 60.0, "h": 3600.0, "hr": 3600.0, "d": 86400.0, "day": 86400.0, "days": 86400.0},
    "force": {"N": 1.0, "kN": 1e3, "lbf": LBM * 9.80665},
    "velocity": {"m/s": 1.0, "mm/s": 1e-3, "um/s": 1e-6},
    "angle": {"deg": math.pi / 180.0, "rad": 1.0},
    "viscosity": {"Pa.s": 1.0, "Pa*s": 1.0, "mPa.s": 1e-3, "mPa*s": 1e-3, "cP": 1e-3},
    "permeability": {"m2": 1.0, "m^2": 1.0, "um2": 1e-12, "darcy": DARCY, "D": DARCY, "mD": 1e-3 * DARCY},
    # fracture conductivity k*w, SI m^3
    "conductivity": {
        "m3": 1.0, "m^3": 1.0,
        "um2*cm": 1e-12 * 1e-2, "um2.cm": 1e-14,
        "mD*ft": 1e-3 * DARCY * FOOT, "mD.ft": 1e-3 * DARCY * FOOT, "D*ft": DARCY * FOOT,
    },
}

#: Longest string read as a quantity (``"41.4 MPa"``; the longest unit spelling is a dozen characters).
MAX_QUANTITY_CHARS = 60
_QUANTITY = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*([^\s\d].*?)?\s*$")


class UnitError(ValueError):
    """A quantity that cannot be read; its message is one line naming the field."""


def parse(value: object, dimension: str, field: str) -> float:
    """Return the SI value of ``value`` (``"41.4 MPa"``) of the given dimension.

    Bare numbers are refused for dimensional quantities: a case file must say its units.
    """
    units = UNITS[dimension]
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        raise UnitError(f"{field}: {show(value)} has no unit; write it with one ({_examples(dimension)})")
    # only a short string can be a quantity: the pattern's lazy unit group is quadratic in a long one
    match = _QUANTITY.match(value) if isinstance(value, str) and len(value) <= MAX_QUANTITY_CHARS else None
    if not match or not match.group(2):
        raise UnitError(f"{field}: {show(value)} is not a quantity; give a number with a unit ({_examples(dimension)})")
    number, unit = float(match.group(1)), match.group(2).replace(" ", "").replace("²", "2").replace("³", "3")
    if unit not in units:
        raise UnitError(f"{field}: unit {show(match.group(2))} is not a {dimension.replace('_', ' ')} unit; "
                        f"use one of {', '.join(units)}")
    return number * units[unit]


def convert(si_value: float, unit: str, dimension: str) -> float:
    """Express an SI value in ``unit`` (e.g. ``convert(41.4e6, "psi", "pressure")``)."""
    return si_value / UNITS[dimension][unit]


def format_quantity(si_value: float, unit: str, dimension: str, digits: int = 4) -> str:
    """``format_quantity(41.4e6, "MPa", "pressure") == "41.4 MPa"``."""
    return f"{convert(si_value, unit, dimension):.{digits}g} {unit}"


def _examples(dimension: str) -> str:
    return "e.g. " + ", ".join(f"'1 {u}'" for u in list(UNITS[dimension])[:3])


def exact(value: float) -> str:
    """The shortest decimal that reads back as the same double (for solver input files)."""
    return repr(float(value))
