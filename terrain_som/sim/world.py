"""Terrain geometry and appearance models, and the world built from them.

Every terrain of Table 1 is a base surface (floor, blocks, slope) with an optional cover
(fabric, turf) and a material (CIELAB colour, texture).  Height fields h(x, y) [m] on a
fine grid (default 0.01 m) in the world (== odom) frame; colours to sRGB uint8 by
:func:`lab_to_rgb`.  See docs/design/sim.md.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import gaussian_filter

from terrain_som.core.grid import GridGeometry, cell_coordinate_np
from terrain_som.core.table1 import TERRAINS, terrain_index

#: (base, cover, material) of every terrain.
TERRAIN_MODELS: dict[str, tuple[str, str | None, str]] = {
    'black_fabric_floor': ('floor', 'fabric', 'black_fabric'),
    'black_fabric_blocks': ('blocks', 'fabric', 'black_fabric'),
    'wooden_blocks': ('blocks', None, 'wood'),
    'turf_blocks': ('blocks', 'turf', 'turf'),
    'flat_floor': ('floor', None, 'floor_grey'),
    'wooden_slope': ('slope', None, 'wood'),
    'turf_floor': ('floor', 'turf', 'turf'),
}


@dataclass(frozen=True)
class Material:
    """CIELAB appearance of a material: mean (L*, a*, b*), texture and point noise sds."""

    lab: tuple[float, float, float]
    texture_sd: tuple[float, float, float]
    point_sd: tuple[float, float, float]
    #: probability that a camera pixel on this material gives no return (IR absorption).
    dropout: float = 0.005


MATERIALS: dict[str, Material] = {
    'floor_grey': Material((58.0, 0.5, 3.0), (2.5, 0.6, 1.0), (1.5, 0.8, 0.8)),
    'black_fabric': Material((13.0, 0.8, -1.5), (1.5, 0.5, 0.6), (1.2, 0.8, 0.8), 0.04),
    'turf': Material((44.0, -32.0, 30.0), (5.0, 4.0, 4.0), (4.0, 3.0, 3.0)),
    'wood': Material((64.0, 8.0, 27.0), (3.0, 1.5, 2.5), (1.5, 1.0, 1.2)),
    # The lightness scenario's dark mat: the grey floor's hue (a*, b*) and texture at the
    # black fabric's lightness, so that only L* tells the two apart.
    'dark_mat': Material((13.0, 0.5, 3.0), (1.5, 0.6, 1.0), (1.2, 0.8, 0.8)),
}

BLOCK_SIZE = 0.12  # [m] side of one wooden block
BLOCK_BASE = 0.02  # [m] lowest block height
BLOCK_STEP = 0.03  # [m] height step between block levels
BLOCK_LEVELS = 4
SLOPE_DEG = 8.0  # inclination of the wooden slope, rising along +x
FLOOR_NOISE = 0.001  # [m] sd of the floor's white height noise
FABRIC_THICKNESS = 0.002  # [m]
FABRIC_WRINKLE = 0.003  # [m] amplitude scale of the wrinkles
TURF_PILE = 0.025  # [m]
TURF_SCATTER = 0.006  # [m] half-width of the uniform grass scatter
FINE_RES = 0.01  # [m] resolution of the height/appearance grids


# --------------------------------------------------------------------------- colour

_WHITE_D65 = np.array([0.95047, 1.0, 1.08883])
_XYZ_TO_RGB = np.array(
    [
        [3.2404542, -1.5371385, -0.4985314],
        [-0.9692660, 1.8760108, 0.0415560],
        [0.0556434, -0.2040259, 1.0572252],
    ]
)


def lab_to_rgb(lab: np.ndarray) -> np.ndarray:
    """CIELAB (..., 3) (D65) -> sRGB uint8 (..., 3), clipped to the gamut."""
    lab = np.asarray(lab, dtype=np.float64)
    if lab.shape[-1] != 3:
        raise ValueError(f'lab must have a last dimension of 3, got shape {lab.shape}')
    fy = (lab[..., 0] + 16.0) / 116.0
    f = np.stack([fy + lab[..., 1] / 500.0, fy, fy - lab[..., 2] / 200.0], axis=-1)
    delta = 6.0 / 29.0
    xyz = np.where(f > delta, f**3, 3 * delta**2 * (f - 4.0 / 29.0)) * _WHITE_D65
    lin = np.clip(xyz @ _XYZ_TO_RGB.T, 0.0, 1.0)
    srgb = np.where(lin <= 0.0031308, 12.92 * lin, 1.055 * lin ** (1 / 2.4) - 0.055)
    return np.clip(np.rint(srgb * 255.0), 0, 255).astype(np.uint8)


# --------------------------------------------------------------------------- geometry


def _block_heights(
    nx: int, ny: int, x0: float, y0: float, res: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Heights [m] of a block grid anchored at (x0, y0) and the block index per cell."""
    xs = x0 + (np.arange(nx) + 0.5) * res
    ys = y0 + (np.arange(ny) + 0.5) * res
    bx = np.floor((xs - x0) / BLOCK_SIZE).astype(int)
    by = np.floor((ys - y0) / BLOCK_SIZE).astype(int)
    levels = rng.integers(0, BLOCK_LEVELS, size=(by.max() + 1, bx.max() + 1))
    block_id = by[:, None] * (bx.max() + 1) + bx[None, :]
    h = BLOCK_BASE + BLOCK_STEP * levels[by[:, None], bx[None, :]]
    return gaussian_filter(h, 1.0, mode='nearest'), block_id


