"""Statistics of a contact face (pure numpy): its area mean and the paper's Rp, Rv, Ra over 3 x 3 blocks.

Conventions (docs/coupling.md):

* A *face displacement* is ``u_z`` of a plate's contact face in the plate-local frame of the rock stage: the
  face is ``z = 0``, the body ``z < 0``, so embedment (the face pushed into the rock) is negative.
* A face field lives on the nodes of a rectangular grid, ``(ny+1, nx+1)`` indexed ``[j, i]`` over the node
  coordinates ``face_x`` (nx+1,) and ``face_y`` (ny+1,), and is bilinear in each cell (the Q1 face of the FE
  plate).
* The *mean line* is the area mean of the face displacement (the trapezoid mean of the node grid, exact for
  the bilinear face field). Heights are measured from it: ``h = u_z - mean``.
* Paper Eqs. 8-10, over ``m`` equal blocks (3 x 3): in block ``i`` the peak height ``P_i`` is the largest
  height above the mean line and the valley depth ``V_i`` the largest depth below it (0 where a block has no
  point on that side); ``Rp = mean |P_i|``, ``Rv = mean |V_i|``, ``Ra = (Rp + Rv) / 2``.
* Besides the node grid, a surface may carry extra sample points (``points`` with ``values``): the contact
  points with the face displacement under each grain (the FE field at mesh scale plus the Hertz indentation at
  contact scale). They join the blocks they lie in; they do not change the mean line.

Callers: ``chain/rock.py`` (means of the FE faces, in the rock subprocess: numpy only), ``chain/coupling.py``
(mean lines and roughness of each rock iteration).

Rough fracture faces (docs/inputs.md ``surface:``, docs/mechanisms.md "roughness"):

* :class:`SelfAffine` is a periodic, self-affine height field given by its power spectrum: RMS height, Hurst
  exponent ``H`` and two cutoff *wavelengths* in metres, fixed independently of any mesh. The 2-D spectrum is
  ``C(q) ~ q^(-2(1+H))`` between the long cutoff (below it, the roll-off: flat) and the short cutoff (above it:
  nothing). The Fourier coefficients of every mode the cutoffs let through are drawn from the seed in an order
  that depends only on the plate and the short cutoff (:func:`self_affine_modes`), so every grid that resolves
  the short cutoff samples the same continuous surface (:func:`sample_modes`: exact, no aliasing).
* :func:`spectral_fit` recovers RMS and Hurst exponent from sampled heights (radially averaged spectrum).
* :func:`read_height_map` and :func:`resample_periodic`: a measured gridded height map (``.npy`` or ``.csv``),
  taken as one period of the face and interpolated periodically (bilinear) onto the plate grid.
* :func:`read_point_cloud`, :func:`grid_point_cloud` and :func:`point_cloud_heights`: a measured point cloud
  (scattered x, y, z: a profilometer or laser-scan export), its best-fit plane removed, interpolated onto a
  regular grid over the scan (linear on the Delaunay triangulation of the points and their periodic images;
  scipy's qhull, imported only there), then taken as one period of the face like a gridded map.
* :func:`stl_face_height`: a face between its grid nodes as the DEM's STL plates have it (two triangles per
  cell), to seat a pack on rough faces (:func:`seating_heights`).

Numpy only at import: ``chain/rock.py`` imports this module in the rock subprocess.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from proppant_wf.physics.interpolation import bilinear


@dataclass(frozen=True)
class Roughness:
    """Paper Eqs. 8-10 of one surface (m): mean peak height, mean valley depth, mean peak-to-valley height."""

    rp: float
    rv: float
    ra: float
    peaks: np.ndarray  # (by, bx) P_i per block
    valleys: np.ndarray  # (by, bx) V_i per block
    mean_line: float


def face_mean(face_x: np.ndarray, face_y: np.ndarray, field: np.ndarray) -> float:
    """Area mean of a node field (ny+1, nx+1) on a rectangular grid (trapezoid rule: exact for bilinear cells)."""
    face_x, face_y, field = np.asarray(face_x, float), np.asarray(face_y, float), np.asarray(field, float)
    area = (face_x[-1] - face_x[0]) * (face_y[-1] - face_y[0])
    return float(np.trapezoid(np.trapezoid(field, face_x, axis=1), face_y) / area)


def block_index(coord: np.ndarray, lo: float, hi: float, blocks: int) -> np.ndarray:
    """Block number (0 .. blocks-1) of coordinates in [lo, hi]; a point on an inner boundary goes to the upper
    block, the last boundary belongs to the last block."""
    k = np.floor((np.asarray(coord, float) - lo) / (hi - lo) * blocks + 1e-12).astype(np.int64)
    return np.clip(k, 0, blocks - 1)


def roughness(face_x: np.ndarray, face_y: np.ndarray, uz: np.ndarray, points: np.ndarray | None = None,
              values: np.ndarray | None = None, blocks: tuple[int, int] = (3, 3),
              mean_line: float | None = None) -> Roughness:
    """Rp, Rv, Ra of the face displacement ``uz`` (ny+1, nx+1) over ``blocks`` = (bx, by) equal blocks.

    ``points`` (N, 2) with ``values`` (N,) are extra samples of the same surface (e.g. under each contact).
    ``mean_line`` defaults to the area mean of the grid field.
    """
    face_x, face_y, uz = np.asarray(face_x, float), np.asarray(face_y, float), np.asarray(uz, float)
    if uz.shape != (face_y.size, face_x.size):
        raise ValueError(f"uz has shape {uz.shape}; expected (len(face_y), len(face_x)) = "
                         f"{(face_y.size, face_x.size)}")
    bx, by = blocks
    mean = face_mean(face_x, face_y, uz) if mean_line is None else float(mean_line)
    xx, yy = np.meshgrid(face_x, face_y)
    xs, ys, hs = [xx.ravel()], [yy.ravel()], [uz.ravel() - mean]
    if points is not None and len(points):
        pts = np.asarray(points, float).reshape(-1, 2)
        vals = np.asarray(values, float).ravel()
        if vals.size != len(pts):
            raise ValueError(f"{len(pts)} points but {vals.size} values")
        xs.append(pts[:, 0])
        ys.append(pts[:, 1])
        hs.append(vals - mean)
    x, y, h = np.concatenate(xs), np.concatenate(ys), np.concatenate(hs)
    ix = block_index(x, face_x[0], face_x[-1], bx)
    iy = block_index(y, face_y[0], face_y[-1], by)
    flat = iy * bx + ix
    peaks = np.zeros(bx * by)
    valleys = np.zeros(bx * by)
    np.maximum.at(peaks, flat, np.maximum(h, 0.0))
    np.maximum.at(valleys, flat, np.maximum(-h, 0.0))
    rp, rv = float(np.mean(np.abs(peaks))), float(np.mean(np.abs(valleys)))
    return Roughness(rp, rv, 0.5 * (rp + rv), peaks.reshape(by, bx), valleys.reshape(by, bx), mean)


# --- rough faces: a seeded, periodic, self-affine height field ---------------------------------------------

#: Grid cells per short-cutoff wavelength a plate grid needs (4: the shortest mode's crests and troughs are
#: nodes of the STL plate, not cut off by its triangles).
CELLS_PER_SHORT_CUTOFF = 4


@dataclass(frozen=True)
class SelfAffine:
    """The spectrum of a self-affine face (SI): ``C(q) = C0`` below ``q_L = 2 pi / long_cutoff`` (roll-off),
    ``C0 (q / q_L)^(-2 (1 + hurst))`` up to ``q_s = 2 pi / short_cutoff``, 0 above; scaled to ``rms``."""

    rms: float  # m, of the heights over the periodic cell
    hurst: float  # 0 < H <= 1
    short_cutoff: float  # m, the shortest wavelength
    long_cutoff: float  # m, the roll-off wavelength (above the plate's length: a pure power law)

    def spectrum(self, q: np.ndarray) -> np.ndarray:
        """The 2-D power spectrum's shape at wave numbers ``q`` (rad/m), 1 at the roll-off."""
        q = np.asarray(q, float)
        q_long, q_short = 2.0 * math.pi / self.long_cutoff, 2.0 * math.pi / self.short_cutoff
        shape = (np.maximum(q, q_long) / q_long) ** (-2.0 * (1.0 + self.hurst))
        return np.where((q > 0.0) & (q <= q_short * (1.0 + 1e-12)), shape, 0.0)


