"""Plastic rock plates: a Drucker–Prager cone with a tension cut-off, matched to the rock's Mohr–Coulomb parameters
(paper Table 2: cohesion, friction angle, tensile strength), solved on the dolfinx plate of ``chain/rock.py``.

Criterion (``docs/rock.md``, "Plasticity"): the compression cone ``q + alpha sigma_m <= k``
(:func:`proppant_wf.physics.mohr_coulomb.compression_cone`; it has Mohr–Coulomb's unconfined strength and, for
phi = 0, is von Mises with ``q = 2c``) and a Rankine cut-off ``sigma_max <= tensile strength``. Perfect
plasticity with associated flow, so the backward-Euler return mapping is the closest point of the elastic domain
in the energy norm; for the intersection of the two surfaces that point comes from Dykstra's alternating
projections (exact in the limit, a few rounds in practice).

Algorithm: strains at the 2x2x2 Gauss points of the Q1 hexahedra, in the mean-dilatation (B-bar) form (the cell's
mean volumetric strain at every point: full integration locks under isochoric plastic flow and overestimates
limit loads); elastic predictor, numpy return mapping, internal forces assembled from the quadrature stresses;
modified Newton: the elastic B-bar stiffness, factorised once (MUMPS), corrects every iteration.

The state between load steps (closure pressures) is the plastic strain and the accumulated equivalent plastic
strain at every quadrature point; the stage writes it and takes it back (``initial_plastic_strain``,
``initial_equivalent_plastic_strain``), so plastic strain accumulates and unloading leaves it in place.

Imports numpy and the package's physics only at module level; dolfinx lazily, inside the solve (rock subprocess).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from proppant_wf.errors import RockInputError, RockStageError
from proppant_wf.physics.mohr_coulomb import compression_cone

#: rock-input keys of a plastic plate (all optional: without ``cohesion`` the plate is elastic)
INPUT_KEYS = ("cohesion", "friction_angle", "tensile_strength", "initial_plastic_strain",
              "initial_equivalent_plastic_strain")
TOLERANCE = 1e-7  # modified Newton: |residual| over the larger of the applied and the reaction forces
MAX_ITERATIONS = 600
STALL_WINDOW = 40  # iterations without halving the residual that end the modified Newton
ANDERSON_DEPTH = 6  # corrections the modified Newton's Anderson mixing remembers
_YIELD_TOL = 1e-9  # relative overshoot of a yield function that counts as yielding (round-off below it)
_DYKSTRA_ROUNDS = 5000  # cheap: principal stresses of the few corner points
_VOIGT = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))  # order of the 6 components (tensor, not engineering)
_QUADRATURE = {"quadrature_degree": 2, "quadrature_scheme": "default"}


# ----------------------------------------------------------------------------------------------------------
# the material and its return mapping (pure numpy)
# ----------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class DruckerPrager:
    """The plastic rock (SI; the friction angle in degrees, as in the case): the compression cone through the
    Mohr–Coulomb parameters and a Rankine tension cut-off (``math.inf``: none)."""

    cohesion: float
    friction_angle: float
    tensile_strength: float = math.inf

    @property
    def alpha(self) -> float:
        return compression_cone(self.cohesion, self.friction_angle)[0]

    @property
    def k(self) -> float:
        return compression_cone(self.cohesion, self.friction_angle)[1]


@dataclass(frozen=True)
class Elastic:
    """Isotropic elastic constants (Pa)."""

    youngs_modulus: float
    poisson_ratio: float

    @property
    def shear(self) -> float:
        return self.youngs_modulus / (2.0 * (1.0 + self.poisson_ratio))

    @property
    def bulk(self) -> float:
        return self.youngs_modulus / (3.0 * (1.0 - 2.0 * self.poisson_ratio))

    def stress(self, strain: np.ndarray) -> np.ndarray:
        """``C : eps`` for strains (n, 3, 3)."""
        tr = np.trace(strain, axis1=1, axis2=2)
        return 2.0 * self.shear * strain + ((self.bulk - 2.0 * self.shear / 3.0) * tr)[:, None, None] * np.eye(3)

    def strain(self, stress: np.ndarray) -> np.ndarray:
        """``C^-1 : sigma`` for stresses (n, 3, 3)."""
        e, nu = self.youngs_modulus, self.poisson_ratio
        tr = np.trace(stress, axis1=1, axis2=2)
        return (1.0 + nu) / e * stress - (nu / e * tr)[:, None, None] * np.eye(3)


def to_tensor(v: np.ndarray) -> np.ndarray:
    """(n, 6) components xx, yy, zz, xy, xz, yz -> symmetric (n, 3, 3)."""
    t = np.empty((len(v), 3, 3))
    for c, (i, j) in enumerate(_VOIGT):
        t[:, i, j] = t[:, j, i] = v[:, c]
    return t


def to_voigt(t: np.ndarray) -> np.ndarray:
    """Symmetric (n, 3, 3) -> (n, 6) components xx, yy, zz, xy, xz, yz."""
    return np.stack([t[:, i, j] for i, j in _VOIGT], axis=1)


def _cone_return(sm: np.ndarray, q: np.ndarray, rock: DruckerPrager, el: Elastic
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The closest point (energy norm) on the Drucker–Prager cone of stresses with mean stress ``sm`` and
    von Mises stress ``q``: radial return in the deviator with the matching volumetric return, or the apex.
    Returns the yielding points, the factor on their deviator and their new mean stress."""
    alpha, k, mu, kb = rock.alpha, rock.k, el.shear, el.bulk
    f = q + alpha * sm - k
    act = f > _YIELD_TOL * k
    dl = f / (3.0 * mu + kb * alpha**2)
    cone = q - 3.0 * mu * dl > 0.0  # else the apex (only with alpha > 0: at alpha = 0 the deviator stays > 0)
    scale = np.where(cone, 1.0 - 3.0 * mu * dl / np.maximum(q, 1e-300), 0.0)
    sm_new = np.where(cone, sm - kb * alpha * dl, k / max(alpha, 1e-300))
    return act, scale, sm_new


