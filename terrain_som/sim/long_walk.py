"""Scenario ``long_walk``: a walk of any length over procedural terrain, far from the origin.

Flat ground split into square tiles (default 4 m) whose terrain is drawn from
:data:`LONG_WALK_TERRAINS` by a hash of the tile index.  :class:`LongWalk` gives the route,
poses, the camera's points (optical frame, m; sRGB) and per gait cycle the true
(c1, c2, c3).  Used by ``terrain_som bench walk``.  See docs/design/sim.md.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from terrain_som.core.poses import pose_matrix_xyz_rpy
from terrain_som.core.table1 import TABLE1
from terrain_som.sim.world import MATERIALS, TERRAIN_MODELS, lab_to_rgb

#: Terrains of the tiles (one per material, so the colours tell them apart).
LONG_WALK_TERRAINS: tuple[str, ...] = (
    'flat_floor',
    'turf_floor',
    'black_fabric_floor',
    'wooden_slope',
)
#: base_link -> camera optical frame of config/terrain_som.yaml (the simulator's hexapod).
CAMERA_XYZ = (0.12, 0.0, 0.25)
CAMERA_RPY = (-2.2689280275926285, 0.0, -1.5707963267948966)


@dataclass(frozen=True)
class WalkPose:
    """One pose of the walk: arc length s [m], position x, y [m] and heading yaw [rad]."""

    s: float
    x: float
    y: float
    yaw: float


class LongWalk:
    """A zig-zag walk of ``length`` [m]: legs of ``leg`` [m] alternating +x and +y.

    ``tile`` [m] is the terrain tile size; ``seed`` fixes the tiles' terrains and the
    point noise.
    """

    def __init__(self, length: float, leg: float = 100.0, tile: float = 4.0, seed: int = 0):
        if not (length > 0 and leg > 0 and tile > 0):
            raise ValueError(f'length, leg and tile must be > 0 [m], got {length}, {leg}, {tile}')
        self.length, self.leg, self.tile, self.seed = float(length), float(leg), float(tile), seed
        n = int(np.ceil(self.length / self.leg))
        corners = [(0.0, 0.0)]
        for i in range(n):
            x, y = corners[-1]
            d = min(self.leg, self.length - i * self.leg)
            corners.append((x + d, y) if i % 2 == 0 else (x, y + d))
        self.corners = np.array(corners)

    def pose(self, s: float) -> WalkPose:
        """Pose at arc length ``s`` [m] (clipped to the route)."""
        s = float(np.clip(s, 0.0, self.length))
        i = min(int(s // self.leg), len(self.corners) - 2)
        a, b = self.corners[i], self.corners[i + 1]
        d = b - a
        u = (s - i * self.leg) / max(float(np.hypot(*d)), 1e-12)
        x, y = a + u * d
        return WalkPose(s, float(x), float(y), float(np.arctan2(d[1], d[0])))

    def poses(self, step: float) -> Iterator[WalkPose]:
        """Poses every ``step`` [m] from the start to the end of the route."""
        for s in np.arange(0.0, self.length + 1e-9, step):
            yield self.pose(s)

    def terrain_at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Index into :data:`LONG_WALK_TERRAINS` of the tile holding each (x, y) [m]."""
        ix = np.floor(np.asarray(x) / self.tile).astype(np.int64)
        iy = np.floor(np.asarray(y) / self.tile).astype(np.int64)
        h = (ix * 73856093) ^ (iy * 19349663) ^ (self.seed * 83492791)
        return (np.abs(h) % len(LONG_WALK_TERRAINS)).astype(np.int64)

    def cloud(
        self, p: WalkPose, rng: np.random.Generator, n: int = 19200
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(xyz (n, 3) float32 camera frame [m], rgb (n, 3) uint8, map_T_camera 4x4).

        n points on the ground 0.4..2.6 m ahead within +-30 deg (160 x 120 pixels by
        default), depth noise 2 mm, colour noise of the material.
        """
        r = np.sqrt(rng.uniform(0.4**2, 2.6**2, n))
        a = p.yaw + rng.uniform(-np.pi / 6, np.pi / 6, n)
        x, y = p.x + r * np.cos(a), p.y + r * np.sin(a)
        t = self.terrain_at(x, y)
        z = rng.normal(0.0, 0.002, n) + np.where(t == 1, rng.uniform(0.0, 0.012, n), 0.0)
        lab = np.empty((n, 3))
        for k, name in enumerate(LONG_WALK_TERRAINS):
            m = t == k
            mat = MATERIALS[TERRAIN_MODELS[name][2]]
            lab[m] = np.asarray(mat.lab) + rng.normal(size=(int(m.sum()), 3)) * mat.point_sd
        rgb = lab_to_rgb(lab)
        map_T_base = pose_matrix_xyz_rpy((p.x, p.y, 0.0), (0.0, 0.0, p.yaw))
        map_T_cam = map_T_base @ pose_matrix_xyz_rpy(CAMERA_XYZ, CAMERA_RPY)
        world = np.stack([x, y, z, np.ones(n)], axis=1)
        cam = (np.linalg.inv(map_T_cam) @ world.T).T[:, :3]
        return cam.astype(np.float32), rgb, map_T_cam

    def costs_at(self, x: float, y: float, rng: np.random.Generator) -> tuple[float, float, float]:
        """(c1 [W], c2 [m/s], c3 [rad^2]) of one gait cycle on the terrain at (x, y) [m]."""
        row = TABLE1[LONG_WALK_TERRAINS[int(self.terrain_at(x, y))]]
        return (
            float(row.c1 + rng.normal(0.0, row.sd_c1)),
            float(max(row.c2 + rng.normal(0.0, row.sd_c2), 1e-3)),
            float(abs(row.c3 + rng.normal(0.0, 0.1 * row.c3))),
        )
