"""Deformed contact faces for the pore space: the Hertz crater swapped in for each contact's own FE response."""

from __future__ import annotations

import numpy as np
import pytest

from proppant_wf.chain.pore_space import faces as contact_faces
from proppant_wf.physics import hertz, surfaces
from tests.conftest import small_case


def test_crater_profile_is_hertz_on_a_half_space():
    g = contact_faces.crater_profile
    assert g(0.0) == pytest.approx(1.0)
    assert g(1.0) == pytest.approx(0.5)  # the contact edge
    assert g(1.0 - 1e-9) == pytest.approx(g(1.0 + 1e-9), abs=1e-6)  # continuous at the edge
    rho = np.linspace(0.0, 30.0, 3001)
    assert np.all(np.diff(g(rho)) < 0)  # deepest under the centre
    # far away the Boussinesq point-load depression (1 - nu^2) F / (pi E r) = s delta 4 a / (3 pi r)
    assert g(50.0) == pytest.approx(4.0 / (3.0 * np.pi * 50.0), rel=1e-3)


def _synthetic_step(tmp_path, case, force=2.0, hat=1e-6):
    """One contact at the plate centre; the FE face field is exactly its own mesh-scale response: a bilinear
    hat of `hat` m/N per N over one cell, the same shape as the kernel."""
    lx = case.plates.length_x
    n = 12
    gx = np.linspace(0.0, lx, n + 1)
    cell = gx[1] - gx[0]
    X, Y = np.meshgrid(gx, gx)  # (ny+1, nx+1), as the FE face fields are stored
    centre = gx[n // 2]
    shape = np.clip(1 - np.abs(X - centre) / cell, 0, None) * np.clip(1 - np.abs(Y - centre) / cell, 0, None)
    depression = hat * shape
    np.savez(tmp_path / "kernel.npz", face_x=gx, face_y=gx, depression=depression, xc=centre, yc=centre, a=0.0,
             b=0.0)
    radius = 0.3e-3
    e_star = hertz.effective_modulus(case.proppant.youngs_modulus, case.proppant.poisson_ratio,
                                     case.rock.youngs_modulus, case.rock.poisson_ratio)
    share = hertz.plate_share(case.proppant.youngs_modulus, case.proppant.poisson_ratio,
                              case.rock.youngs_modulus, case.rock.poisson_ratio)
    plate_hertz = share * hertz.hertz_approach(force, radius, e_star)
    face_u = np.zeros((n + 1, n + 1, 3))
    face_u[:, :, 2] = -force * depression
    mean = float(surfaces.face_mean(gx, gx, face_u[:, :, 2]))
    fields = {"face_x": gx, "face_y": gx}
    for plate in ("bottom", "top"):
        fields |= {f"{plate}_face_u": face_u, f"{plate}_contact_xy": np.array([[centre, centre]]),
                   f"{plate}_contact_force": np.array([[0.0, 0.0, -force]]),
                   f"{plate}_contact_grain": np.array([0]), f"{plate}_hertz_plate": np.array([plate_hertz]),
                   f"{plate}_mean_uz": np.float64(mean)}
    np.savez(tmp_path / "coupling.npz", **fields)
    np.savez(tmp_path / "dem.npz", radius=np.array([radius]), bottom_z=0.0, top_z=0.7e-3)
    a = float(hertz.hertz_radius(force, radius, e_star))
    return centre, mean, plate_hertz, a, cell


def test_the_own_fe_response_is_replaced_by_the_hertz_crater(tmp_path):
    case = small_case()
    centre, mean, plate_hertz, a, cell = _synthetic_step(tmp_path, case)
    x = y = np.arange(240) * 1e-5  # a column on the contact
    faces = contact_faces.deformed_faces(tmp_path / "coupling.npz", tmp_path / "dem.npz", tmp_path / "kernel.npz",
                                         case, x, y)
    X, Y = np.meshgrid(x, y, indexing="ij")
    r = np.hypot(X - centre, Y - centre)
    inside = r < contact_faces.SWAP_CELLS * cell
    crater = -plate_hertz * contact_faces.crater_profile(r / a)
    # the FE field was nothing but the contact's own response: within the swap radius only the crater is left
    np.testing.assert_allclose(faces.bottom[inside], crater[inside] - mean, atol=1e-12)
    np.testing.assert_allclose(faces.top[inside], 0.7e-3 - (crater[inside] - mean), atol=1e-12)
    # under the grain the face is as deep as the plate's share of the Hertz approach
    assert faces.bottom.min() == pytest.approx(-plate_hertz - mean, rel=0.02)
    assert faces.top.max() == pytest.approx(0.7e-3 + plate_hertz + mean, rel=1e-3)
