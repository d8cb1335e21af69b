"""``--fidelity corrected``: the fast model corrected by solver-chain runs, with a model-discrepancy term.

The fast model is cheap and smooth in its parameters; the chain is what the project trusts. For each series,
the chain runs the study's model at an *anchor* (the model's parameters, snapped to a lattice) and gives an
additive correction of the fast model at the series' measurement points (a zeroth-order additive correction,
in the sense of Dakota's hierarchical surrogates)::

    width(theta)  = width_fast(theta) + [width_chain(anchor) - width_fast(anchor)]
    ln K(theta)   = ln K_fast(theta)  + [ln K_chain(anchor)  - ln K_fast(anchor)]

Once the anchor has moved, the correction is first order: interpolated (or extrapolated by up to a step)
along the segment to the nearest other anchor of the same mechanisms (:meth:`CorrectedModel.secant`), so
that the corrected model follows the chain's own response to the parameter where the fast model's differs
(crushing: the fast law breaks too few grains at high pressure). The pack draws are the same at every
anchor (common random numbers), so the difference between two anchors is smooth.

The chain's value at the anchor is the mean over ``pack_seeds`` draws of the pack (``dem.seed``): a
small-plate pack is one draw of many, and its draw moves the width and, more, the conductivity - mostly as a
shift of the whole curve (measured on 4 x 4 mm plates: widths 745 and 762 um at 6.9 MPa, conductivities
2433 and 3111 mD*ft, for two draws). The spread over the draws is the correction's own uncertainty, a
covariance over each series' points: an ``offset`` variance (the same for every point of a series) plus a
``point`` variance, both pooled over the study's distinct packs (:class:`DrawSpread`, :func:`pack_key`),
times ``1 + 1/n`` for ``n`` draws (the specimen measured is one more draw about the mean of ``n``; for a
laboratory cell much larger than the model's plates this overstates the term and the misfit comes out low),
each widened to the Student-t predictive variance of its degrees of freedom (two draws can both fall on one
side). It is added to the measurements' covariance in the likelihood
(:func:`proppant_wf.evidence.calibrate.series_residuals`). One draw gives no spread: the term is then zero, and
the result says so.

**Trust region.** A fit with the correction of one anchor is trusted within that anchor's lattice cell:
each fitted coordinate (in its fit scale, log for log-uniform priors) is snapped to the nearest multiple of
``TRUST_CELL`` of its prior range. A fit that ends in another cell moves the anchor there (new chain runs)
and is fitted again, up to ``MAX_REFRESH`` times; fits that end in the same cell share one anchor, and so
its chain runs (the run cache serves them). Every anchor's chain runs count against ``max_runs``
(``--max-solver-runs``), cached or not, so a rerun on a warm cache makes the same choices; an anchor that
does not fit in what is left is not run, and the fit says that its correction stayed behind.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np

from proppant_wf import mechanisms as mech_mod
from proppant_wf.evidence import calibrate
from proppant_wf.evidence import diagnose as diagnose_mod
from proppant_wf.evidence.full import ChainPredictor, count_runs, summary
from proppant_wf.evidence.measurements import FREE_PARAMETERS, Series, Study, StudyError
from proppant_wf.models.prediction import Prediction
from proppant_wf.workflow import pipeline
from proppant_wf.workflow.workspace import data_hash

#: a lattice cell of the trust region: this fraction of each fitted coordinate's prior range
TRUST_CELL = 0.04
MAX_REFRESH = 3
DEFAULT_PACK_SEEDS = 3
#: below this many degrees of freedom of the pooled spread, the report asks for more pack draws
MIN_SPREAD_DOF = 3
DEFAULT_MAX_RUNS = 400
Model = tuple[dict[str, dict[str, float]], dict[str, float]]


@dataclasses.dataclass
class Correction:
    """The chain-minus-fast correction of one series at one anchor, at the series' points, and its
    covariance over those points (the pack-draw term)."""

    width: np.ndarray  # m
    log_conductivity: np.ndarray  # 1
    width_covariance: np.ndarray  # m^2
    log_conductivity_covariance: np.ndarray  # 1


@dataclasses.dataclass
class DrawSpread:
    """The pack-draw spread of one quantity, pooled over series: a shift of the whole curve (``offset``) and
    a scatter about it (``point``), as sums of squares and their degrees of freedom."""

    offset_ss: float = 0.0
    offset_dof: int = 0
    point_ss: float = 0.0
    point_dof: int = 0
    points: int = 0  # points per series, summed over the series that gave an offset (for the offset's bias)
    series: int = 0

    def add(self, values: np.ndarray) -> None:
        """Add one series' chain values (draws x points); points the chain left NaN are skipped."""
        v = values[:, np.all(np.isfinite(values), axis=0)]
        n, m = v.shape
        if n < 2 or m == 0:
            return
        e = v - v.mean(axis=0)
        offsets = e.mean(axis=1)
        self.offset_ss += float(offsets @ offsets)
        self.offset_dof += n - 1
        self.point_ss += float(np.sum((e - offsets[:, None]) ** 2))
        self.point_dof += (n - 1) * (m - 1)
        self.points += m
        self.series += 1

    def variances(self) -> tuple[float, float]:
        """(offset, point) variances of one draw: the scatter's from its sum of squares; the offset's from
        the offsets' less the scatter's share in them (a series mean of m points carries point / m)."""
        point = self.point_ss / self.point_dof if self.point_dof else 0.0
        if not self.offset_dof:
            return 0.0, point
        mean_m = self.points / self.series
        return max(0.0, self.offset_ss / self.offset_dof - point / mean_m), point

    def covariance(self, points: int, draws: int) -> np.ndarray:
        """The term over ``points`` points of a series: the variance of one more draw about the mean of
        ``draws`` (``1 + 1/draws``), each component widened to the Student-t predictive variance of its
        degrees of freedom (:func:`t_factor`): a spread measured from a few draws may be too small."""
        offset, point = self.variances()
        return (1.0 + 1.0 / draws) * (t_factor(self.offset_dof) * offset * np.ones((points, points))
                                      + t_factor(self.point_dof) * point * np.eye(points))


