"""Linear viscoelastic rock: the standard linear solid (SLS, Zener), the one place of its formulas for the solver
chain (``chain/rock_creep.py``, ``workflow/pipeline.py`` through ``mechanisms/creep.py``) and the fast model.

The SLS is a spring ``E_inf`` (relaxed) in parallel with a Maxwell branch (spring ``E0 - E_inf``, dashpot); the
whole stiffness tensor relaxes alike (constant Poisson ratio), so the correspondence principle holds for any
geometry. Parameters: the instantaneous modulus ``E0`` (the rock's Young's modulus of the case), the
``modulus_ratio`` r = E_inf / E0 (0 < r <= 1) and the ``retardation_time`` tau (s), the time scale of creep at
constant stress; the relaxation time at constant strain is r tau.

* creep compliance ``J(t) = 1/E_inf - (1/E_inf - 1/E0) exp(-t/tau)``; ``E0 J(t) = 1 + (1/r - 1)(1 - exp(-t/tau))``
  (:func:`creep_function`), from 1 at t = 0+ to 1/r;
* correspondence principle at constant load: the displacement of any linear body is the elastic one with
  E -> 1/J(t) (:func:`creep_modulus`);
* Hertz contact of a rigid sphere on the SLS half-space at constant load (Lee & Radok 1960): a^3 ~ J(t), so
  ``delta(t)/delta(0) = (J(t)/J(0))^(2/3)`` (:func:`lee_radok_ratio`); an elastic sphere: Hertz with the rock's
  E -> 1/J(t) (Ting 1966: exact while the contact area does not shrink);
* a stepwise load history p_j from t_j (Boltzmann superposition): ``u(t) ~ sum_j (p_j - p_(j-1)) J(t - t_j)``,
  so the secant modulus that carries p_now is ``p_now / sum_j dp_j J(t - t_j)`` (:func:`hereditary_modulus`);
  exact for linear bodies and for Hertz contacts whose loads stay proportional to the closure pressure;
* the exact recursive update of the Maxwell branch over a time step dt under a strain rate constant in the step
  (:func:`maxwell_step`): ``s_(n+1) = a s_n + g (1 - r) C0 (e_(n+1) - e_n)``, a = exp(-dt/(r tau)),
  g = (r tau / dt)(1 - a).
"""

from __future__ import annotations

import math

import numpy as np


def creep_function(t, modulus_ratio: float, retardation_time: float):
    """``E0 J(t)``: the creep compliance over the instantaneous compliance (1 at t = 0, 1/r for t >> tau).

    ``t`` in s (float or array, t >= 0); exactly 1 at t = 0, so that no hold leaves every modulus as it was.
    """
    t = np.asarray(t, dtype=float)
    out = 1.0 + (1.0 / modulus_ratio - 1.0) * -np.expm1(-np.maximum(t, 0.0) / retardation_time)
    return float(out) if out.ndim == 0 else out


def creep_compliance(t, youngs_modulus: float, modulus_ratio: float, retardation_time: float):
    """``J(t)`` (1/Pa) of the SLS with instantaneous modulus ``youngs_modulus``."""
    return creep_function(t, modulus_ratio, retardation_time) / youngs_modulus


def creep_modulus(t, youngs_modulus: float, modulus_ratio: float, retardation_time: float):
    """``1/J(t)`` (Pa): the modulus of the correspondence principle after a time ``t`` at constant load."""
    return youngs_modulus / creep_function(t, modulus_ratio, retardation_time)


def lee_radok_ratio(t, modulus_ratio: float, retardation_time: float):
    """``delta(t)/delta(0) = (J(t)/J(0))^(2/3)``: the approach of a rigid sphere on the SLS at constant load."""
    return creep_function(t, modulus_ratio, retardation_time) ** (2.0 / 3.0)


def hereditary_modulus(pressures, starts, t: float, youngs_modulus: float, modulus_ratio: float,
                       retardation_time: float) -> float:
    """The secant modulus (Pa) that carries the last of ``pressures`` at time ``t`` (s) after the stepwise history
    p_j applied from ``starts`` t_j (s, ascending, all <= t): ``p_now / sum_j (p_j - p_(j-1)) J(t - t_j)``.

    Without time at pressure (every t - t_j = 0) it is ``youngs_modulus`` exactly.
    """
    p = np.asarray(pressures, dtype=float)
    ages = t - np.asarray(starts, dtype=float)
    if np.any(ages < 0):
        raise ValueError("every load step must start before the time asked for")
    if not np.any(ages > 0):
        return float(youngs_modulus)
    steps = np.diff(p, prepend=0.0)
    strain = float(np.sum(steps * creep_function(ages, modulus_ratio, retardation_time)))
    return float(youngs_modulus * p[-1] / strain)


def maxwell_step(dt: float, modulus_ratio: float, retardation_time: float) -> tuple[float, float]:
    """``(a, g)`` of the exact Maxwell-branch update over ``dt`` (module docstring); the algorithmic stiffness of
    the step is ``(r + g (1 - r)) C0``, the same for every step of the same ``dt``."""
    if dt <= 0:
        raise ValueError(f"time step {dt!r} must be > 0")
    relax = modulus_ratio * retardation_time
    a = math.exp(-dt / relax)
    return a, -math.expm1(-dt / relax) * relax / dt
