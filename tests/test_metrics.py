"""Embedment metrics on synthetic surfaces with known answers (pure numpy, no solver)."""

from __future__ import annotations

import numpy as np
import pytest

from proppant_wf.physics import fracture as metrics
from proppant_wf.physics import hertz, interpolation, surfaces

L = 9e-3
GRID = np.linspace(0.0, L, 37)  # 36 cells: 12 per block, block boundaries on nodes


def test_face_mean_is_exact_for_bilinear_fields():
    x, y = np.linspace(0.0, 2.0, 5), np.linspace(0.0, 3.0, 7)
    xx, yy = np.meshgrid(x, y)
    field = 1.0 + 2.0 * xx - 0.5 * yy + 0.25 * xx * yy
    # exact mean over [0, 2] x [0, 3]: 1 + 2*1 - 0.5*1.5 + 0.25*1*1.5
    assert surfaces.face_mean(x, y, field) == pytest.approx(1.0 + 2.0 - 0.75 + 0.375, rel=1e-14)


def test_flat_surface_has_no_roughness():
    r = surfaces.roughness(GRID, GRID, np.full((37, 37), -3e-6))
    assert r.rp == r.rv == r.ra == 0.0 and r.mean_line == pytest.approx(-3e-6)


def test_one_peak_and_one_valley_per_block():
    """Eqs. 8-10 with the mean line given: Rp, Rv are the block means of the largest heights and depths."""
    rng = np.random.default_rng(3)
    peaks, valleys = rng.uniform(1e-6, 5e-6, (3, 3)), rng.uniform(2e-6, 9e-6, (3, 3))
    uz = np.zeros((37, 37))
    for j in range(3):
        for i in range(3):
            uz[12 * j + 3, 12 * i + 4] = peaks[j, i]
            uz[12 * j + 8, 12 * i + 7] = -valleys[j, i]
            uz[12 * j + 9, 12 * i + 2] = -0.5 * valleys[j, i]  # a smaller valley in the same block: not counted
    r = surfaces.roughness(GRID, GRID, uz, mean_line=0.0)
    assert r.rp == pytest.approx(peaks.mean(), rel=1e-12)
    assert r.rv == pytest.approx(valleys.mean(), rel=1e-12)
    assert r.ra == pytest.approx(0.5 * (peaks.mean() + valleys.mean()), rel=1e-12)
    assert np.allclose(r.peaks, peaks) and np.allclose(r.valleys, valleys)


def test_a_block_without_valleys_counts_zero():
    uz = np.zeros((37, 37))
    uz[5, 5] = -6e-6  # a valley in block (0, 0) only
    r = surfaces.roughness(GRID, GRID, uz, mean_line=0.0)
    assert r.rv == pytest.approx(6e-6 / 9) and r.rp == 0.0


def test_the_default_mean_line_ignores_a_uniform_compression():
    """A uniform offset (the plate body's compression) moves the mean line with it: Ra is unchanged."""
    xx, yy = np.meshgrid(GRID, GRID)
    dimples = -4e-6 * np.exp(-((xx % 3e-3 - 1.5e-3) ** 2 + (yy % 3e-3 - 1.5e-3) ** 2) / (0.3e-3) ** 2)
    a = surfaces.roughness(GRID, GRID, dimples)
    b = surfaces.roughness(GRID, GRID, dimples - 50e-6)
    assert a.ra > 0 and b.ra == pytest.approx(a.ra, rel=1e-9) and b.mean_line == pytest.approx(a.mean_line - 50e-6)
    # one dimple per block centred in it: every block has the same peak and valley
    assert np.allclose(a.valleys, a.valleys[0, 0], rtol=1e-9) and np.allclose(a.peaks, a.peaks[0, 0], rtol=1e-9)
    assert a.rv == pytest.approx(4e-6 + a.mean_line, rel=1e-6) and a.rp == pytest.approx(-a.mean_line, rel=1e-6)


def test_contact_points_join_their_blocks_but_not_the_mean_line():
    uz = np.zeros((37, 37))
    points = np.array([[1.0e-3, 1.0e-3], [L / 3, 0.5e-3], [L, L]])  # block (0,0); x on a boundary -> block 1; corner
    values = np.array([-9e-6, -3e-6, -6e-6])
    r = surfaces.roughness(GRID, GRID, uz, points, values)
    assert r.mean_line == 0.0
    assert r.valleys[0, 0] == pytest.approx(9e-6) and r.valleys[0, 1] == pytest.approx(3e-6)
    assert r.valleys[2, 2] == pytest.approx(6e-6) and r.rv == pytest.approx(18e-6 / 9)


def test_block_index_and_shape_checks():
    assert surfaces.block_index(np.array([0.0, 2.999, 3.0, 6.0, 9.0]), 0.0, 9.0, 3).tolist() == [0, 0, 1, 2, 2]
    with pytest.raises(ValueError, match="shape"):
        surfaces.roughness(GRID, GRID[:10], np.zeros((37, 37)))
    with pytest.raises(ValueError, match="values"):
        surfaces.roughness(GRID, GRID, np.zeros((37, 37)), np.zeros((2, 2)), np.zeros(3))