def pack_key(case: Any) -> str:
    """What makes a series' pack draws its own: the pack stage's inputs (grains, concentration, plates, seed).
    Series that differ only in the rock, a soak or a hold time are the same specimens, whose draws move them
    together."""
    return data_hash(pipeline.pack_inputs(case))


def t_factor(dof: int) -> float:
    """nu / (nu - 2): the variance of a Student-t of ``nu`` degrees of freedom over its scale squared, the
    predictive variance of a draw whose variance was estimated with ``nu`` degrees of freedom; 3 (that of
    nu = 3) below 3, where the t's variance is infinite (the report asks for more pack draws)."""
    return dof / (dof - 2.0) if dof >= 3 else 3.0


def coordinates(study: Study, mechs: dict[str, dict[str, float]], scales: dict[str, float]) -> list[tuple]:
    """The model's fitted coordinates as the fits see them (:func:`calibrate.fit_spaces`): (key, value, lo,
    hi, log) of each mechanism's fitted parameters and of the study's free scales."""
    out = []
    for key, name, pname, lo, hi, log in calibrate.fit_spaces(study, mechs, sorted(mechs)):
        value = scales.get(pname, FREE_PARAMETERS[pname][1]) if name is None else \
            mechs[name].get(pname, mech_mod.get(name).parameter(pname).default)
        out.append((key, float(value), lo, hi, log))
    return out


def _fit_scale(coords: list[tuple]) -> np.ndarray:
    """The coordinates' values in their fit scale (log for log-uniform priors), in units of a lattice cell."""
    out = []
    for _name, value, lo, hi, log in coords:
        f = math.log if log else float
        out.append((f(max(value, lo)) if log else value) / (TRUST_CELL * (f(hi) - f(lo))))
    return np.array(out)


def snap(study: Study, model: Model) -> tuple[tuple, Model]:
    """The anchor of a model: (its key, the model with every fitted coordinate on the trust-region lattice)."""
    mechs = {k: dict(v) for k, v in model[0].items()}
    scales = dict(model[1])
    key = []
    for name, value, lo, hi, log in coordinates(study, mechs, scales):
        f = math.log if log else float
        x, a, b = f(max(value, lo) if log else value), f(lo), f(hi)
        step = TRUST_CELL * (b - a)
        cell = round((min(max(x, a), b) - a) / step)
        v = a + cell * step
        v = min(max(math.exp(v) if log else v, lo), hi)
        key.append((name, cell))
        if "." in name:
            mech, prm = name.split(".", 1)
            mechs[mech][prm] = v
        else:
            scales[name] = v
    return (tuple(sorted(mechs)), tuple(key)), (mechs, scales)