def _wrinkles(nx: int, ny: int, res: float, rng: np.random.Generator) -> np.ndarray:
    """Soft fabric wrinkles [m]: a sum of six random plane waves, 0.1-0.4 m wavelength."""
    x = np.arange(nx) * res
    y = np.arange(ny) * res
    out = np.zeros((ny, nx))
    for _ in range(6):
        k = 2 * np.pi / rng.uniform(0.1, 0.4)
        ang = rng.uniform(0, np.pi)
        phase = rng.uniform(0, 2 * np.pi)
        out += np.sin(k * (np.cos(ang) * x[None, :] + np.sin(ang) * y[:, None]) + phase)
    return FABRIC_WRINKLE * out / np.sqrt(6.0)


def _texture(
    ny: int, nx: int, sd: tuple[float, float, float], sigma_cells: float, rng: np.random.Generator
) -> np.ndarray:
    """Spatially correlated (ny, nx, 3) CIELAB offsets with the given sds."""
    noise = rng.standard_normal((ny, nx, 3))
    out = np.empty_like(noise)
    for c in range(3):
        f = gaussian_filter(noise[..., c], sigma_cells, mode='wrap')
        f /= max(float(f.std()), 1e-12)
        out[..., c] = sd[c] * f
    return out


@dataclass
class TerrainPatch:
    """Height [m], terrain index and CIELAB texture on a fine grid of one terrain.

    Cell (iy, ix) covers x0 + ix*res .. x0 + (ix+1)*res (same for y).
    """

    terrain: str
    x0: float
    y0: float
    res: float
    height: np.ndarray  # (ny, nx) float64 [m]
    lab: np.ndarray  # (ny, nx, 3) float32 CIELAB (mean colour + texture)