def _project_cone(sig: np.ndarray, rock: DruckerPrager, el: Elastic) -> np.ndarray:
    """:func:`_cone_return` of stress tensors (n, 3, 3)."""
    sm = np.trace(sig, axis1=1, axis2=2) / 3.0
    s = sig - sm[:, None, None] * np.eye(3)
    act, scale, sm_new = _cone_return(sm, np.sqrt(1.5 * np.einsum("nij,nij->n", s, s)), rock, el)
    out = sig.copy()
    out[act] = s[act] * scale[act, None, None] + sm_new[act, None, None] * np.eye(3)
    return out


def _cone_principal(x: np.ndarray, rock: DruckerPrager, el: Elastic) -> np.ndarray:
    """:func:`_cone_return` of principal stresses (n, 3) (the return is coaxial)."""
    sm = x.mean(axis=1)
    s = x - sm[:, None]
    act, scale, sm_new = _cone_return(sm, np.sqrt(1.5 * np.einsum("ni,ni->n", s, s)), rock, el)
    return np.where(act[:, None], s * scale[:, None] + sm_new[:, None], x)


def _compliance(el: Elastic) -> np.ndarray:
    """The elastic compliance in principal stresses (the energy norm's metric there)."""
    nu = el.poisson_ratio
    return (np.full((3, 3), -nu) + (1.0 + nu) * np.eye(3)) / el.youngs_modulus