class CorrectedModel:
    """Predictions of the fast model corrected at the current anchor (``__call__`` as the fast predictor);
    :meth:`fit` moves the anchor with the fit (the trust region)."""

    fidelity = "corrected"

    def __init__(self, study: Study, runs: Path | None = None, progress: pipeline.Progress | None = None,
                 max_runs: int = DEFAULT_MAX_RUNS, pack_seeds: int = DEFAULT_PACK_SEEDS) -> None:
        if isinstance(pack_seeds, bool) or not isinstance(pack_seeds, int) or not 1 <= pack_seeds <= 16:
            raise StudyError(f"--pack-seeds: {pack_seeds!r} is out of range; allowed integers 1 to 16")
        self.study = study
        self.chain = ChainPredictor(study, runs, progress)
        self.max_runs = max_runs
        self.pack_seeds = pack_seeds
        self.runs_used = 0
        self.anchors: dict[tuple, dict[str, Correction]] = {}
        self.anchor_models: dict[tuple, Model] = {}
        self.spreads: list[tuple[DrawSpread, DrawSpread]] = []  # (width, ln K) of each anchor, in order
        self.current: tuple | None = None

    # -- anchors --------------------------------------------------------------------------------------------
    def cost(self, model: Model) -> int:
        """Solver runs an anchor at ``model`` takes (every series, every pack draw)."""
        return count_runs(self.study, [model]) * self.pack_seeds

    def anchor(self, model: Model) -> bool:
        """Make the anchor of ``model`` current, running the chain there if it is new; False (the anchor
        unchanged) when its runs do not fit in the budget left."""
        key, snapped = snap(self.study, model)
        if key not in self.anchors:
            need = self.cost(snapped)
            if self.runs_used + need > self.max_runs:
                if self.current is None:
                    raise StudyError(f"--fidelity corrected: the first correction needs {need} solver runs "
                                     f"({self.pack_seeds} pack draws of {len(self.study.series)} series); the "
                                     f"limit is {self.max_runs} (raise it with --max-solver-runs)")
                return False
            self.runs_used += need
            self.anchors[key] = self._corrections(snapped)
            self.anchor_models[key] = snapped
        self.current = key
        return True

    def _corrections(self, model: Model) -> dict[str, Correction]:
        """Every series' correction at ``model``: the chain over the pack draws (the case's ``dem.seed`` and
        the next ones), the spread pooled over the series."""
        width, log_k = DrawSpread(), DrawSpread()
        runs, packs = {}, {}
        for s in self.study.series:
            chain = [self.chain(s, *model, seed=s.case.dem.seed + i) for i in range(self.pack_seeds)]
            w = np.array([c.width for c in chain])
            lk = np.log(np.array([c.conductivity for c in chain]))
            group = packs.setdefault(pack_key(s.case), {})
            group.setdefault(w.tobytes(), (w, lk))  # a series whose case is another's (the stage cache ran it
            runs[s.name] = (calibrate.predict_series(s, *model), w, lk)  # once) adds nothing about the spread
        for group in packs.values():  # series on the same packs shift together: one draw's offset, not several
            width.add(np.hstack([w for w, _ in group.values()]))
            log_k.add(np.hstack([lk for _, lk in group.values()]))
        n = self.pack_seeds
        self.spreads.append((width, log_k))
        return {name: Correction(width=w.mean(axis=0) - fast.width,
                                 log_conductivity=lk.mean(axis=0) - np.log(fast.conductivity),
                                 width_covariance=width.covariance(w.shape[1], n),
                                 log_conductivity_covariance=log_k.covariance(w.shape[1], n))
                for name, (fast, w, lk) in runs.items()}

    def __call__(self, series: Series, mechs: dict[str, dict[str, float]],
                 scales: dict[str, float] | None = None) -> Prediction:
        if self.current is None:
            self.anchor((mechs, scales or {}))
        c = self.anchors[self.current][series.name]
        dw, dlk = c.width, c.log_conductivity
        secant = self.secant((mechs, scales or {}))
        if secant is not None:  # first order: the chain's own slope between two anchors, not the fast model's
            other, t = secant
            dw = dw + t * (other[series.name].width - c.width)
            dlk = dlk + t * (other[series.name].log_conductivity - c.log_conductivity)
        fast = calibrate.predict_series(series, mechs, scales)
        return dataclasses.replace(fast, fidelity="corrected", width=fast.width + dw,
                                   conductivity=fast.conductivity * np.exp(dlk),
                                   width_covariance=c.width_covariance,
                                   log_conductivity_covariance=c.log_conductivity_covariance,
                                   run={"anchor": self.describe(self.current)})

    def secant(self, model: Model) -> tuple[dict[str, Correction], float] | None:
        """The first-order term at ``model``: (the nearest other anchor of the same mechanisms, the position
        ``t`` of the model along the segment from the current anchor to it, ``t`` in [-1, 2]); None before
        the anchor has moved. The correction is then interpolated (or extrapolated a step) along that
        segment, so that the corrected model follows the chain's response to the parameter where the fast
        model's differs (a secant estimate of the first-order correction)."""
        here = self.anchor_models[self.current]
        others = [k for k in self.anchors if k != self.current and k[0] == self.current[0]]
        if not others or tuple(sorted(model[0])) != self.current[0]:  # (a candidate on the model without it)
            return None
        x0 = _fit_scale(coordinates(self.study, *here))
        x = _fit_scale(coordinates(self.study, *model)) - x0
        near = min(others, key=lambda k: float(np.sum((_fit_scale(coordinates(self.study, *self.anchor_models[k]))
                                                       - x0) ** 2)))
        step = _fit_scale(coordinates(self.study, *self.anchor_models[near])) - x0
        t = float(x @ step / (step @ step)) if step @ step > 0 else 0.0
        return self.anchors[near], min(max(t, -1.0), 2.0)

    def describe(self, key: tuple) -> str:
        """An anchor in words: its model's fitted values."""
        mechs, scales = self.anchor_models[key]
        coords = coordinates(self.study, mechs, scales)
        names = "+".join(["embedment", *key[0]])
        return names + "".join(f", {k} = {v:.4g}" for k, v, *_ in coords)

    # -- fits ------------------------------------------------------------------------------------------------
    def fit(self, study: Study, mechs: dict[str, dict[str, float]], scales: dict[str, float],
            fit_names: list[str]) -> calibrate.FitResult:
        """:func:`calibrate.fit` with the correction anchored at the model given, then moved to the fit's own
        lattice cell until the fit stays in its anchor's cell (or ``MAX_REFRESH`` moves, or the budget).

        A move is accepted only when the chain itself fits better there (the misfit at the new anchor, where
        the corrected model is the chain, is below the best anchor's so far); a rejected move goes back to
        the best anchor and refits, the rejected one now informing the first-order term (trust-region model
        management: a step that the chain does not confirm is not taken)."""
        self.anchor((mechs, scales))
        best = (self.chain_misfit(study), self.current)
        res = calibrate.fit(study, mechs, scales, fit_names, predict=self)
        own = tuple(sorted(res.mechanisms))  # the fitted model's mechanisms (a candidate's included)
        for _ in range(MAX_REFRESH):
            key, _snapped = snap(study, (res.mechanisms, res.scales))
            if key == self.current:
                break
            if key in self.anchors:  # back to a cell already run: use the best anchor and stop
                if self.current != best[1]:  # (after a refused move the fit at the best one is already done)
                    res = self._refit_at(best[1], study, mechs, scales, fit_names)
                break
            if not self.anchor((res.mechanisms, res.scales)):
                res.notes.append(f"the correction stayed at {self.describe(self.current)}: the fit's own anchor "
                                 f"needs more than the {self.max_runs - self.runs_used} solver runs left")
                break
            misfit = self.chain_misfit(study)
            if misfit > best[0]:
                note = (f"the move to {self.describe(key)} was not taken: the chain's chi2 there is "
                        f"{misfit:.4g}, against {best[0]:.4g}")
                if best[1][0] != own:  # the chain never confirmed the added mechanism: judge it where it was run
                    res = self._refit_at(key, study, mechs, scales, fit_names)
                    res.notes.append(note.replace("was not taken", "is where the chain judged the fit"))
                    break
                res = self._refit_at(best[1], study, mechs, scales, fit_names)
                res.notes.append(note)
                continue
            best = (misfit, key)
            res = calibrate.fit(study, mechs, scales, fit_names, predict=self)
        else:
            if snap(study, (res.mechanisms, res.scales))[0] != self.current:
                res.notes.append(f"the fit had not settled in its anchor's cell after {MAX_REFRESH} moves")
        res.notes.insert(0, f"corrected at {self.describe(self.current)}")
        return res

    def chain_misfit(self, study: Study) -> float:
        """chi2 of the current anchor's own model, where the corrected model is the chain (the draws' mean)."""
        r = calibrate.residuals(study, *self.anchor_models[self.current], self)
        return float(r @ r)

    def _refit_at(self, key: tuple, study: Study, mechs, scales, fit_names) -> calibrate.FitResult:
        """:func:`calibrate.fit` with the correction of anchor ``key``."""
        self.current = key
        return calibrate.fit(study, mechs, scales, fit_names, predict=self)

    def fixed_fit(self, study: Study, mechs: dict[str, dict[str, float]], scales: dict[str, float],
                  fit_names: list[str]) -> calibrate.FitResult:
        """:func:`calibrate.fit` with the correction of the model given (a candidate's first ranking)."""
        self.anchor((mechs, scales))
        res = calibrate.fit(study, mechs, scales, fit_names, predict=self)
        res.notes.append(f"corrected at {self.describe(self.current)} (the model without the candidate)")
        return res

    def report(self) -> dict[str, Any]:
        """What the chain did for the correction: runs, anchors and the pack draws."""
        out = summary(self.chain.log)
        out |= {"fidelity": "corrected", "pack_seeds": self.pack_seeds, "solver_runs_counted": self.runs_used,
                "max_solver_runs": self.max_runs, "anchors": [self.describe(k) for k in self.anchors]}
        out["pack_draw_spread"] = [_spread_words(w, k) for w, k in self.spreads]
        if self.pack_seeds < 2:
            out["fast_model_only"] = [*out["fast_model_only"], "one pack draw: the correction's own uncertainty "
                                      "is not estimated (zero)"]
        elif any(w.offset_dof < MIN_SPREAD_DOF for w, _ in self.spreads):
            out["fast_model_only"] = [*out["fast_model_only"], f"the pack-draw spread rests on fewer than "
                                      f"{MIN_SPREAD_DOF} degrees of freedom: raise --pack-seeds"]
        return out


