"""Physical effects as plugins.

A mechanism is one module that declares its parameters (:class:`Parameter`: name, unit, bounds,
default, prior) and acts only through hooks:

* solver chain: :meth:`Mechanism.material` (material properties before a run),
  :meth:`Mechanism.between_increments` (the particle set between load increments, e.g. crushing),
  :meth:`Mechanism.plate_geometry` (the fracture faces), :meth:`Mechanism.pore_space` and
  :meth:`Mechanism.permeability` (the flow stage);
* solver chain through the case: :meth:`Mechanism.apply_to_case` - the case the chain runs with the
  effect at given parameters, for an effect that changes only inputs the chain already uses (softening:
  the rock's Young's modulus). A mechanism that overrides it is *in the solver chain*
  (:func:`in_solver_chain`); full-fidelity evidence (``pwf compare|diagnose --fidelity full``) applies
  it and reports every other one as "not in the solver chain yet - fast model only";
* fast model (:mod:`proppant_wf.models.fast`): :meth:`Mechanism.fast_material`, :meth:`Mechanism.fast_load`,
  :meth:`Mechanism.fast_embedment`, :meth:`Mechanism.fast_pore`.

Discovery: the built-ins below plus every entry point of the group ``proppant_wf.mechanisms``
(``importlib.metadata``), whose object is a :class:`Mechanism` subclass or instance. A case names the
mechanisms it switches on::

    mechanisms:
      crushing: {strength: 50 MPa}
      softening: {soak_time: 21 d}

:func:`resolve` validates that section and returns ``[(mechanism, params_SI), ...]``.
"""

from __future__ import annotations

import importlib
import math
from dataclasses import dataclass
from importlib import metadata
from typing import Any

from proppant_wf.case import units

ENTRY_POINT_GROUP = "proppant_wf.mechanisms"
BUILTINS = ("embedment", "crushing", "softening", "roughness", "fines", "plasticity", "creep")


@dataclass(frozen=True)
class Parameter:
    """One parameter of a mechanism, in SI inside.

    ``dimension`` is a :data:`proppant_wf.case.units.UNITS` dimension (``None``: dimensionless number);
    ``unit`` is the display unit. ``prior`` is ``"uniform"`` or ``"log-uniform"`` over ``bounds``
    (also the scale the fits work in). ``fit``: whether diagnose/calibrate fit it. ``condition``: a
    condition of the experiment (soak time), read from a study series rather than fitted.
    """

    name: str
    unit: str
    bounds: tuple[float, float]
    default: float
    prior: str = "uniform"
    dimension: str | None = None
    fit: bool = True
    condition: bool = False
    doc: str = ""

    @property
    def log(self) -> bool:
        return self.prior == "log-uniform"

    def display(self, si_value: float) -> float:
        return si_value if self.dimension is None else units.convert(si_value, self.unit, self.dimension)

    def format(self, si_value: float) -> str:
        if self.dimension is None:
            return f"{si_value:.4g}"
        return units.format_quantity(si_value, self.unit, self.dimension)

    def parse(self, value: Any, field: str) -> float:
        from proppant_wf.case import CaseError

        if self.dimension is None:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise CaseError(f"{field}: {value!r} is not a number; allowed {self.bounds[0]:g} to {self.bounds[1]:g}")
            si = float(value)
        else:
            try:
                si = units.parse(value, self.dimension, field)
            except units.UnitError as exc:
                raise CaseError(str(exc)) from None
        lo, hi = self.bounds
        if not (lo <= si <= hi) or math.isnan(si):
            raise CaseError(f"{field}: {value!r} is out of range; allowed {self.format(lo)} to {self.format(hi)}")
        return si


class Mechanism:
    """Base class: override the hooks the effect needs; every hook defaults to doing nothing."""

    name: str = ""
    always_on: bool = False
    parameters: tuple[Parameter, ...] = ()
    doc: str = ""

    # -- parameters ---------------------------------------------------------------------------------
    def defaults(self, case=None) -> dict[str, float]:
        return {p.name: p.default for p in self.parameters}

    def parameter(self, name: str) -> Parameter:
        for p in self.parameters:
            if p.name == name:
                return p
        raise KeyError(name)

    @property
    def fitted(self) -> tuple[Parameter, ...]:
        return tuple(p for p in self.parameters if p.fit and not p.condition)

    # -- solver-chain hooks ---------------------------------------------------------------------------
    def material(self, props: dict[str, Any], params: dict[str, float]) -> dict[str, Any]:
        """Material properties (``rock_youngs_modulus``, ``proppant_youngs_modulus``, ...) before a run."""
        return props

    def between_increments(self, particles: dict[str, Any], params: dict[str, float]) -> dict[str, Any]:
        """The particle set between load increments (``centers`` (N,3), ``radii`` (N,), ``stress`` (N,))."""
        return particles

    def plate_geometry(self, heights, params: dict[str, float], rng=None):
        """Face heights (m) on a grid: the plate geometry."""
        return heights

    def pore_space(self, solid, params: dict[str, float]):
        """The voxelized pore space (boolean solid mask) before the flow solve."""
        return solid

    def permeability(self, k: float, params: dict[str, float], state: dict[str, Any]) -> float:
        """The permeability (m^2) after the flow solve."""
        return k

    def apply_to_case(self, case, params: dict[str, float]):
        """The case the solver chain should run to show this effect at ``params`` (SI, conditions filled in),
        as a new :class:`proppant_wf.case.Case` (``dataclasses.replace``); ``case`` itself is not changed.

        Override it only when the chain represents the effect: intrinsically (``embedment``: return the case
        unchanged) or because the effect acts only through case inputs the chain already uses (``softening``:
        a lower rock modulus). The base returns ``None``: not in the solver chain (yet).
        """
        return None

    # -- fast-model hooks (state: proppant_wf.models.fast.State, arrays over the measurement points) ---------
    def fast_material(self, state, params: dict[str, float]) -> None:
        """Material properties (state.rock_E, state.grain_E, ...)."""

    def fast_load(self, state, params: dict[str, float]) -> None:
        """After the contact loads (state.force) are known; may set state.crushed (self-consistently)."""

    def fast_embedment(self, state, params: dict[str, float]) -> None:
        """After the elastic (Hertz) indentation state.embedment is known."""

    def fast_pore(self, state, params: dict[str, float]) -> None:
        """After porosity and Sauter diameter, before Kozeny–Carman (state.porosity, state.sauter, state.k_factor)."""

    def __repr__(self) -> str:
        return f"<mechanism {self.name}>"


