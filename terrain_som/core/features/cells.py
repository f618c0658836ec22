"""Exteroceptive terrain features d_sa = (s1, s2, s3, a1, a2) on a 2-D grid in the map frame.

Each grid cell keeps *sufficient statistics* of the points that fell into it (point
count, sums of x, y, z and of their outer products, count and sums of CIELAB a*, b*),
so that cells seen in many frames, and the union of several cells, are combined exactly
(up to floating-point rounding) instead of averaging per-frame features.

Shape features (s1, s2, s3)
    From the eigenvalues l1 >= l2 >= l3 >= 0 of the population covariance of the cell's
    points (x, y, z in metres, map frame).  The paper cites Kragh et al. 2015 for "three
    shape features"; we could not obtain the exact formulas used by the authors, so we
    use the standard normalised eigenvalue features of that family (Demantke/Weinmann):

    - s1 linearity  = (l1 - l2) / l1
    - s2 planarity  = (l2 - l3) / l1
    - s3 scattering = l3 / l1

    They are dimensionless, lie in [0, 1], sum to 1, and are invariant to rotation
    (a tilted plane gives the same features as a flat one) and to the scale of the
    cell.  A degenerate cell (l1 == 0: all points identical) gives NaN.

Appearance features (a1, a2)
    Means of CIELAB a* and b* in true CIELAB units (D65 white, sRGB companding; not
    OpenCV's offset and scaled 8-bit Lab).  A cloud without colour updates the shape
    statistics only; a cell whose points never had colour has a1 = a2 = NaN.

Cell layout
    ix = floor((x - x0) / res), iy = floor((y - y0) / res); arrays are row-major
    (iy, ix), i.e. the same order as nav_msgs/OccupancyGrid data (index = ix + iy * nx,
    origin = corner of cell (0, 0)).

Numerical stability
    Sums are stored relative to a per-cell reference point (the cell centre in x, y and
    the first z seen in the cell), so millimetre-scale eigenvalues survive in float64
    even tens of metres from the origin.

Bounded memory
    The grid has a fixed extent (default 40 m x 40 m = 400 x 400 cells at 0.1 m, about
    20 MB, centred on the map origin unless an origin is given; use
    ``FeatureGrid.centred_on`` to centre it where the robot starts).  It does not scroll:
    points outside it are refused and counted in ``counters['outside']``.  The extent
    is capped at ``MAX_CELLS`` cells.

Validity
    A cell is *valid* when it has at least ``min_points`` points and finite shape
    features; it is *complete* when additionally at least ``min_points`` of its points
    had colour (so a1, a2 are defined).  Only complete cells give a full d_sa.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from terrain_som.core.geometry import quaternion_to_matrix

#: Default cell size [m]: the paper's test grid has 380 x 30 cells over 38 m x 3 m.
DEFAULT_RESOLUTION = 0.1
#: Default grid extent (width x, height y) [m] around the grid centre.
DEFAULT_SIZE = (40.0, 40.0)
#: Minimum number of points for a cell to have features (and coloured points for a1, a2);
#: an RGB-D camera 0.3 m above ground puts hundreds of points in a 0.1 m cell.
DEFAULT_MIN_POINTS = 10
#: Largest allowed grid (cells); 16 float64 statistics per cell -> about 1.3 GB at the cap.
MAX_CELLS = 10_000_000

#: Linear sRGB -> CIE XYZ (D65) matrix (IEC 61966-2-1, Lindbloom's digits).
SRGB_TO_XYZ = np.array([[0.4124564, 0.3575761, 0.1804375],
                        [0.2126729, 0.7151522, 0.0721750],
                        [0.0193339, 0.1191920, 0.9503041]])
#: D65 reference white (X, Y, Z) ~ (0.95047, 1.0, 1.08883): the matrix row sums, so that
#: sRGB white maps to a* = b* = 0 exactly.
D65_WHITE = SRGB_TO_XYZ.sum(axis=1)
#: XYZ / white, folded into one matrix.
_M_LAB = SRGB_TO_XYZ / D65_WHITE[:, None]


def _srgb_to_linear(c: np.ndarray) -> np.ndarray:
    """Inverse sRGB companding of values in [0, 1]."""
    c = np.asarray(c, dtype=np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


#: uint8 sRGB value -> linear intensity in [0, 1].
_LINEAR_LUT = _srgb_to_linear(np.arange(256) / 255.0)
#: cbrt(k / 1024), k = 0..1024: initial guess of the fast cube root (XYZ/white is in [0, 1]).
_CBRT_LUT = np.cbrt(np.arange(1025) / 1024.0)

# Statistic columns of the grid's (ncells, _NSTAT) float64 array.
_N, _ZREF, _SX, _SY, _SZ, _SXX, _SXY, _SXZ, _SYY, _SYZ, _SZZ, _NAB, _SA, _SB = range(14)
_NSTAT = 16  # padded to 128 bytes per cell


# --------------------------------------------------------------------------------------
# Colour
# --------------------------------------------------------------------------------------

def unpack_rgb(packed: np.ndarray) -> np.ndarray:
    """(N,) packed PCL colour -> (N, 3) uint8 RGB.

    ``packed`` is the float32 ``rgb`` field (bits 0x00RRGGBB) or the uint32 ``rgba``
    field (0xAARRGGBB); the float is reinterpreted bit-wise, not converted.
    """
    packed = np.asarray(packed)
    if packed.dtype == np.float32:
        u = packed.view(np.uint32)
    elif packed.dtype in (np.uint32, np.int32):
        u = packed.view(np.uint32)
    else:
        raise ValueError(f"packed colour must be float32 (rgb) or uint32 (rgba), "
                         f"got {packed.dtype}")
    u = u.reshape(-1)
    out = np.empty((u.shape[0], 3), dtype=np.uint8)
    out[:, 0] = (u >> 16) & 0xFF
    out[:, 1] = (u >> 8) & 0xFF
    out[:, 2] = u & 0xFF
    return out


def _linear_rgb(rgb: np.ndarray) -> np.ndarray:
    rgb = np.asarray(rgb)
    if rgb.ndim != 2 or rgb.shape[1] != 3:
        raise ValueError(f"rgb must have shape (N, 3), got {rgb.shape}")
    if rgb.dtype == np.uint8:
        return _LINEAR_LUT[rgb]
    if np.issubdtype(rgb.dtype, np.floating):
        return _srgb_to_linear(np.clip(rgb, 0.0, 1.0))
    raise ValueError(f"rgb must be uint8 or float in [0, 1], got {rgb.dtype}")


def _lab_f(t: np.ndarray) -> np.ndarray:
    eps = (6.0 / 29.0) ** 3
    return np.where(t > eps, np.cbrt(t), t / (3.0 * (6.0 / 29.0) ** 2) + 4.0 / 29.0)


def rgb_to_ab(rgb: np.ndarray) -> np.ndarray:
    """(N, 3) sRGB (uint8, or float in [0, 1]) -> (N, 2) float32 CIELAB (a*, b*), D65.

    True CIELAB units (a*, b* roughly in [-128, 127]); NaN colour gives NaN.
    """
    rgb = np.asarray(rgb)
    if rgb.dtype == np.uint8 and rgb.ndim == 2 and rgb.shape[1] == 3:
        out = np.empty((rgb.shape[0], 2), dtype=np.float32)
        _rgb8_to_ab(rgb, _LINEAR_LUT, _CBRT_LUT, _M_LAB, out)
        return out
    lin = _linear_rgb(rgb)
    f = _lab_f(lin @ _M_LAB.T)
    out = np.empty((lin.shape[0], 2), dtype=np.float32)
    out[:, 0] = 500.0 * (f[:, 0] - f[:, 1])
    out[:, 1] = 200.0 * (f[:, 1] - f[:, 2])
    return out


def _as_points(xyz: np.ndarray) -> np.ndarray:
    xyz = np.asarray(xyz)
    if xyz.shape[-1:] != (3,):
        raise ValueError(f"points must have shape (..., 3), got {xyz.shape}")
    if not np.issubdtype(xyz.dtype, np.floating):
        raise ValueError(f"points must be float, got {xyz.dtype}")
    return xyz.reshape(-1, 3)


# --------------------------------------------------------------------------------------
# Shape features and cell statistics
# --------------------------------------------------------------------------------------

def shape_features(cov: np.ndarray) -> np.ndarray:
    """(..., 3, 3) covariance -> (..., 3) (s1 linearity, s2 planarity, s3 scattering).

    NaN where l1 == 0 or the covariance is not finite.
    """
    cov = np.asarray(cov, dtype=np.float64)
    if cov.shape[-2:] != (3, 3):
        raise ValueError(f"covariance must have shape (..., 3, 3), got {cov.shape}")
    out = np.full(cov.shape[:-2] + (3,), np.nan)
    ok = np.all(np.isfinite(cov), axis=(-2, -1))
    if not np.any(ok):
        return out
    lam = np.linalg.eigvalsh(cov[ok])[..., ::-1]  # descending
    lam = np.maximum(lam, 0.0)
    l1 = lam[..., 0]
    good = l1 > 0
    with np.errstate(invalid="ignore", divide="ignore"):
        f = np.stack([(lam[..., 0] - lam[..., 1]) / l1,
                      (lam[..., 1] - lam[..., 2]) / l1,
                      lam[..., 2] / l1], axis=-1)
    f[~good] = np.nan
    out[ok] = f
    return out


@dataclass(frozen=True)
class CellStats:
    """Reference-free sufficient statistics of K point sets (cells), exactly combinable.

    count (K,) points; mean (K, 3) [m] mean x, y, z (NaN if empty); scatter (K, 3, 3)
    [m^2] sum of outer products of deviations from the mean; count_ab (K,) points with
    colour; sum_ab (K, 2) sums of CIELAB a*, b*.
    """

    count: np.ndarray
    mean: np.ndarray
    scatter: np.ndarray
    count_ab: np.ndarray
    sum_ab: np.ndarray

    def __len__(self) -> int:
        return int(self.count.shape[0])

    @classmethod
    def from_points(cls, xyz: np.ndarray, ab: np.ndarray | None = None) -> CellStats:
        """Statistics of one point set (K = 1); non-finite points/colours are ignored."""
        p = _as_points(xyz).astype(np.float64)
        ok = np.all(np.isfinite(p), axis=1)
        p = p[ok]
        n = p.shape[0]
        mean = p.mean(axis=0) if n else np.full(3, np.nan)
        d = p - mean if n else p
        scatter = d.T @ d
        if ab is None:
            n_ab, s_ab = 0, np.zeros(2)
        else:
            ab = np.asarray(ab, dtype=np.float64).reshape(-1, 2)
            if ab.shape[0] != ok.shape[0]:
                raise ValueError(f"ab has {ab.shape[0]} rows for {ok.shape[0]} points")
            ab = ab[ok]
            ab = ab[np.all(np.isfinite(ab), axis=1)]
            n_ab, s_ab = ab.shape[0], ab.sum(axis=0)
        return cls(np.array([float(n)]), mean[None], scatter[None],
                   np.array([float(n_ab)]), s_ab[None])

    def combined(self) -> CellStats:
        """Statistics of the union of all K sets (K = 1), by the parallel-variance formula."""
        n_i = self.count
        nz = n_i > 0
        n = float(n_i.sum())
        if n == 0:
            mean = np.full(3, np.nan)
            scatter = np.zeros((3, 3))
        else:
            mean = (n_i[nz, None] * self.mean[nz]).sum(axis=0) / n
            d = self.mean[nz] - mean
            scatter = self.scatter[nz].sum(axis=0) + np.einsum("k,ki,kj->ij", n_i[nz], d, d)
        return CellStats(np.array([n]), mean[None], scatter[None],
                         np.array([float(self.count_ab.sum())]),
                         self.sum_ab.sum(axis=0)[None])

    def covariance(self) -> np.ndarray:
        """(K, 3, 3) population covariance [m^2] (NaN for empty sets)."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return self.scatter / np.where(self.count > 0, self.count, np.nan)[:, None, None]

    def descriptors(self, min_points: int = 1) -> np.ndarray:
        """(K, 5) d_sa; shape NaN below min_points points, a1/a2 NaN below min_points colours."""
        out = np.full((len(self), 5), np.nan)
        enough = self.count >= max(min_points, 1)
        if np.any(enough):
            out[enough, :3] = shape_features(self.covariance()[enough])
        col = self.count_ab >= max(min_points, 1)
        out[col, 3:] = self.sum_ab[col] / self.count_ab[col, None]
        return out