def _tension_principal(x_star: np.ndarray, rock: DruckerPrager, el: Elastic) -> np.ndarray:
    """Closest point (energy norm) of principal stresses (n, 3) with every one <= the tensile strength: per
    active set (the largest, the two largest, all three at the strength), the free ones from the metric, the
    first set whose KKT conditions hold."""
    t = rock.tensile_strength
    if not math.isfinite(t):
        return x_star
    order = np.argsort(-x_star, axis=1)
    xd = np.take_along_axis(x_star, order, axis=1)  # descending
    comp = _compliance(el)
    x_new = xd.copy()
    tol = _YIELD_TOL * max(abs(t), rock.k)
    todo = xd[:, 0] > t + tol
    for n_active in (1, 2, 3):
        a, f = np.arange(n_active), np.arange(n_active, 3)
        cand = np.full_like(xd, t)
        if f.size:
            gain = -np.linalg.solve(comp[np.ix_(f, f)], comp[np.ix_(f, a)])
            cand[:, f] = xd[:, f] + np.einsum("na,fa->nf", t - xd[:, a], gain)
        lam = -np.einsum("nj,ij->ni", cand - xd, comp)[:, a]
        ok = todo & np.all(cand[:, f] <= t + tol, axis=1) & np.all(lam >= -tol / el.youngs_modulus, axis=1)
        x_new[ok] = cand[ok]
        todo &= ~ok
    out = np.empty_like(x_new)
    np.put_along_axis(out, order, x_new, axis=1)
    return out


def _project_tension(sig: np.ndarray, rock: DruckerPrager, el: Elastic) -> np.ndarray:
    """:func:`_tension_principal` of stress tensors (n, 3, 3), the eigenvalues only where Gershgorin's bound on
    the largest exceeds the strength."""
    out = sig.copy()
    if not math.isfinite(rock.tensile_strength):
        return out
    diag = np.einsum("nii->ni", sig)
    bound = np.max(diag + np.abs(sig).sum(axis=2) - np.abs(diag), axis=1)
    over = np.flatnonzero(bound > rock.tensile_strength)
    if over.size:
        w, vec = np.linalg.eigh(sig[over])
        x = _tension_principal(w, rock, el)
        changed = np.any(x != w, axis=1)
        out[over[changed]] = np.einsum("nik,nk,njk->nij", vec[changed], x[changed], vec[changed])
    return out


def return_map(trial: np.ndarray, rock: DruckerPrager, el: Elastic) -> np.ndarray:
    """The stress (n, 3, 3) of the elastic trial stresses: their closest point in the energy norm on the
    intersection of the cone and the tension cut-off. Where one projection alone lands outside the other
    surface, Dykstra's alternating projections in principal stresses (the return is coaxial) find it."""
    y = _project_cone(trial, rock, el)  # the answer where it keeps the tensile strength
    y_ok = np.all(_project_tension(y, rock, el) == y, axis=(1, 2))
    x = np.where(y_ok[:, None, None], y, _project_tension(trial, rock, el))  # else the cut-off's, inside the cone
    sm = np.trace(x, axis1=1, axis2=2) / 3.0
    both = np.flatnonzero(~y_ok & (_cone_violation(x, sm, rock) > _YIELD_TOL * rock.k))  # else the corner
    if both.size == 0:
        return x
    w, vec = np.linalg.eigh(trial[both])
    xb, p, q = w.copy(), np.zeros_like(w), np.zeros_like(w)
    for _ in range(_DYKSTRA_ROUNDS):
        yb = _cone_principal(xb + p, rock, el)
        p = xb + p - yb
        x_next = _tension_principal(yb + q, rock, el)
        q = yb + q - x_next
        change = np.abs(x_next - xb).max()
        xb = x_next
        if change < 1e-12 * rock.k:
            break
    x[both] = np.einsum("nik,nk,njk->nij", vec, xb, vec)
    return x


def _cone_violation(sig: np.ndarray, sm: np.ndarray, rock: DruckerPrager) -> np.ndarray:
    """The cone's yield function q + alpha sigma_m - k of stresses (n, 3, 3) with mean stresses ``sm``."""
    return von_mises(sig) + rock.alpha * sm - rock.k


@dataclass
class PlasticState:
    """Plastic strain (n, 6: xx, yy, zz, xy, xz, yz) and accumulated equivalent plastic strain (n,) at the
    plate's quadrature points (cell-major, 8 points per cell)."""

    plastic_strain: np.ndarray
    equivalent: np.ndarray

    @classmethod
    def zero(cls, points: int) -> PlasticState:
        return cls(np.zeros((points, 6)), np.zeros(points))