def in_solver_chain(mech: Mechanism) -> bool:
    """Whether the solver chain represents ``mech`` (it overrides :meth:`Mechanism.apply_to_case`)."""
    return type(mech).apply_to_case is not Mechanism.apply_to_case


MATERIAL_FIELDS = {"rock_youngs_modulus": ("rock", "youngs_modulus"), "rock_poisson_ratio": ("rock", "poisson_ratio"),
                   "proppant_youngs_modulus": ("proppant", "youngs_modulus"),
                   "proppant_poisson_ratio": ("proppant", "poisson_ratio")}


def material_props(case) -> dict[str, float]:
    """The material properties a :meth:`Mechanism.material` hook reads, from a case."""
    return {key: float(getattr(getattr(case, section), attr)) for key, (section, attr) in MATERIAL_FIELDS.items()}


def case_with_material(case, props: dict[str, float]):
    """``case`` with the material properties ``props`` (as :func:`material_props` names them)."""
    import dataclasses

    changes: dict[str, dict[str, float]] = {}
    for key, value in props.items():
        if key not in MATERIAL_FIELDS:
            raise KeyError(f"{key}: not a material property of the case; known: {', '.join(MATERIAL_FIELDS)}")
        section, attr = MATERIAL_FIELDS[key]
        if float(getattr(getattr(case, section), attr)) != float(value):
            changes.setdefault(section, {})[attr] = float(value)
    return dataclasses.replace(case, **{section: dataclasses.replace(getattr(case, section), **kw)
                                        for section, kw in changes.items()})


_REGISTRY: dict[str, Mechanism] | None = None


def _instance(obj: Any) -> Mechanism:
    if isinstance(obj, type) and issubclass(obj, Mechanism):
        return obj()
    if isinstance(obj, Mechanism):
        return obj
    raise TypeError(f"{obj!r} is not a proppant_wf Mechanism")


def registry(refresh: bool = False) -> dict[str, Mechanism]:
    """All mechanisms by name: the built-ins and the entry points of ``proppant_wf.mechanisms``."""
    global _REGISTRY
    if _REGISTRY is not None and not refresh:
        return _REGISTRY
    found: dict[str, Mechanism] = {}
    for name in BUILTINS:
        module = importlib.import_module(f"{__name__}.{name}")
        found[name] = _instance(module.MECHANISM)
    try:
        eps = metadata.entry_points(group=ENTRY_POINT_GROUP)
    except Exception:  # noqa: BLE001 - broken metadata of an unrelated package must not stop the tool
        eps = ()
    for ep in eps:
        try:
            mech = _instance(ep.load())
        except Exception:  # noqa: BLE001 - a broken plugin is skipped, not fatal
            continue
        found.setdefault(mech.name or ep.name, mech)
    _REGISTRY = found
    return found


def register(mech: Mechanism | type) -> Mechanism:
    """Add a mechanism at run time (tests, notebooks)."""
    inst = _instance(mech)
    registry()[inst.name] = inst
    return inst


def get(name: str) -> Mechanism:
    from proppant_wf.case import CaseError

    reg = registry()
    if name not in reg:
        raise CaseError(f"mechanisms.{name}: unknown mechanism; allowed: {', '.join(sorted(reg))}")
    return reg[name]


def catalogue() -> list[str]:
    """Names of the optional mechanisms (candidates for diagnose)."""
    return [n for n, m in registry().items() if not m.always_on]


def parse_params(mech: Mechanism, raw: Any, prefix: str | None = None, case=None) -> dict[str, float]:
    """Validate one mechanism's parameter mapping (units, ranges) → SI dict with defaults filled."""
    from proppant_wf.case import CaseError

    prefix = prefix or f"mechanisms.{mech.name}"
    if raw is None or raw is True or raw == {}:
        raw = {}
    if not isinstance(raw, dict):
        raise CaseError(f"{prefix}: must be a mapping of parameters, got {raw!r}")
    params = mech.defaults(case)
    known = {p.name for p in mech.parameters}
    for key, value in raw.items():
        if key not in known:
            allowed = ", ".join(sorted(known)) or "none"
            raise CaseError(f"{prefix}.{key}: unknown parameter; allowed: {allowed}")
        params[key] = mech.parameter(key).parse(value, f"{prefix}.{key}")
    return params


def resolve(case, extra: dict[str, Any] | None = None) -> list[tuple[Mechanism, dict[str, float]]]:
    """The case's mechanisms, validated, always-on ones first: ``[(mechanism, params), ...]``."""
    section = dict(case.mechanisms or {})
    if extra:
        section.update(extra)
    out = [(m, m.defaults(case)) for m in registry().values() if m.always_on and m.name not in section]
    for name, raw in section.items():
        if raw is False:
            continue
        mech = get(str(name))
        out.append((mech, parse_params(mech, raw, case=case)))
    out.sort(key=lambda mp: (not mp[0].always_on))
    return out
