"""The one grid geometry of terrain_som: world (map frame) <-> cell, centres, queries, sweeps.

Every grid of the project is a :class:`GridGeometry`: square cells of ``resolution`` [m],
``origin`` (x0, y0) [m] the corner of cell (0, 0), ``shape`` (ny, nx), indexed
(row, col) = (iy, ix) row-major as nav_msgs/OccupancyGrid; one rounding rule
ix = floor((x - x0) / resolution) (:func:`cell_coordinate`) everywhere.
:class:`FootprintSweep` is the learner's swept-disc query; :class:`RollingWindow` makes a
grid follow the robot by whole cells of the initial lattice (:func:`shift_grid` moves
per-cell arrays with it).  Details: docs/design/costmap.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

#: Tolerance [m] of the "cell centre within the radius" tests (disc and sweep).
RADIUS_EPS = 1e-9
#: A rolling window ignores positions farther than this from the map origin [m] (absurd
#: odometry must not throw the grids to 1e300 m); the learner's pose guard uses the same.
MAX_WINDOW_POSITION_M = 1e7


@njit(cache=True, inline='always')
def cell_coordinate(v, v0, resolution):
    """Continuous cell coordinate (v - v0) / resolution; floor of it is the cell index."""
    return (v - v0) / resolution


@njit(cache=True, inline='always')
def cell_index(x, y, x0, y0, resolution, nx, ny):
    """(flat index, ix, iy) of map point (x, y) [m]; flat index -1 outside (or NaN)."""
    fx = cell_coordinate(x, x0, resolution)
    fy = cell_coordinate(y, y0, resolution)
    if not (fx >= 0.0 and fx < nx and fy >= 0.0 and fy < ny):
        return -1, 0, 0
    ix = int(fx)
    iy = int(fy)
    return iy * nx + ix, ix, iy


def cells_for_extent(size: float, resolution: float) -> int:
    """Return the number of cells that cover ``size`` [m] (1e-9 cells of slack)."""
    return int(math.ceil(float(size) / float(resolution) - 1e-9))


@dataclass(frozen=True)
class GridGeometry:
    """Cells of a regular grid: ``resolution`` [m], ``origin`` (x0, y0) [m], ``shape`` (ny, nx)."""

    resolution: float
    origin: tuple[float, float]
    shape: tuple[int, int]

    def __post_init__(self) -> None:
        """Validate and normalise the fields (floats and ints)."""
        res = float(self.resolution)
        if not (math.isfinite(res) and res > 0):
            raise ValueError(f'resolution must be a positive number of metres, got {res}')
        x0, y0 = (float(v) for v in self.origin)
        if not (math.isfinite(x0) and math.isfinite(y0)):
            raise ValueError(f'grid origin must be finite, got {self.origin}')
        ny, nx = (int(v) for v in self.shape)
        if ny <= 0 or nx <= 0:
            raise ValueError(f'grid shape must be positive (ny, nx), got {self.shape}')
        object.__setattr__(self, 'resolution', res)
        object.__setattr__(self, 'origin', (x0, y0))
        object.__setattr__(self, 'shape', (ny, nx))

    # -- construction --------------------------------------------------------------
    @classmethod
    def from_extent(
        cls,
        resolution: float,
        size: tuple[float, float],
        origin: tuple[float, float] | None = None,
    ) -> GridGeometry:
        """Grid covering ``size`` (width x, height y) [m] from ``origin`` (default: centred)."""
        res = float(resolution)
        if not (math.isfinite(res) and res > 0):
            raise ValueError(f'resolution must be a positive number of metres, got {res}')
        sx, sy = (float(v) for v in size)
        if not (math.isfinite(sx) and math.isfinite(sy) and sx > 0 and sy > 0):
            raise ValueError(f'size must be two positive lengths [m], got {size}')
        nx, ny = cells_for_extent(sx, res), cells_for_extent(sy, res)
        if origin is None:
            origin = (-nx * res / 2.0, -ny * res / 2.0)
        return cls(res, origin, (ny, nx))

    @classmethod
    def centred_on(
        cls, x: float, y: float, resolution: float, size: tuple[float, float]
    ) -> GridGeometry:
        """Grid of the given extent [m] centred on (x, y) [m]."""
        g = cls.from_extent(resolution, size, (0.0, 0.0))
        ny, nx = g.shape
        return cls(
            g.resolution, (x - nx * g.resolution / 2.0, y - ny * g.resolution / 2.0), g.shape
        )

    # -- properties ------------------------------------------------------------------
    @property
    def nx(self) -> int:
        """Cells along map x (columns)."""
        return self.shape[1]

    @property
    def ny(self) -> int:
        """Cells along map y (rows)."""
        return self.shape[0]

    @property
    def size(self) -> int:
        """Number of cells."""
        return self.shape[0] * self.shape[1]

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(x0, y0, x1, y1) [m] of the grid's outer edges."""
        x0, y0 = self.origin
        return x0, y0, x0 + self.nx * self.resolution, y0 + self.ny * self.resolution

    # -- world <-> cell ----------------------------------------------------------------
    def cell_of(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(row, col, inside) of map points (arrays); NaN, inf and overflow are outside."""
        xa = np.asarray(x, dtype=np.float64)
        ya = np.asarray(y, dtype=np.float64)
        with np.errstate(invalid='ignore', over='ignore'):
            fx = np.floor(cell_coordinate_np(xa, self.origin[0], self.resolution))
            fy = np.floor(cell_coordinate_np(ya, self.origin[1], self.resolution))
            inside = (fy >= 0) & (fy < self.ny) & (fx >= 0) & (fx < self.nx)
        col = np.where(inside, fx, -1).astype(np.int64)
        row = np.where(inside, fy, -1).astype(np.int64)
        return row, col, inside

    def cell(self, x: float, y: float) -> tuple[int, int] | None:
        """(row, col) of the cell holding map point (x, y) [m], or None outside / not finite.

        The scalar form of :meth:`cell_of` (the same IEEE arithmetic, per odometry message).
        """
        fx = (float(x) - float(self.origin[0])) / self.resolution
        fy = (float(y) - float(self.origin[1])) / self.resolution
        if not (math.isfinite(fx) and math.isfinite(fy)):
            return None
        row, col = math.floor(fy), math.floor(fx)
        return (row, col) if 0 <= row < self.ny and 0 <= col < self.nx else None

    def centres(self, cells: np.ndarray) -> np.ndarray:
        """(K, 2) [m] map x, y of the centres of (K, 2) (row, col) cells (any integers)."""
        c = np.asarray(cells, dtype=np.float64).reshape(-1, 2)
        x0, y0 = self.origin
        return np.column_stack(
            [x0 + (c[:, 1] + 0.5) * self.resolution, y0 + (c[:, 0] + 0.5) * self.resolution]
        )

    def axis_centres(self) -> tuple[np.ndarray, np.ndarray]:
        """(xs (nx,), ys (ny,)) [m]: cell-centre coordinates of the columns and the rows."""
        x0, y0 = self.origin
        return (
            x0 + (np.arange(self.nx) + 0.5) * self.resolution,
            y0 + (np.arange(self.ny) + 0.5) * self.resolution,
        )

    def contains(self, cells: np.ndarray) -> np.ndarray:
        """(K,) bool: which of the (K, 2) (row, col) cells lie in the grid."""
        c = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
        return (c[:, 0] >= 0) & (c[:, 0] < self.ny) & (c[:, 1] >= 0) & (c[:, 1] < self.nx)

    def check_cells(self, cells: np.ndarray) -> np.ndarray:
        """(K, 2) int64 copy of ``cells``; ValueError if one lies outside the grid."""
        c = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
        if not np.all(self.contains(c)):
            raise ValueError(f'cell indices (row, col) must lie in the grid {self.shape}')
        return c

    def flat(self, cells: np.ndarray) -> np.ndarray:
        """Flat indices (row * nx + col) of (K, 2) cells in the grid."""
        c = self.check_cells(cells)
        return c[:, 0] * self.nx + c[:, 1]

    def unflat(self, flat: np.ndarray) -> np.ndarray:
        """(K, 2) (row, col) of flat indices."""
        f = np.asarray(flat, dtype=np.int64).reshape(-1)
        return np.stack([f // self.nx, f % self.nx], axis=1)

    # -- queries -------------------------------------------------------------------------
    def cells_in_rect(self, x_min: float, y_min: float, x_max: float, y_max: float) -> np.ndarray:
        """(K, 2) (row, col) of the cells whose centres lie in the axis-aligned box [m]."""
        r, (x0, y0) = self.resolution, self.origin
        ix0 = max(int(math.ceil((x_min - x0) / r - 0.5)), 0)
        ix1 = min(int(math.floor((x_max - x0) / r - 0.5)), self.nx - 1)
        iy0 = max(int(math.ceil((y_min - y0) / r - 0.5)), 0)
        iy1 = min(int(math.floor((y_max - y0) / r - 0.5)), self.ny - 1)
        if ix1 < ix0 or iy1 < iy0:
            return np.zeros((0, 2), dtype=np.int64)
        iy, ix = np.mgrid[iy0 : iy1 + 1, ix0 : ix1 + 1]
        return np.stack([iy.ravel(), ix.ravel()], axis=1).astype(np.int64)

    def cells_in_disc(self, x: float, y: float, radius: float) -> np.ndarray:
        """(K, 2) (row, col) of the cells whose centres are within ``radius`` [m] of (x, y)."""
        if not radius >= 0:
            raise ValueError(f'radius must be >= 0, got {radius}')
        c = self.cells_in_rect(x - radius, y - radius, x + radius, y + radius)
        if len(c) == 0:
            return c
        xy = self.centres(c)
        return c[(xy[:, 0] - x) ** 2 + (xy[:, 1] - y) ** 2 <= radius * radius]


def cell_coordinate_np(v: np.ndarray, v0: float, resolution: float) -> np.ndarray:
    """Vectorised :func:`cell_coordinate` (the same IEEE division, so the same result)."""
    return (v - v0) / resolution


class FootprintSweep:
    """Cells of a grid whose centres a disc of ``radius`` [m] covers along a path.

    The distance from each candidate cell centre to each path segment is computed
    exactly (no sampling), so no cell is skipped whatever the pose rate.  Cells outside
    the grid are never returned.
    """

    def __init__(self, radius: float, geometry: GridGeometry) -> None:
        radius = float(radius)
        if not (math.isfinite(radius) and radius > 0):
            raise ValueError(f'footprint radius must be a positive number of metres, got {radius}')
        self.radius = radius
        self.geometry = geometry

    def _candidates(
        self, xmin: float, xmax: float, ymin: float, ymax: float
    ) -> tuple[np.ndarray, np.ndarray]:
        g, r = self.geometry, self.radius
        res, (x0, y0), (ny, nx) = g.resolution, g.origin, g.shape
        ix0 = max(0, int(math.floor((xmin - r - x0) / res - 0.5)))
        ix1 = min(nx - 1, int(math.ceil((xmax + r - x0) / res - 0.5)))
        iy0 = max(0, int(math.floor((ymin - r - y0) / res - 0.5)))
        iy1 = min(ny - 1, int(math.ceil((ymax + r - y0) / res - 0.5)))
        if ix1 < ix0 or iy1 < iy0:
            return np.empty((0, 2), dtype=np.int64), np.empty((0, 2))
        iy, ix = np.mgrid[iy0 : iy1 + 1, ix0 : ix1 + 1]
        cells = np.stack([iy.ravel(), ix.ravel()], axis=1).astype(np.int64)
        return cells, g.centres(cells)

    def segment(
        self, p0: tuple[float, float], p1: tuple[float, float]
    ) -> tuple[np.ndarray, np.ndarray]:
        """Cells covered while the disc centre moves from p0 to p1 [m], in order of contact.

        Returns (cells (M, 2) int (row, col), u (M,)) where u in [0, 1] is the fraction of
        the segment at which the disc first covers the cell centre (ties: row-major).
        """
        ax, ay = float(p0[0]), float(p0[1])
        bx, by = float(p1[0]), float(p1[1])
        cells, c = self._candidates(min(ax, bx), max(ax, bx), min(ay, by), max(ay, by))
        if len(cells) == 0:
            return cells, np.empty(0)
        dx, dy = bx - ax, by - ay
        length2 = dx * dx + dy * dy
        r2 = (self.radius + RADIUS_EPS) ** 2
        wx, wy = c[:, 0] - ax, c[:, 1] - ay
        if length2 == 0.0:
            inside = wx * wx + wy * wy <= r2
            return cells[inside], np.zeros(int(inside.sum()))
        proj = (wx * dx + wy * dy) / length2  # along-segment parameter of the foot point
        perp2 = np.maximum(wx * wx + wy * wy - (proj * proj) * length2, 0.0)
        t = np.clip(proj, 0.0, 1.0)
        ex, ey = wx - t * dx, wy - t * dy
        inside = ex * ex + ey * ey <= r2
        half = np.sqrt(np.maximum(r2 - perp2, 0.0) / length2)
        u = np.clip(proj - half, 0.0, 1.0)[inside]
        cells = cells[inside]
        order = np.lexsort((cells[:, 1], cells[:, 0], np.round(u, 9)))
        return cells[order], u[order]

    def disc(self, x: float, y: float) -> np.ndarray:
        """Cells (M, 2) (row, col) whose centres the disc at (x, y) [m] covers."""
        return self.segment((x, y), (x, y))[0]

    def path(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Cells swept along the polyline xy (P, 2) [m], each once, in order of first contact.

        Returns (cells (M, 2) int (row, col), segment (M,) int): the index of the polyline
        segment (from point i to i + 1; 0 for a single point) that first covers the cell.
        """
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        if len(xy) == 0:
            return np.empty((0, 2), dtype=np.int64), np.empty(0, dtype=np.int64)
        if not np.all(np.isfinite(xy)):
            raise ValueError('path points must be finite')
        segs = [(xy[0], xy[0])] if len(xy) == 1 else list(zip(xy[:-1], xy[1:]))
        seen: set[tuple[int, int]] = set()
        out: list[tuple[int, int]] = []
        seg_of: list[int] = []
        for k, (a, b) in enumerate(segs):
            cells, _ = self.segment(a, b)
            for row, col in cells.tolist():
                if (row, col) not in seen:
                    seen.add((row, col))
                    out.append((row, col))
                    seg_of.append(k)
        return (np.array(out, dtype=np.int64).reshape(-1, 2), np.array(seg_of, dtype=np.int64))


def cell_offset(old: GridGeometry, new: GridGeometry) -> tuple[int, int]:
    """(rows, cols) by which ``new``'s origin lies above / right of ``old``'s, in whole cells.

    ValueError unless both grids have the same shape and resolution and the origins
    differ by whole cells (to 1e-6 of a cell).
    """
    if old.shape != new.shape or old.resolution != new.resolution:
        raise ValueError(
            f'grids differ in shape or resolution: {old.shape} @ {old.resolution} m vs '
            f'{new.shape} @ {new.resolution} m'
        )
    fx = (new.origin[0] - old.origin[0]) / old.resolution
    fy = (new.origin[1] - old.origin[1]) / old.resolution
    dcol, drow = round(fx), round(fy)
    if abs(fx - dcol) > 1e-6 or abs(fy - drow) > 1e-6:
        raise ValueError(f'grid origins differ by ({fx}, {fy}) cells, not whole cells')
    return int(drow), int(dcol)


def shift_grid(array: np.ndarray, drow: int, dcol: int, fill) -> np.ndarray:
    """Return a copy of ``array`` (ny, nx, ...) whose cell (r, c) is its cell (r + drow, c + dcol).

    The contents move with a window whose origin moved by (drow, dcol) cells; cells with
    no counterpart get ``fill``.
    """
    a = np.asarray(array)
    ny, nx = a.shape[:2]
    out = np.full_like(a, fill)
    r0, r1 = max(0, -drow), min(ny, ny - drow)
    c0, c1 = max(0, -dcol), min(nx, nx - dcol)
    if r0 < r1 and c0 < c1:
        out[r0:r1, c0:c1] = a[r0 + drow : r1 + drow, c0 + dcol : c1 + dcol]
    return out


class RollingWindow:
    """A grid of fixed shape that re-centres on the robot near its edge (see module doc).

    ``initial`` is the grid at start (its origin anchors the lattice); ``margin`` [m] is
    the distance to an edge at which the window re-centres (0 <= margin < half the
    smaller extent minus one cell); ``enabled`` False keeps the initial grid for ever.
    """

    def __init__(self, initial: GridGeometry, margin: float, enabled: bool = True) -> None:
        margin = float(margin)
        half = min(initial.nx, initial.ny) * initial.resolution / 2.0 - initial.resolution
        if not (math.isfinite(margin) and 0.0 <= margin < half):
            raise ValueError(
                f'recentre margin must be in [0, {half:g}) m for a '
                f'{initial.nx} x {initial.ny} grid of {initial.resolution:g} m, got {margin}'
            )
        self.initial = initial
        self.margin = margin
        self.enabled = bool(enabled)
        self._offset = (0, 0)  # (rows, cols) of the current origin from the initial one
        self._geometry = initial
        #: Number of re-centrings so far.
        self.moves = 0

    @property
    def geometry(self) -> GridGeometry:
        """The current grid."""
        return self._geometry

    @property
    def offset(self) -> tuple[int, int]:
        """(rows, cols) by which the current origin lies above / right of the initial one."""
        return self._offset

    def _axis(self, v: float, v0: float, n: int, k: int) -> int:
        """Return the cell offset along one axis for position v (current offset k)."""
        res = self.initial.resolution
        lo = v0 + k * res
        if self.margin <= v - lo <= n * res - self.margin:
            return k
        return math.floor((v - v0) / res) - n // 2

    def update(self, x: float, y: float) -> tuple[int, int] | None:
        """Follow the robot at (x, y) [m, map frame]: the (rows, cols) moved, or None.

        A non-finite position, or one beyond MAX_WINDOW_POSITION_M, is ignored.
        """
        x, y = float(x), float(y)
        if not self.enabled or not (math.isfinite(x) and math.isfinite(y)):
            return None
        if max(abs(x), abs(y)) > MAX_WINDOW_POSITION_M:
            return None
        (x0, y0), (ny, nx) = self.initial.origin, self.initial.shape
        kr, kc = self._offset
        nr, nc = self._axis(y, y0, ny, kr), self._axis(x, x0, nx, kc)
        if (nr, nc) == (kr, kc):
            return None
        self._offset = (nr, nc)
        res = self.initial.resolution
        self._geometry = GridGeometry(res, (x0 + nc * res, y0 + nr * res), (ny, nx))
        self.moves += 1
        return nr - kr, nc - kc