def update(strain: np.ndarray, state: PlasticState, rock: DruckerPrager, el: Elastic
           ) -> tuple[np.ndarray, PlasticState]:
    """The stress (n, 3, 3) at total strains (n, 3, 3) from ``state`` (the start of the load step) and the state
    at the end of it: eps_p += C^-1 (sigma_trial - sigma), equivalent += sqrt(2/3 d eps_p : d eps_p)."""
    trial = el.stress(strain - to_tensor(state.plastic_strain))
    sigma = return_map(trial, rock, el)
    d_eps = el.strain(trial - sigma)
    d_eq = np.sqrt(2.0 / 3.0 * np.einsum("nij,nij->n", d_eps, d_eps))
    return sigma, PlasticState(state.plastic_strain + to_voigt(d_eps), state.equivalent + d_eq)


# ----------------------------------------------------------------------------------------------------------
# the rock stage's plastic input
# ----------------------------------------------------------------------------------------------------------


def read_input(raw: dict[str, np.ndarray]) -> dict[str, Any]:
    """The plastic part of a rock input (``{}``: an elastic plate), checked: ``plasticity`` (DruckerPrager) and
    ``initial_state`` (PlasticState or None)."""
    if "cohesion" not in raw:
        extra = sorted(k for k in INPUT_KEYS if k in raw)
        if extra:
            raise RockInputError(f"{extra} given without cohesion: a plastic plate needs its cohesion")
        return {}
    c = float(raw["cohesion"])
    phi = float(raw.get("friction_angle", 0.0))
    t = float(raw.get("tensile_strength", math.inf))
    if not (math.isfinite(c) and c > 0):
        raise RockInputError(f"cohesion must be a positive finite number (Pa), got {c!r}")
    if not 0.0 <= phi <= 70.0:
        raise RockInputError(f"friction_angle must lie in [0, 70] degrees, got {phi!r}")
    if not t >= 0:
        raise RockInputError(f"tensile_strength must be >= 0 (Pa; inf: no cut-off), got {t!r}")
    state = None
    if "initial_plastic_strain" in raw or "initial_equivalent_plastic_strain" in raw:
        try:
            strain = np.asarray(raw["initial_plastic_strain"], float).reshape(-1, 6)
            eq = np.asarray(raw["initial_equivalent_plastic_strain"], float).ravel()
        except (KeyError, ValueError) as exc:
            raise RockInputError("initial_plastic_strain (n, 6) and initial_equivalent_plastic_strain (n,) "
                                 "come together") from exc
        if len(strain) != len(eq) or not (np.all(np.isfinite(strain)) and np.all(np.isfinite(eq))):
            raise RockInputError("initial_plastic_strain and initial_equivalent_plastic_strain: different lengths "
                                 "or non-finite values")
        state = PlasticState(strain, eq)
    return {"plasticity": DruckerPrager(c, phi, t), "initial_state": state}


# ----------------------------------------------------------------------------------------------------------
# the plastic plate in dolfinx (lazy imports)
# ----------------------------------------------------------------------------------------------------------


def bbar_form(domain: Any, V: Any, el: Elastic) -> tuple[Any, Callable[[Any], Any]]:
    """The elastic B-bar stiffness form and the stress of a displacement (for ``rock.ElasticityForm``): deviatoric
    part at the 2x2x2 points, volumetric part at the cell centre (the cell mean of div u for Q1 on box cells)."""
    import ufl
    from dolfinx import fem

    def eps(w: Any) -> Any:
        return ufl.sym(ufl.grad(w))

    def sigma(w: Any) -> Any:
        return 2.0 * el.shear * ufl.dev(eps(w)) + el.bulk * ufl.tr(eps(w)) * ufl.Identity(3)

    u_t, v_t = ufl.TrialFunction(V), ufl.TestFunction(V)
    dx2 = ufl.Measure("dx", domain=domain, metadata=_QUADRATURE)
    dx1 = ufl.Measure("dx", domain=domain, metadata={"quadrature_degree": 1, "quadrature_scheme": "default"})
    a = (2.0 * el.shear * ufl.inner(ufl.dev(eps(u_t)), ufl.dev(eps(v_t))) * dx2
         + el.bulk * ufl.div(u_t) * ufl.div(v_t) * dx1)
    return fem.form(a), sigma


