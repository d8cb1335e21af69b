"""Voxelization of spheres and plate faces into the solid mask of the flow stage."""

from __future__ import annotations

import math
import time
import tracemalloc

import numpy as np
import pytest

from proppant_wf.chain.pore_space import voxelize
from proppant_wf.chain.pore_space.voxelize import grid_shape, porosity, porosity_profile, solid_mask, surface_heights


def test_grid_shape_rounds_extents() -> None:
    assert grid_shape(10e-3, 10e-3, 2e-5, 0.0, 0.79e-3) == (500, 500, 40)  # 39.5 rounds to 40
    with pytest.raises(ValueError):
        grid_shape(1.0, 1.0, 0.0, 0.0, 1.0)


def test_single_sphere_volume_within_one_percent() -> None:
    r = 20.0
    mask = solid_mask(np.array([[25.3, 24.6, 25.15]]), np.array([r]), 50.0, 50.0, 1.0, 0.0, 50.0)
    assert mask.shape == (50, 50, 50)
    exact = 4.0 / 3.0 * math.pi * r**3
    assert abs(mask.sum() / exact - 1.0) < 0.01
    assert porosity(mask) == pytest.approx(1.0 - mask.sum() / mask.size)


def test_sphere_in_si_units_matches_voxel_units() -> None:
    voxel = 2e-5
    a = solid_mask(np.array([[3e-4, 2e-4, 2.5e-4]]), np.array([1.2e-4]), 6e-4, 4e-4, voxel, 0.0, 5e-4)
    b = solid_mask(np.array([[15.0, 10.0, 12.5]]), np.array([6.0]), 30.0, 20.0, 1.0, 0.0, 25.0)
    np.testing.assert_array_equal(a, b)


def test_periodic_wrap_in_x_and_y() -> None:
    box, r = 40.0, 8.0
    centre = solid_mask(np.array([[20.0, 20.0, 12.0]]), np.array([r]), box, box, 1.0, 0.0, 24.0)
    at_x0 = solid_mask(np.array([[0.0, 20.0, 12.0]]), np.array([r]), box, box, 1.0, 0.0, 24.0)
    assert at_x0[0].any() and at_x0[-1].any()  # appears at both ends
    np.testing.assert_array_equal(at_x0, np.roll(centre, -20, axis=0))
    corner = solid_mask(np.array([[40.0, -0.0, 12.0]]), np.array([r]), box, box, 1.0, 0.0, 24.0)
    np.testing.assert_array_equal(corner, np.roll(np.roll(centre, -20, axis=0), -20, axis=1))
    # centres outside the box are wrapped too
    shifted = solid_mask(np.array([[80.0, 20.0 - 80.0, 12.0]]), np.array([r]), box, box, 1.0, 0.0, 24.0)
    np.testing.assert_array_equal(shifted, at_x0)


def test_sphere_larger_than_box_fills_periodic_images() -> None:
    # radius above half the box: every column is within reach, the minimum image decides
    mask = solid_mask(np.array([[2.0, 2.0, 5.0]]), np.array([4.5]), 6.0, 6.0, 1.0, 0.0, 10.0)
    i, j, k = np.indices(mask.shape) + 0.5
    dx = (i - 2.0 + 3.0) % 6.0 - 3.0
    dy = (j - 2.0 + 3.0) % 6.0 - 3.0
    np.testing.assert_array_equal(mask, dx**2 + dy**2 + (k - 5.0) ** 2 <= 4.5**2)


def test_z_is_not_periodic_and_clips() -> None:
    mask = solid_mask(np.array([[15.0, 15.0, 0.0]]), np.array([10.0]), 30.0, 30.0, 1.0, 0.0, 30.0)
    assert mask[:, :, 0].any() and not mask[:, :, -1].any()
    # the half of the sphere below z_bottom is cut off, not wrapped to the top
    assert mask.sum() == pytest.approx(2.0 / 3.0 * math.pi * 10.0**3, rel=0.02)


def test_flat_and_callable_plate_faces() -> None:
    nz = 20
    mask = solid_mask(np.zeros((0, 3)), np.zeros(0), 8.0, 6.0, 1.0, 0.0, float(nz),
                      bottom_surface=5.2, top_surface=lambda x, y: 15.0 + 0.5 * x)
    z = np.arange(nz) + 0.5
    for i in range(8):
        top = 15.0 + 0.5 * (i + 0.5)
        expected = (z < 5.2) | (z > top)
        for j in range(6):
            np.testing.assert_array_equal(mask[i, j], expected)
    assert mask[:, :, :5].all() and not mask[:, :, 5].any()