def _spread_words(width: DrawSpread, log_k: DrawSpread) -> dict[str, Any]:
    """One anchor's pooled pack-draw spread for the JSON and the report (um, and relative for k)."""
    (wo, wp), (ko, kp) = width.variances(), log_k.variances()
    return {"width_offset_um": math.sqrt(wo) * 1e6, "width_point_um": math.sqrt(wp) * 1e6,
            "log_conductivity_offset": math.sqrt(ko), "log_conductivity_point": math.sqrt(kp),
            "offset_dof": width.offset_dof, "point_dof": width.point_dof}


def diagnose(study: Study, model: CorrectedModel, candidates: list[str] | None = None) -> dict[str, Any]:
    """:func:`proppant_wf.evidence.diagnose.diagnose` on the corrected model: every candidate ranked with the
    correction of the model without it, each warranted one refitted with its own anchor before the verdict."""
    result = diagnose_mod.diagnose(study, candidates, fit_fn=model.fixed_fit, refit=model.fit)
    result["corrected"] = model.report()
    return result


def compare(study: Study, model: CorrectedModel) -> dict[str, Any]:
    """:func:`proppant_wf.evidence.compare.compare` of the study's current model on the corrected model."""
    from proppant_wf.evidence import compare as compare_mod

    mechs, scales, _ = calibrate.model_state(study)
    model.anchor((mechs, scales))
    result = compare_mod.compare(study, mechs, scales, predict=model)
    return result | {"fidelity": "corrected", "solver_chain": model.report()}


def calibrate_study(study: Study, add: str, model: CorrectedModel, write: bool = True):
    """``pwf calibrate --add`` on the corrected model (the ledger entry says so)."""
    return calibrate.calibrate(study, add, write=write, fit_fn=model.fit, fidelity="corrected")
