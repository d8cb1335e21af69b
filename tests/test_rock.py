"""Rock-plate stage: real dolfinx solves through the subprocess entry point, checked against exact answers.

Coarse plates (10x10x5 mm, about 1 mm cells) keep the file to a few seconds per solve; the checks that are
exact for Q1 elements (uniform pressure, force conservation, reciprocity, linearity) hold to round-off there.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from proppant_wf.chain import rock
from proppant_wf.physics.surfaces import face_mean

LX, LY, H = 10e-3, 10e-3, 5e-3  # m, the paper's plate
E, NU = 20e9, 0.25  # Pa, Table 2 sandstone after 2 hours in DI water
AREA = LX * LY


def _run(stage: Path, **overrides: object) -> dict:
    """Write a rock input (defaults: 10x10x5 mm plate, 10x10x5 cells, free sides), run the stage, read it."""
    args: dict = dict(length_x=LX, length_y=LY, thickness=H, cells=np.array([10, 10, 5]), grading=1.0,
                      youngs_modulus=E, poisson_ratio=NU, support="free_sides")
    args.update(overrides)
    rock.write_rock_input(stage, **args)
    return rock.run_rock_stage(stage, timeout=300)


def _grid_contacts(n: int, pressure: float, radius: float) -> dict:
    """n x n equal normal contacts at the centres of an n x n tiling of the face: a uniform pressure."""
    g = (np.arange(n) + 0.5) / n
    x, y = np.meshgrid(g * LX, g * LY)
    points = np.column_stack((x.ravel(), y.ravel()))
    forces = np.zeros((n * n, 3))
    forces[:, 2] = -pressure * AREA / (n * n)
    return dict(contact_points=points, contact_forces=forces, patch_radius=np.full(n * n, radius))


def _random_contacts(seed: int = 7, n: int = 60) -> dict:
    """Random contacts, patches from 1e-4 to 2 element widths, some on the edges and corners of the face."""
    rng = np.random.default_rng(seed)
    points = rng.uniform(0.0, 1.0, (n, 2)) * [LX, LY]
    points[:4] = [[0.0, 0.0], [LX, LY], [0.0, 0.5 * LY], [0.3 * LX, LY]]  # edge/corner contacts
    radius = 10.0 ** rng.uniform(-7.0, np.log10(2e-3), n)  # element width is 1 mm
    radius[:4] = [1e-3, 5e-4, 2e-3, 1e-7]
    forces = np.zeros((n, 3))
    forces[:, 2] = -rng.uniform(0.5, 5.0, n)
    # tangential loads only where the patch lies inside the face (keeps the reciprocity check exact)
    inside = np.all((points - radius[:, None] > 0) & (points + radius[:, None] < [LX, LY]), axis=1)
    forces[inside, :2] = rng.normal(0.0, 0.3, (int(inside.sum()), 2))
    return dict(contact_points=points, contact_forces=forces, patch_radius=radius)


def _face_mean_uz(out: dict) -> float:
    return face_mean(out["face_x"], out["face_y"], out["face_u"][:, :, 2])


@pytest.fixture(scope="module")
def random_case(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, dict, Path]:
    """One solve of the random contact set, shared by the force and linearity checks."""
    stage = tmp_path_factory.mktemp("rock_random")
    contacts = _random_contacts()
    return contacts, _run(stage, **contacts), stage


# ---------------------------------------------------------------------------------------------- no dolfinx


def test_import_does_not_load_dolfinx() -> None:
    code = "import sys, proppant_wf.chain.rock; sys.exit('dolfinx' in sys.modules or 'ufl' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0


def test_write_rejects_unknown_and_missing_keys(tmp_path: Path) -> None:
    with pytest.raises(rock.RockInputError, match="youngs_modulos"):
        rock.write_rock_input(tmp_path, youngs_modulos=1.0)
    with pytest.raises(rock.RockInputError, match="missing"):
        rock.write_rock_input(tmp_path, length_x=1.0)


def test_patch_quadrature_and_spreading_conserve_force() -> None:
    face_x, face_y = np.linspace(0, LX, 11), np.linspace(0, LY, 11)
    for a in (0.0, 1e-7, 3e-4, 5e-3):
        pts, w = rock.hertz_patch_quadrature(a, 1e-3)
        assert abs(w.sum() - 1.0) < 1e-15 and np.allclose(w @ pts, 0.0, atol=1e-18)
    c = _random_contacts()
    nodal = rock.spread_contact_forces(face_x, face_y, c["contact_points"], c["contact_forces"],
                                       c["patch_radius"])
    total = c["contact_forces"].sum(axis=0)
    assert np.abs(nodal.sum(axis=(0, 1)) - total).max() <= 1e-13 * np.abs(c["contact_forces"]).sum()


def test_bad_input_fails_with_pointer_to_log(tmp_path: Path) -> None:
    rock.write_rock_input(tmp_path, length_x=LX, length_y=LY, thickness=H, youngs_modulus=E, poisson_ratio=NU,
                          grading=0.5, contact_points=np.zeros((0, 2)), contact_forces=np.zeros((0, 3)),
                          patch_radius=np.zeros(0))
    with pytest.raises(rock.RockStageError, match="rock.log") as err:
        rock.run_rock_stage(tmp_path)
    assert "grading" in str(err.value)
    assert "grading" in (tmp_path / "rock.log").read_text()
    assert not (tmp_path / "rock_output.npz").exists()


# ------------------------------------------------------------------------------------------ real solves


@pytest.mark.solver
def test_uniform_pressure_free_sides(tmp_path: Path) -> None:
    """(a) Contacts at the face-cell centres give the consistent load of a uniform pressure: u_z = -p h/E."""
    p = 41.4e6
    out = _run(tmp_path, **_grid_contacts(10, p, 2e-5))
    exact = -p * H / E
    assert abs(_face_mean_uz(out) / exact - 1.0) < 5e-3
    assert np.abs(out["face_u"][:, :, 2] / exact - 1.0).max() < 1e-9  # pointwise, not only on average
    assert np.abs(out["von_mises_face"] / p - 1.0).max() < 1e-9  # uniaxial stress: von Mises = p
    assert abs(out["far_face_uz_mean"]) < 1e-12 * abs(exact)
    assert out["dofs"] == 11 * 11 * 6 * 3
    with h5py.File(tmp_path / "plate.h5") as f:  # the ParaView field is there and complete
        assert f["Function/displacement/0"].shape == (11 * 11 * 6, 3)
    assert (tmp_path / "plate.xdmf").is_file() and not list(tmp_path.glob("*.tmp"))


@pytest.mark.solver
def test_uniform_pressure_confined_graded(tmp_path: Path) -> None:
    """(a) Rollers on the sides: uniaxial strain, u_z = -p h (1+nu)(1-2nu) / (E (1-nu)).

    The 23 x 23 contact grid does not line up with the 10 x 10 mesh and z is graded; the face mean is still
    exact (Betti: the uniform-pressure state has a uniform u_z on the face).
    """
    p = 13.8e6
    out = _run(tmp_path, support="confined", grading=2.5, **_grid_contacts(23, p, 1e-4))
    exact = -p * H * (1 + NU) * (1 - 2 * NU) / (E * (1 - NU))
    assert abs(_face_mean_uz(out) / exact - 1.0) < 5e-3
    assert abs(_face_mean_uz(out) / exact - 1.0) < 1e-9
    # uniform to a few % pointwise despite the discrete loads
    assert np.abs(out["face_u"][:, :, 2] / exact - 1.0).max() < 0.05


@pytest.mark.solver
def test_assembled_force_equals_contact_forces(random_case: tuple[dict, dict, Path]) -> None:
    """(b) Total assembled force = sum of contact forces, patches from 1e-4 to 2 elements, edges included."""
    contacts, out, stage = random_case
    total = contacts["contact_forces"].sum(axis=0)
    assert np.linalg.norm(out["assembled_force"] - total) <= 1e-10 * np.linalg.norm(total)
    assert out["contact_uz"].shape == (60,) and out["face_u"].shape == (11, 11, 3)
    assert "relative difference" in (stage / "rock.log").read_text()
    # Betti with the uniform-pressure state (u = (nu p x/E, nu p y/E, -p h/E) on the face, pinned at x=y=0):
    # the face-mean u_z of any load is (sum Fz h - nu sum (Fx x + Fy y)) / (E A), exactly for Q1.
    f, x = contacts["contact_forces"], contacts["contact_points"]
    expected = (f[:, 2].sum() * H - NU * (f[:, 0] @ x[:, 0] + f[:, 1] @ x[:, 1])) / (E * AREA)
    assert abs(_face_mean_uz(out) / expected - 1.0) < 1e-9


@pytest.mark.solver
def test_central_point_load_symmetry_and_decay(tmp_path: Path) -> None:
    """(c) Central point load on a thick plate (10 mm): mirror symmetry and Boussinesq ~1/r decay."""
    h = 10e-3
    out = _run(tmp_path, thickness=h, cells=np.array([20, 20, 20]),
               contact_points=np.array([[LX / 2, LY / 2]]), contact_forces=np.array([[0.0, 0.0, -1.0]]),
               patch_radius=np.array([5e-5]))
    u = out["face_u"]
    scale = np.abs(u).max()
    mirror = u[:, ::-1, :]  # x -> Lx - x
    assert np.abs(u[..., 2] - mirror[..., 2]).max() < 1e-9 * scale
    assert np.abs(u[..., 1] - mirror[..., 1]).max() < 1e-9 * scale
    assert np.abs(u[..., 0] + mirror[..., 0]).max() < 1e-9 * scale  # u_x is odd in x
    # along the line y = Ly/2 from the load: decay, and Boussinesq u_z = -F (1 - nu^2) / (pi E r)
    r = out["face_x"][10:] - LX / 2
    uz = u[10, 10:, 2]
    assert np.all(np.diff(uz) > 0)
    i2, i4 = 4, 8  # r = 2 mm and 4 mm (0.5 mm cells)
    assert abs(uz[i2] / uz[i4] - 2.0) < 0.2
    boussinesq = -(1 - NU**2) / (np.pi * E * r[[i2, i4]])
    assert np.all(np.abs(uz[[i2, i4]] / boussinesq - 1.0) < 0.15)
    assert abs(out["self_compliance"] + uz[0]) < 1e-12 * scale  # same single unit load at the centre


@pytest.mark.solver
def test_linearity_in_force_and_modulus(random_case: tuple[dict, dict, Path], tmp_path: Path) -> None:
    """(d) Doubling the forces doubles the displacement; E / 2.5 multiplies it by 2.5."""
    contacts, base, _ = random_case
    doubled = dict(contacts, contact_forces=2.0 * contacts["contact_forces"])
    out2 = _run(tmp_path / "double", **doubled)
    soft = _run(tmp_path / "soft", youngs_modulus=E / 2.5, **contacts)
    scale = np.abs(base["face_u"]).max()
    assert np.abs(out2["face_u"] - 2.0 * base["face_u"]).max() < 1e-10 * 2.0 * scale
    assert np.abs(out2["contact_uz"] - 2.0 * base["contact_uz"]).max() < 1e-10 * 2.0 * scale
    assert np.abs(soft["face_u"] - 2.5 * base["face_u"]).max() < 1e-10 * 2.5 * scale
    assert abs(soft["self_compliance"] / base["self_compliance"] - 2.5) < 1e-10
