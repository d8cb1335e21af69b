"""Benchmark: the cost of a plastic rock plate against the elastic one, measured in one run on the same plate and
loads.

    .venv/bin/python bench/rock_plastic.py [--cells 30 30 15] [--force 45] [--factor 5]

The paper's plate (10 x 10 x 5 mm, default 30 x 30 x 15 Q1 hexahedra, confined sides) of Table 2 sandstone under
a 4 x 4 grid of contacts on the coupling's patches (2 cells), each ``--force`` N (45 N: the largest grain loads the
chain measures on monolayers), then ``--factor`` times that. Each load is solved by the rock stage (its own
subprocess, as the chain runs it) once elastic (full integration, one MUMPS solve) and once plastic (Drucker–
Prager through c, phi and the tensile strength: B-bar, return mapping, modified Newton on the factorised elastic
stiffness). Prints the ``solve_seconds`` of each (assembly, factorisation and solve; the JIT and imports are not
in it), their ratio, the modified-Newton iterations and the plastic volume.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from proppant_wf.case import materials  # noqa: E402
from proppant_wf.chain import rock  # noqa: E402


def plate_input(cells: list[int], force: float, plastic: bool) -> dict:
    """The rock-stage input of the paper's plate under a 4 x 4 contact grid (SI)."""
    sandstone = materials.ROCKS["sandstone_2h"]
    g = (np.arange(4) + 0.5) * 2.5e-3
    x, y = np.meshgrid(g, g)
    forces = np.zeros((16, 3))
    forces[:, 2] = -force
    args = dict(length_x=10e-3, length_y=10e-3, thickness=5e-3, cells=np.array(cells), grading=1.0,
                youngs_modulus=sandstone.youngs_modulus, poisson_ratio=sandstone.poisson_ratio, support="confined",
                contact_points=np.column_stack((x.ravel(), y.ravel())), contact_forces=forces,
                patch_radius=np.full(16, 2.0 * 10e-3 / cells[0]))
    if plastic:
        args |= dict(cohesion=sandstone.cohesion, friction_angle=sandstone.friction_angle,
                     tensile_strength=sandstone.tensile_strength)
    return args


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cells", type=int, nargs=3, default=[30, 30, 15])
    parser.add_argument("--force", type=float, default=45.0, help="N per contact")
    parser.add_argument("--factor", type=float, default=5.0, help="the second load, times --force")
    args = parser.parse_args()
    print(f"plate 10 x 10 x 5 mm, {'x'.join(map(str, args.cells))} cells, 16 contacts, sandstone_2h (Table 2)")
    print(f"{'N/contact':>10} {'elastic s':>10} {'plastic s':>10} {'ratio':>7} {'iterations':>10} "
          f"{'plastic mm3':>12} {'min uz um (el/pl)':>20}")
    with tempfile.TemporaryDirectory() as tmp:
        for force in (args.force, args.force * args.factor):
            out = {}
            for plastic in (False, True):
                stage = Path(tmp) / f"{force:g}-{'plastic' if plastic else 'elastic'}"
                stage.mkdir()
                rock.write_rock_input(stage, **plate_input(args.cells, force, plastic))
                out[plastic] = rock.run_rock_stage(stage, timeout=1800)
            el, pl = out[False], out[True]
            ratio = float(pl["solve_seconds"]) / float(el["solve_seconds"])
            print(f"{force:10.1f} {el['solve_seconds']:10.2f} {pl['solve_seconds']:10.2f} {ratio:7.2f} "
                  f"{pl['plastic_iterations']:10d} {pl['plastic_volume'] * 1e9:12.4f} "
                  f"{el['face_u'][:, :, 2].min() * 1e6:9.3f}/{pl['face_u'][:, :, 2].min() * 1e6:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
