"""Fines placed in the pore space (physics/deposit.py): volume conserved, nearest fluid voxels first, never in
solid voxels, never above the fines' packing."""

from __future__ import annotations

import numpy as np
import pytest

from proppant_wf.physics.deposit import deposit_fines
from proppant_wf.physics.porous import carman_permeability


def test_fines_fill_the_nearest_fluid_voxels_first_and_keep_their_volume():
    solid = np.zeros((20, 20, 10), dtype=bool)
    solid[:, :, :2] = True  # a plate
    voxel, packing = 1e-5, 0.6
    point = np.array([[1.05e-4, 1.05e-4, 2.5e-5]])  # in voxel (10, 10, 2), just above the plate
    volume = np.array([7.3 * packing * voxel**3])
    fines, left = deposit_fines(solid, voxel, np.zeros(3), point, volume, packing, reach=5e-5)
    assert left == 0.0
    assert fines.sum() * voxel**3 == pytest.approx(volume[0], rel=1e-12)
    assert fines.max() <= packing + 1e-15 and not fines[solid].any()
    assert fines[10, 10, 2] == pytest.approx(packing)  # the voxel of the neck itself is full
    assert np.count_nonzero(fines == packing) == 7 and np.count_nonzero(fines) == 8


def test_what_finds_no_room_is_reported_and_the_box_wraps_in_x_and_y():
    solid = np.ones((8, 8, 4), dtype=bool)
    solid[0, 0, 1] = solid[7, 0, 1] = False  # two fluid voxels either side of the periodic x side
    voxel = 1e-5
    fines, left = deposit_fines(solid, voxel, np.zeros(3), np.array([[1e-6, 5e-6, 1.5e-5]]), np.array([3 * voxel**3]),
                                packing=0.5, reach=3e-5)
    assert fines[0, 0, 1] == fines[7, 0, 1] == 0.5
    assert left == pytest.approx(2 * voxel**3, rel=1e-12)


def test_carman_permeability_of_a_pack():
    assert carman_permeability(1e-4, 0.4) == pytest.approx(1e-8 * 0.216 / (180 * 0.16))
    assert np.isinf(carman_permeability(1e-4, 0.0))