def points_descriptor(xyz: np.ndarray, rgb: np.ndarray | None = None,
                      min_points: int = 1) -> np.ndarray:
    """(5,) d_sa of one point set, with exactly the grid's feature definition.

    ``xyz`` (N, 3) [m]; ``rgb`` (N, 3) uint8 or float in [0, 1], or None (a1 = a2 = NaN).
    """
    ab = None if rgb is None else rgb_to_ab(np.asarray(rgb).reshape(-1, 3))
    return CellStats.from_points(xyz, ab).descriptors(min_points)[0]


@dataclass(frozen=True)
class FeatureSet:
    """Features of K grid cells.

    indices (K, 2) int (row = iy, col = ix); centres (K, 3) [m] cell centre x, y and mean
    z in the map frame; d_sa (K, 5); count (K,) points; complete (K,) bool (all 5 finite).
    """

    indices: np.ndarray
    centres: np.ndarray
    d_sa: np.ndarray
    count: np.ndarray
    complete: np.ndarray

    def __len__(self) -> int:
        return int(self.indices.shape[0])


# --------------------------------------------------------------------------------------
# numba kernels
# --------------------------------------------------------------------------------------

@njit(cache=True, inline="always")
def _cell_index(x, y, x0, y0, inv_res, nx, ny):
    fx = (x - x0) * inv_res
    fy = (y - y0) * inv_res
    if not (fx >= 0.0 and fx < nx and fy >= 0.0 and fy < ny):
        return -1, 0, 0
    ix = int(fx)
    iy = int(fy)
    return iy * nx + ix, ix, iy