def make_terrain_patch(
    terrain: str,
    x0: float,
    y0: float,
    width: float,
    length: float,
    rng: np.random.Generator,
    res: float = FINE_RES,
    model: tuple[str, str | None, str] | None = None,
) -> TerrainPatch:
    """Generate one terrain's geometry and appearance over [x0, x0+length] x [y0, y0+width].

    ``length`` is along x, ``width`` along y [m]; ``rng`` draws every random detail;
    ``model`` (base, cover, material) replaces the terrain's :data:`TERRAIN_MODELS` entry
    (the terrain still gives the costs).
    """
    if terrain not in TERRAIN_MODELS:
        raise ValueError(f'unknown terrain {terrain!r}; expected one of {TERRAINS}')
    if width <= 0 or length <= 0 or res <= 0:
        raise ValueError(f'width, length and res must be positive, got {width}, {length}, {res}')
    base, cover, material = TERRAIN_MODELS[terrain] if model is None else model
    if material not in MATERIALS:
        raise ValueError(f'unknown material {material!r}; expected one of {tuple(MATERIALS)}')
    nx = max(1, int(round(length / res)))
    ny = max(1, int(round(width / res)))
    block_id = None
    if base == 'floor':
        h = np.zeros((ny, nx))
    elif base == 'blocks':
        h, block_id = _block_heights(nx, ny, x0, y0, res, rng)
    else:  # slope
        xs = (np.arange(nx) + 0.5) * res
        ridge = np.minimum(xs, nx * res - xs)
        h = np.broadcast_to(np.tan(np.radians(SLOPE_DEG)) * ridge, (ny, nx)).copy()
    h = h + rng.normal(0.0, FLOOR_NOISE, size=h.shape)
    if cover == 'fabric':
        if base == 'blocks':
            h = gaussian_filter(h, 0.025 / res, mode='nearest')
        h = h + FABRIC_THICKNESS + _wrinkles(nx, ny, res, rng)
    elif cover == 'turf':
        if base == 'blocks':
            h = gaussian_filter(h, 0.015 / res, mode='nearest')
        h = h + TURF_PILE + rng.uniform(-TURF_SCATTER, TURF_SCATTER, size=h.shape)
    mat = MATERIALS[material]
    lab = np.asarray(mat.lab) + _texture(ny, nx, mat.texture_sd, 2.0, rng)
    if material == 'wood':
        grain = np.sin(2 * np.pi * (np.arange(ny) * res / 0.008 + rng.uniform(0, 1)))
        lab[..., 0] += 1.5 * grain[:, None]
        if block_id is not None:
            tint = rng.normal(0.0, 1.0, size=(int(block_id.max()) + 1, 3)) * (4.0, 1.0, 3.0)
            lab += tint[block_id]
    return TerrainPatch(terrain, x0, y0, res, h, lab.astype(np.float32))


# --------------------------------------------------------------------------- world


@dataclass(frozen=True)
class PatchSpec:
    """A rectangular terrain patch [m] in the world (odom) frame: x0 <= x < x1, y0 <= y < y1.

    ``model`` (base, cover, material) overrides the terrain's look (see make_terrain_patch).
    """

    terrain: str
    x0: float
    y0: float
    x1: float
    y1: float
    model: tuple[str, str | None, str] | None = None


