"""Time-stepped viscoelastic rock plate: the standard linear solid (``physics/viscoelastic.py``) in dolfinx.

::

    python -m proppant_wf.chain.rock_creep STAGE_DIR

reads the plate and its contact loads from ``STAGE_DIR/rock_input.npz`` (as :mod:`proppant_wf.chain.rock` does,
whose mesh, supports, load spreading and elastic form it reuses) and the creep controls from
``STAGE_DIR/creep_input.npz`` (output ``times`` in s, ``modulus_ratio``, ``retardation_time`` in s, ``steps``
over the last time, an optional ``uniform_pressure`` on the contact face in Pa), holds the loads constant and
writes the contact face's displacement at each time to ``STAGE_DIR/creep_output.npz`` (log: ``rock_creep.log``).

The solve: at t = 0+ the plate is elastic with the instantaneous modulus E0; each time step then updates the
Maxwell-branch stress at the quadrature points exactly (``viscoelastic.maxwell_step``) and solves equilibrium
``int (r C0 eps(u) + s_M) : eps(v) dx = f``. As the whole stiffness relaxes alike, the algorithmic stiffness of
every step is a scalar multiple (r + g (1 - r)) of the elastic one, so one MUMPS factorisation serves the elastic
solve and every step, whatever its length. At constant loads the correspondence principle gives the same
displacements with E -> 1/J(t) (the chain's mode, workflow/pipeline.py): this solver is its check.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from proppant_wf.chain import rock
from proppant_wf.chain.solver_process import package_env, run_solver
from proppant_wf.errors import RockError, RockInputError
from proppant_wf.physics import viscoelastic
from proppant_wf.physics.surfaces import face_mean
from proppant_wf.workflow.workspace import atomic_save_npz

CREEP_INPUT = "creep_input.npz"
OUTPUT_NAME = "creep_output.npz"
LOG_NAME = "rock_creep.log"
DEFAULT_STEPS = 40  # over the last output time: u(50 h)/u(0+) within 1e-4 of the analytic SLS (solvers.md)


def write_creep_input(stage_dir: str | os.PathLike[str], times, modulus_ratio: float, retardation_time: float,
                      steps: int = DEFAULT_STEPS, uniform_pressure: float = 0.0, **rock_arrays: Any) -> Path:
    """Write the stage's two inputs: ``rock_input.npz`` (``rock_arrays``, the keys of ``rock.INPUT_KEYS``) and
    ``creep_input.npz`` (output ``times`` s, ascending and > 0; ``modulus_ratio`` E_inf/E0; ``retardation_time``
    s; ``steps`` over the last time; ``uniform_pressure`` Pa on the contact face besides the contacts)."""
    times = np.asarray(times, dtype=float).ravel()
    if times.size == 0 or np.any(times <= 0) or np.any(np.diff(times) <= 0):
        raise RockInputError(f"creep times must be ascending and > 0, got {times.tolist()}")
    if not (0.0 < modulus_ratio <= 1.0) or retardation_time <= 0 or steps < 1:
        raise RockInputError(f"modulus_ratio {modulus_ratio!r} must lie in (0, 1], retardation_time "
                             f"{retardation_time!r} s be > 0 and steps {steps!r} >= 1")
    Path(stage_dir).mkdir(parents=True, exist_ok=True)
    rock.write_rock_input(stage_dir, **rock_arrays)
    path = Path(stage_dir) / CREEP_INPUT
    atomic_save_npz(path, times=times, modulus_ratio=np.float64(modulus_ratio),
                    retardation_time=np.float64(retardation_time), steps=np.int64(steps),
                    uniform_pressure=np.float64(uniform_pressure))
    return path


def run_creep_stage(stage_dir: str | os.PathLike[str], python: str | os.PathLike[str] | None = None,
                    timeout: float | None = None) -> dict[str, Any]:
    """Run ``python -m proppant_wf.chain.rock_creep STAGE_DIR`` (the dolfinx Python, as ``rock.run_rock_stage``)
    and return ``creep_output.npz`` as a dict."""
    stage_dir = Path(stage_dir)
    py = rock._dolfinx_python(python)
    env = package_env()
    run_solver([py, "-m", "proppant_wf.chain.rock_creep", str(stage_dir)], error=RockError,
               log=stage_dir / LOG_NAME, env=env, timeout=timeout, outputs=[stage_dir / OUTPUT_NAME],
               hint=f"is {py!r} a Python with numpy and dolfinx 0.11? set {rock.PYTHON_ENV} or pass python=")
    with np.load(stage_dir / OUTPUT_NAME) as data:
        return {k: (data[k].item() if data[k].ndim == 0 else data[k]) for k in data.files}


def time_grid(times: np.ndarray, steps: int) -> np.ndarray:
    """The step ends (s): each interval between output times (from 0) cut into equal steps, about ``steps``
    over the last time, at least one per interval; the output times are on the grid."""
    edges = np.concatenate(([0.0], np.asarray(times, float)))
    grid = [np.linspace(lo, hi, max(1, round(steps * (hi - lo) / edges[-1])) + 1)[1:]
            for lo, hi in zip(edges[:-1], edges[1:], strict=True)]
    return np.concatenate(grid)


def uniform_face_loads(face_x: np.ndarray, face_y: np.ndarray, pressure: float) -> np.ndarray:
    """Consistent Q1 nodal forces (ny+1, nx+1, 3) of a uniform compressive pressure on the contact face."""
    def tributary(x: np.ndarray) -> np.ndarray:  # trapezoid weights: half a cell each side of a node
        w = np.zeros_like(x)
        w[:-1] += 0.5 * np.diff(x)
        w[1:] += 0.5 * np.diff(x)
        return w

    wx, wy = tributary(face_x), tributary(face_y)
    nodal = np.zeros((face_y.size, face_x.size, 3))
    nodal[:, :, 2] = -pressure * np.outer(wy, wx)
    return nodal


def _factorise(a: Any, bcs: list[Any], comm: Any) -> tuple[Any, Any]:
    """The assembled stiffness (unit rows at the supports) and its MUMPS LU as a PETSc KSP."""
    import dolfinx.fem.petsc
    from petsc4py import PETSc

    A = dolfinx.fem.petsc.assemble_matrix(a, bcs=bcs)
    A.assemble()
    ksp = PETSc.KSP().create(comm)
    ksp.setOperators(A)
    ksp.setType("preonly")
    ksp.getPC().setType("lu")
    ksp.getPC().setFactorSolverType("mumps")
    return A, ksp


class SlsPlate:
    """The plate as a standard linear solid: the elastic stiffness K0 factorised once, the Maxwell-branch stress
    at the quadrature points, the constant load vector; :meth:`elastic` (t = 0+), then :meth:`step` (dt)."""

    def __init__(self, domain: Any, space: rock.PlateSpace, form: rock.ElasticityForm, bcs: list[Any],
                 nodal: np.ndarray, modulus_ratio: float, retardation_time: float, comm: Any) -> None:
        import basix.ufl
        import dolfinx.fem.petsc
        import ufl
        from dolfinx import fem

        self.space, self.bcs, self.sigma0 = space, bcs, form.sigma
        self.r, self.tau = modulus_ratio, retardation_time
        started = time.perf_counter()
        self.A, self.ksp = _factorise(form.a, bcs, comm)  # K0 and its LU (MUMPS)
        self.factor_seconds = time.perf_counter() - started
        element = basix.ufl.quadrature_element(domain.basix_cell(), value_shape=(3, 3), degree=2)
        self.Q = fem.functionspace(domain, element)
        self.s_m = fem.Function(self.Q)  # Maxwell-branch stress, Pa
        self.u = fem.Function(space.V, name="displacement")
        self.u_old = fem.Function(space.V)
        self.load = np.zeros(self.u.x.array.size)
        self.load.reshape(-1, 3)[space.top.ravel()] = nodal.reshape(-1, 3)
        self.s_old = fem.Function(self.Q)
        # the step's decay a and gain g (1 - r) as constants: the forms are compiled once for every step
        self.a, self.gain = fem.Constant(domain, 0.0), fem.Constant(domain, 0.0)
        v = ufl.TestFunction(space.V)
        dx = ufl.Measure("dx", domain=domain, metadata={"quadrature_degree": 2, "quadrature_scheme": "default"})
        self.history = fem.form(ufl.inner(self.a * self.s_m - self.gain * self.sigma0(self.u_old),
                                          ufl.sym(ufl.grad(v))) * dx)
        self.update = fem.Expression(self.a * self.s_old + self.gain * self.sigma0(self.u - self.u_old),
                                     self.Q.element.interpolation_points)
        self._fem, self._petsc = fem, dolfinx.fem.petsc

    def _solve(self, rhs: np.ndarray, scale: float) -> None:
        """u = (K0^-1 rhs) / scale, the supports' rows held at zero."""
        b = self._fem.Function(self.space.V)
        b.x.array[:] = rhs / scale
        for bc in self.bcs:
            bc.set(b.x.array)
        self.ksp.solve(b.x.petsc_vec, self.u.x.petsc_vec)
        if self.ksp.getConvergedReason() < 0:
            raise RuntimeError(f"MUMPS solve failed (KSP converged reason {self.ksp.getConvergedReason()})")
        self.u.x.scatter_forward()

    def _update_stress(self) -> None:
        """s_M <- a s_M + g (1 - r) C0 : (eps(u) - eps(u_old)), exact for a strain rate constant in the step."""
        self.s_old.x.array[:] = self.s_m.x.array
        self.s_m.interpolate(self.update)

    def elastic(self) -> None:
        """t = 0+: the instantaneous elastic solve; the Maxwell branch carries (1 - r) of the stress."""
        self.u_old.x.array[:] = 0.0
        self._solve(self.load, 1.0)
        self.a.value, self.gain.value = 0.0, 1.0 - self.r
        self._update_stress()

    def step(self, dt: float) -> None:
        """One time step of length ``dt`` (s) at the same loads."""
        a, g = viscoelastic.maxwell_step(dt, self.r, self.tau)
        self.a.value, self.gain.value = a, g * (1.0 - self.r)
        self.u_old.x.array[:] = self.u.x.array
        vec = self._petsc.assemble_vector(self.history)
        self._solve(self.load - vec.array, self.r + g * (1.0 - self.r))
        vec.destroy()
        self._update_stress()

    def face_uz(self) -> np.ndarray:
        """u_z (ny+1, nx+1) of the contact face now."""
        return self.u.x.array.reshape(-1, 3)[self.space.top][:, :, 2].copy()