@njit(cache=True, inline="always")
def _add_point(stats, c, ix, iy, x, y, z, x0, y0, res, a, b, has_ab):
    row = stats[c]
    if row[_N] == 0.0:
        row[_ZREF] = z
    dx = x - (x0 + (ix + 0.5) * res)
    dy = y - (y0 + (iy + 0.5) * res)
    dz = z - row[_ZREF]
    row[_N] += 1.0
    row[_SX] += dx
    row[_SY] += dy
    row[_SZ] += dz
    row[_SXX] += dx * dx
    row[_SXY] += dx * dy
    row[_SXZ] += dx * dz
    row[_SYY] += dy * dy
    row[_SYZ] += dy * dz
    row[_SZZ] += dz * dz
    if has_ab and np.isfinite(a) and np.isfinite(b):
        row[_NAB] += 1.0
        row[_SA] += a
        row[_SB] += b


@njit(cache=True, inline="always")
def _fast_cbrt(t, table):
    """Cube root of t > 0.008: table guess + two Halley steps (~1e-15 rel.; libm is slower)."""
    k = int(t * 1024.0 + 0.5)
    if k > 1024:
        k = 1024
    y = table[k]
    for _ in range(2):
        y3 = y * y * y
        y = y * (y3 + 2.0 * t) / (2.0 * y3 + t)
    return y