@dataclass
class World:
    """Fine grids of height [m], terrain index and CIELAB colour over a rectangle.

    Cell (iy, ix) covers [x0 + ix*res, x0 + (ix+1)*res) x [y0 + iy*res, ...) in the world
    frame (= odom).  Outside the grid the world is flat floor at height 0.
    """

    x0: float
    y0: float
    res: float
    height: np.ndarray  # (ny, nx) float64 [m]
    terrain: np.ndarray  # (ny, nx) int8 terrain index (TERRAINS order)
    lab: np.ndarray  # (ny, nx, 3) float32
    patches: list[PatchSpec] = field(default_factory=list)

    @property
    def shape(self) -> tuple[int, int]:
        """(ny, nx) of the fine grids."""
        return self.height.shape

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(x0, y0, x1, y1) [m] of the grids."""
        ny, nx = self.shape
        return self.x0, self.y0, self.x0 + nx * self.res, self.y0 + ny * self.res

    @property
    def geometry(self) -> GridGeometry:
        """The fine grid's cells (terrain_som.core.grid)."""
        return GridGeometry(self.res, (self.x0, self.y0), self.shape)

    def _index(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        x, y = np.broadcast_arrays(
            np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
        )
        iy, ix, inside = self.geometry.cell_of(x, y)
        return np.where(inside, ix, 0), np.where(inside, iy, 0), inside

    def height_at(self, x, y) -> np.ndarray:
        """Bilinearly interpolated height [m] at world points (0 outside the grid)."""
        return bilinear(
            self.height, self.x0, self.y0, self.res, np.asarray(x, float), np.asarray(y, float)
        )

    def terrain_at(self, x, y) -> np.ndarray:
        """Terrain index at world points (flat floor outside the grid)."""
        ix, iy, inside = self._index(x, y)
        return np.where(inside, self.terrain[iy, ix], terrain_index('flat_floor'))

    def lab_at(self, x, y) -> np.ndarray:
        """CIELAB colour (..., 3) at world points (floor grey outside the grid)."""
        ix, iy, inside = self._index(x, y)
        out = self.lab[iy, ix].astype(np.float64)
        out[~inside] = MATERIALS['floor_grey'].lab
        return out

    def dropout_at(self, x, y) -> np.ndarray:
        """Camera no-return probability at world points, from the material."""
        table = np.array([MATERIALS[TERRAIN_MODELS[t][2]].dropout for t in TERRAINS])
        return table[self.terrain_at(x, y)]

    def layout(self, res: float = 0.1) -> np.ndarray:
        """(rows, cols) int8 terrain index per ``res`` cell (sampled at the cell centres)."""
        ny, nx = self.shape
        rows = int(round(ny * self.res / res))
        cols = int(round(nx * self.res / res))
        xs = self.x0 + (np.arange(cols) + 0.5) * res
        ys = self.y0 + (np.arange(rows) + 0.5) * res
        return self.terrain_at(xs[None, :], ys[:, None]).astype(np.int8)


def bilinear(
    grid: np.ndarray, x0: float, y0: float, res: float, x: np.ndarray, y: np.ndarray
) -> np.ndarray:
    ny, nx = grid.shape
    fx = cell_coordinate_np(x, x0, res) - 0.5  # 0 at the centre of cell 0
    fy = cell_coordinate_np(y, y0, res) - 0.5
    ix = np.floor(fx).astype(np.int64)
    iy = np.floor(fy).astype(np.int64)
    tx = fx - ix
    ty = fy - iy
    ix0 = np.clip(ix, 0, nx - 1)
    ix1 = np.clip(ix + 1, 0, nx - 1)
    iy0 = np.clip(iy, 0, ny - 1)
    iy1 = np.clip(iy + 1, 0, ny - 1)
    h = (
        (1 - tx) * (1 - ty) * grid[iy0, ix0]
        + tx * (1 - ty) * grid[iy0, ix1]
        + (1 - tx) * ty * grid[iy1, ix0]
        + tx * ty * grid[iy1, ix1]
    )
    inside = (fx >= -0.5) & (fx < nx - 0.5) & (fy >= -0.5) & (fy < ny - 0.5)
    return np.where(inside, h, 0.0)


def build_world(
    patches: list[PatchSpec],
    extent: tuple[float, float, float, float],
    rng: np.random.Generator,
    res: float = FINE_RES,
) -> World:
    """Flat floor over ``extent`` (x0, y0, x1, y1) [m] with the given patches pasted in."""
    x0, y0, x1, y1 = extent
    if x1 <= x0 or y1 <= y0:
        raise ValueError(f'empty extent {extent}')
    floor = make_terrain_patch('flat_floor', x0, y0, y1 - y0, x1 - x0, rng, res)
    height = floor.height.copy()
    lab = floor.lab.copy()
    terrain = np.full(height.shape, terrain_index('flat_floor'), dtype=np.int8)
    for p in patches:
        ix0 = int(round((p.x0 - x0) / res))
        iy0 = int(round((p.y0 - y0) / res))
        ix1 = int(round((p.x1 - x0) / res))
        iy1 = int(round((p.y1 - y0) / res))
        if ix0 < 0 or iy0 < 0 or ix1 > height.shape[1] or iy1 > height.shape[0]:
            raise ValueError(f'patch {p} leaves the world extent {extent}')
        patch = make_terrain_patch(
            p.terrain,
            x0 + ix0 * res,
            y0 + iy0 * res,
            (iy1 - iy0) * res,
            (ix1 - ix0) * res,
            rng,
            res,
            p.model,
        )
        height[iy0:iy1, ix0:ix1] = patch.height
        lab[iy0:iy1, ix0:ix1] = patch.lab
        terrain[iy0:iy1, ix0:ix1] = terrain_index(p.terrain)
    return World(x0, y0, res, height, terrain, lab, list(patches))