def solve_creep(inp: dict[str, Any], creep: dict[str, Any], log: Callable[[str], None] = print) -> dict[str, Any]:
    """The plate of ``inp`` (``rock._read_input``) under constant loads through ``creep['times']``; returns the
    contact face's u_z at t = 0+ and at each time, its mean, and the cost of the elastic solve and of a step."""
    comm = rock._import_fenicsx()
    domain = rock.plate_mesh(comm, inp)
    space = rock.function_space(domain, inp)
    bcs = rock.boundary_conditions(domain, space.V, inp)
    form = rock.elasticity_form(domain, space.V, inp["youngs_modulus"], inp["poisson_ratio"])
    nodal = rock.spread_contact_forces(space.face_x, space.face_y, inp["contact_points"], inp["contact_forces"],
                                       inp["patch_radius"])
    nodal += uniform_face_loads(space.face_x, space.face_y, float(creep["uniform_pressure"]))
    plate = SlsPlate(domain, space, form, bcs, nodal, float(creep["modulus_ratio"]),
                     float(creep["retardation_time"]), comm)
    t0 = time.perf_counter()
    plate.elastic()
    # assembly, factorisation and solve: what one elastic plate solve costs (forms compiled before)
    elastic_seconds = plate.factor_seconds + time.perf_counter() - t0
    times = np.asarray(creep["times"], float)
    grid = time_grid(times, int(creep["steps"]))
    faces, now, step_seconds = [plate.face_uz()], 0.0, []
    for t_end in grid:
        t1 = time.perf_counter()
        plate.step(float(t_end - now))
        step_seconds.append(time.perf_counter() - t1)
        now = float(t_end)
        if np.any(np.isclose(times, now, rtol=1e-12, atol=0.0)):
            faces.append(plate.face_uz())
    face_uz = np.array(faces)
    means = np.array([face_mean(space.face_x, space.face_y, f) for f in face_uz])
    log(f"SLS plate: r {plate.r:g}, tau {plate.tau:g} s, {grid.size} steps; elastic solve {elastic_seconds:.3f} s, "
        f"step {np.mean(step_seconds):.3f} s; mean face uz {means[0]:.6e} -> {means[-1]:.6e} m")
    plate.ksp.destroy()
    plate.A.destroy()
    return {"times": np.concatenate(([0.0], times)), "face_x": space.face_x, "face_y": space.face_y,
            "face_uz": face_uz, "face_uz_mean": means, "elastic_seconds": np.float64(elastic_seconds),
            "step_seconds": np.float64(np.mean(step_seconds)), "steps": np.int64(grid.size),
            "factor_seconds": np.float64(plate.factor_seconds)}


def _read_creep(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise RockInputError(f"{path} does not exist")
    with np.load(path) as data:
        return {k: data[k] for k in data.files}


def main(argv: list[str] | None = None) -> int:
    """Entry point: ``python -m proppant_wf.chain.rock_creep STAGE_DIR``; returns the exit code."""
    return rock.run_stage_main(
        sys.argv[1:] if argv is None else argv, "rock creep", (OUTPUT_NAME, LOG_NAME), (),
        lambda d, log: solve_creep(rock._read_input(d / rock.INPUT_NAME), _read_creep(d / CREEP_INPUT), log))


if __name__ == "__main__":
    sys.exit(main())
