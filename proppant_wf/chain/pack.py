"""Initial proppant packs: grain sizes from the case's distribution, count from the concentration,
placement without overlaps in a box periodic in x and y.

Monolayer: grains rest on the bottom face (z = r) and are spread over it by overlap removal in 2-D.
Multilayer: grains are spread through a loose slab (solid fraction ``LOOSE_FRACTION``) by overlap
removal in 3-D; the closure in the DEM stage then compacts it. Gravity is left out: at closure
stresses of MPa it is ~1e-5 of the contact forces.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from proppant_wf.case import Case

LOOSE_FRACTION = 0.45  # solid fraction of the initial multilayer slab (random loose packing ~0.55-0.60)


@dataclass
class Pack:
    """Grains between two plates: centres (N, 3) and radii (N,) in metres, box [0, Lx] x [0, Ly]."""

    centers: np.ndarray
    radii: np.ndarray
    length_x: float
    length_y: float
    top: float  # height of the slab's top, where the upper plate starts (before clearance)

    @property
    def count(self) -> int:
        return int(self.radii.size)

    def solid_volume(self) -> float:
        return float(np.sum(4.0 / 3.0 * np.pi * self.radii**3))

    def max_overlap(self) -> float:
        """Largest overlap between grains (m), honouring the periodic x-y box."""
        return _max_overlap(self.centers, self.radii, self.length_x, self.length_y, periodic_z=False)


def grain_count(case: Case, rng: np.random.Generator) -> np.ndarray:
    """Diameters of the grains for the case's concentration (layers or mass per area)."""
    dist = case.size_distribution
    area = case.plates.length_x * case.plates.length_y
    conc = case.concentration
    if conc.areal_density is not None:
        mass = conc.areal_density * area
        n = max(1, int(round(mass / (case.proppant.density * dist.mean_grain_volume()))))
        return dist.sample(n, rng)
    # full monolayer: projected grain area covers `coverage` of the face, per layer
    mean_disc = _mean_disc_area(dist, rng)
    n = max(1, int(round(conc.layers * conc.coverage * area / mean_disc)))
    return dist.sample(n, rng)


def build(case: Case) -> Pack:
    """The case's initial pack (deterministic for a given ``dem.seed``)."""
    rng = np.random.default_rng(case.dem.seed)
    d = np.sort(grain_count(case, rng))[::-1]
    r = d / 2.0
    lx, ly = case.plates.length_x, case.plates.length_y
    projected = np.sum(np.pi * r**2) / (lx * ly)
    if projected <= 0.86:
        # fits as one layer on the bottom face
        xy = _with_retries(lambda: _inflate(rng.random((r.size, 2)) * [lx, ly], r, (lx, ly)))
        centers = np.column_stack([xy, r])
        return Pack(centers, r, lx, ly, top=float(np.max(2 * r)))
    height = np.sum(4 / 3 * np.pi * r**3) / (LOOSE_FRACTION * lx * ly)
    height = max(height, 2.0 * r.max() * 1.05)
    start = rng.random((r.size, 3)) * [lx, ly, 1.0]
    start[:, 2] = r + start[:, 2] * (height - 2 * r)
    centers = _with_retries(lambda: _inflate(start, r, (lx, ly), z_range=(0.0, height)))
    return Pack(centers, r, lx, ly, top=float(np.max(centers[:, 2] + r)))


def _with_retries(place, tries: int = 4) -> np.ndarray:
    """Placement from a few random starts: a dense random start occasionally jams."""
    for attempt in range(tries):
        try:
            return place()
        except RuntimeError:
            if attempt == tries - 1:
                raise
    raise AssertionError("unreachable")


def _mean_disc_area(dist, rng: np.random.Generator) -> float:
    sample = dist.sample(20_000, rng)
    return float(np.mean(np.pi * sample**2 / 4.0))


