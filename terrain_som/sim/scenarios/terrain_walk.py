"""``generate_terrain_walk``: a straight walk on one terrain, proprioception only by default."""

from __future__ import annotations

import numpy as np

from terrain_som.core.table1 import TABLE1
from terrain_som.sim.camera import CameraModel
from terrain_som.sim.robot import GAIT_CYCLE_S, RobotModel, Route
from terrain_som.sim.scenarios.walk import WalkSimulation
from terrain_som.sim.world import PatchSpec, build_world


def generate_terrain_walk(
    terrain: str,
    n_cycles: int,
    seed: int = 0,
    robot: RobotModel | None = None,
    camera: CameraModel | None = None,
) -> WalkSimulation:
    """Simulate a straight walk of ``n_cycles`` gait cycles on one terrain (no camera)."""
    if n_cycles < 1:
        raise ValueError(f'n_cycles must be >= 1, got {n_cycles}')
    row = TABLE1[terrain]
    length = 1.0 + n_cycles * GAIT_CYCLE_S * (row.c2 + 6 * row.sd_c2)
    world = build_world(
        [PatchSpec(terrain, 0.0, 0.0, length, 1.0)],
        (0.0, 0.0, length, 1.0),
        np.random.default_rng([seed, 0]),
    )
    route = Route(np.array([(0.5, 0.5), (length - 0.5, 0.5)]), smoothing=0)
    return WalkSimulation(seed, world, route, n_cycles * GAIT_CYCLE_S, camera, robot)
