"""The paper's conclusions as trend checks on a figure's collected table (pure functions, SI records).

Each check reads the :class:`Record` rows of one figure's sweep and returns a :class:`Check`: passed or not,
an effect size (a plain number whose meaning the check's ``effect`` text states) and one line of detail.
The trends are read at the highest closure pressure of the table, where the paper's figures separate most.
A check whose series are missing from the table is "not run" (``passed is None``), never passed.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

GPA = 1e9
#: The paper's modulus where embedment "gradually reached stable values" (Fig. 16, conclusion 3).
FLAT_ABOVE = 5 * GPA


@dataclass(frozen=True)
class Record:
    """One (point, closure pressure) of a figure's sweep, SI units (NaN where the run has no such value)."""

    series: str
    rock_modulus: float  # Pa
    closure_pressure: float  # Pa
    width: float  # m, the aperture face to face
    width_reduction: float  # fraction of the initial width
    embedment_depth: float  # m
    embedment_ratio: float  # embedment depth / initial width
    conductivity: float  # m^3 (k w)
    crushed_fraction: float  # crushed grains / grains


@dataclass(frozen=True)
class Check:
    """The verdict of one conclusion on one table."""

    name: str
    conclusion: str  # the paper's statement, shortened
    passed: bool | None  # None: the table lacks the series the check needs
    effect: float  # NaN when not run
    effect_meaning: str
    detail: str


def _top(records: Sequence[Record]) -> list[Record]:
    """The rows at the table's highest closure pressure."""
    if not records:
        return []
    p = max(r.closure_pressure for r in records)
    return [r for r in records if r.closure_pressure == p]


def _series(rows: Sequence[Record], name: str) -> list[Record]:
    return sorted((r for r in rows if r.series == name), key=lambda r: r.rock_modulus)


def _value(rows: Sequence[Record], series: str, modulus: float, field: str) -> float:
    """``field`` of ``series`` at ``modulus`` (NaN if absent)."""
    for r in rows:
        if r.series == series and math.isclose(r.rock_modulus, modulus, rel_tol=1e-6):
            return float(getattr(r, field))
    return math.nan


def _not_run(name: str, conclusion: str, meaning: str, why: str) -> Check:
    return Check(name, conclusion, None, math.nan, meaning, f"not run: {why}")


def _verdict(name: str, conclusion: str, ok: bool, effect: float, meaning: str, detail: str) -> Check:
    """A check whose effect is not finite has not shown its trend: it fails."""
    return Check(name, conclusion, bool(ok and math.isfinite(effect)), effect, meaning, detail)


def embedment_falls_with_modulus(records: Sequence[Record], series: str = "monolayer") -> Check:
    """Conclusion 3: embedment depth falls as the rock stiffens (every pressure of ``series``)."""
    name, text = "embedment_falls_with_modulus", "embedment depth falls with the rock's Young's modulus"
    meaning = "embedment at the softest rock / at the stiffest, highest pressure"
    rows = [r for r in records if r.series == series]
    moduli = sorted({r.rock_modulus for r in rows})
    if len(moduli) < 2:
        return _not_run(name, text, meaning, f"series {series!r} needs two rock moduli")
    falls = []
    for p in sorted({r.closure_pressure for r in rows}):
        at_p = [r for r in rows if r.closure_pressure == p]
        falls.append(_value(at_p, series, moduli[0], "embedment_depth")
                     > _value(at_p, series, moduli[-1], "embedment_depth"))
    top = _top(rows)
    effect = _value(top, series, moduli[0], "embedment_depth") / _value(top, series, moduli[-1], "embedment_depth")
    return _verdict(name, text, all(falls), effect, meaning,
                    f"falls at {sum(falls)} of {len(falls)} pressures ({series})")


def embedment_flattens_above_5_gpa(records: Sequence[Record], series: str = "monolayer") -> Check:
    """Conclusion 3: most of the fall of embedment happens below 5 GPa (stable values above it)."""
    name, text = "embedment_flattens_above_5_gpa", "above 5 GPa embedment is alleviated and nearly stable"
    meaning = "share of the embedment fall (softest to stiffest rock) that happens below 5 GPa"
    top = _top([r for r in records if r.series == series])
    moduli = sorted({r.rock_modulus for r in top})
    if len(moduli) < 3 or not moduli[0] < FLAT_ABOVE < moduli[-1]:
        return _not_run(name, text, meaning, f"series {series!r} needs moduli below, at and above 5 GPa")
    mid = min(moduli, key=lambda e: abs(math.log(e / FLAT_ABOVE)))
    soft, at5, stiff = (_value(top, series, e, "embedment_depth") for e in (moduli[0], mid, moduli[-1]))
    total = soft - stiff
    share = (soft - at5) / total if total > 0 else math.nan
    return _verdict(name, text, share > 0.5, share, meaning,
                    f"{soft * 1e3:.4g} mm at {moduli[0] / GPA:g} GPa, {at5 * 1e3:.4g} mm at {mid / GPA:g} GPa, "
                    f"{stiff * 1e3:.4g} mm at {moduli[-1] / GPA:g} GPa")