@njit(cache=True)
def _integrate_map_points(xyz, ab, has_ab, stats, x0, y0, res, nx, ny):
    """Accumulate map-frame points; returns (accepted, invalid, outside)."""
    inv_res = 1.0 / res
    acc = 0
    bad = 0
    out = 0
    for i in range(xyz.shape[0]):
        x = np.float64(xyz[i, 0])
        y = np.float64(xyz[i, 1])
        z = np.float64(xyz[i, 2])
        if not (np.isfinite(x) and np.isfinite(y) and np.isfinite(z)):
            bad += 1
            continue
        c, ix, iy = _cell_index(x, y, x0, y0, inv_res, nx, ny)
        if c < 0:
            out += 1
            continue
        a = 0.0
        b = 0.0
        if has_ab:
            a = np.float64(ab[i, 0])
            b = np.float64(ab[i, 1])
        _add_point(stats, c, ix, iy, x, y, z, x0, y0, res, a, b, has_ab)
        acc += 1
    return acc, bad, out


@njit(cache=True, inline="always")
def _lab_ab(lr, lg, lb, cbrt_lut, m_lab):
    """Linear RGB -> (a*, b*)."""
    eps = (6.0 / 29.0) ** 3
    k = 1.0 / (3.0 * (6.0 / 29.0) ** 2)
    c0 = 4.0 / 29.0
    fx = m_lab[0, 0] * lr + m_lab[0, 1] * lg + m_lab[0, 2] * lb
    fy = m_lab[1, 0] * lr + m_lab[1, 1] * lg + m_lab[1, 2] * lb
    fz = m_lab[2, 0] * lr + m_lab[2, 1] * lg + m_lab[2, 2] * lb
    fx = _fast_cbrt(fx, cbrt_lut) if fx > eps else fx * k + c0
    fy = _fast_cbrt(fy, cbrt_lut) if fy > eps else fy * k + c0
    fz = _fast_cbrt(fz, cbrt_lut) if fz > eps else fz * k + c0
    return 500.0 * (fx - fy), 200.0 * (fy - fz)


@njit(cache=True)
def _rgb8_to_ab(rgb, lut, cbrt_lut, m_lab, out):
    for i in range(rgb.shape[0]):
        a, b = _lab_ab(lut[rgb[i, 0]], lut[rgb[i, 1]], lut[rgb[i, 2]], cbrt_lut, m_lab)
        out[i, 0] = a
        out[i, 1] = b