def test_gridded_height_field_interpolates_bilinearly() -> None:
    xs = np.linspace(0.0, 1e-3, 6)  # plate mesh nodes including both box ends
    ys = np.linspace(0.0, 1e-3, 4)
    plane = lambda x, y: 1e-4 + 0.05 * x + 0.02 * y  # noqa: E731 - a bilinear grid reproduces a plane exactly
    heights = plane(xs[:, None], ys[None, :])
    voxel = 2e-5
    mask = solid_mask(np.zeros((0, 3)), np.zeros(0), 1e-3, 1e-3, voxel, 0.0, 4e-4,
                      bottom_surface=(xs, ys, heights))
    x = (np.arange(50) + 0.5) * voxel
    z = (np.arange(20) + 0.5) * voxel
    expected = z[None, None, :] < plane(x[:, None], x[None, :])[:, :, None]
    np.testing.assert_array_equal(mask, expected)
    h = surface_heights((xs, ys, heights), x, x)
    np.testing.assert_allclose(h, plane(x[:, None], x[None, :]), rtol=1e-12)
    with pytest.raises(ValueError):
        surface_heights((xs, ys, heights.T), x, x)


def test_porosity_profile_shows_plates() -> None:
    mask = solid_mask(np.zeros((0, 3)), np.zeros(0), 4.0, 4.0, 1.0, 0.0, 10.0, bottom_surface=2.0,
                      top_surface=9.0)
    np.testing.assert_array_equal(porosity_profile(mask), [0, 0, 1, 1, 1, 1, 1, 1, 1, 0])


def test_paper_scale_pack_is_fast_and_small() -> None:
    """10 x 10 mm, 300 spheres of 0.42-0.84 mm, 0.02 mm voxels -> 500 x 500 x 40."""
    rng = np.random.default_rng(7)
    n, box = 300, 10e-3
    radii = rng.uniform(0.21e-3, 0.42e-3, n)
    centres = np.column_stack([rng.uniform(0, box, n), rng.uniform(0, box, n),
                               rng.uniform(0.2e-3, 0.6e-3, n)])
    tracemalloc.start()
    t0 = time.perf_counter()
    mask = solid_mask(centres, radii, box, box, 2e-5, 0.0, 0.8e-3, bottom_surface=1e-5, top_surface=0.79e-3)
    elapsed = time.perf_counter() - t0
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert mask.shape == (500, 500, 40)
    assert 0.2 < porosity(mask) < 0.9
    assert elapsed < 20.0  # ~1 s unloaded; generous for a shared machine
    assert peak < 300e6


@pytest.mark.parametrize("aperture", [0.7455e-3, 0.7292e-3, 0.7111e-3, 0.6983e-3, 0.41e-3])
def test_fitted_grid_puts_both_faces_on_voxel_boundaries(aperture):
    box, nominal = 4e-3, 0.04e-3
    grid = voxelize.fitted_grid(box, nominal, 0.0, aperture, z_min=-0.03e-3, z_max=aperture + 0.01e-3)
    n = box / grid.voxel
    assert n == pytest.approx(round(n), abs=1e-9)  # x stays periodic in whole voxels
    assert abs(grid.voxel / nominal - 1) <= 0.05
    layers = aperture / grid.voxel
    assert abs(layers - round(layers)) == pytest.approx(grid.wall_misfit) and grid.wall_misfit < 0.1
    # the bottom plane is a voxel boundary and the grid covers the faces' lowest and highest points
    assert (0.0 - grid.z_bottom) / grid.voxel == pytest.approx(round((0.0 - grid.z_bottom) / grid.voxel), abs=1e-9)
    assert grid.z_bottom <= -0.03e-3 and grid.z_top >= aperture + 0.01e-3 - grid.wall_misfit * grid.voxel


def test_a_grid_that_already_fits_is_kept():
    grid = voxelize.fitted_grid(1.2e-3, 0.02e-3, 0.0, 0.46e-3)
    assert grid.voxel == pytest.approx(0.02e-3) and grid.wall_misfit == pytest.approx(0.0, abs=1e-9)
    assert (grid.z_bottom, grid.z_top) == pytest.approx((0.0, 0.46e-3))
