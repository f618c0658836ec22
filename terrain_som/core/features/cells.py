"""The feature grid: per-cell sufficient statistics of RGB-D points, and their features.

Each cell of a :class:`terrain_som.core.grid.GridGeometry` (map frame, metres; arrays
row-major, row = iy, col = ix) keeps point count, sums of x, y, z and their outer
products (relative to the cell centre and the first z seen) and CIELAB sums, so cells
seen in many frames, and unions of cells, combine exactly.  Features are those of
:mod:`~terrain_som.core.features.shape` and :mod:`~terrain_som.core.features.colour`.
Validity rules, bounded memory and the rolling window: docs/design/features.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from terrain_som.core.descriptor import (
    FEATURE_FIELDS,
    SHAPE_SLICE,
    DescriptorProfile,
    get_profile,
)
from terrain_som.core.features.colour import (
    CBRT_LUT,
    LINEAR_LUT,
    M_LAB,
    colour_layout,
    lab_lab,
    unpack_word,
)
from terrain_som.core.features.shape import CellStats, as_points
from terrain_som.core.grid import GridGeometry, cell_index, cell_offset, shift_grid
from terrain_som.core.poses import quaternion_to_matrix

#: Default cell size [m]: the paper's test grid has 380 x 30 cells over 38 m x 3 m.
DEFAULT_RESOLUTION = 0.1
#: Default grid extent (width x, height y) [m] around the grid centre.
DEFAULT_SIZE = (40.0, 40.0)
#: Minimum number of points for a cell to have features (and coloured points for a1, a2);
#: an RGB-D camera 0.3 m above ground puts hundreds of points in a 0.1 m cell.
DEFAULT_MIN_POINTS = 10
#: Largest allowed grid (cells); 16 float64 statistics per cell -> about 1.3 GB at the cap.
MAX_CELLS = 10_000_000

# Statistic columns of the grid's (ncells, _NSTAT) float64 array.
(_N, _ZREF, _SX, _SY, _SZ, _SXX, _SXY, _SXZ, _SYY, _SYZ, _SZZ, _NAB, _SA, _SB, _NL, _SL) = range(
    16
)
_NSTAT = 16  # 128 bytes per cell
_SECOND = [_SXX, _SXY, _SXZ, _SXY, _SYY, _SYZ, _SXZ, _SYZ, _SZZ]
#: The point counters of an integration, in the order the kernels count them.
COUNTERS = ('accepted', 'invalid', 'zero', 'too_close', 'outside', 'beyond_range')
_ACCEPTED, _INVALID, _ZERO, _TOO_CLOSE, _OUTSIDE, _BEYOND_RANGE = range(len(COUNTERS))


@dataclass(frozen=True)
class FeatureSet:
    """Features of K grid cells.

    indices (K, 2) int (row = iy, col = ix); centres (K, 3) [m] cell centre x, y and mean
    z in the map frame; d_sa (K, 5); count (K,) points; complete (K,) bool (all 5 finite);
    lightness (K,) mean CIELAB L* (feature l1) and plane (K, 2) roughness [m] and
    inclination [rad] (features r1, n1); when None they are computed on demand from
    ``stats`` (the cells' statistics, ``min_points`` as for d_sa), so the paper's
    profile pays nothing for them.
    """

    indices: np.ndarray
    centres: np.ndarray
    d_sa: np.ndarray
    count: np.ndarray
    complete: np.ndarray
    lightness: np.ndarray | None = None
    plane: np.ndarray | None = None
    stats: CellStats | None = field(default=None, repr=False, compare=False)
    min_points: int = 1

    def __len__(self) -> int:
        return int(self.indices.shape[0])

    def features(self, profile: str | DescriptorProfile | None = None) -> np.ndarray:
        """(K, n_features) features of ``profile`` (default ``paper``: d_sa itself)."""
        prof = get_profile(profile)
        if prof.feature_fields == FEATURE_FIELDS:
            return self.d_sa
        lum, plane = self.lightness, self.plane
        if lum is None:
            lum = (
                np.full(len(self), np.nan)
                if self.stats is None
                else self.stats.lightness(self.min_points)
            )
        if plane is None and any(f in prof.feature_fields for f in ('r1', 'n1')):
            plane = None if self.stats is None else self.stats.plane(self.min_points)
        if plane is None:
            plane = np.full((len(self), 2), np.nan)
        return prof.select(np.column_stack([self.d_sa, lum, plane]))


# --------------------------------------------------------------------------------------
# numba kernels
# --------------------------------------------------------------------------------------


@njit(cache=True, inline='always')
def _add_point(stats, c, ix, iy, x, y, z, x0, y0, res, a, b, has_ab, lum, has_l):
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
    if has_l and np.isfinite(lum):
        row[_NL] += 1.0
        row[_SL] += lum


@njit(cache=True, inline='always')
def _read_point(xyz, i):
    """Point ``i`` of ``xyz`` as float64 (x, y, z) and whether all three are finite."""
    x = np.float64(xyz[i, 0])
    y = np.float64(xyz[i, 1])
    z = np.float64(xyz[i, 2])
    return x, y, z, np.isfinite(x) and np.isfinite(y) and np.isfinite(z)


@njit(cache=True, nogil=True)
def _integrate_map_points(xyz, ab, has_ab, lum, has_l, stats, x0, y0, res, nx, ny):
    """Accumulate map-frame points; returns the counts (COUNTERS order)."""
    counts = np.zeros(len(COUNTERS), dtype=np.int64)
    for i in range(xyz.shape[0]):
        x, y, z, ok = _read_point(xyz, i)
        if not ok:
            counts[_INVALID] += 1
            continue
        c, ix, iy = cell_index(x, y, x0, y0, res, nx, ny)
        if c < 0:
            counts[_OUTSIDE] += 1
            continue
        a = np.float64(ab[i, 0]) if has_ab else 0.0
        b = np.float64(ab[i, 1]) if has_ab else 0.0
        li = np.float64(lum[i]) if has_l else 0.0
        _add_point(stats, c, ix, iy, x, y, z, x0, y0, res, a, b, has_ab, li, has_l)
        counts[_ACCEPTED] += 1
    return counts


@njit(cache=True, nogil=True)
def _integrate_cloud(
    xyz, mode, packed, rgb8, R, t, lut, cbrt_lut, m_lab, stats, x0, y0, res, nx, ny, min2, range2
):
    """Fuse validity and range filter, transform, colour -> CIELAB, accumulation.

    mode 0: no colour, 1: packed uint32 0x??RRGGBB, 2: (N, 3) uint8 RGB; sensor-frame
    points with a NaN/inf coordinate or exactly (0, 0, 0) are invalid, then those whose
    squared range [m^2] is below ``min2`` or above ``range2`` are left out.  Returns
    the counts (COUNTERS order).
    """
    counts = np.zeros(len(COUNTERS), dtype=np.int64)
    for i in range(xyz.shape[0]):
        px, py, pz, ok = _read_point(xyz, i)
        if not ok:
            counts[_INVALID] += 1
            continue
        r2 = px * px + py * py + pz * pz
        if r2 < min2 or r2 > range2 or r2 == 0.0:
            if r2 == 0.0:  # exactly (0, 0, 0): RealSense's invalid point when ordered
                counts[_ZERO] += 1
            elif r2 < min2:
                counts[_TOO_CLOSE] += 1
            else:
                counts[_BEYOND_RANGE] += 1
            continue
        x = R[0, 0] * px + R[0, 1] * py + R[0, 2] * pz + t[0]
        y = R[1, 0] * px + R[1, 1] * py + R[1, 2] * pz + t[1]
        z = R[2, 0] * px + R[2, 1] * py + R[2, 2] * pz + t[2]
        c, ix, iy = cell_index(x, y, x0, y0, res, nx, ny)
        if c < 0:
            counts[_OUTSIDE] += 1
            continue
        a = 0.0
        b = 0.0
        li = 0.0
        if mode == 1:
            r8, g8, b8 = unpack_word(packed[i])
            li, a, b = lab_lab(lut[r8], lut[g8], lut[b8], cbrt_lut, m_lab)
        elif mode == 2:
            li, a, b = lab_lab(lut[rgb8[i, 0]], lut[rgb8[i, 1]], lut[rgb8[i, 2]], cbrt_lut, m_lab)
        _add_point(stats, c, ix, iy, x, y, z, x0, y0, res, a, b, mode != 0, li, mode != 0)
        counts[_ACCEPTED] += 1
    return counts


def _cell_stats(ref, n, sums, S2, nab, sab, nl, sl) -> CellStats:
    """CellStats of sums (K, 3) and second moments (K, 3, 3) taken about ``ref`` (K, 3)."""
    with np.errstate(invalid='ignore', divide='ignore'):
        d = sums / n[:, None]
    d[n == 0] = 0.0
    scatter = S2 - n[:, None, None] * d[:, :, None] * d[:, None, :]
    mean = ref + d
    mean[n == 0] = np.nan
    return CellStats(n, mean, scatter, nab, sab, nl, sl)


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

    def __init__(
        self,
        resolution: float = DEFAULT_RESOLUTION,
        size: tuple[float, float] = DEFAULT_SIZE,
        origin: tuple[float, float] | None = None,
        min_points: int = DEFAULT_MIN_POINTS,
    ) -> None:
        self._init(GridGeometry.from_extent(resolution, size, origin), min_points)

    @classmethod
    def from_geometry(
        cls, geometry: GridGeometry, min_points: int = DEFAULT_MIN_POINTS
    ) -> FeatureGrid:
        """Grid with the cells of ``geometry``."""
        grid = cls.__new__(cls)
        grid._init(geometry, min_points)
        return grid

    @classmethod
    def centred_on(
        cls,
        x: float,
        y: float,
        resolution: float = DEFAULT_RESOLUTION,
        size: tuple[float, float] = DEFAULT_SIZE,
        min_points: int = DEFAULT_MIN_POINTS,
    ) -> FeatureGrid:
        """Grid of the given extent centred on (x, y) [m] (e.g. where the robot starts)."""
        return cls.from_geometry(GridGeometry.centred_on(x, y, resolution, size), min_points)

    def _init(self, geometry: GridGeometry, min_points: int) -> None:
        if geometry.size > MAX_CELLS:
            raise ValueError(
                f'grid of {geometry.nx} x {geometry.ny} cells exceeds '
                f'MAX_CELLS={MAX_CELLS}; use a coarser resolution or a smaller size'
            )
        if int(min_points) < 1:
            raise ValueError(f'min_points must be >= 1, got {min_points}')
        self._geo = geometry
        self._ny, self._nx = geometry.shape
        self.min_points = int(min_points)
        self._stats = np.zeros((geometry.size, _NSTAT), dtype=np.float64)
        self.counters: dict[str, int] = {}
        self.reset()

    # -- properties ---------------------------------------------------------------
    @property
    def geometry(self) -> GridGeometry:
        """The cells of the grid."""
        return self._geo

    @property
    def shape(self) -> tuple[int, int]:
        """(ny, nx) cells."""
        return self._geo.shape

    @property
    def origin(self) -> tuple[float, float]:
        """(x0, y0) [m] of the corner of cell (0, 0) in the map frame."""
        return self._geo.origin

    @property
    def resolution(self) -> float:
        """Cell size [m]."""
        return self._geo.resolution

    def reset(self) -> None:
        """Forget all points and zero the counters."""
        self._stats[:] = 0.0
        self.counters = dict.fromkeys(('frames', 'points') + COUNTERS, 0)

    def _count(self, n: int, counts: np.ndarray) -> int:
        c = self.counters
        c['frames'] += 1
        c['points'] += n
        for name, k in zip(COUNTERS, counts, strict=True):
            c[name] += int(k)
        return int(counts[_ACCEPTED])

    # -- integration ------------------------------------------------------------------
    def integrate(
        self,
        xyz_map: np.ndarray,
        ab: np.ndarray | None = None,
        lightness: np.ndarray | None = None,
    ) -> int:
        """Add points (..., 3) [m] in the map frame, optional CIELAB a*, b* (..., 2), L* (...,).

        NaN/inf points and points outside the grid are ignored and counted; a point
        with NaN colour still counts for shape.  Returns the number of points accepted.
        """
        p = as_points(xyz_map)
        if ab is None:
            abv = np.zeros((1, 2), dtype=np.float32)
        else:
            abv = np.asarray(ab).reshape(-1, 2)
            if abv.shape[0] != p.shape[0]:
                raise ValueError(f'ab has {abv.shape[0]} rows for {p.shape[0]} points')
            if not np.issubdtype(abv.dtype, np.floating):
                abv = abv.astype(np.float32)
        if lightness is None:
            lum = np.zeros(1)
        else:
            lum = np.asarray(lightness, dtype=np.float64).reshape(-1)
            if lum.shape[0] != p.shape[0]:
                raise ValueError(f'lightness has {lum.shape[0]} values for {p.shape[0]} points')
        x0, y0 = self._geo.origin
        counts = _integrate_map_points(
            p,
            abv,
            ab is not None,
            lum,
            lightness is not None,
            self._stats,
            x0,
            y0,
            self._geo.resolution,
            self._nx,
            self._ny,
        )
        return self._count(p.shape[0], counts)

    def integrate_cloud(
        self,
        xyz: np.ndarray,
        rgb: np.ndarray | None = None,
        translation=(0.0, 0.0, 0.0),
        quaternion=(0.0, 0.0, 0.0, 1.0),
        transform: np.ndarray | None = None,
        max_range: float = math.inf,
        min_range: float = 0.0,
    ) -> int:
        """Fast path: sensor-frame points + colour + pose of the sensor in the map frame.

        ``xyz`` (..., 3) float (may be a strided view into a PointCloud2 buffer);
        ``rgb`` is the packed float32 ``rgb`` / uint32 ``rgba`` field (...,)
        (0x00RRGGBB / 0xAARRGGBB), or (..., 3) uint8 R, G, B, or None; the pose is
        ``translation`` [m] + ``quaternion`` (x, y, z, w), or a 4x4 ``transform``
        (map_T_sensor).  Invalid points are left out: a NaN/inf coordinate
        (``counters['invalid']``) or exactly (0, 0, 0), the invalid point of ordered
        RealSense clouds (``counters['zero']``); so are points closer than ``min_range``
        [m] to the sensor (``counters['too_close']``) or farther than ``max_range``
        (``counters['beyond_range']``).  Validity, range filter, transform, colour
        conversion and accumulation are one fused pass without per-point temporaries.
        Returns the number of points accepted.
        """
        max_range, min_range = float(max_range), float(min_range)
        if not max_range > 0.0:
            raise ValueError(f'max_range must be > 0 [m], got {max_range}')
        if not 0.0 <= min_range < max_range:
            raise ValueError(f'min_range must be in [0, max_range) [m], got {min_range}')
        p = as_points(xyz)
        if transform is not None:
            T = np.asarray(transform, dtype=np.float64)
            if T.shape != (4, 4) or not np.all(np.isfinite(T)):
                raise ValueError('transform must be a finite 4x4 matrix')
            R, t = np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3])
        else:
            R = quaternion_to_matrix(quaternion)
            t = np.asarray(translation, dtype=np.float64).reshape(3)
            if not np.all(np.isfinite(t)):
                raise ValueError(f'translation must be finite, got {translation}')
        mode, u, rgb8 = colour_layout(rgb, p.shape[0])
        x0, y0 = self._geo.origin
        counts = _integrate_cloud(
            p,
            mode,
            u,
            rgb8,
            R,
            t,
            LINEAR_LUT,
            CBRT_LUT,
            M_LAB,
            self._stats,
            x0,
            y0,
            self._geo.resolution,
            self._nx,
            self._ny,
            min_range * min_range,
            max_range * max_range,
        )
        return self._count(p.shape[0], counts)

    # -- statistics and features -------------------------------------------------------
    @property
    def nbytes(self) -> int:
        """Memory of the per-cell statistics [bytes]."""
        return int(self._stats.nbytes)

    def snapshot_stats(self, cells=None) -> CellStats:
        """Copy of the sufficient statistics of cells (K, 2) (iy, ix), or of all cells.

        Independent of later integration: freeze cells before the robot steps on them.
        """
        if cells is None:
            flat = np.arange(self._nx * self._ny)
        else:
            c = self._geo.check_cells(cells)
            flat = c[:, 0] * self._nx + c[:, 1]
        s = self._stats[flat]
        ref = np.column_stack([self._geo.centres(self._geo.unflat(flat)), s[:, _ZREF]])
        return _cell_stats(
            ref,
            s[:, _N].copy(),
            s[:, [_SX, _SY, _SZ]],
            s[:, _SECOND].reshape(-1, 3, 3),
            s[:, _NAB].copy(),
            s[:, [_SA, _SB]].copy(),
            s[:, _NL].copy(),
            s[:, _SL].copy(),
        )

    def count_image(self) -> np.ndarray:
        """(ny, nx) int64 points per cell."""
        return self._stats[:, _N].astype(np.int64).reshape(self._ny, self._nx)

    def _candidates(self) -> np.ndarray:
        return np.flatnonzero(self._stats[:, _N] >= self.min_points)

    def neighbourhood_stats(self, cells, radius: int) -> CellStats:
        """Statistics of the union of the (2 radius + 1)^2 cells centred on each cell.

        Exact (the parallel-variance combination of the cells' sums, all taken relative
        to the centre cell's reference point so that no precision is lost); cells outside
        the grid contribute nothing.  ``radius`` 0 gives :meth:`snapshot_stats`.
        """
        c = self._geo.check_cells(cells)
        r = int(radius)
        if r < 0:
            raise ValueError(f'radius must be >= 0 cells, got {radius}')
        S = self._stats.reshape(self._ny, self._nx, _NSTAT)
        res = self._geo.resolution
        rows, cols = c[:, 0], c[:, 1]
        k = len(c)
        n, nab, nl, sl = np.zeros(k), np.zeros(k), np.zeros(k), np.zeros(k)
        sums, sab = np.zeros((k, 3)), np.zeros((k, 2))
        S2 = np.zeros((k, 3, 3))
        zc = S[rows, cols, _ZREF]
        for dr in range(-r, r + 1):
            for dc in range(-r, r + 1):
                rr, cc = rows + dr, cols + dc
                ok = (rr >= 0) & (rr < self._ny) & (cc >= 0) & (cc < self._nx)
                s = S[rr[ok], cc[ok]]
                ni = s[:, _N]
                off = np.stack(
                    [
                        np.full(len(s), dc * res),
                        np.full(len(s), dr * res),
                        np.where(ni > 0, s[:, _ZREF] - zc[ok], 0.0),
                    ],
                    axis=1,
                )
                si = s[:, [_SX, _SY, _SZ]]
                n[ok] += ni
                sums[ok] += si + ni[:, None] * off
                S2[ok] += (
                    s[:, _SECOND].reshape(-1, 3, 3)
                    + off[:, :, None] * si[:, None, :]
                    + si[:, :, None] * off[:, None, :]
                    + ni[:, None, None] * off[:, :, None] * off[:, None, :]
                )
                nab[ok] += s[:, _NAB]
                sab[ok] += s[:, [_SA, _SB]]
                nl[ok] += s[:, _NL]
                sl[ok] += s[:, _SL]
        ref = np.column_stack([self._geo.centres(c) if k else np.zeros((0, 2)), zc])
        return _cell_stats(ref, n, sums, S2, nab, sab, nl, sl)

    def descriptors(self, cells=None, radius: int = 0) -> FeatureSet:
        """Features of the given cells (K, 2) (iy, ix), or of all valid cells if None.

        ``radius`` > 0: each cell's features are those of the union of the points of the
        (2 radius + 1)^2 cells centred on it (a larger support at the same cell spacing);
        the cells listed are still those with min_points points of their own.
        """
        if cells is None:
            c = self._geo.unflat(self._candidates())
        else:
            c = self._geo.check_cells(cells)
        st = self.neighbourhood_stats(c, radius) if radius else self.snapshot_stats(c)
        d = st.descriptors(self.min_points)
        if cells is None:
            keep = np.all(np.isfinite(d[:, SHAPE_SLICE]), axis=1)
            c, d = c[keep], d[keep]
            st = st.take(keep)
        centres = np.empty((len(c), 3))
        centres[:, :2] = self._geo.centres(c) if len(c) else np.zeros((0, 2))
        centres[:, 2] = st.mean[:, 2]
        return FeatureSet(
            c,
            centres,
            d,
            st.count.astype(np.int64),
            np.all(np.isfinite(d), axis=1),
            st.lightness(self.min_points),
            None,
            st,
            self.min_points,
        )

    def valid_mask(self) -> np.ndarray:
        """(ny, nx) bool: cell has >= min_points points and finite shape features."""
        m = np.zeros(self._nx * self._ny, dtype=bool)
        fs = self.descriptors()
        m[fs.indices[:, 0] * self._nx + fs.indices[:, 1]] = True
        return m.reshape(self._ny, self._nx)

    def feature_image(self, profile: str | DescriptorProfile | None = None) -> np.ndarray:
        """(ny, nx, n_features) float32 features of ``profile`` (default d_sa).

        NaN where a cell is not valid (colour features NaN without colour).
        """
        prof = get_profile(profile)
        img = np.full((self._ny, self._nx, prof.n_features), np.nan, dtype=np.float32)
        fs = self.descriptors()
        img[fs.indices[:, 0], fs.indices[:, 1]] = fs.features(prof)
        return img

    def combined_descriptor(self, cells) -> np.ndarray:
        """(5,) d_sa of the union of the cells' points (NaN if fewer than min_points)."""
        return self.snapshot_stats(cells).combined().descriptors(self.min_points)[0]

    # -- rolling window -----------------------------------------------------------------
    def move_to(self, geometry: GridGeometry) -> int:
        """Move the grid onto ``geometry`` (same shape and resolution, origin moved by cells).

        Cells in both grids keep their statistics (they are stored relative to the cell
        centre, so nothing is recomputed); cells that leave are forgotten.  Returns the
        number of cells with points that were dropped (also added to
        ``counters['cells_dropped']``; ``counters['moves']`` counts the moves).
        """
        drow, dcol = cell_offset(self._geo, geometry)
        if (drow, dcol) == (0, 0):
            return 0
        stats = self._stats.reshape(self._ny, self._nx, _NSTAT)
        kept = shift_grid(stats, drow, dcol, 0.0)
        before = int(np.count_nonzero(stats[..., _N]))
        dropped = before - int(np.count_nonzero(kept[..., _N]))
        self._stats = kept.reshape(-1, _NSTAT)
        self._geo = geometry
        c = self.counters
        c['moves'] = c.get('moves', 0) + 1
        c['cells_dropped'] = c.get('cells_dropped', 0) + dropped
        return dropped