@njit(cache=True)
def _integrate_cloud(xyz, mode, packed, rgb8, R, t, lut, cbrt_lut, m_lab, stats,
                     x0, y0, res, nx, ny, range2):
    """Fuse range filter, transform, colour -> CIELAB, accumulation.

    mode 0: no colour, 1: packed uint32 0x??RRGGBB, 2: (N, 3) uint8 RGB; ``range2`` is the
    largest squared sensor-frame range [m^2] kept.  Returns (accepted, invalid, outside,
    beyond range).
    """
    inv_res = 1.0 / res
    acc = 0
    bad = 0
    out = 0
    far = 0
    for i in range(xyz.shape[0]):
        px = np.float64(xyz[i, 0])
        py = np.float64(xyz[i, 1])
        pz = np.float64(xyz[i, 2])
        if not (np.isfinite(px) and np.isfinite(py) and np.isfinite(pz)):
            bad += 1
            continue
        if px * px + py * py + pz * pz > range2:
            far += 1
            continue
        x = R[0, 0] * px + R[0, 1] * py + R[0, 2] * pz + t[0]
        y = R[1, 0] * px + R[1, 1] * py + R[1, 2] * pz + t[1]
        z = R[2, 0] * px + R[2, 1] * py + R[2, 2] * pz + t[2]
        c, ix, iy = _cell_index(x, y, x0, y0, inv_res, nx, ny)
        if c < 0:
            out += 1
            continue
        a = 0.0
        b = 0.0
        if mode == 1:
            u = packed[i]
            a, b = _lab_ab(lut[(u >> 16) & 0xFF], lut[(u >> 8) & 0xFF], lut[u & 0xFF],
                           cbrt_lut, m_lab)
        elif mode == 2:
            a, b = _lab_ab(lut[rgb8[i, 0]], lut[rgb8[i, 1]], lut[rgb8[i, 2]], cbrt_lut, m_lab)
        _add_point(stats, c, ix, iy, x, y, z, x0, y0, res, a, b, mode != 0)
        acc += 1
    return acc, bad, out, far


# --------------------------------------------------------------------------------------
# The grid
# --------------------------------------------------------------------------------------

