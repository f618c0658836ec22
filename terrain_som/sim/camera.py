"""RGB-D camera on the hexapod body: ray-cast organized clouds of the height field.

Mount base_link -> camera_color_optical_frame (:data:`CAMERA_EXTRINSIC`, the feature
node's default): 0.25 m above the ground, optical axis 40 deg below the horizontal,
REP-103 optical frame.  Defaults: 160 x 120 pixels, 70 deg field of view, 0.2 Hz,
range 0.15-2.0 m; pixels without a return are NaN (and black).  Positions in m.
See docs/design/sim.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from terrain_som.core.grid import cell_coordinate
from terrain_som.core.poses import rpy_to_matrix
from terrain_som.sim.world import World, lab_to_rgb

CAMERA_FRAME = 'camera_color_optical_frame'
BASE_FRAME = 'base_link'
ODOM_FRAME = 'odom'

#: base_link -> camera optical frame: (x, y, z) [m], (roll, pitch, yaw) [rad].
CAMERA_EXTRINSIC: dict[str, tuple[float, float, float]] = {
    'xyz': (0.12, 0.0, 0.25),
    'rpy': (-math.radians(130.0), 0.0, -math.pi / 2),
}


@dataclass(frozen=True)
class CameraModel:
    """Pinhole RGB-D camera parameters (see the module docstring for the defaults)."""

    width: int = 160
    height: int = 120
    hfov_deg: float = 70.0
    rate: float = 0.2  # [Hz]
    min_range: float = 0.15  # [m]
    max_range: float = 2.0  # [m]
    depth_noise_a: float = 0.0005  # [m]
    depth_noise_b: float = 0.0015  # [1/m]
    grazing_cos: float = 0.08
    march_step: float = 0.01  # [m] ray-marching step
    light_sd: float = 0.04  # relative per-frame lighting gain sd on L*
    dropout: bool = True  # per-material random no-returns

    def __post_init__(self) -> None:
        if self.width < 1 or self.height < 1:
            raise ValueError(f'camera size must be positive, got {self.width}x{self.height}')
        if not 0 < self.hfov_deg < 180:
            raise ValueError(f'hfov_deg must be in (0, 180), got {self.hfov_deg}')
        if not 0 < self.min_range < self.max_range:
            raise ValueError(
                f'need 0 < min_range < max_range, got {self.min_range}, {self.max_range}'
            )
        if self.rate <= 0:
            raise ValueError(f'rate must be positive, got {self.rate}')

    @property
    def fx(self) -> float:
        """Focal length [px] (fx = fy)."""
        return 0.5 * self.width / math.tan(math.radians(self.hfov_deg) / 2)

    @property
    def cx(self) -> float:
        """Principal point x [px]."""
        return 0.5 * (self.width - 1)

    @property
    def cy(self) -> float:
        """Principal point y [px]."""
        return 0.5 * (self.height - 1)

    def rays(self) -> np.ndarray:
        """(H, W, 3) unit ray directions in the optical frame."""
        u = np.arange(self.width) - self.cx
        v = np.arange(self.height) - self.cy
        d = np.stack(
            np.broadcast_arrays(
                u[None, :] / self.fx, v[:, None] / self.fx, np.ones((self.height, self.width))
            ),
            -1,
        )
        return d / np.linalg.norm(d, axis=-1, keepdims=True)

    def describe(self) -> dict:
        """JSON-able intrinsics, extrinsic and noise for the ground-truth sidecar."""
        return {
            'frame_id': CAMERA_FRAME,
            'width': self.width,
            'height': self.height,
            'fx': self.fx,
            'fy': self.fx,
            'cx': self.cx,
            'cy': self.cy,
            'rate_hz': self.rate,
            'min_range': self.min_range,
            'max_range': self.max_range,
            'depth_noise_sd': f'{self.depth_noise_a} + {self.depth_noise_b} * z^2',
            'extrinsic_base_link': {
                'xyz': list(CAMERA_EXTRINSIC['xyz']),
                'rpy': list(CAMERA_EXTRINSIC['rpy']),
                'convention': 'R = Rz(yaw) Ry(pitch) Rx(roll)',
            },
        }


@njit(cache=True)
def _height(grid, x0, y0, res, x, y):  # pragma: no cover - numba
    ny, nx = grid.shape
    fx = cell_coordinate(x, x0, res) - 0.5  # 0 at the centre of cell 0
    fy = cell_coordinate(y, y0, res) - 0.5
    if fx < -0.5 or fy < -0.5 or fx >= nx - 0.5 or fy >= ny - 0.5:
        return 0.0
    ix = int(math.floor(fx))
    iy = int(math.floor(fy))
    tx = fx - ix
    ty = fy - iy
    ix0 = min(max(ix, 0), nx - 1)
    ix1 = min(max(ix + 1, 0), nx - 1)
    iy0 = min(max(iy, 0), ny - 1)
    iy1 = min(max(iy + 1, 0), ny - 1)
    return (
        (1 - tx) * (1 - ty) * grid[iy0, ix0]
        + tx * (1 - ty) * grid[iy0, ix1]
        + (1 - tx) * ty * grid[iy1, ix0]
        + tx * ty * grid[iy1, ix1]
    )


@njit(cache=True)
def march_rays(origin, dirs, grid, x0, y0, res, t_min, t_max, step):  # pragma: no cover
    """Distance [m] along each unit ray (N, 3) to the height field, NaN if no hit."""
    n = dirs.shape[0]
    out = np.full(n, np.nan)
    for k in range(n):
        dx, dy, dz = dirs[k, 0], dirs[k, 1], dirs[k, 2]
        t_prev = t_min
        px = origin[0] + dx * t_prev
        py = origin[1] + dy * t_prev
        pz = origin[2] + dz * t_prev
        g_prev = pz - _height(grid, x0, y0, res, px, py)
        if g_prev <= 0:
            continue
        t = t_min
        while t < t_max:
            t = min(t + step, t_max)
            g = (origin[2] + dz * t) - _height(
                grid, x0, y0, res, origin[0] + dx * t, origin[1] + dy * t
            )
            if g <= 0:
                lo, hi = t_prev, t
                for _ in range(12):
                    mid = 0.5 * (lo + hi)
                    gm = (origin[2] + dz * mid) - _height(
                        grid, x0, y0, res, origin[0] + dx * mid, origin[1] + dy * mid
                    )
                    if gm > 0:
                        lo = mid
                    else:
                        hi = mid
                out[k] = 0.5 * (lo + hi)
                break
            t_prev = t
            g_prev = g
    return out


def camera_pose(base_xyz: np.ndarray, base_rpy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World position (3,) and rotation (3, 3) of the optical frame for a base_link pose."""
    r_wb = rpy_to_matrix(*base_rpy)
    r_bc = rpy_to_matrix(*CAMERA_EXTRINSIC['rpy'])
    return (np.asarray(base_xyz, float) + r_wb @ np.asarray(CAMERA_EXTRINSIC['xyz']), r_wb @ r_bc)


