"""Physical effects as plugins.

A mechanism is one module that declares its parameters (:class:`Parameter`: name, unit, bounds,
default, prior) and acts only through hooks:

* solver chain (:mod:`proppant_wf.mechanisms.hooks`: when each is called and the data it gets):
  :meth:`Mechanism.apply_to_case` and :meth:`Mechanism.material` (before a run),
  :meth:`Mechanism.plate_faces` (the fracture faces before the DEM sees them),
  :meth:`Mechanism.between_increments` (the grain set with per-grain stress after each closure pressure),
  :meth:`Mechanism.hold_material` (the materials of each DEM step after time at pressure, ``hold:``),
  :meth:`Mechanism.pore_space` (the solid fraction before the flow solve) and
  :meth:`Mechanism.permeability` (after it). A mechanism lists the hooks it implements in ``chain_hooks``;
  one that lists none is not in the solver chain (:func:`in_solver_chain`): ``pwf run`` refuses a case
  naming it (:func:`chain_plan`), ``pwf compare|diagnose`` use it at ``--fidelity fast`` only;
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
from collections.abc import Callable
from dataclasses import dataclass
from importlib import metadata
from typing import Any

from proppant_wf.case import units
from proppant_wf.errors import CaseError
from proppant_wf.mechanisms import hooks

ENTRY_POINT_GROUP = "proppant_wf.mechanisms"
#: The word that starts a parameter's plausibility flag (after its identification flag, if any).
IMPLAUSIBLE = "implausible"
BUILTINS = ("embedment", "crushing", "softening", "roughness", "fines", "plasticity", "creep")


@dataclass(frozen=True)
class Parameter:
    """One parameter of a mechanism, in SI inside.

    ``dimension`` is a :data:`proppant_wf.case.units.UNITS` dimension (``None``: dimensionless number);
    ``unit`` is the display unit. ``prior`` is ``"uniform"`` or ``"log-uniform"`` over ``bounds``
    (also the scale the fits work in). ``fit``: whether diagnose/calibrate fit it. ``condition``: a
    condition of the experiment (soak time), read from a study series rather than fitted. ``plausible``
    (SI, inside ``bounds``) is the range a laboratory specimen can physically have, with its one-line
    ``plausible_reason``; the bounds stay the fit's box, and a fit outside the plausible range is flagged
    ``implausible`` (:meth:`Mechanism.implausibility`). ``None``: every value in the bounds is plausible.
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
    plausible: tuple[float, float] | None = None
    plausible_reason: str = ""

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


def implausible_flag(label: str, value: float, plausible: tuple[float, float, str],
                     show: Callable[[float], str] = lambda x: f"{x:.4g}") -> str:
    """``""`` when ``value`` lies in ``plausible`` = (low, high, reason), else the flag
    ``implausible: <label> = <value> is above|below <limit> (<reason>)`` (values written by ``show``)."""
    lo, hi, reason = plausible
    if lo <= value <= hi:
        return ""
    side, limit = ("above", hi) if value > hi else ("below", lo)
    return f"{IMPLAUSIBLE}: {label} = {show(value)} is {side} {show(limit)} ({reason})"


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

    def plausible_range(self, name: str, cases=()) -> tuple[float, float, str] | None:
        """The physically plausible range (SI) of parameter ``name`` and its reason, for a study of ``cases``
        (its series' cases; a mechanism whose range depends on the specimen overrides this); ``None``: any
        value inside the bounds is plausible."""
        p = self.parameter(name)
        return None if p.plausible is None else (*p.plausible, p.plausible_reason)

    def implausibility(self, name: str, value: float, cases=()) -> str:
        """``""`` when ``value`` (SI) is plausible for ``cases``, else the flag
        ``implausible: <mechanism>.<name> = <value> is above|below <limit> (<reason>)``."""
        found = self.plausible_range(name, cases)
        if found is None:
            return ""
        return implausible_flag(f"{self.name}.{name}", value, found, self.parameter(name).format)

    # -- solver-chain hooks (mechanisms/hooks.py: when the chain calls each, and its data) -------------
    # The hooks a mechanism implements in the solver chain, by name (hooks.CHAIN_HOOKS, or hooks.INTRINSIC
    # for an effect the solvers are by themselves). Declared, so that a case naming a mechanism the chain
    # cannot run is refused up front; checked against the overridden methods when the class is made.
    chain_hooks: tuple[str, ...] = ()

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        _check_declared_hooks(cls)

    def apply_to_case(self, case, params: dict[str, float]):
        """The case the chain runs with this effect at ``params`` (SI), as a new Case; ``case`` is unchanged.

        The base applies :meth:`material` (when declared); override it for an effect that changes other
        case inputs the chain already uses.
        """
        if hooks.MATERIAL not in self.chain_hooks:
            return case
        return case_with_material(case, self.material(material_props(case), params))

    def material(self, props: dict[str, Any], params: dict[str, float]) -> dict[str, Any]:
        """Material properties (``rock_youngs_modulus``, ``proppant_youngs_modulus``, ...) before a run."""
        return props

    def plate_faces(self, faces: hooks.PlateFaces, params: dict[str, float]) -> hooks.PlateFaces:
        """The two contact faces before the DEM (and the FE plates) see them."""
        return faces

    def between_increments(self, grains: hooks.GrainSet, params: dict[str, float]) -> hooks.GrainSet:
        """The grain set after one closure pressure's hold (per-grain stress from all contacts, Eq. 3)."""
        return grains

    def hold_material(self, props: dict[str, Any], params: dict[str, float], history: hooks.LoadHistory
                      ) -> dict[str, Any]:
        """Material properties of a DEM step after time at closure pressure (the case's ``hold:``), given the
        load history the rock carried; called before every closure step of a case with ``hold:``."""
        return props

    def pore_space(self, pores: hooks.PoreSpaceField, params: dict[str, float]) -> hooks.PoreSpaceField:
        """The voxelized pore space (solid fraction per voxel) before the flow solve."""
        return pores

    def permeability(self, k: hooks.Permeability, params: dict[str, float]) -> hooks.Permeability:
        """The permeability after the flow solve."""
        return k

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
    """Whether the solver chain represents ``mech``: it declares chain hooks (or is intrinsic to the solvers)."""
    return bool(mech.chain_hooks)


