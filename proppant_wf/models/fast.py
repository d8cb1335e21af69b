"""The fast model: a case -> fracture width, embedment and conductivity against closure pressure, in
milliseconds, from the physics of the pack (not a curve fit). See docs/fast_model.md.

Steps (arrays over the points, vectorized):

1. Grains: number per face area from the concentration (as :mod:`proppant_wf.chain.pack` does), the Sauter
   diameter d_s of the size distribution (load-bearing and flow diameter).
2. Contacts: monolayer - every grain touches both faces (n_wall = n_A). Multilayer - load-bearing
   columns (force chains) from face to face: a pack that seats on its loose slab (two-grain columns span
   it, slab height <= 2 d_max) is carried by its tallest columns, whose number grows with the closure u
   (n_c = 2 pi d_s n_w^2 u, Greenwood-Williamson); a thicker pack rearranges to seat, jams at
   JAMMED_POROSITY, and carries the load on n_w chains of L grains (n_w = WALL_CONTACT_FRACTION of a layer).
3. Loads: F = p / (n_wall (1 - crushed)), solved self-consistently with the mechanisms' ``fast_load``.
4. Hertz (physics/hertz.py): sphere (E_p, nu_p) on a half-space (E_r, nu_r): approach
   delta = (9 F^2 / (16 E*^2 R))^(1/3),
   1/E* = (1-nu_r^2)/E_r + (1-nu_p^2)/E_p; the rock's share (1-nu_r^2)/E_r * E* is the embedment.
   Grain-grain contacts (E*_pp = E_p / (2(1-nu_p^2)), R/2) compress a multilayer's columns in series.
   ``dem.contact_model: paper_linear`` (the paper's springs, physics/contact.py): the grain's own deformation is
   the linear spring F / k_n of Eq. 2 (wall pi R E_a, grain-grain pi R E_a / 2) and the rock's indentation that
   of a rigid sphere on it (Hertz with the rock's compliance alone), in series.
5. Width: w = w0 + extra aperture - 2 (embedment + grain flattening) (monolayer) or - u (multilayer).
   Plate compliance 2 p h / E_r (the plates' own compression) is reported apart: it moves a
   displacement transducer but does not narrow the aperture.
6. Kozeny–Carman on the compressed, embedded pack: porosity from the solid left in the aperture (grain
   volume less the embedded spherical caps, grain by grain for a polydisperse monolayer),
   k = d_s^2 phi^3 / (KOZENY_CARMAN (1 - phi)^2), conductivity k w.
   Polydisperse monolayers: only the grains taller than the aperture carry load (each squeezed by
   d_i - w between two Hertz contacts); the aperture solves n_A <F_i(w)> = p.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from proppant_wf import mechanisms as mech_mod
from proppant_wf.chain.pack import LOOSE_FRACTION
from proppant_wf.models.prediction import Prediction
from proppant_wf.physics import contact, hertz
from proppant_wf.physics.fragments import FRAGMENT_RADII, FRAGMENT_SCALE
from proppant_wf.physics.porous import KOZENY_CARMAN  # one constant for both fidelities

JAMMED_COVERAGE = 0.82  # projected-area fraction at which random discs jam (wall layer of a multilayer)
# multilayer packs (docs/fast_model.md, "Multilayers"): the DEM stage builds them as a loose slab of solid
# fraction pack.LOOSE_FRACTION; measured in the DEM stage (20/40 ceramic, 4 x 4 and 10 x 10 mm):
WALL_CONTACT_FRACTION = 0.45  # of a wall layer's grains touching the face (slab faces 0.35-0.47, seated 3 layers 0.5)
JAMMED_POROSITY = 0.465  # porosity of a 3-layer pack after the seating rearranged it (0.4655, 0.4636; two packs)
REFERENCE_COVERAGE = 0.75  # coverage of a "full monolayer" used to turn a mass per area into layers
LOAD_ITERATIONS = 40  # fixed-point iterations load <-> crushing
SURVIVAL_TOLERANCE = 1e-3  # a polydisperse monolayer's grain-by-grain crushing: converged share of a grain
FRAGMENT_HEIGHT = FRAGMENT_SCALE * max(FRAGMENT_RADII)  # the largest fragment's diameter over its parent's


@functools.lru_cache(maxsize=64)
def grain_stats(distribution) -> tuple[float, float, float]:
    """(mean disc area, mean grain volume, Sauter diameter) of a size distribution (deterministic)."""
    d = distribution.sample(20_000, np.random.default_rng(12345))
    return float(np.mean(np.pi * d**2 / 4.0)), float(np.mean(np.pi * d**3 / 6.0)), float(np.sum(d**3) / np.sum(d**2))


@dataclass(eq=False)
class State:
    """What the mechanisms' fast hooks may read and change: arrays over the measurement points (SI).

    The model fills the fields in its order of steps and calls the hooks in between (docs/fast_model.md):
    ``fast_material`` sees the inputs (it may change the materials, ``n_wall``, ``extra_aperture``, ...);
    ``fast_load`` sees ``force`` as well and may set ``crushed`` (iterated to a fixed point); ``fast_embedment``
    sees ``embedment`` and ``flattening`` and may increase ``embedment``; ``fast_pore`` sees ``porosity`` and
    may change ``porosity``, ``sauter`` and ``k_factor``. A field that is ``None`` has not been computed yet.
    A value that a hook changes must keep its shape (an array over the points, or a scalar where the field
    allows it). A hook may add attributes of its own for a later hook of the same mechanism.
    """

    case: Any
    """The case being predicted (:class:`proppant_wf.case.Case`); read only."""
    p: np.ndarray
    """Closure pressure at each point, Pa; read only."""
    time: np.ndarray
    """Time at each point's pressure, s (creep); read only."""
    proppant: str
    """The proppant's type name (``case.proppant.name``: a material of ``case/materials.py``)."""
    radius: float
    """Radius of the load-bearing grains, m: half the Sauter diameter of the size distribution."""
    sauter: float | np.ndarray
    """Sauter diameter, m: the flow diameter of Kozeny–Carman; fines and crushing fragments lower it
    (``fast_pore``; it then becomes an array over the points)."""
    rock_E: np.ndarray
    """The rock's Young's modulus at each point, Pa (``fast_material``: softening lowers it with soak time, creep
    sets 1/J(t) at the point's time at pressure, the correspondence principle; physics/viscoelastic.py)."""
    rock_nu: float
    """The rock's Poisson ratio."""
    grain_E: float
    """The grains' Young's modulus, Pa."""
    grain_nu: float
    """The grains' Poisson ratio."""
    friction_angle: float
    """The rock's friction angle (degrees, as in the case; plasticity's hardness)."""
    n_wall: np.ndarray
    """Grains per face area that carry the load on a face, 1/m^2 (roughness lowers it)."""
    extra_aperture: np.ndarray
    """Aperture added to the pack's own width, m (roughness: the faces' asperities hold them apart)."""
    crushed: np.ndarray
    """Fraction of the load-bearing grains crushed (``fast_load``; they drop out of the load)."""
    fines: np.ndarray
    """Volume fraction of the solid turned into fines (``fast_pore``)."""
    k_factor: np.ndarray
    """Factor on the Kozeny–Carman permeability (1 unless a ``fast_pore`` hook changes it)."""
    force: np.ndarray | None = None
    """Mean load on a grain-face contact, N (before ``fast_load``; a multilayer's is that of a column's foot)."""
    poly_width: np.ndarray | None = None
    """Aperture of a polydisperse monolayer, m (only there: the grains taller than it carry the load)."""
    grain_radius: np.ndarray | None = None
    """A polydisperse monolayer's grains on a face (quantiles of the size distribution), their radii, m (only there)."""
    grain_force: np.ndarray | None = None
    """Their loads (points, grains), N: each grain taller than the aperture carries its own (only there). A
    ``fast_load`` hook may then crush grain by grain (``grain_crushed``) rather than on the mean load."""
    grain_crushed: np.ndarray | None = None
    """Fraction of each of those grains crushed (points, grains), set by a ``fast_load`` hook; ``crushed`` is then
    its mean over the grains."""
    embedment: np.ndarray | None = None
    """Indentation of the rock per face, m: the rock's share of the Hertz approach when ``fast_embedment``
    sees it, which may change it (plasticity increases it); then limited to 0.95 grain radii."""
    flattening: np.ndarray | None = None
    """The grain's own Hertz deformation at each face, m (the grain's share of the approach)."""
    porosity: np.ndarray | None = None
    """Porosity of the pack between the faces (before ``fast_pore``, which may change it)."""