def test_widths_and_embedment_definitions():
    # a plate face that moved 10 um into its plate adds 10 um to the gap between the faces
    assert metrics.aperture(0.70e-3, -10e-6, -12e-6) == pytest.approx(0.722e-3)
    assert metrics.width_reduction_ratio(0.8e-3, 0.6e-3) == pytest.approx(0.25)
    # monolayer: the width reduction; multilayer: minus the rigid-plate reduction of the same pack
    assert metrics.embedment_depth(0.80e-3, 0.70e-3) == pytest.approx(0.1e-3)
    assert metrics.embedment_depth(2.4e-3, 2.1e-3, rigid_reduction=0.22e-3) == pytest.approx(0.08e-3)
    assert metrics.embedment_ratio(0.1e-3, 0.8e-3) == pytest.approx(0.125)


def test_hertz_helpers():
    e_star = hertz.effective_modulus(60e9, 0.25, 20e9, 0.25)
    assert e_star == pytest.approx(16e9)
    delta = hertz.hertz_approach(np.array([10.0]), np.array([0.3e-3]), e_star)
    a = hertz.hertz_radius(np.array([10.0]), np.array([0.3e-3]), e_star)
    assert a[0] ** 2 == pytest.approx(0.3e-3 * delta[0], rel=1e-12)  # a^2 = R delta
    # F = 4/3 E* sqrt(R) delta^1.5
    assert 4.0 / 3.0 * e_star * np.sqrt(0.3e-3) * delta[0] ** 1.5 == pytest.approx(10.0, rel=1e-12)
    assert hertz.plate_share(20e9, 0.25, 20e9, 0.25) == pytest.approx(0.5)
    assert hertz.plate_share(60e9, 0.25, 20e9, 0.25) == pytest.approx(0.75)
    assert hertz.hertz_approach(np.array([-1.0]), np.array([1e-3]), e_star)[0] == 0.0


def test_hertz_forms_agree():
    """The force, coefficient and same-material forms of physics/hertz.py are the approach formula's."""
    e_star, radius = hertz.effective_modulus(60e9, 0.25, 20e9, 0.25), 0.3e-3
    delta = hertz.hertz_approach(np.array([10.0]), radius, e_star)
    assert hertz.hertz_force(delta, radius, e_star)[0] == pytest.approx(10.0, rel=1e-12)
    coefficient_form = hertz.approach_coefficient(radius) * e_star ** (-2 / 3) * 10.0 ** (2 / 3)
    assert coefficient_form == pytest.approx(delta[0], rel=1e-12)
    assert hertz.pair_modulus(60e9, 0.25) == pytest.approx(hertz.effective_modulus(60e9, 0.25, 60e9, 0.25), rel=1e-14)


def test_bilinear_interpolation_of_face_fields():
    gx, gy = np.linspace(0.0, 4.0, 9), np.linspace(1.0, 4.0, 7)
    field = 0.5 + 2.0 * gx[None, :] - 0.75 * gy[:, None] + 0.375 * gx[None, :] * gy[:, None]  # bilinear
    rng = np.random.default_rng(4)
    x, y = rng.uniform(0.0, 4.0, 200), rng.uniform(1.0, 4.0, 200)
    exact = 0.5 + 2.0 * x - 0.75 * y + 0.375 * x * y
    np.testing.assert_allclose(interpolation.bilinear(gx, gy, field, x, y), exact, rtol=1e-13)
    np.testing.assert_allclose(interpolation.at_points(gx, gy, field, np.column_stack([x, y])), exact, rtol=1e-13)
    i, j, w = interpolation.node_weights(gx, gy, x, y)
    np.testing.assert_allclose(w.sum(axis=1), 1.0, rtol=1e-15)
    assert interpolation.at_points(gx, gy, field, np.zeros((0, 2))).shape == (0,)
    # off the grid: clamped, a fill value, or wrapped around a periodic face
    assert interpolation.bilinear(gx, gy, field, 5.0, 2.0) == pytest.approx(field[2, -1])
    assert interpolation.bilinear(gx, gy, field, 5.0, 2.0, outside=-1.0) == -1.0
    periodic = np.sin(2 * np.pi * gx / 4.0)[None, :] * np.cos(2 * np.pi * (gy - 1.0) / 3.0)[:, None]
    on, off = (interpolation.bilinear(gx, gy, periodic, xq, 2.2, periodic=True) for xq in (1.3, 1.3 + 8.0))
    assert off == pytest.approx(on, rel=1e-12)
    assert interpolation.bilinear(gx, gy, periodic, -0.3, 2.2, periodic=True) == pytest.approx(
        interpolation.bilinear(gx, gy, periodic, 3.7, 2.2), rel=1e-12)
