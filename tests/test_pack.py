import numpy as np
import pytest

from proppant_wf.chain import pack
from tests.conftest import small_case


@pytest.mark.parametrize("layers", [1, 2, 3])
def test_packs_have_no_overlaps_and_grow_with_layers(layers):
    c = small_case(concentration={"layers": layers}, plates={"length_x": "4 mm", "length_y": "4 mm"})
    p = pack.build(c)
    assert p.max_overlap() < 1e-6 * p.radii.min()
    assert np.all(p.centers[:, 2] - p.radii >= -1e-12)  # nothing below the bottom face
    assert np.all((p.centers[:, 0] >= 0) & (p.centers[:, 0] < 4e-3))
    mono = pack.build(small_case(plates={"length_x": "4 mm", "length_y": "4 mm"}))
    assert p.count == pytest.approx(layers * mono.count, rel=0.1)
    assert len(np.unique(p.radii)) > p.count // 2  # polydisperse


def test_monolayer_covers_the_face():
    c = small_case(plates={"length_x": "6 mm", "length_y": "6 mm"})
    p = pack.build(c)
    coverage = np.sum(np.pi * p.radii**2) / 36e-6
    assert coverage == pytest.approx(c.concentration.coverage, abs=0.06)
    assert np.allclose(p.centers[:, 2], p.radii)  # a monolayer rests on the bottom face


def test_areal_concentration_sets_the_mass():
    c = small_case(concentration={"areal_density": "0.5 lb/ft2"}, plates={"length_x": "5 mm", "length_y": "5 mm"})
    p = pack.build(c)
    mass = p.solid_volume() * c.proppant.density
    target = 0.5 * 4.882428 * 25e-6
    assert mass == pytest.approx(target, rel=0.1)


def test_same_seed_same_pack_other_seed_other_pack():
    a, b = pack.build(small_case()), pack.build(small_case())
    assert np.array_equal(a.centers, b.centers)
    c = pack.build(small_case(dem={"seed": 7}))
    assert c.count != a.count or not np.allclose(c.centers, a.centers)