class PlasticPlate:
    """Quadrature-point plasticity on a plate: strains of a displacement, internal forces of the stresses, and
    the modified-Newton equilibrium that reuses a factorised elastic B-bar stiffness (``solver``, a
    :class:`proppant_wf.chain.rock.PlateSolver`)."""

    def __init__(self, domain: Any, solver: Any, rock: DruckerPrager, el: Elastic,
                 state: PlasticState | None = None) -> None:
        import basix.ufl
        import ufl
        from dolfinx import fem

        V = solver.space.V
        self.solver, self.rock, self.el, self.domain = solver, rock, el, domain
        Qe = basix.ufl.quadrature_element(domain.basix_cell(), value_shape=(6,), degree=2)
        self.Q = fem.functionspace(domain, Qe)
        points = self.Q.element.interpolation_points
        self.cells = np.arange(domain.topology.index_map(3).size_local, dtype=np.int32)
        self.u = fem.Function(V, name="displacement")
        e = ufl.sym(ufl.grad(self.u))
        self._strain = fem.Expression(ufl.as_vector([e[i, j] for i, j in _VOIGT]), points)
        weight = fem.Expression(abs(ufl.JacobianDeterminant(domain)), points).eval(domain, self.cells)
        self.weight = weight.reshape(len(self.cells), -1) / points.shape[0]  # 2x2x2 Gauss: equal reference weights
        self.xyz = fem.Expression(ufl.SpatialCoordinate(domain), points).eval(domain, self.cells).reshape(-1, 3)
        self.sigma = fem.Function(self.Q)
        s = self.sigma
        stress = ufl.as_tensor([[s[0], s[3], s[4]], [s[3], s[1], s[5]], [s[4], s[5], s[2]]])
        v = ufl.TestFunction(V)
        self._internal = fem.form(ufl.inner(stress, ufl.sym(ufl.grad(v))) * ufl.Measure(
            "dx", domain=domain, metadata=_QUADRATURE))
        self._order = self.Q.dofmap.list.ravel()
        n = self.weight.size
        if state is not None and len(state.equivalent) != n:
            raise RockInputError(f"the initial plastic state has {len(state.equivalent)} quadrature points, this "
                                 f"plate {n}: it is from another mesh")
        self.state = state or PlasticState.zero(n)
        fixed = np.ones(self.u.x.array.size)
        for bc in solver.bcs:
            bc.set(fixed)  # the supports are homogeneous: their dofs become 0
        self.fixed = fixed == 0.0

    @property
    def points(self) -> int:
        return int(self.weight.size)

    def strain(self) -> np.ndarray:
        """B-bar strain (n, 3, 3) of the current displacement: each point's deviator, the cell's mean dilatation."""
        eps = to_tensor(self._strain.eval(self.domain, self.cells).reshape(-1, 6))
        tr = np.trace(eps, axis1=1, axis2=2).reshape(self.weight.shape)
        mean = (tr * self.weight).sum(axis=1) / self.weight.sum(axis=1)
        shift = (np.repeat(mean, self.weight.shape[1]) - tr.ravel()) / 3.0
        return eps + shift[:, None, None] * np.eye(3)

    def internal_force(self, sigma: np.ndarray) -> np.ndarray:
        """Nodal internal forces (dof array) of quadrature stresses (n, 3, 3), in the B-bar form: the deviator at
        each point plus the cell's weighted mean of the mean stress."""
        from dolfinx import fem

        sm = np.trace(sigma, axis1=1, axis2=2).reshape(self.weight.shape) / 3.0
        mean = (sm * self.weight).sum(axis=1) / self.weight.sum(axis=1)
        shift = np.repeat(mean, self.weight.shape[1]) - sm.ravel()
        bbar = sigma + shift[:, None, None] * np.eye(3)
        self.sigma.x.array.reshape(-1, 6)[self._order] = to_voigt(bbar)
        return fem.assemble_vector(self._internal).array.copy()

    def equilibrate(self, f_ext: np.ndarray, prescribed: tuple[np.ndarray, np.ndarray] | None = None,
                    tolerance: float = TOLERANCE, max_iterations: int = MAX_ITERATIONS) -> dict[str, Any]:
        """Solve one load step from the committed state: external nodal forces ``f_ext`` (dof array) and
        optionally prescribed displacements ``(dofs, values)`` on dofs the solver's supports hold.

        Modified Newton, du = K^-1 (f_ext - f_int(u)) with the factorised elastic B-bar K, accelerated by
        Anderson mixing of the last :data:`ANDERSON_DEPTH` corrections (the fixed point u = u + du of a convex
        problem; the plain iteration slows down as the plastic zone grows), until the residual on the free
        dofs is below ``tolerance`` times the larger of |f_ext| and the reactions. Leaves ``self.u``,
        ``self.trial_state`` (the state at the end of the step, not committed) and returns the iteration record.
        """
        u = self.u.x.array
        if prescribed is not None:
            u[prescribed[0]] = prescribed[1]
        rhs, du = (self._function() for _ in range(2))
        mixer = _Anderson(ANDERSON_DEPTH)
        history: list[float] = []
        for _ in range(max_iterations):
            sigma, state = update(self.strain(), self.state, self.rock, self.el)
            f_int = self.internal_force(sigma)
            residual = np.where(self.fixed, 0.0, f_ext - f_int)
            scale = max(_norm(f_ext), _norm(np.where(self.fixed, f_int, 0.0)), 1e-300)
            history.append(_norm(residual) / scale)
            if history[-1] <= tolerance or _stalled(history):
                break
            rhs.x.array[:] = residual
            self.solver.ksp.solve(rhs.x.petsc_vec, du.x.petsc_vec)
            du.x.scatter_forward()
            u += mixer.step(u, du.x.array)
        self.trial_state, self.stress_now, self.f_int = state, sigma, f_int
        return {"iterations": len(history), "residual": history[-1], "converged": history[-1] <= tolerance,
                "history": np.array(history)}

    def _function(self) -> Any:
        from dolfinx import fem

        return fem.Function(self.solver.space.V)

    def commit(self) -> None:
        """The step's end state becomes the start of the next."""
        self.state = self.trial_state

    def plastic_volume(self, state: PlasticState | None = None) -> float:
        """Volume (m^3) of the quadrature points that have yielded (accumulated equivalent plastic strain > 0)."""
        eq = (state or self.state).equivalent.reshape(self.weight.shape)
        return float(self.weight[eq > 0.0].sum())