def render(
    world: World,
    base_xyz: np.ndarray,
    base_rpy: np.ndarray,
    camera: CameraModel,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """Organized cloud of one frame: xyz (H, W, 3) float32 [m] in the optical frame, rgb uint8.

    ``base_xyz`` [m] and ``base_rpy`` [rad] are the true base_link pose in the world.
    """
    origin, r_wc = camera_pose(base_xyz, base_rpy)
    rays_c = camera.rays().reshape(-1, 3)
    rays_w = rays_c @ r_wc.T
    t = march_rays(
        origin,
        np.ascontiguousarray(rays_w),
        world.height,
        world.x0,
        world.y0,
        world.res,
        camera.min_range * 0.5,
        camera.max_range * 1.1 / float(rays_c[:, 2].min()),
        camera.march_step,
    )
    hit = np.isfinite(t)
    depth = t * rays_c[:, 2]
    p_w = origin + np.where(hit, t, 0.0)[:, None] * rays_w
    # Surface normal from the height gradient, for grazing-incidence no-returns.
    e = world.res
    hx = world.height_at(p_w[:, 0] + e, p_w[:, 1]) - world.height_at(p_w[:, 0] - e, p_w[:, 1])
    hy = world.height_at(p_w[:, 0], p_w[:, 1] + e) - world.height_at(p_w[:, 0], p_w[:, 1] - e)
    nrm = np.stack([-hx / (2 * e), -hy / (2 * e), np.ones_like(hx)], 1)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    cos_inc = np.abs(np.sum(nrm * rays_w, axis=1))
    sd = camera.depth_noise_a + camera.depth_noise_b * np.nan_to_num(depth) ** 2
    noisy = depth + sd * rng.standard_normal(depth.shape)
    valid = hit & (cos_inc >= camera.grazing_cos)
    if camera.dropout:
        valid &= rng.random(depth.shape) >= world.dropout_at(p_w[:, 0], p_w[:, 1])
    valid &= (noisy >= camera.min_range) & (noisy <= camera.max_range)
    scale = np.where(valid, noisy / np.where(hit, depth, 1.0), np.nan)
    xyz_c = (rays_c * (np.where(hit, t, np.nan) * scale)[:, None]).astype(np.float32)
    lab = world.lab_at(p_w[:, 0], p_w[:, 1])
    gain = 1.0 + camera.light_sd * rng.standard_normal()
    lab[:, 0] = lab[:, 0] * gain * (0.85 + 0.15 * nrm[:, 2])
    lab += rng.standard_normal(lab.shape) * point_sd(world, p_w)
    rgb = lab_to_rgb(lab)
    rgb[~valid] = 0
    xyz_c[~valid] = np.nan
    h, w = camera.height, camera.width
    return xyz_c.reshape(h, w, 3), rgb.reshape(h, w, 3)


def point_sd(world: World, p_w: np.ndarray) -> np.ndarray:
    from terrain_som.core.table1 import TERRAINS
    from terrain_som.sim.world import MATERIALS, TERRAIN_MODELS

    table = np.array([MATERIALS[TERRAIN_MODELS[t][2]].point_sd for t in TERRAINS])
    return table[world.terrain_at(p_w[:, 0], p_w[:, 1])]