class FeatureGrid:
    """Fixed-extent 2-D grid in the map frame accumulating per-cell point statistics.

    ``resolution`` [m] cell size; ``size`` (width x, height y) [m]; ``origin`` (x0, y0)
    [m] of the corner of cell (0, 0) in the map frame (default: grid centred on the map
    origin); ``min_points`` points for a cell to have features.  Points outside the
    grid are refused (counted), the grid never scrolls.
    """

    def __init__(self, resolution: float = DEFAULT_RESOLUTION,
                 size: tuple[float, float] = DEFAULT_SIZE,
                 origin: tuple[float, float] | None = None,
                 min_points: int = DEFAULT_MIN_POINTS) -> None:
        resolution = float(resolution)
        if not (np.isfinite(resolution) and resolution > 0):
            raise ValueError(f"resolution must be a positive number of metres, got {resolution}")
        sx, sy = (float(v) for v in size)
        if not (np.isfinite(sx) and np.isfinite(sy) and sx > 0 and sy > 0):
            raise ValueError(f"size must be two positive lengths [m], got {size}")
        nx = int(np.ceil(sx / resolution - 1e-9))
        ny = int(np.ceil(sy / resolution - 1e-9))
        if nx * ny > MAX_CELLS:
            raise ValueError(f"grid of {nx} x {ny} cells exceeds MAX_CELLS={MAX_CELLS}; "
                             "use a coarser resolution or a smaller size")
        if int(min_points) < 1:
            raise ValueError(f"min_points must be >= 1, got {min_points}")
        if origin is None:
            origin = (-nx * resolution / 2.0, -ny * resolution / 2.0)
        x0, y0 = (float(v) for v in origin)
        if not (np.isfinite(x0) and np.isfinite(y0)):
            raise ValueError(f"origin must be finite, got {origin}")
        self._res = resolution
        self._nx, self._ny = nx, ny
        self._origin = (x0, y0)
        self.min_points = int(min_points)
        self._stats = np.zeros((nx * ny, _NSTAT), dtype=np.float64)
        self.counters: dict[str, int] = {}
        self.reset()

    @classmethod
    def centred_on(cls, x: float, y: float, resolution: float = DEFAULT_RESOLUTION,
                   size: tuple[float, float] = DEFAULT_SIZE,
                   min_points: int = DEFAULT_MIN_POINTS) -> FeatureGrid:
        """Grid of the given extent centred on (x, y) [m] (e.g. where the robot starts)."""
        nx = int(np.ceil(size[0] / resolution - 1e-9))
        ny = int(np.ceil(size[1] / resolution - 1e-9))
        return cls(resolution, size, (x - nx * resolution / 2.0, y - ny * resolution / 2.0),
                   min_points)

    # -- properties ---------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int]:
        """(ny, nx) cells."""
        return (self._ny, self._nx)

    @property
    def origin(self) -> tuple[float, float]:
        """(x0, y0) [m] of the corner of cell (0, 0) in the map frame."""
        return self._origin

    @property
    def resolution(self) -> float:
        """Cell size [m]."""
        return self._res

    def reset(self) -> None:
        """Forget all points and zero the counters."""
        self._stats[:] = 0.0
        self.counters = {"frames": 0, "points": 0, "accepted": 0, "invalid": 0, "outside": 0,
                         "beyond_range": 0}

    def _count(self, n: int, acc: int, bad: int, out: int, far: int = 0) -> int:
        c = self.counters
        c["frames"] += 1
        c["points"] += n
        c["accepted"] += int(acc)
        c["invalid"] += int(bad)
        c["outside"] += int(out)
        c["beyond_range"] += int(far)
        return int(acc)

    # -- integration ------------------------------------------------------------------
    def integrate(self, xyz_map: np.ndarray, ab: np.ndarray | None = None) -> int:
        """Add points (..., 3) [m] in the map frame with optional CIELAB (..., 2).

        NaN/inf points and points outside the grid are ignored and counted; a point
        with NaN colour still counts for shape.  Returns the number of points accepted.
        """
        p = _as_points(xyz_map)
        if ab is None:
            abv = np.zeros((1, 2), dtype=np.float32)
        else:
            abv = np.asarray(ab).reshape(-1, 2)
            if abv.shape[0] != p.shape[0]:
                raise ValueError(f"ab has {abv.shape[0]} rows for {p.shape[0]} points")
            if not np.issubdtype(abv.dtype, np.floating):
                abv = abv.astype(np.float32)
        x0, y0 = self._origin
        acc, bad, out = _integrate_map_points(p, abv, ab is not None, self._stats, x0, y0,
                                              self._res, self._nx, self._ny)
        return self._count(p.shape[0], acc, bad, out)

    def integrate_cloud(self, xyz: np.ndarray, rgb: np.ndarray | None = None,
                        translation=(0.0, 0.0, 0.0), quaternion=(0.0, 0.0, 0.0, 1.0),
                        transform: np.ndarray | None = None,
                        max_range: float = math.inf) -> int:
        """Fast path: sensor-frame points + colour + pose of the sensor in the map frame.

        ``xyz`` (..., 3) float (may be a strided view into a PointCloud2 buffer);
        ``rgb`` is the packed float32 ``rgb`` / uint32 ``rgba`` field (...,)
        (0x00RRGGBB / 0xAARRGGBB), or (..., 3) uint8 R, G, B, or None; the pose is
        ``translation`` [m] + ``quaternion`` (x, y, z, w), or a 4x4 ``transform``
        (map_T_sensor).  Points farther than ``max_range`` [m] from the sensor are
        ignored (counted in ``counters['beyond_range']``).  Range filter, transform,
        colour conversion and accumulation are one fused pass without per-point
        temporaries.  Returns the number of points accepted.
        """
        max_range = float(max_range)
        if not max_range > 0.0:
            raise ValueError(f"max_range must be > 0 [m], got {max_range}")
        p = _as_points(xyz)
        if transform is not None:
            T = np.asarray(transform, dtype=np.float64)
            if T.shape != (4, 4) or not np.all(np.isfinite(T)):
                raise ValueError("transform must be a finite 4x4 matrix")
            R, t = np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3])
        else:
            R = quaternion_to_matrix(quaternion)
            t = np.asarray(translation, dtype=np.float64).reshape(3)
            if not np.all(np.isfinite(t)):
                raise ValueError(f"translation must be finite, got {translation}")
        u = np.zeros(1, dtype=np.uint32)
        rgb8 = np.zeros((1, 3), dtype=np.uint8)
        mode = 0
        if rgb is not None:
            c = np.asarray(rgb)
            if c.dtype == np.uint8 and c.shape[-1:] == (3,):
                rgb8, mode = c.reshape(-1, 3), 2
                n_col = rgb8.shape[0]
            elif c.dtype in (np.float32, np.uint32, np.int32):
                u, mode = c.view(np.uint32).reshape(-1), 1
                n_col = u.shape[0]
            else:
                raise ValueError(f"colour must be packed float32 rgb / uint32 rgba or "
                                 f"(N, 3) uint8, got {c.dtype} {c.shape}")
            if n_col != p.shape[0]:
                raise ValueError(f"colour has {n_col} values for {p.shape[0]} points")
        x0, y0 = self._origin
        acc, bad, out, far = _integrate_cloud(p, mode, u, rgb8, R, t, _LINEAR_LUT, _CBRT_LUT,
                                              _M_LAB, self._stats, x0, y0, self._res,
                                              self._nx, self._ny, max_range * max_range)
        return self._count(p.shape[0], acc, bad, out, far)

    # -- cell selection -------------------------------------------------------------
    def cell_of(self, x: float, y: float) -> tuple[int, int] | None:
        """(iy, ix) of the cell holding map point (x, y) [m], or None outside the grid."""
        fx = (x - self._origin[0]) / self._res
        fy = (y - self._origin[1]) / self._res
        if not (0 <= fx < self._nx and 0 <= fy < self._ny):
            return None
        return int(fy), int(fx)

    def cell_centres(self, cells: np.ndarray) -> np.ndarray:
        """(K, 2) [m] map-frame x, y of the centres of cells (K, 2) given as (iy, ix)."""
        c = self._check_cells(cells)
        return np.stack([self._origin[0] + (c[:, 1] + 0.5) * self._res,
                         self._origin[1] + (c[:, 0] + 0.5) * self._res], axis=1)

    def cells_in_rect(self, x_min: float, y_min: float, x_max: float, y_max: float
                      ) -> np.ndarray:
        """(K, 2) (iy, ix) of the cells whose centres lie in the axis-aligned box [m]."""
        r, x0, y0 = self._res, self._origin[0], self._origin[1]
        ix0 = max(int(np.ceil((x_min - x0) / r - 0.5)), 0)
        ix1 = min(int(np.floor((x_max - x0) / r - 0.5)), self._nx - 1)
        iy0 = max(int(np.ceil((y_min - y0) / r - 0.5)), 0)
        iy1 = min(int(np.floor((y_max - y0) / r - 0.5)), self._ny - 1)
        if ix1 < ix0 or iy1 < iy0:
            return np.zeros((0, 2), dtype=np.int64)
        iy, ix = np.mgrid[iy0:iy1 + 1, ix0:ix1 + 1]
        return np.stack([iy.ravel(), ix.ravel()], axis=1).astype(np.int64)

    def cells_in_disc(self, x: float, y: float, radius: float) -> np.ndarray:
        """(K, 2) (iy, ix) of the cells whose centres are within radius [m] of (x, y)."""
        if not radius >= 0:
            raise ValueError(f"radius must be >= 0, got {radius}")
        c = self.cells_in_rect(x - radius, y - radius, x + radius, y + radius)
        if len(c) == 0:
            return c
        xy = self.cell_centres(c)
        return c[(xy[:, 0] - x) ** 2 + (xy[:, 1] - y) ** 2 <= radius * radius]

    def cells_along_path(self, xy: np.ndarray, radius: float) -> np.ndarray:
        """Return the unique (K, 2) (iy, ix) cells within radius [m] of any point of xy (M, 2).

        The footprint swept by the robot: sample the path densely (spacing below the
        resolution) for a gapless swath.
        """
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        parts = [self.cells_in_disc(px, py, radius) for px, py in xy]
        if not parts:
            return np.zeros((0, 2), dtype=np.int64)
        return np.unique(np.concatenate(parts), axis=0)

    def _check_cells(self, cells) -> np.ndarray:
        c = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
        if np.any(c < 0) or np.any(c[:, 0] >= self._ny) or np.any(c[:, 1] >= self._nx):
            raise ValueError(f"cell indices (iy, ix) must lie in the grid {self.shape}")
        return c

    # -- statistics and features -------------------------------------------------------
    def snapshot_stats(self, cells=None) -> CellStats:
        """Copy of the sufficient statistics of cells (K, 2) (iy, ix), or of all cells.

        Independent of later integration: freeze cells before the robot steps on them.
        """
        if cells is None:
            flat = np.arange(self._nx * self._ny)
        else:
            c = self._check_cells(cells)
            flat = c[:, 0] * self._nx + c[:, 1]
        s = self._stats[flat]
        n = s[:, _N]
        x0, y0 = self._origin
        ref = np.stack([x0 + (flat % self._nx + 0.5) * self._res,
                        y0 + (flat // self._nx + 0.5) * self._res,
                        s[:, _ZREF]], axis=1)
        sums = s[:, [_SX, _SY, _SZ]]
        S2 = s[:, [_SXX, _SXY, _SXZ, _SXY, _SYY, _SYZ, _SXZ, _SYZ, _SZZ]].reshape(-1, 3, 3)
        with np.errstate(invalid="ignore", divide="ignore"):
            d = sums / n[:, None]
        d[n == 0] = 0.0
        scatter = S2 - n[:, None, None] * d[:, :, None] * d[:, None, :]
        mean = ref + d
        mean[n == 0] = np.nan
        return CellStats(n.copy(), mean, scatter, s[:, _NAB].copy(), s[:, [_SA, _SB]].copy())

    def count_image(self) -> np.ndarray:
        """(ny, nx) int64 points per cell."""
        return self._stats[:, _N].astype(np.int64).reshape(self._ny, self._nx)

    def _candidates(self) -> np.ndarray:
        return np.flatnonzero(self._stats[:, _N] >= self.min_points)

    def _flat_to_cells(self, flat: np.ndarray) -> np.ndarray:
        return np.stack([flat // self._nx, flat % self._nx], axis=1).astype(np.int64)

    def neighbourhood_stats(self, cells, radius: int) -> CellStats:
        """Statistics of the union of the (2 radius + 1)^2 cells centred on each cell.

        Exact (the parallel-variance combination of the cells' sums, all taken relative
        to the centre cell's reference point so that no precision is lost); cells outside
        the grid contribute nothing.  ``radius`` 0 gives :meth:`snapshot_stats`.
        """
        c = self._check_cells(cells)
        r = int(radius)
        if r < 0:
            raise ValueError(f"radius must be >= 0 cells, got {radius}")
        S = self._stats.reshape(self._ny, self._nx, _NSTAT)
        rows, cols = c[:, 0], c[:, 1]
        k = len(c)
        n, nab = np.zeros(k), np.zeros(k)
        sums, sab = np.zeros((k, 3)), np.zeros((k, 2))
        S2 = np.zeros((k, 3, 3))
        zc = S[rows, cols, _ZREF]
        second = [_SXX, _SXY, _SXZ, _SXY, _SYY, _SYZ, _SXZ, _SYZ, _SZZ]
        for dr in range(-r, r + 1):
            for dc in range(-r, r + 1):
                rr, cc = rows + dr, cols + dc
                ok = (rr >= 0) & (rr < self._ny) & (cc >= 0) & (cc < self._nx)
                s = S[rr[ok], cc[ok]]
                ni = s[:, _N]
                off = np.stack([np.full(len(s), dc * self._res), np.full(len(s), dr * self._res),
                                np.where(ni > 0, s[:, _ZREF] - zc[ok], 0.0)], axis=1)
                si = s[:, [_SX, _SY, _SZ]]
                n[ok] += ni
                sums[ok] += si + ni[:, None] * off
                S2[ok] += (s[:, second].reshape(-1, 3, 3) + off[:, :, None] * si[:, None, :]
                           + si[:, :, None] * off[:, None, :]
                           + ni[:, None, None] * off[:, :, None] * off[:, None, :])
                nab[ok] += s[:, _NAB]
                sab[ok] += s[:, [_SA, _SB]]
        ref = np.column_stack([self.cell_centres(c) if k else np.zeros((0, 2)), zc])
        with np.errstate(invalid="ignore", divide="ignore"):
            d = sums / n[:, None]
        d[n == 0] = 0.0
        scatter = S2 - n[:, None, None] * d[:, :, None] * d[:, None, :]
        mean = ref + d
        mean[n == 0] = np.nan
        return CellStats(n, mean, scatter, nab, sab)

    def descriptors(self, cells=None, radius: int = 0) -> FeatureSet:
        """Features of the given cells (K, 2) (iy, ix), or of all valid cells if None.

        ``radius`` > 0: each cell's features are those of the union of the points of the
        (2 radius + 1)^2 cells centred on it (a larger support at the same cell spacing);
        the cells listed are still those with min_points points of their own.
        """
        if cells is None:
            c = self._flat_to_cells(self._candidates())
        else:
            c = self._check_cells(cells)
        st = self.neighbourhood_stats(c, radius) if radius else self.snapshot_stats(c)
        d = st.descriptors(self.min_points)
        if cells is None:
            keep = np.all(np.isfinite(d[:, :3]), axis=1)
            c, d = c[keep], d[keep]
            st = CellStats(st.count[keep], st.mean[keep], st.scatter[keep],
                           st.count_ab[keep], st.sum_ab[keep])
        centres = np.empty((len(c), 3))
        centres[:, :2] = self.cell_centres(c) if len(c) else np.zeros((0, 2))
        centres[:, 2] = st.mean[:, 2]
        return FeatureSet(c, centres, d, st.count.astype(np.int64),
                          np.all(np.isfinite(d), axis=1))

    def valid_mask(self) -> np.ndarray:
        """(ny, nx) bool: cell has >= min_points points and finite shape features."""
        m = np.zeros(self._nx * self._ny, dtype=bool)
        fs = self.descriptors()
        m[fs.indices[:, 0] * self._nx + fs.indices[:, 1]] = True
        return m.reshape(self._ny, self._nx)

    def feature_image(self) -> np.ndarray:
        """(ny, nx, 5) float32 d_sa, NaN where a cell is not valid (a1/a2 NaN without colour)."""
        img = np.full((self._ny, self._nx, 5), np.nan, dtype=np.float32)
        fs = self.descriptors()
        img[fs.indices[:, 0], fs.indices[:, 1]] = fs.d_sa
        return img

    def combined_descriptor(self, cells) -> np.ndarray:
        """(5,) d_sa of the union of the cells' points (NaN if fewer than min_points)."""
        return self.snapshot_stats(cells).combined().descriptors(self.min_points)[0]