@dataclass(frozen=True)
class PackGeometry:
    """Steps 1-2: the grains on a face and how they carry the load (monolayer, polydisperse monolayer or columns)."""

    disc: float  # m^2, mean projected area of a grain
    volume: float  # m^3, mean grain volume
    sauter: float  # m, Sauter diameter d_s
    layers: float
    n_a: float  # grains per face area, 1/m^2
    n_wall: float  # grains per face area sharing the load when crushing is judged, 1/m^2
    initial_width: float  # m
    columns: dict[str, Any] | None  # a multilayer's load-bearing columns (:func:`_columns`)
    mono: np.ndarray | None  # a polydisperse monolayer's grain diameters (m), else None


@dataclass(frozen=True)
class ContactModuli:
    """The Hertz moduli of a grain on the rock at each point: the compliances ``(1 - nu^2)/E`` and ``E*``.

    ``apparent_modulus``: the paper_linear law's E_a (None: Hertz). The Hertz part is then the rock's alone
    (``grain_c`` 0, ``E*`` the rock's), and the grain deforms by its linear springs (physics/contact.py)."""

    rock_c: np.ndarray
    grain_c: float
    e_star: np.ndarray
    apparent_modulus: float | None = None

    @classmethod
    def of(cls, s: State) -> ContactModuli:
        rock_c = hertz.compliance(s.rock_E, s.rock_nu)
        if s.case.dem.contact_model == contact.PAPER_LINEAR:
            return cls(rock_c, 0.0, 1.0 / rock_c, s.case.proppant.apparent_modulus)
        return cls(rock_c, hertz.compliance(s.grain_E, s.grain_nu),
                   hertz.effective_modulus(s.rock_E, s.rock_nu, s.grain_E, s.grain_nu))

    def wall_stiffness(self, radius):
        """The grain's linear wall spring pi R E_a (N/m); infinite under Hertz (no linear part)."""
        if self.apparent_modulus is None:
            return np.inf
        return contact.wall_stiffness(radius, self.apparent_modulus)