def _softest_against(records: Sequence[Record], base: str, others: Sequence[str]
                     ) -> tuple[list[Record], list[str], float] | None:
    """The highest pressure's rows, the ``others`` series present there and the softest rock of ``base``; None
    when ``base`` or all ``others`` are missing (the check cannot run)."""
    top = _top(records)
    present = [m for m in others if _series(top, m)]
    if not _series(top, base) or not present:
        return None
    return top, present, min(r.rock_modulus for r in _series(top, base))


def layers_keep_conductivity(records: Sequence[Record], mono: str = "monolayer",
                             multi: Sequence[str] = ("two_layers", "three_layers")) -> Check:
    """Conclusion 4: on the softest rock, two or more layers keep more conductivity and width than one."""
    name, text = "layers_keep_conductivity", "two or more layers keep the conductivity on softened rock"
    meaning = "smallest conductivity of a multilayer / monolayer conductivity, softest rock, highest pressure"
    found = _softest_against(records, mono, multi)
    if found is None:
        return _not_run(name, text, meaning, f"needs series {mono!r} and one of {', '.join(multi)}")
    top, present, soft = found
    k1, w1 = _value(top, mono, soft, "conductivity"), _value(top, mono, soft, "width_reduction")
    ratios = [_value(top, m, soft, "conductivity") / k1 for m in present]
    narrower = [_value(top, m, soft, "width_reduction") < w1 for m in present]
    effect = min(ratios)
    return _verdict(name, text, effect > 1.0 and all(narrower), effect, meaning,
                    f"at {soft / GPA:g} GPa: " + ", ".join(f"{m} x{q:.3g}" for m, q in zip(present, ratios,
                                                                                           strict=True))
                    + f"; width reduction below the monolayer's in {sum(narrower)} of {len(present)}")


def _retained(rows: Sequence[Record], series: str) -> float:
    """Conductivity on the softest rock / on the stiffest (1: insensitive to the modulus)."""
    s = _series(rows, series)
    return s[0].conductivity / s[-1].conductivity if len(s) >= 2 else math.nan


def large_grains_more_sensitive(records: Sequence[Record], large: str = "mesh_20_40",
                                small: Sequence[str] = ("mesh_40_70", "mesh_100")) -> Check:
    """Conclusion 5: the conductivity of large grains changes more with the rock's modulus than of small."""
    name, text = "large_grains_more_sensitive", "large grains are more sensitive to the rock's modulus"
    meaning = "retained conductivity (softest/stiffest rock) of the smallest grains / of 20/40, highest pressure"
    top = _top(records)
    present = [s for s in small if len(_series(top, s)) >= 2]
    if len(_series(top, large)) < 2 or not present:
        return _not_run(name, text, meaning, f"needs {large!r} and one of {', '.join(small)} at two moduli")
    kept_large = _retained(top, large)
    ratios = [_retained(top, s) / kept_large for s in present]
    return _verdict(name, text, min(ratios) > 1.0, min(ratios), meaning,
                    f"{large} keeps {kept_large:.3g}; " + ", ".join(
                        f"{s} {_retained(top, s):.3g}" for s in present))


def small_grains_keep_width(records: Sequence[Record], large: str = "mesh_20_40",
                            small: Sequence[str] = ("mesh_40_70", "mesh_100")) -> Check:
    """Conclusion 5 (Fig. 19a): on the softest rock, smaller grains lose less of the fracture width."""
    name, text = "small_grains_keep_width", "40/70 and 100 mesh keep the fracture (smaller width reduction)"
    meaning = "width reduction of 20/40 minus the largest of the smaller meshes, softest rock, highest pressure"
    found = _softest_against(records, large, small)
    if found is None:
        return _not_run(name, text, meaning, f"needs {large!r} and one of {', '.join(small)}")
    top, present, soft = found
    big = _value(top, large, soft, "width_reduction")
    others = [_value(top, s, soft, "width_reduction") for s in present]
    effect = big - max(others)
    return _verdict(name, text, effect > 0, effect, meaning,
                    f"at {soft / GPA:g} GPa: {large} {big:.3f}, " + ", ".join(
                        f"{s} {w:.3f}" for s, w in zip(present, others, strict=True)))