def _stalled(history: list[float]) -> bool:
    """No progress: the best residual of the last :data:`STALL_WINDOW` iterations is not half the best before
    (beyond the limit load there is no equilibrium to find)."""
    if len(history) <= 2 * STALL_WINDOW:
        return False
    return min(history[-STALL_WINDOW:]) > 0.5 * min(history[:-STALL_WINDOW])


def _norm(v: np.ndarray) -> float:
    """Euclidean norm without BLAS (its threads stall beside PETSc's on a shared machine)."""
    return math.sqrt(float(np.einsum("i,i->", v, v)))


class _Anderson:
    """Anderson mixing (type II) of a fixed-point iteration u <- u + f(u): the step that combines the last
    ``depth`` iterates so that the mixed correction is smallest in the least-squares sense."""

    def __init__(self, depth: int) -> None:
        self.depth = depth
        self.d_u: list[np.ndarray] = []
        self.d_f: list[np.ndarray] = []
        self.last: tuple[np.ndarray, np.ndarray] | None = None

    def step(self, u: np.ndarray, f: np.ndarray) -> np.ndarray:
        """The increment to add to ``u`` given the plain correction ``f`` at ``u``."""
        if self.last is not None:
            self.d_u.append(u - self.last[0])
            self.d_f.append(f - self.last[1])
            del self.d_u[:-self.depth], self.d_f[:-self.depth]
        self.last = (u.copy(), f.copy())
        if not self.d_f:
            return f
        df = np.stack(self.d_f)
        gram = np.einsum("in,jn->ij", df, df)
        gram += 1e-12 * np.trace(gram) * np.eye(len(df))
        gamma = np.linalg.solve(gram, np.einsum("in,n->i", df, f))
        return f - np.einsum("i,in->n", gamma, np.stack(self.d_u) + df)


