"""Benchmark: one creep time step of the viscoelastic (SLS) rock plate against one elastic plate solve, measured in
the same run of ``chain/rock_creep.py`` on the same plate and loads.

    .venv/bin/python bench/creep.py [--cells 30 30 15] [--contacts 40] [--steps 40]

The paper's plate (10 x 10 x 5 mm, 30 x 30 x 15 Q1 hexes, confined) under ``--contacts`` Hertz-patch contacts that
carry 41.4 MPa, held 50 h (modulus ratio 0.5, retardation time 20 h). The elastic solve is the stiffness assembly,
its MUMPS factorisation and the solve (what ``chain/rock.py`` does per solve); a creep step is the assembly of
the Maxwell-branch history, the back-substitution with the same factorisation and the stress update at the
quadrature points. Prints both times, their ratio, and the contact face's mean creep u(50 h)/u(0+) against the
analytic J(50 h)/J(0) (exact at fixed loads: the correspondence principle).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from proppant_wf.chain import rock_creep  # noqa: E402
from proppant_wf.physics import viscoelastic  # noqa: E402

H = 3600.0
RATIO, TAU, PRESSURE = 0.5, 20 * H, 41.4e6


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cells", type=int, nargs=3, default=[30, 30, 15])
    parser.add_argument("--contacts", type=int, default=40)
    parser.add_argument("--steps", type=int, default=40)
    args = parser.parse_args(argv)
    rng = np.random.default_rng(7)
    side, n = 10e-3, args.contacts
    points = rng.uniform(0.5e-3, side - 0.5e-3, (n, 2))
    forces = np.zeros((n, 3))
    forces[:, 2] = -PRESSURE * side * side / n  # each contact's share of the closure load
    with tempfile.TemporaryDirectory(prefix="pwf-bench-creep-") as tmp:
        rock_creep.write_creep_input(tmp, [5 * H, 25 * H, 50 * H], RATIO, TAU, steps=args.steps,
                                     length_x=side, length_y=side, thickness=5e-3, cells=np.array(args.cells),
                                     youngs_modulus=20e9, poisson_ratio=0.25, support="confined",
                                     contact_points=points, contact_forces=forces, patch_radius=np.full(n, 0.2e-3))
        out = rock_creep.run_creep_stage(tmp)
    elastic, step = float(out["elastic_seconds"]), float(out["step_seconds"])
    creep = out["face_uz_mean"][-1] / out["face_uz_mean"][0]
    analytic = viscoelastic.creep_function(50 * H, RATIO, TAU)
    nx, ny, nz = args.cells
    print(f"plate {nx}x{ny}x{nz} Q1 hexes, {n} contacts at {PRESSURE / 1e6:g} MPa, {int(out['steps'])} steps over 50 h")
    print(f"elastic solve (assembly + MUMPS LU + solve): {elastic:.3f} s")
    print(f"creep time step (history assembly + solve + stress update): {step:.4f} s")
    print(f"ratio creep step / elastic solve: {step / elastic:.3f}")
    print(f"mean face creep u(50 h)/u(0+) {creep:.5f}, analytic J(50 h)/J(0) {analytic:.5f} "
          f"(difference {creep / analytic - 1:.2e})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