def _check_declared_hooks(cls: type) -> None:
    """A mechanism class declares exactly the chain hooks it overrides (an undeclared override would never be
    called; a declared hook without its method would be a lie)."""
    declared = set(cls.chain_hooks)
    unknown = declared - set(hooks.CHAIN_HOOKS) - {hooks.INTRINSIC}
    if unknown:
        raise TypeError(f"{cls.__name__}.chain_hooks: unknown hook(s) {sorted(unknown)}; "
                        f"known: {', '.join(hooks.CHAIN_HOOKS)}, {hooks.INTRINSIC}")
    overridden = {h for h in hooks.CHAIN_HOOKS if getattr(cls, h) is not getattr(Mechanism, h)}
    if hooks.CASE in overridden and hooks.CASE not in declared:
        declared.add(hooks.CASE)  # an apply_to_case override is its own declaration
        cls.chain_hooks = (*cls.chain_hooks, hooks.CASE)
    if overridden - declared:
        raise TypeError(f"{cls.__name__} overrides chain hook(s) {sorted(overridden - declared)} without "
                        f"declaring them in chain_hooks")
    missing = declared - overridden - {hooks.INTRINSIC, hooks.CASE}
    if missing:
        raise TypeError(f"{cls.__name__}.chain_hooks declares {sorted(missing)} but does not implement them")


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
    reg = registry()
    if name not in reg:
        raise CaseError(f"mechanisms.{name}: unknown mechanism; allowed: {', '.join(sorted(reg))}")
    return reg[name]


def catalogue() -> list[str]:
    """Names of the optional mechanisms (candidates for diagnose)."""
    return [n for n, m in registry().items() if not m.always_on]


def parse_params(mech: Mechanism, raw: Any, prefix: str | None = None, case=None) -> dict[str, float]:
    """Validate one mechanism's parameter mapping (units, ranges) → SI dict with defaults filled."""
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


FAST_ONLY_CHOICES = ("refuse", "ignore")


@dataclass(frozen=True)
class ChainPlan:
    """A case's mechanisms as the solver chain runs them: the active ones with their parameters (SI), and
    the fast-only ones left out on request (``pwf run --fast-only-mechanisms ignore``)."""

    active: tuple[tuple[Mechanism, dict[str, float]], ...]
    left_out: tuple[str, ...] = ()

    def at(self, hook: str) -> list[tuple[Mechanism, dict[str, float]]]:
        """The active mechanisms that implement ``hook``, in the case's order (always-on ones first)."""
        return [(m, p) for m, p in self.active if hook in m.chain_hooks]

    def acting_on(self, hook_names: tuple[str, ...]) -> dict[str, dict[str, float]]:
        """``{name: params}`` of the mechanisms acting through any of ``hook_names``: part of the keys of
        the stages those hooks change, so that a changed mechanism reruns exactly those stages."""
        return {m.name: dict(p) for m, p in self.active if set(m.chain_hooks) & set(hook_names)}

    def apply_to_case(self, case):
        """The case with every active mechanism's case and material hooks applied, in order."""
        for mech, params in self.active:
            if {hooks.CASE, hooks.MATERIAL} & set(mech.chain_hooks):
                case = mech.apply_to_case(case, params)
        return case

    def record(self) -> dict[str, Any]:
        """What the run applied and what it left out (written with the results)."""
        return {"applied": {m.name: {"hooks": list(m.chain_hooks), "parameters": dict(p)} for m, p in self.active},
                "left_out": list(self.left_out)}


def not_in_chain_message(name: str) -> str:
    """The one line that refuses a case naming a mechanism the solver chain does not represent."""
    return (f"mechanisms.{name}: not in the solver chain yet; pwf compare/diagnose use it at --fidelity fast "
            f"(pwf run --fast-only-mechanisms ignore runs the chain without it and records that)")


def chain_plan(case, fast_only: str = "refuse", mechanisms=None) -> ChainPlan:
    """The plan for running ``case`` through the solver chain, checked before any solver starts.

    ``mechanisms``: ``[(mechanism, params_SI), ...]`` to use instead of the case's own section (the evidence
    loop's fitted models). Raises :class:`~proppant_wf.errors.CaseError` (one line) for a mechanism the chain
    cannot run, unless ``fast_only == "ignore"``, which leaves it out and records its name.
    """
    if fast_only not in FAST_ONLY_CHOICES:
        raise CaseError(f"--fast-only-mechanisms: {fast_only!r} is not allowed; "
                        f"allowed: {', '.join(FAST_ONLY_CHOICES)}")
    chosen = resolve(case) if mechanisms is None else list(mechanisms)
    active, left_out = [], []
    for mech, params in chosen:
        if in_solver_chain(mech):
            active.append((mech, params))
        elif fast_only == "ignore":
            left_out.append(mech.name)
        else:
            raise CaseError(not_in_chain_message(mech.name))
    # rough faces (surface:, plate_faces hooks) run between rigid and coupled FE plates alike (chain/coupling.py)
    return ChainPlan(tuple(active), tuple(left_out))