def mode_limits(length_x: float, length_y: float, short_cutoff: float) -> tuple[int, int]:
    """The largest mode numbers ``(mx, my)`` with a wavelength of at least ``short_cutoff`` along x and y."""
    return int(math.floor(length_x / short_cutoff + 1e-9)), int(math.floor(length_y / short_cutoff + 1e-9))


def required_cells(length: float, short_cutoff: float) -> int:
    """Plate grid cells along a side of ``length`` that resolve ``short_cutoff`` (:data:`CELLS_PER_SHORT_CUTOFF`
    per wavelength; at least enough to hold every mode without aliasing)."""
    modes = int(math.floor(length / short_cutoff + 1e-9))
    return max(2 * modes + 1, int(math.ceil(CELLS_PER_SHORT_CUTOFF * length / short_cutoff - 1e-9)))


def self_affine_modes(spec: SelfAffine, length_x: float, length_y: float, seed: int | tuple[int, ...]
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mode numbers ``m`` (Mx,), ``n`` (My,) and the complex coefficients ``d`` (Mx, My) of one seeded face:
    ``h(x, y) = sum d[a, b] exp(2 pi i (m[a] x / Lx + n[b] y / Ly))``, real (``d`` is Hermitian), mean 0, RMS
    ``spec.rms`` exactly (Parseval). The random numbers depend only on the seed and the mode box, never on a grid.
    """
    mx, my = mode_limits(length_x, length_y, spec.short_cutoff)
    m, n = np.arange(-mx, mx + 1), np.arange(-my, my + 1)
    M, N = np.meshgrid(m, n, indexing="ij")
    q = 2.0 * math.pi * np.hypot(M / length_x, N / length_y)
    noise = np.random.default_rng(seed).standard_normal((m.size, n.size, 2))
    c = (noise[..., 0] + 1j * noise[..., 1]) * np.sqrt(spec.spectrum(q))
    d = 0.5 * (c + np.conj(c[::-1, ::-1]))  # d[-k] = conj(d[k]): a real field
    power = float(np.sum(np.abs(d) ** 2))
    if power == 0.0:
        raise ValueError(f"no Fourier mode between the cutoffs on a {length_x:g} x {length_y:g} m plate")
    return m, n, d * (spec.rms / math.sqrt(power))


def sample_modes(m: np.ndarray, n: np.ndarray, d: np.ndarray, nx: int, ny: int) -> np.ndarray:
    """Heights ``(nx, ny)`` indexed [x, y] of the face of :func:`self_affine_modes` at ``x_i = i Lx / nx``,
    ``y_j = j Ly / ny`` (one period, no repeated end); exact when ``nx > 2 max|m|`` and ``ny > 2 max|n|``."""
    if nx <= 2 * int(np.max(np.abs(m))) or ny <= 2 * int(np.max(np.abs(n))):
        raise ValueError(f"a {nx} x {ny} grid cannot hold modes up to ({np.max(m)}, {np.max(n)}) without aliasing")
    grid = np.zeros((nx, ny), complex)
    grid[np.ix_(np.mod(m, nx), np.mod(n, ny))] = d
    return np.real(np.fft.ifft2(grid, norm="forward"))


def periodic_nodes(heights: np.ndarray) -> np.ndarray:
    """One period ``(nx, ny)`` of a periodic field as node values ``(nx+1, ny+1)``: the first row and column
    repeated at the far ends (the PlateFaces and STL plate grids span the cell including both ends)."""
    rows = np.concatenate([np.asarray(heights, float), np.asarray(heights, float)[:1]], axis=0)
    return np.concatenate([rows, rows[:, :1]], axis=1)


def self_affine_face(spec: SelfAffine, length_x: float, length_y: float, cells: int, seed: int | tuple[int, ...],
                     ra: float | None = None) -> np.ndarray:
    """A seeded self-affine face on the plate grid of ``cells`` x ``cells`` cells: node heights
    ``(cells+1, cells+1)`` indexed [x, y], mean 0, RMS ``spec.rms`` (or, given ``ra``, scaled so that the paper's
    Ra over 3 x 3 blocks, Eqs. 8-10, of the node heights is ``ra``)."""
    m, n, d = self_affine_modes(spec, length_x, length_y, seed)
    nodes = periodic_nodes(sample_modes(m, n, d, cells, cells))
    if ra is None:
        return nodes
    x, y = np.linspace(0.0, length_x, cells + 1), np.linspace(0.0, length_y, cells + 1)
    unit = roughness(x, y, nodes.T).ra
    return nodes * (ra / unit)


@dataclass(frozen=True)
class SpectralFit:
    """RMS height (m) and Hurst exponent fitted to a sampled face; ``slope`` of log C against log q."""

    rms: float
    hurst: float
    slope: float


def spectral_fit(heights: np.ndarray, length_x: float, length_y: float, short_cutoff: float,
                 long_cutoff: float) -> SpectralFit:
    """RMS and Hurst exponent of one period of a face, ``heights`` (nx, ny) indexed [x, y] (no repeated end).

    The Hurst exponent comes from a least-squares line of ``log |d_q|^2`` against ``log q`` over every Fourier
    mode between the cutoffs' wave numbers (``C ~ q^(-2(1+H))``). Each mode's power of a Gaussian face is the
    spectrum times an exponential variable, whose logarithm only shifts the line (by Euler's gamma): the slope is
    unbiased, and each mode weighs the same, so the few long waves do not dominate as they do in a ring average.
    """
    h = np.asarray(heights, float)
    nx, ny = h.shape
    d = np.fft.fft2(h - h.mean(), norm="forward")
    qx = 2.0 * math.pi * np.fft.fftfreq(nx, d=length_x / nx)
    qy = 2.0 * math.pi * np.fft.fftfreq(ny, d=length_y / ny)
    q = np.hypot(*np.meshgrid(qx, qy, indexing="ij")).ravel()
    power = (np.abs(d) ** 2).ravel()
    lo, hi = 2.0 * math.pi / long_cutoff, 2.0 * math.pi / short_cutoff
    band = (q >= lo * (1 - 1e-9)) & (q <= hi * (1 + 1e-9)) & (power > 0.0)
    if np.count_nonzero(band) < 8:
        raise ValueError("too few Fourier modes between the cutoffs to fit a spectrum")
    slope = float(np.polyfit(np.log(q[band]), np.log(power[band]), 1)[0])
    return SpectralFit(float(np.sqrt(np.mean((h - h.mean()) ** 2))), -0.5 * slope - 1.0, slope)


# --- measured faces ----------------------------------------------------------------------------------------

#: Most samples of a measured height map (a 2048 x 2048 profilometer map).
MAX_MAP_SAMPLES = 2048 * 2048


def read_height_map(path: str | Path) -> np.ndarray:
    """A gridded height map as stored: a 2-D array, rows along y and columns along x (an image of the face seen
    from the fracture), in the file's own length unit. ``.npy`` (no pickles) or ``.csv`` (numbers separated by
    commas, one row per line, ``#`` comments). ValueError (a short reason) for anything else."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".npy":
        grid = np.load(path, allow_pickle=False)
    elif suffix == ".csv":
        grid = np.loadtxt(path, delimiter=",", comments="#", ndmin=2, encoding="utf-8")
    else:
        raise ValueError("must be a .npy or .csv height map")
    if grid.ndim != 2 or min(grid.shape) < 2 or grid.size > MAX_MAP_SAMPLES:
        raise ValueError(f"must be a 2-D grid of 2 x 2 to {MAX_MAP_SAMPLES:,} heights; got shape {grid.shape}")
    if not np.issubdtype(grid.dtype, np.number) or np.iscomplexobj(grid):
        raise ValueError(f"must hold real numbers; got {grid.dtype}")
    grid = grid.astype(float)
    if not np.all(np.isfinite(grid)):
        raise ValueError("holds a NaN or infinite height")
    return grid


def resample_periodic(grid: np.ndarray, map_length_x: float, map_length_y: float, x: np.ndarray,
                      y: np.ndarray) -> np.ndarray:
    """Heights of a measured map (rows y, columns x; samples ``map_length / count`` apart, one period of the
    face) at the nodes ``x`` (nx,), ``y`` (ny,): ``(nx, ny)`` indexed [x, y], bilinear, wrapped around
    periodically, less their mean (heights from the mean plane)."""
    g = np.asarray(grid, float)
    rows, cols = g.shape
    gx, gy = np.linspace(0.0, map_length_x, cols + 1), np.linspace(0.0, map_length_y, rows + 1)
    X, Y = np.meshgrid(np.asarray(x, float), np.asarray(y, float), indexing="ij")
    wrapped = periodic_nodes(g.T).T  # (rows+1, cols+1): the map's nodes with its period closed
    heights = bilinear(gx, gy, wrapped, X, Y, periodic=True)
    return heights - _period_mean(heights)


def _period_mean(nodes: np.ndarray) -> float:
    """Mean of a node field over its cell: the trapezoid mean, which for a closed period is the mean of one period
    (the far row and column repeat the first); of the field as it is otherwise."""
    h = np.asarray(nodes, float)
    if h.shape[0] > 1 and h.shape[1] > 1 and np.array_equal(h[-1], h[0]) and np.array_equal(h[:, -1], h[:, 0]):
        return float(np.mean(h[:-1, :-1]))
    return float(np.mean(h))


# --- measured faces: a point cloud -------------------------------------------------------------------------

#: Fewest points of a point cloud (a 4 x 4 raster: a plane and some relief beyond it); the most is
#: :data:`MAX_MAP_SAMPLES`, as for a gridded map.
MIN_CLOUD_POINTS = 16
#: Largest point-cloud file read (bytes): 64 characters a point at the most points.
MAX_CLOUD_BYTES = 64 * MAX_MAP_SAMPLES
POINT_CLOUD_SUFFIXES = (".csv", ".txt", ".xyz")
_SEPARATORS = re.compile(r"[\s,;]+")  # profilometer exports: commas, semicolons, tabs or spaces
_LINES = re.compile(r"\r\n|\r|\n")  # Unix, Windows and old Mac line ends


@dataclass(frozen=True)
class CloudGrid:
    """A point cloud on a regular grid over its scan (SI): one period of the face, as a gridded map is."""

    heights: np.ndarray  # (rows, cols), rows along y: the heights less the best-fit plane (m)
    period_x: float  # m: the grid spans cols samples period_x / cols apart, from the scan's smallest x
    period_y: float
    plane: tuple[float, float, float]  # the removed plane z = a + b (x - x0) + c (y - y0): a (m), b, c
    origin: tuple[float, float]  # (x0, y0): the scan's smallest x and y (m), the plate's origin


def read_point_cloud(path: str | Path) -> np.ndarray:
    """A scattered point cloud as stored: ``(N, 3)`` columns x, y, z in the file's own units.

    UTF-8 text (``.csv``, ``.txt`` or ``.xyz``), one point a line, three numbers separated by commas,
    semicolons, tabs or spaces; ``#`` starts a comment; the first line may be a header (no number in it).
    ValueError with a short reason (the line, the allowed values) for anything else: another column count, a
    word or a NaN or infinite value, fewer than :data:`MIN_CLOUD_POINTS` or more than :data:`MAX_MAP_SAMPLES`
    points, an x, y given twice, points all on one line (:func:`check_cloud_geometry`).
    """
    path = Path(path)
    if path.suffix.lower() not in POINT_CLOUD_SUFFIXES:
        raise ValueError("must be a .csv, .txt or .xyz point cloud")
    size = path.stat().st_size
    if size > MAX_CLOUD_BYTES:
        raise ValueError(f"is {size / 1e6:.0f} MB; allowed up to {MAX_CLOUD_BYTES / 1e6:.0f} MB of x, y, z lines")
    try:
        text = path.read_bytes().decode("utf-8-sig")  # a byte-order mark as spreadsheets write it
    except UnicodeDecodeError:
        raise ValueError("is not UTF-8 text; allowed x, y, z numbers, one point a line") from None
    points, lines = _parse_cloud(text)
    if len(points) < MIN_CLOUD_POINTS:
        raise ValueError(f"has {len(points)} points; allowed {MIN_CLOUD_POINTS} to {MAX_MAP_SAMPLES:,}")
    check_cloud_geometry(points[:, :2], lines)
    return points


def _parse_cloud(text: str) -> tuple[np.ndarray, np.ndarray]:
    """The points ``(N, 3)`` of a point cloud's text and their line numbers ``(N,)`` (ValueError: why not)."""
    rows: list[list[float]] = []
    numbers: list[int] = []
    first = True
    for number, raw in enumerate(_LINES.split(text), 1):
        tokens = [t for t in _SEPARATORS.split(raw.split("#", 1)[0]) if t]
        if not tokens:
            continue
        values = [_number_or_none(t) for t in tokens]
        if first and all(v is None for v in values):  # a header: x,y,z or X(mm) Y(mm) Z(um)
            first = False
            continue
        first = False
        word = next((t for t, v in zip(tokens, values, strict=True) if v is None), None)
        if word is not None:
            raise ValueError(f"line {number}: {_echo(word)} is not a number; allowed x, y, z numbers "
                             "(a header first)")
        if len(values) != 3:
            raise ValueError(f"line {number} has {len(values)} columns; allowed 3 (x, y, z)")
        if not all(math.isfinite(v) for v in values):
            raise ValueError(f"line {number} holds a NaN or infinite value; allowed finite x, y, z")
        if len(rows) == MAX_MAP_SAMPLES:
            raise ValueError(f"has more than {MAX_MAP_SAMPLES:,} points; allowed {MIN_CLOUD_POINTS} to "
                             f"{MAX_MAP_SAMPLES:,}")
        rows.append(values)
        numbers.append(number)
    return np.array(rows, float).reshape(-1, 3), np.array(numbers, np.int64)


def _number_or_none(token: str) -> float | None:
    if "_" in token:  # float() reads 1_000 as 1000: no export writes that
        return None
    try:
        return float(token)
    except ValueError:
        return None


def _echo(token: str) -> str:
    """A word of a file as a message quotes it: printable ASCII, at most about 30 characters."""
    text = repr(token).encode("ascii", "backslashreplace").decode("ascii")
    return text if len(text) <= 30 else text[:26] + "...'"


def check_cloud_geometry(xy: np.ndarray, lines: np.ndarray | None = None) -> None:
    """ValueError unless the points ``xy`` (N, 2) are distinct and span an area (not all on one line): two
    heights at one x, y, or a scan without width, leave the interpolation undefined. ``lines``: each point's
    line in its file, for the message."""
    xy = np.asarray(xy, float)
    order = np.lexsort((xy[:, 1], xy[:, 0]))
    same = np.all(xy[order[1:]] == xy[order[:-1]], axis=1)
    if np.any(same):
        k = int(np.argmax(same))
        where = "" if lines is None else " on lines {} and {}".format(*sorted(lines[order[[k, k + 1]]]))
        x, y = xy[order[k]]
        raise ValueError(f"repeats the point x = {x:g}, y = {y:g}{where}; allowed each x, y once")
    spread = np.linalg.svd(xy - xy.mean(axis=0), compute_uv=False)
    if not spread[1] > 1e-9 * spread[0]:
        raise ValueError("has its points on one line; allowed a scan of an area (x and y both vary)")


def cloud_period(coord: np.ndarray) -> float:
    """The period along one axis of a scan taken as one period of the face: its span times ``n / (n - 1)``
    for ``n`` distinct coordinates. A raster of ``n`` columns ``s`` apart: ``n s``, as a gridded map of those
    samples; scattered points (``n`` about their count): the span, to within span / n."""
    c = np.asarray(coord, float)
    n = np.unique(c).size
    return float((c.max() - c.min()) * n / (n - 1))


def grid_point_cloud(points: np.ndarray) -> CloudGrid:
    """A point cloud ``(N, 3)`` (SI) on a regular grid over its scan, its best-fit plane removed.

    The least-squares plane through the points goes first (a scanned face is never level); the interpolation
    then fills only the relief, and the rim is not extrapolated along the tilt. The grid starts at the scan's
    smallest x and y, has its period (:func:`cloud_period`) and about the points' own spacing
    (:func:`_cloud_grid_shape`): a full, evenly spaced raster is its own grid; other points are interpolated
    (:func:`_interpolate_on_grid`).
    """
    p = np.asarray(points, float)
    x0, y0 = float(p[:, 0].min()), float(p[:, 1].min())
    x, y = p[:, 0] - x0, p[:, 1] - y0
    check_cloud_geometry(np.column_stack([x, y]))  # again in SI: a shift may merge points a rounding apart
    design = np.column_stack([np.ones_like(x), x - x.mean(), y - y.mean()])
    coef = np.linalg.lstsq(design, p[:, 2], rcond=None)[0]
    z = p[:, 2] - design @ coef
    px, py = cloud_period(x), cloud_period(y)
    if not (math.isfinite(px) and math.isfinite(py) and np.all(np.isfinite(z))):
        raise ValueError("spans more than the largest number; allowed finite x, y spans and heights")
    cols, rows = _cloud_grid_shape(x, y, px, py)
    heights = _raster_on_grid(x, y, z, cols, rows)
    if heights is None:
        heights = _interpolate_on_grid(x, y, z, px, py, cols, rows)
    if not np.all(np.isfinite(heights)):
        raise ValueError("gives heights beyond the largest number; allowed finite heights")
    a = float(coef[0] - coef[1] * x.mean() - coef[2] * y.mean())
    return CloudGrid(heights, px, py, (a, float(coef[1]), float(coef[2])), (x0, y0))


def _raster_on_grid(x: np.ndarray, y: np.ndarray, z: np.ndarray, cols: int, rows: int) -> np.ndarray | None:
    """The heights ``(rows, cols)`` of a full raster evenly spaced in x and in y, as they are (its points are
    the grid's nodes: what linear interpolation would give, without a triangulation); None for other clouds."""
    ux, uy = np.unique(x), np.unique(y)
    if (ux.size, uy.size) != (cols, rows) or x.size != cols * rows:
        return None
    for u in (ux, uy):
        step = np.diff(u)
        if not np.allclose(step, step.mean(), rtol=1e-6, atol=0.0):
            return None
    heights = np.empty((rows, cols))
    heights[np.searchsorted(uy, y), np.searchsorted(ux, x)] = z  # distinct x, y: every node once
    return heights


def _interpolate_on_grid(x: np.ndarray, y: np.ndarray, z: np.ndarray, period_x: float, period_y: float,
                         cols: int, rows: int) -> np.ndarray:
    """Heights ``(rows, cols)`` at the nodes ``(i period_x / cols, j period_y / rows)``: linear on the Delaunay
    triangulation (scipy's qhull) of the points and their periodic images near the cell's edges
    (:func:`_periodic_images`: the scan is one period, so its rim interpolates across the seam instead of along
    the hull's slivers); the nearest point's wherever a node is still outside the hull. The same values as
    ``scipy.interpolate.griddata(..., "linear")``, but the barycentric weights are computed here
    (:func:`_linear_on_nodes`): scipy's per-triangle LAPACK transforms take minutes on a busy node."""
    from scipy.spatial import Delaunay, QhullError, cKDTree  # scipy only here: the rock subprocess imports us

    hx, hy = period_x / cols, period_y / rows
    tx, ty, tz = _periodic_images(x, y, z, period_x, period_y, 3.0 * max(hx, hy))
    try:
        simplices = Delaunay(np.column_stack([tx, ty])).simplices
    except (QhullError, ValueError) as exc:
        code = re.search(r"QH\d+", str(exc))
        raise ValueError(f"cannot be triangulated (qhull {code.group() if code else 'refused'}); allowed points "
                         "spread over an area") from None
    heights = _linear_on_nodes(tx, ty, tz, simplices, hx, hy, cols, rows)
    rim = np.isnan(heights)
    if np.any(rim):  # none with the images around the scan; kept for a cloud thinner than the margin
        j, i = np.nonzero(rim)
        heights[rim] = tz[cKDTree(np.column_stack([tx, ty])).query(np.column_stack([i * hx, j * hy]))[1]]
    return heights


def _linear_on_nodes(x: np.ndarray, y: np.ndarray, z: np.ndarray, simplices: np.ndarray, hx: float, hy: float,
                     cols: int, rows: int, chunk: int = 1 << 18) -> np.ndarray:
    """Linear interpolation of ``z`` on the triangles ``simplices`` (T, 3) at the grid nodes ``(i hx, j hy)``:
    each triangle's barycentric weights at the nodes of its bounding box (:func:`_box_nodes`), kept where all
    three are >= 0 (to round-off); NaN at a node no triangle covers. ``chunk`` triangles at a time."""
    heights = np.full((rows, cols), np.nan)
    for start in range(0, len(simplices), chunk):
        tri = simplices[start:start + chunk]
        t, i, j = _box_nodes(x[tri], y[tri], hx, hy, cols, rows)
        corner = tri[t]  # (m, 3): the triangle of each (triangle, node) pair
        ax, ay = x[corner[:, 0]], y[corner[:, 0]]
        ux, uy = x[corner[:, 1]] - ax, y[corner[:, 1]] - ay
        vx, vy = x[corner[:, 2]] - ax, y[corner[:, 2]] - ay
        det = ux * vy - uy * vx
        px, py = i * hx - ax, j * hy - ay
        with np.errstate(divide="ignore", invalid="ignore"):
            b, c = (px * vy - py * vx) / det, (ux * py - uy * px) / det
        inside = (b >= -1e-9) & (c >= -1e-9) & (b + c <= 1 + 1e-9) & (det != 0)
        value = (1 - b - c) * z[corner[:, 0]] + b * z[corner[:, 1]] + c * z[corner[:, 2]]
        heights[j[inside], i[inside]] = value[inside]
    return heights


def _box_nodes(tx: np.ndarray, ty: np.ndarray, hx: float, hy: float, cols: int,
               rows: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For triangles with corners ``tx``, ``ty`` (t, 3): every pair (triangle ``t``, grid node ``(i, j)``) of a
    node of the grid ``(i hx, j hy)``, ``0 <= i < cols``, ``0 <= j < rows``, inside the triangle's bounding box."""
    i0 = np.maximum(np.ceil(tx.min(axis=1) / hx - 1e-9), 0).astype(np.int64)
    i1 = np.minimum(np.floor(tx.max(axis=1) / hx + 1e-9), cols - 1).astype(np.int64)
    j0 = np.maximum(np.ceil(ty.min(axis=1) / hy - 1e-9), 0).astype(np.int64)
    j1 = np.minimum(np.floor(ty.max(axis=1) / hy + 1e-9), rows - 1).astype(np.int64)
    ni, nj = np.maximum(i1 - i0 + 1, 0), np.maximum(j1 - j0 + 1, 0)
    count = ni * nj
    t = np.repeat(np.arange(len(tx)), count)
    k = np.arange(t.size) - np.repeat(np.cumsum(count) - count, count)  # the node's place in its box
    return t, i0[t] + k % np.maximum(ni[t], 1), j0[t] + k // np.maximum(ni[t], 1)


def _periodic_images(x: np.ndarray, y: np.ndarray, z: np.ndarray, period_x: float, period_y: float,
                     margin: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The points and their periodic images (shifted by a period in x, y or both) within ``margin`` of the
    period cell ``[0, period_x] x [0, period_y]``: triangulated together, the cell has no hull rim, and the
    seam between the scan's far and near edges is bridged as the periodic resampling's wrap cell is."""
    xs, ys, zs = [], [], []
    for i in (-1, 0, 1):
        for j in (-1, 0, 1):
            X, Y = x + i * period_x, y + j * period_y
            keep = (X >= -margin) & (X <= period_x + margin) & (Y >= -margin) & (Y <= period_y + margin)
            xs.append(X[keep])
            ys.append(Y[keep])
            zs.append(z[keep])
    return np.concatenate(xs), np.concatenate(ys), np.concatenate(zs)


def _cloud_grid_shape(x: np.ndarray, y: np.ndarray, period_x: float, period_y: float) -> tuple[int, int]:
    """Samples ``(cols, rows)`` of a cloud's grid: one per mean point spacing ``sqrt(period_x period_y / N)``,
    no more than the distinct x (y) coordinates (a raster: its own columns and rows), at least 2 and at most
    :data:`MAX_MAP_SAMPLES` in all."""
    # the aspect, not the spacing itself, which underflows for a scan in 1e-300 units; clamped: 2 samples beyond
    aspect = min(max(period_x / period_y, 1e-12), 1e12)
    cols = max(2, math.ceil(min(float(np.unique(x).size), math.sqrt(x.size * aspect)) - 1e-9))
    rows = max(2, math.ceil(min(float(np.unique(y).size), math.sqrt(x.size / aspect)) - 1e-9))
    return min(cols, MAX_MAP_SAMPLES // rows), rows


def load_point_cloud(path: str | Path, unit: float, xy_unit: float) -> CloudGrid:
    """A point-cloud file (:func:`read_point_cloud`) with x, y in ``xy_unit`` and z in ``unit`` (m per file
    unit each), on its detrended grid (:func:`grid_point_cloud`)."""
    return grid_point_cloud(read_point_cloud(path) * np.array([xy_unit, xy_unit, unit]))


def point_cloud_heights(path: str | Path, unit: float, xy_unit: float, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Heights ``(nx, ny)`` [x, y] (m) of a point-cloud file at the plate nodes ``x`` (nx,), ``y`` (ny,): its
    detrended grid (:func:`load_point_cloud`), the scan's smallest x, y at the plate's origin, taken as one
    period of the face and resampled like a gridded map (:func:`resample_periodic`: bilinear, wrapped, mean 0)."""
    grid = load_point_cloud(path, unit, xy_unit)
    return resample_periodic(grid.heights, grid.period_x, grid.period_y, x, y)


# --- a pack on rough faces -------------------------------------------------------------------------------

def stl_face_height(x_nodes: np.ndarray, y_nodes: np.ndarray, heights: np.ndarray, x: np.ndarray,
                    y: np.ndarray) -> np.ndarray:
    """The face of node ``heights`` (nx+1, ny+1) [x, y] at points ``x``, ``y`` (wrapped periodically) as the
    DEM's STL plate has it: per cell the triangles (i, j)-(i+1, j)-(i+1, j+1) and (i, j)-(i+1, j+1)-(i, j+1)
    (``chain.dem.write_plate_stl``)."""
    h = np.asarray(heights, float)
    nx, ny = h.shape[0] - 1, h.shape[1] - 1
    lx, ly = float(x_nodes[-1] - x_nodes[0]), float(y_nodes[-1] - y_nodes[0])
    sx = np.mod((np.asarray(x, float) - x_nodes[0]) / lx, 1.0) * nx
    sy = np.mod((np.asarray(y, float) - y_nodes[0]) / ly, 1.0) * ny
    i, j = np.minimum(sx.astype(np.int64), nx - 1), np.minimum(sy.astype(np.int64), ny - 1)
    s, t = sx - i, sy - j
    a, b, c, d = h[i, j], h[i + 1, j], h[i + 1, j + 1], h[i, j + 1]
    return np.where(s >= t, a + s * (b - a) + t * (c - b), a + s * (c - d) + t * (d - a))


def seating_heights(x_nodes: np.ndarray, y_nodes: np.ndarray, bottom: np.ndarray, top: np.ndarray,
                    centers: np.ndarray, radii: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where grains meet rough faces: per grain the centre height ``touch`` (N,) at which it rests on the bottom
    face, and the height ``reach`` (N,) above its centre that the top face's plane must have for the grain to
    clear the top face.

    Each grain's footprint is sampled on a lattice finer than the face grid (:func:`stl_face_height`); a sphere
    clears a face point ``h`` at distance ``r`` when ``z - sqrt(R^2 - r^2) >= h`` (bottom) and
    ``z + sqrt(R^2 - r^2) <= Z + h`` (top plane ``Z``).
    """
    step = 0.25 * min(float(np.min(np.diff(x_nodes))), float(np.min(np.diff(y_nodes))), float(np.min(radii)))
    centers, radii = np.asarray(centers, float), np.asarray(radii, float)
    touch, reach = np.empty(radii.size), np.empty(radii.size)
    for g, ((cx, cy, _), r) in enumerate(zip(centers, radii, strict=True)):
        k = np.arange(-np.ceil(r / step), np.ceil(r / step) + 1) * step
        DX, DY = np.meshgrid(k, k, indexing="ij")
        inside = DX**2 + DY**2 <= r * r
        dx, dy = DX[inside], DY[inside]
        cap = np.sqrt(np.maximum(r * r - dx**2 - dy**2, 0.0))
        touch[g] = np.max(stl_face_height(x_nodes, y_nodes, bottom, cx + dx, cy + dy) + cap)
        reach[g] = np.max(cap - stl_face_height(x_nodes, y_nodes, top, cx + dx, cy + dy))
    return touch, reach


def lift_apart(centers: np.ndarray, radii: np.ndarray, length_x: float, length_y: float,
               rounds: int = 100) -> np.ndarray:
    """Centre heights (N,) with every overlap of two grains removed by lifting the higher one straight up until
    the two just touch (x, y periodic); heights only grow, so grains resting on a face stay clear of it. A
    monolayer set down grain by grain on a rough face needs this where a small grain sits beside a large one."""
    xyz = np.asarray(centers, float)
    z, r = xyz[:, 2].copy(), np.asarray(radii, float)
    box = np.array([length_x, length_y])
    d = xyz[:, None, :2] - xyz[None, :, :2]
    d -= box * np.round(d / box)
    planar = np.sum(d**2, axis=-1)
    contact = (r[:, None] + r[None, :]) ** 2
    np.fill_diagonal(contact, 0.0)
    for _ in range(rounds):
        gap = planar + (z[:, None] - z[None, :]) ** 2 - contact
        i, j = np.nonzero(np.triu(gap < -1e-12 * contact, 1))
        if not i.size:
            return z
        upper = np.where(z[i] >= z[j], i, j)
        lower = np.where(upper == i, j, i)
        need = z[lower] + np.sqrt(np.maximum(contact[i, j] - planar[i, j], 0.0))
        np.maximum.at(z, upper, need)
    return z