def _layers(case, disc: float, volume: float) -> tuple[float, float]:
    """(layers L, grains per face area n_A)."""
    conc = case.concentration
    if conc.areal_density is not None:
        n_a = conc.areal_density / (case.proppant.density * volume)
        return max(n_a * disc / REFERENCE_COVERAGE, 1e-3), n_a
    return float(conc.layers), conc.layers * conc.coverage / disc


def _monolayer_diameters(case, n_a: float) -> np.ndarray | None:
    """Diameters of the grains on the case's face (quantiles of the size distribution), or None if one size."""
    dist = case.size_distribution
    if dist.d_max - dist.d_min < 1e-12:
        return None
    count = int(min(max(round(n_a * case.plates.length_x * case.plates.length_y), 2), 300))
    sample = _size_sample(dist)
    return np.quantile(sample, (np.arange(count) + 0.5) / count)


@functools.lru_cache(maxsize=64)
def _size_sample(distribution) -> np.ndarray:
    return np.sort(distribution.sample(20_000, np.random.default_rng(54321)))


def _monolayer_closure(d: np.ndarray, n_a: float, p: np.ndarray, e_star: np.ndarray,
                       apparent_modulus: float | None = None, survival: np.ndarray | None = None
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Aperture w(p) of a polydisperse monolayer and each intact grain's load F_i there (points, grains).

    Each grain taller than w is squeezed by d - w, shared by its two Hertz grain-face contacts:
    F_i = 4/3 E* sqrt(R_i) ((d_i - w)/2)^(3/2); the closure stress is n_a <F_i> over the grains (bisection in
    w). ``survival`` (points x grains; None: all intact) is the share of each grain not crushed: a crushed
    grain's place is taken by its two largest fragments (physics/fragments.py, 0.728 d each), which carry load
    once the aperture is below them. With ``apparent_modulus`` (paper_linear) each contact is the rock's Hertz
    indentation in series with the grain's spring pi R_i E_a (:func:`proppant_wf.physics.contact.series_force`).
    """
    e_star = np.broadcast_to(e_star, p.shape)
    intact = np.ones((p.size, d.size)) if survival is None else survival
    sizes = np.concatenate([d, FRAGMENT_HEIGHT * d])
    weight = np.concatenate([intact, 2.0 * (1.0 - intact)], axis=1)
    lo = np.full_like(p, 0.3 * d.min())
    hi = np.full_like(p, d.max())

    # Hertz: F = 4/3 E* sqrt(R) gap^(3/2) (physics/hertz.py), its coefficient taken out of the bisection
    coefficient = hertz.hertz_force(1.0, sizes[None, :] / 2.0, e_star[:, None])

    def forces(w: np.ndarray) -> np.ndarray:
        gap = np.clip(sizes[None, :] - w[:, None], 0.0, None) / 2.0
        if apparent_modulus is None:
            return coefficient * gap * np.sqrt(gap)
        hertz_part = hertz.approach_coefficient(sizes[None, :] / 2.0) * e_star[:, None] ** (-2.0 / 3.0)
        return contact.series_force(gap, hertz_part, contact.wall_stiffness(sizes[None, :] / 2.0, apparent_modulus))

    w = _illinois(lambda w: n_a * np.sum(weight * forces(w), axis=1) / d.size / p - 1.0, lo, hi,
                  1e-11 * float(d.max()))
    return w, forces(w)[:, : d.size]


def _illinois(excess, lo: np.ndarray, hi: np.ndarray, tolerance: float, steps: int = 60) -> np.ndarray:
    """The root of ``excess`` (relative, decreasing, > 0 at ``lo``, < 0 at ``hi``; arrays over the points) by the
    Illinois regula falsi: a bracket like bisection's, closing superlinearly. Done when the bracket is below
    ``tolerance`` or the excess below 1e-10 (the closure stress balanced to 1e-10 of itself)."""
    f_lo, f_hi = excess(lo), excess(hi)
    side = np.zeros_like(lo)
    for _ in range(steps):
        w = np.clip((lo * f_hi - hi * f_lo) / np.where(f_hi == f_lo, -1.0, f_hi - f_lo), lo, hi)
        f = excess(w)
        right = f < 0.0  # too open: the root is below w
        hi, f_hi = np.where(right, w, hi), np.where(right, f, f_hi)
        lo, f_lo = np.where(right, lo, w), np.where(right, f_lo, f)
        # Illinois: halve the value kept at the end that stayed twice in a row
        f_lo = np.where(right & (side > 0), 0.5 * f_lo, f_lo)
        f_hi = np.where(~right & (side < 0), 0.5 * f_hi, f_hi)
        side = np.where(right, 1.0, -1.0)
        if np.all((hi - lo < tolerance) | (np.abs(f) < 1e-10)):
            break
    return w


def _columns(case, layers: float, n_a: float, volume: float, ds: float) -> dict[str, Any]:
    """The load-bearing columns of a multilayer pack (docs/fast_model.md, "Multilayers").

    The DEM stage builds a multilayer as a slab of solid fraction ``pack.LOOSE_FRACTION`` whose top and
    bottom grains touch its faces. Where two grains can span the slab (height <= 2 d_max) the plate seats
    on the tallest such column and closes onto more: a top and a bottom grain with lateral offset rho
    (sum of radii ~ d_s) meet after a closure rho^2 / (2 d_s), so with n_w wall grains per area on each face
    the columns per area grow as n_c(u) = 2 pi d_s n_w^2 u (Greenwood-Williamson, uniform gap density).
    A thicker slab has no spanning column: the seating rearranges it until it jams (``JAMMED_POROSITY``)
    and n_w chains of L grains per area carry the load from the start.
    """
    n_w = WALL_CONTACT_FRACTION * n_a / layers
    d_max = case.size_distribution.d_max
    slab = max(n_a * volume / LOOSE_FRACTION, 1.05 * d_max)  # as pack.build makes it
    direct = slab <= 2.0 * d_max
    chain = 2.0 if direct else layers  # grains in series in a column
    # Hertz approach coefficients (9 / (16 R))^(1/3) of one wall contact (R = d_s/2) and of the chain's
    # grain-grain contacts (R_eff = d_s/4); the approach is coefficient * E*^(-2/3) * F^(2/3)
    a_wall = hertz.approach_coefficient(ds / 2.0)
    a_pair = (chain - 1.0) * hertz.approach_coefficient(ds / 4.0)
    # paper_linear: the grains' springs in series instead (two walls and chain - 1 grain-grain contacts)
    linear = case.dem.contact_model == contact.PAPER_LINEAR
    e_a = case.proppant.apparent_modulus
    springs = (2.0 / contact.wall_stiffness(ds / 2.0, e_a) + (chain - 1.0) / contact.pair_stiffness(
        ds / 2.0, ds / 2.0, e_a)) if linear else 0.0
    return {"w0": slab if direct else n_a * volume / (1.0 - JAMMED_POROSITY), "direct": direct, "n_w": n_w,
            "growth": 2.0 * math.pi * ds * n_w**2, "a_wall": a_wall, "a_pair": 0.0 if linear else a_pair,
            "springs": float(springs)}


def _column_closure(columns: dict[str, Any], p: np.ndarray, e_star: np.ndarray, grain_E: float,
                    grain_nu: float, share: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closure u of a multilayer and its loaded columns (wall contacts) per face area, at each pressure.

    A column compressed by x carries F = (x / a)^(3/2), a = 2 a_wall E*^(-2/3) + a_pair E*_pp^(-2/3).
    Seated on its tallest column (GW): p = n_c'(u) int_0^u F(u - g) dg = 2/5 growth a^(-3/2) u^(5/2);
    jammed: p = n_w F(u). ``share``: the fraction of the columns left (roughness, crushing).
    paper_linear (``columns["springs"]`` = b > 0, the grains' spring compliances in series): x(F) = a F^(2/3) + b F,
    so int_0^u F dx = F x - int_0^F x dF' = 2/5 a F^(5/3) + b F^2 / 2 = p / growth, solved for F by bisection.
    """
    e_pp = hertz.pair_modulus(grain_E, grain_nu)
    a = 2.0 * columns["a_wall"] * e_star ** (-2.0 / 3.0) + columns["a_pair"] * e_pp ** (-2.0 / 3.0)
    b = columns["springs"]
    if columns["direct"]:
        growth = columns["growth"] * share
        if b:
            lo, hi = np.zeros_like(p), np.sqrt(2.0 * p / (growth * b))  # the springs alone bound F
            for _ in range(60):
                mid = 0.5 * (lo + hi)
                low = 0.4 * a * mid ** (5.0 / 3.0) + 0.5 * b * mid**2 < p / growth
                lo, hi = np.where(low, mid, lo), np.where(low, hi, mid)
            force = 0.5 * (lo + hi)
            u = a * force ** (2.0 / 3.0) + b * force
        else:
            u = (2.5 * p * a**1.5 / growth) ** 0.4
        loaded = np.maximum(growth * u, 1e-30)
    else:
        loaded = columns["n_w"] * share
        u = a * (p / loaded) ** (2.0 / 3.0) + b * p / loaded
    return u, loaded


def predict(case, pressures=None, time_h=None, mechanisms=None, conditions: dict[str, float] | None = None,
            scales: dict[str, float] | None = None) -> Prediction:
    """Width, embedment and conductivity of ``case`` at ``pressures`` (Pa; default: the case's).

    ``mechanisms``: ``[(mechanism, params), ...]`` (default: :func:`proppant_wf.mechanisms.resolve`);
    ``conditions``: experiment conditions (e.g. ``soak_time`` in s) given to every mechanism with a condition
    parameter of that name; ``time_h``: hours at each pressure (creep); ``scales``: study free parameters
    ``conductivity_scale`` (multiplies Kozeny–Carman) and ``rock_modulus_scale``.
    """
    p = np.asarray(case.closure_pressures if pressures is None else pressures, dtype=float)
    t = np.zeros_like(p) if time_h is None else np.asarray(time_h, dtype=float) * 3600.0 * np.ones_like(p)
    active = _with_conditions(mech_mod.resolve(case) if mechanisms is None else mechanisms, conditions or {})
    scales = scales or {}

    pack = pack_geometry(case)
    s = initial_state(case, p, t, pack, scales)
    for m, params in active:
        m.fast_material(s, params)
    wall_factor = s.n_wall / pack.n_wall  # mechanisms (roughness) change the share of grains on a face
    moduli = ContactModuli.of(s)
    contact_loads(s, pack, active, moduli)
    closure = hertz_indentation(s, pack, active, moduli, wall_factor)
    width = fracture_width(s, pack, closure)
    pore_space(s, pack, width, closure, active)
    phi = s.porosity
    k = kozeny_carman(s, width, scales.get("conductivity_scale", 1.0))
    plate = 2.0 * p * case.plates.thickness / s.rock_E
    w0 = pack.initial_width
    embedment = np.asarray(s.embedment)
    return Prediction(fidelity="fast", pressure=p, time=t, width=width, initial_width=float(w0),
                      conductivity=k * width, permeability=k, porosity=phi, embedment=embedment,
                      embedment_depth=2.0 * embedment, crushed=np.asarray(s.crushed), plate_compression=plate)


def _with_conditions(mechs, conditions: dict[str, float]) -> list[tuple[Any, dict[str, float]]]:
    """The mechanisms with their parameters, the experiment's conditions filled into condition parameters."""
    active = []
    for m, params in mechs:
        params = dict(params)
        for prm in m.parameters:
            if prm.condition and prm.name in conditions:
                params[prm.name] = conditions[prm.name]
        active.append((m, params))
    return active


def pack_geometry(case) -> PackGeometry:
    """Steps 1-2: grains per face area, the Sauter diameter, the wall contacts and the initial width."""
    disc, volume, ds = grain_stats(case.size_distribution)
    layers, n_a = _layers(case, disc, volume)
    c = case.concentration.coverage
    columns = None
    if layers > 1.0:
        wall_cov = c + (JAMMED_COVERAGE - c) * (1.0 - 1.0 / layers)
        n_wall = wall_cov / disc  # grains sharing the load when crushing is judged
        columns = _columns(case, layers, n_a, volume, ds)
        w0 = columns["w0"]
    else:
        n_wall = n_a
        w0 = ds
    mono = _monolayer_diameters(case, n_a) if layers <= 1.0 else None
    if mono is not None:
        w0 = float(mono.max())  # the tallest grain meets the top face first
    return PackGeometry(disc, volume, ds, layers, n_a, n_wall, w0, columns, mono)


def initial_state(case, p: np.ndarray, t: np.ndarray, pack: PackGeometry, scales: dict[str, float]) -> State:
    """The state the ``fast_material`` hooks see."""
    ds = pack.sauter
    return State(case=case, p=p, time=t, proppant=case.proppant.name, radius=ds / 2.0, sauter=ds,
                 rock_E=np.full_like(p, case.rock.youngs_modulus * scales.get("rock_modulus_scale", 1.0)),
                 rock_nu=case.rock.poisson_ratio, grain_E=case.proppant.youngs_modulus,
                 grain_nu=case.proppant.poisson_ratio, friction_angle=case.rock.friction_angle,
                 n_wall=np.full_like(p, pack.n_wall), extra_aperture=np.zeros_like(p), crushed=np.zeros_like(p),
                 fines=np.zeros_like(p), k_factor=np.ones_like(p))


def contact_loads(s: State, pack: PackGeometry, active, moduli: ContactModuli) -> None:
    """Step 3: the mean load per wall contact ``s.force``, self-consistent with crushing (``fast_load``); a
    polydisperse monolayer's aperture ``s.poly_width`` and grain loads (:func:`_monolayer_loads`)."""
    p = s.p
    loaders = [(m, prm) for m, prm in active if type(m).fast_load is not mech_mod.Mechanism.fast_load]
    if pack.mono is not None:
        _monolayer_loads(s, pack, loaders, moduli)
        return
    for _ in range(LOAD_ITERATIONS if loaders else 1):
        s.force = p / (s.n_wall * (1.0 - s.crushed))
        previous = s.crushed
        for m, params in loaders:
            m.fast_load(s, params)
        if loaders:
            s.crushed = 0.5 * (previous + s.crushed)  # damped: the crushed fraction feeds back on the load
    s.force = p / (s.n_wall * (1.0 - s.crushed))


def _monolayer_loads(s: State, pack: PackGeometry, loaders, moduli: ContactModuli) -> None:
    """A polydisperse monolayer rests on its tallest grains, each with its own load (the chain finds 3 of 17
    grains carrying a 2.4 mm pack at 13.8 MPa): the ``fast_load`` hooks see every grain's load and may crush
    grain by grain (``grain_crushed``); crushed grains drop out and the aperture closes until the others carry
    the closure stress, iterated to a fixed point. ``s.force`` stays the mean load over all grains on the face."""
    p, mono = s.p, pack.mono
    s.grain_radius = mono / 2.0
    survival = np.ones((p.size, mono.size))
    for _ in range(LOAD_ITERATIONS if loaders else 1):
        s.poly_width, s.grain_force = _monolayer_closure(mono, pack.n_a, p, moduli.e_star, moduli.apparent_modulus,
                                                         survival)
        s.force = p / (s.n_wall * (1.0 - s.crushed))
        s.grain_crushed = None
        for m, params in loaders:
            m.fast_load(s, params)
        crushed_i = (np.broadcast_to(s.crushed[:, None], survival.shape) if s.grain_crushed is None
                     else s.grain_crushed)
        # from all intact, each pass crushes more (a crushed grain loads the others): monotone, undamped
        previous, survival = survival, np.minimum(survival, 1.0 - crushed_i)
        s.crushed = 1.0 - survival.mean(axis=1)
        if np.max(np.abs(survival - previous)) < SURVIVAL_TOLERANCE:
            break
    s.poly_width, s.grain_force = _monolayer_closure(mono, pack.n_a, p, moduli.e_star, moduli.apparent_modulus,
                                                     survival)
    s.force = p / (s.n_wall * (1.0 - s.crushed))


@dataclass(frozen=True)
class Closure:
    """Step 4's result besides the state: a multilayer's closure ``u`` and loaded columns per area (None for a
    monolayer), and the elastic embedment before the ``fast_embedment`` hooks."""

    u: np.ndarray | None
    loaded: np.ndarray | None
    elastic: np.ndarray


def hertz_indentation(s: State, pack: PackGeometry, active, moduli: ContactModuli, wall_factor: np.ndarray
                      ) -> Closure:
    """Step 4: the Hertz approach of the wall contacts, split into the rock's embedment and the grain's
    flattening; then the ``fast_embedment`` hooks."""
    p, e_star = s.p, moduli.e_star
    u = loaded = None
    if pack.columns is not None:
        # multilayer: the closure u of the columns (Hertz wall, grain-grain and wall contacts in series);
        # fewer grains on a face (wall_factor, both faces) or crushed grains leave fewer columns
        share = wall_factor**2 * (1.0 - s.crushed)
        u, loaded = _column_closure(pack.columns, p, e_star, s.grain_E, s.grain_nu, share)
        s.force = p / loaded  # mean load on a wall contact (the foot of a column)
        approach = pack.columns["a_wall"] * e_star ** (-2.0 / 3.0) * s.force ** (2.0 / 3.0)
        spring = contact.linear_approach(s.force, moduli.wall_stiffness(s.radius))
    elif pack.mono is None:
        approach = hertz.hertz_approach(s.force, s.radius, e_star)  # sphere on a half-space
        spring = contact.linear_approach(s.force, moduli.wall_stiffness(s.radius))
    else:
        approach, spring = _tallest_grain(s, pack, moduli, wall_factor)
    s.embedment = approach * moduli.rock_c * e_star
    s.flattening = approach * moduli.grain_c * e_star + spring  # the paper_linear grain's spring (Hertz: 0)
    elastic = np.minimum(s.embedment, 0.95 * s.radius)
    for m, params in active:
        m.fast_embedment(s, params)
    s.embedment = np.minimum(s.embedment, 0.95 * s.radius)
    return Closure(u, loaded, elastic)


def _tallest_grain(s: State, pack: PackGeometry, moduli: ContactModuli, wall_factor: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """A polydisperse monolayer's Hertz approach and linear spring approach at the tallest grain's contacts, which
    are squeezed by (d_max - w) / 2 each; fewer grains on a face (wall_factor) load each more."""
    gap = 0.5 * (pack.initial_width - s.poly_width)
    if moduli.apparent_modulus is None:
        return gap * wall_factor ** (-2.0 / 3.0), np.zeros_like(gap)
    radius = 0.5 * pack.initial_width
    hertz_part = hertz.approach_coefficient(radius) * moduli.e_star ** (-2.0 / 3.0)
    k = moduli.wall_stiffness(radius)
    force = contact.series_force(gap, hertz_part, k) / wall_factor
    return hertz_part * force ** (2.0 / 3.0), contact.linear_approach(force, k)


def fracture_width(s: State, pack: PackGeometry, closure: Closure) -> np.ndarray:
    """Step 5: the aperture, face to face (at least 5 % of d_s)."""
    w0 = pack.initial_width
    if pack.columns is not None:
        # the mechanisms' extra indentation (plasticity) sinks every column further into both faces
        width = w0 + s.extra_aperture - closure.u - 2.0 * (s.embedment - closure.elastic)
    else:
        width = w0 + s.extra_aperture - 2.0 * (s.embedment + s.flattening)
    return np.maximum(width, 0.05 * pack.sauter)


def pore_space(s: State, pack: PackGeometry, width: np.ndarray, closure: Closure, active) -> None:
    """Step 6a: the porosity ``s.porosity`` of the solid left between the faces (the grains less their embedded
    caps); then the ``fast_pore`` hooks."""
    r, e, w0, mono = s.radius, s.embedment, pack.initial_width, pack.mono
    if mono is not None:
        # each loaded grain sinks by its own share of d_i - w: sum its two embedded caps
        share = e / np.maximum(0.5 * (w0 - s.poly_width), 1e-30)
        e_i = np.minimum(np.clip(mono[None, :] - s.poly_width[:, None], 0.0, None) / 2.0 * share[:, None],
                         0.95 * mono[None, :] / 2.0)
        caps = 2.0 * pack.n_a * np.mean(np.pi * e_i**2 * (1.5 * mono[None, :] - e_i) / 3.0, axis=1)
    else:
        n_caps = closure.loaded if pack.columns is not None else s.n_wall
        caps = 2.0 * n_caps * np.pi * e**2 * (3.0 * r - e) / 3.0
    solid = pack.n_a * pack.volume - caps
    s.porosity = np.clip(1.0 - solid / width, 0.05, 0.95)
    for m, params in active:
        m.fast_pore(s, params)


def kozeny_carman(s: State, width: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """Step 6b: the permeability (m^2) of the pore space between the faces.

    Kozeny with the hydraulic radius of the pore space between the faces: pore volume over wetted area, the
    grains' (specific surface 6/d_s) and both faces' - far from the faces this is Carman's
    d^2 phi^3 / (180 (1 - phi)^2); a thin pack also feels the faces (an empty slit tends to w^2/15).
    """
    phi = s.porosity
    wetted = 6.0 * (1.0 - phi) * width / s.sauter + 2.0
    hydraulic_radius = phi * width / wetted
    return scale * s.k_factor * phi * hydraulic_radius**2 / (KOZENY_CARMAN / 36.0)