def _inflate(points: np.ndarray, r: np.ndarray, box: tuple[float, float],
             z_range: tuple[float, float] | None = None) -> np.ndarray:
    """Grow the grains from 60 % of their size to full size, removing overlaps at each step.

    Growing slowly lets dense arrangements form that a single relaxation at full size cannot reach.
    """
    x = points
    for scale in np.linspace(0.6, 1.0, 9):
        x = _relax(x, r * scale, box, z_range, max_sweeps=2000 if scale < 1.0 else 20_000,
                   strict=scale == 1.0)
    return x


def _relax(points: np.ndarray, r: np.ndarray, box: tuple[float, float],
           z_range: tuple[float, float] | None = None, max_sweeps: int = 20_000,
           strict: bool = True) -> np.ndarray:
    """Push overlapping grains apart until no two overlap (tolerance 1e-6 of the smallest radius).

    Works in 2-D (x, y periodic) or 3-D (z bounded by ``z_range``, each centre kept at least its
    radius from the bounds). Pairwise half-overlap moves, accumulated per sweep; converges well below
    jamming (area fraction < ~0.84 in 2-D, solid fraction < ~0.6 in 3-D).
    """
    x = points.copy()
    dim = x.shape[1]
    period = np.array(box + ((np.inf,) if dim == 3 else ()))
    # cKDTree wants a finite box in every dimension: make z "periodic" over a length it never wraps
    tree_box = period.copy()
    if dim == 3:
        tree_box[2] = 10.0 * (z_range[1] - z_range[0]) + 1.0
    from scipy.spatial import cKDTree  # imported here: a cached rerun never builds a pack

    tol = 1e-6 * r.min()
    cutoff = 2.0 * r.max()
    for _ in range(max_sweeps):
        x[:, 0] %= box[0]
        x[:, 1] %= box[1]
        if dim == 3:
            x[:, 2] = np.clip(x[:, 2], z_range[0] + r, z_range[1] - r)
        pairs = cKDTree(x, boxsize=tree_box).query_pairs(cutoff, output_type="ndarray")
        if pairs.size == 0:
            return x
        i, j = pairs[:, 0], pairs[:, 1]
        delta = x[i] - x[j]
        delta[:, :2] -= np.round(delta[:, :2] / period[:2]) * period[:2]
        dist = np.linalg.norm(delta, axis=1)
        overlap = r[i] + r[j] - dist
        hit = overlap > tol
        if not hit.any():
            return x
        i, j, delta, dist, overlap = i[hit], j[hit], delta[hit], dist[hit], overlap[hit]
        dist = np.maximum(dist, 1e-12 * r.min())
        # move each grain by half the overlap plus a little, weighted so that small grains move more
        share_i = r[j] ** 3 / (r[i] ** 3 + r[j] ** 3)
        push = (overlap * 1.02 + tol)[:, None] * delta / dist[:, None]
        move = np.zeros_like(x)
        np.add.at(move, i, push * share_i[:, None])
        np.add.at(move, j, -push * (1.0 - share_i)[:, None])
        x += move
    if not strict:
        return x
    raise RuntimeError("pack: could not remove the overlaps; lower concentration.coverage")


def _max_overlap(centers: np.ndarray, r: np.ndarray, lx: float, ly: float, periodic_z: bool) -> float:
    from scipy.spatial import cKDTree

    zspan = np.ptp(centers[:, 2]) + 4 * r.max() + 1.0
    tree = cKDTree(np.column_stack([centers[:, 0] % lx, centers[:, 1] % ly, centers[:, 2]]),
                   boxsize=[lx, ly, 10 * zspan])
    pairs = tree.query_pairs(2 * r.max(), output_type="ndarray")
    if pairs.size == 0:
        return 0.0
    i, j = pairs[:, 0], pairs[:, 1]
    delta = centers[i] - centers[j]
    delta[:, 0] -= np.round(delta[:, 0] / lx) * lx
    delta[:, 1] -= np.round(delta[:, 1] / ly) * ly
    overlap = r[i] + r[j] - np.linalg.norm(delta, axis=1)
    return float(max(0.0, overlap.max()))