def distribution_matters_less_on_stiff_rock(records: Sequence[Record], first: str = "homogeneous",
                                            second: str = "ceramic_distribution") -> Check:
    """Conclusion 6: the conductivity difference between size distributions is smaller on stiff rock."""
    name, text = "distribution_matters_less_on_stiff_rock", "on stiff rock the size distribution matters less"
    meaning = "relative conductivity difference of the distributions on the softest rock minus on the stiffest"
    top = _top(records)
    a, b = _series(top, first), _series(top, second)
    moduli = sorted({r.rock_modulus for r in a} & {r.rock_modulus for r in b})
    if len(moduli) < 2:
        return _not_run(name, text, meaning, f"needs {first!r} and {second!r} at two common moduli")

    def gap(e: float) -> float:
        ka, kb = _value(top, first, e, "conductivity"), _value(top, second, e, "conductivity")
        return abs(ka - kb) / (0.5 * (ka + kb))

    soft, stiff = gap(moduli[0]), gap(moduli[-1])
    return _verdict(name, text, stiff < soft, soft - stiff, meaning,
                    f"difference {soft:.1%} at {moduli[0] / GPA:g} GPa, {stiff:.1%} at {moduli[-1] / GPA:g} GPa")


def rough_faces_keep_monolayer(records: Sequence[Record], rough: str = "ceramic_shale_rough",
                               smooth: str = "ceramic_shale_smooth") -> Check:
    """Conclusion 2: a monolayer between rough faces stays wider and more conductive than between smooth."""
    name, text = "rough_faces_keep_monolayer", "rough faces keep a monolayer wider and more conductive"
    meaning = "conductivity rough / smooth, highest pressure"
    top = _top(records)
    r, s = _series(top, rough), _series(top, smooth)
    if not r or not s:
        return _not_run(name, text, meaning, f"needs series {rough!r} and {smooth!r}")
    ratio = r[0].conductivity / s[0].conductivity
    return _verdict(name, text, ratio > 1.0 and r[0].width > s[0].width, ratio, meaning,
                    f"width {r[0].width * 1e3:.4g} mm rough, {s[0].width * 1e3:.4g} mm smooth")


def long_soaking_costs_conductivity(records: Sequence[Record],
                                    pairs: Sequence[tuple[str, str]] = (
                                        ("ceramic_sandstone_2h", "ceramic_sandstone_21d"),
                                        ("sand_sandstone_2h", "sand_sandstone_21d"))) -> Check:
    """Conclusion 1: 21 days of soaking cost a monolayer most (over half) of its 2 h conductivity."""
    name, text = "long_soaking_costs_conductivity", "long soaking costs most of a monolayer's conductivity"
    meaning = "smallest fraction of the 2 h conductivity lost after 21 d, highest pressure"
    top = _top(records)
    found = [(a, b) for a, b in pairs if _series(top, a) and _series(top, b)]
    if not found:
        return _not_run(name, text, meaning, "needs a 2 h and a 21 d series of one proppant")
    losses = [1.0 - _series(top, b)[0].conductivity / _series(top, a)[0].conductivity for a, b in found]
    return _verdict(name, text, min(losses) > 0.5, min(losses), meaning,
                    ", ".join(f"{a.split('_')[0]} loses {loss:.0%}" for (a, _), loss in zip(found, losses,
                                                                                         strict=True)))


def crushing_starts_between(records: Sequence[Record], series: str = "sand_20_40") -> Check:
    """Fig. 22-23: no sand grain crushes at the lowest pressure; grains crush at the highest."""
    name, text = "crushing_onset", "sand crushes from about 4,000 psi (27.6 MPa), not at 1,000 psi"
    meaning = "crushed fraction at the highest pressure (softest rock)"
    rows = [r for r in records if r.series == series]
    if len({r.closure_pressure for r in rows}) < 2:
        return _not_run(name, text, meaning, f"series {series!r} needs two closure pressures")
    low = min(r.closure_pressure for r in rows)
    soft = min(r.rock_modulus for r in rows)
    first = [r.crushed_fraction for r in rows if r.closure_pressure == low and r.rock_modulus == soft][0]
    last = [r.crushed_fraction for r in _top(rows) if r.rock_modulus == soft][0]
    return _verdict(name, text, first == 0 and last > 0, last, meaning,
                    f"{first:.0%} crushed at {low / 1e6:g} MPa, {last:.0%} at the top pressure")


#: The checks of each figure (``pwf paper FIG --check``).
CHECKS: dict[str, tuple[Callable[[Sequence[Record]], Check], ...]] = {
    "fig11": (),
    "fig12_13": (long_soaking_costs_conductivity, rough_faces_keep_monolayer),
    "fig16_17": (embedment_falls_with_modulus, embedment_flattens_above_5_gpa, layers_keep_conductivity),
    "fig18_19": (large_grains_more_sensitive, small_grains_keep_width),
    "fig20_21": (distribution_matters_less_on_stiff_rock,),
    "fig23": (crushing_starts_between,
              lambda rows: layers_keep_conductivity(rows, "sand_20_40", ("two_layers",))),
}


def run_checks(figure: str, records: Sequence[Record]) -> list[Check]:
    """Every check of ``figure`` on ``records``."""
    return [check(records) for check in CHECKS[figure]]