def face_map(plate: PlasticPlate, space: Any, values: np.ndarray) -> np.ndarray:
    """Point values (n,) as a map (ny+1, nx+1) on the contact-face nodes: the weighted mean over each cell of the
    top cell layer, averaged over the cells that share a node."""
    ny, nx = space.top.shape[0] - 1, space.top.shape[1] - 1
    w = plate.weight
    cell_mean = (values.reshape(w.shape) * w).sum(axis=1) / w.sum(axis=1)
    centre = plate.xyz.reshape(*w.shape, 3).mean(axis=1)
    i_all = np.clip((centre[:, 0] / space.face_x[-1] * nx).astype(int), 0, nx - 1)
    j_all = np.clip((centre[:, 1] / space.face_y[-1] * ny).astype(int), 0, ny - 1)
    column = j_all * nx + i_all
    order = np.lexsort((-centre[:, 2], column))  # per column of cells, the highest first (faces need not be flat)
    top = order[np.r_[True, column[order][1:] != column[order][:-1]]]
    i, j = i_all[top], j_all[top]
    total, count = np.zeros((ny + 1, nx + 1)), np.zeros((ny + 1, nx + 1))
    for di in (0, 1):
        for dj in (0, 1):
            np.add.at(total, (j + dj, i + di), cell_mean[top])
            np.add.at(count, (j + dj, i + di), 1.0)
    return total / np.maximum(count, 1.0)


def von_mises(sigma: np.ndarray) -> np.ndarray:
    """Von Mises stress q = sqrt(3 J2) of stresses (n, 3, 3)."""
    s = sigma - (np.trace(sigma, axis1=1, axis2=2) / 3.0)[:, None, None] * np.eye(3)
    return np.sqrt(1.5 * np.einsum("nij,nij->n", s, s))


def solve_contacts(solver: Any, domain: Any, inp: dict[str, Any], log: Callable[[str], None]
                   ) -> tuple[Any, np.ndarray, dict[str, Any]]:
    """The plastic plate under the input's contact loads from its initial plastic state (the rock stage's solve
    when the input names a cohesion): the displacement Function, the assembled load and the plastic outputs
    (the state at the end of the step for the next one, face maps, plastic volume, iterations)."""
    el = Elastic(inp["youngs_modulus"], inp["poisson_ratio"])
    plate = PlasticPlate(domain, solver, inp["plasticity"], el, inp["initial_state"])
    b, assembled = solver.load(inp["contact_points"], inp["contact_forces"], inp["patch_radius"])
    start = time.perf_counter()
    record = plate.equilibrate(b.x.array.copy())
    seconds = time.perf_counter() - start
    rock = inp["plasticity"]
    log(f"plastic plate (Drucker-Prager compression cone alpha {rock.alpha:.4f}, k {rock.k:.4e} Pa, tension "
        f"cut-off {rock.tensile_strength:.4e} Pa; B-bar, modified Newton): {record['iterations']} iterations, "
        f"residual {record['residual']:.2e}, {seconds:.2f} s")
    if not record["converged"]:
        raise RockStageError(f"the plastic plate did not reach equilibrium in {record['iterations']} modified-Newton "
                             f"iterations (residual {record['residual']:.2e}): the loads exceed what the plate can "
                             f"carry, or the yield zone is too large for the modified Newton")
    plate.commit()
    state = plate.state
    out = {"plastic_state_strain": state.plastic_strain, "plastic_state_equivalent": state.equivalent,
           "plastic_strain_face": face_map(plate, solver.space, state.equivalent),
           "von_mises_face": face_map(plate, solver.space, von_mises(plate.stress_now)),
           "plastic_volume": plate.plastic_volume(), "plastic_points": int(np.count_nonzero(state.equivalent)),
           "plastic_iterations": record["iterations"], "plastic_seconds": seconds}
    log(f"plastic points {out['plastic_points']} of {plate.points}, plastic volume {out['plastic_volume']:.4e} m3, "
        f"max equivalent plastic strain {float(state.equivalent.max(initial=0.0)):.3e}")
    return plate.u, assembled, out
