"""The lightness scenario ``mats``: flat neutral terrains that differ in lightness and cost.

A 6 m x 4 m light grey floor (``flat_floor``, 10.6 W in Table 1) with a dark mat
(terrain ``black_fabric_floor``, 13.2 W) lying across the straight line from the start to
the goal.  The mat is flat and has the floor's hue: material ``dark_mat`` of
:data:`terrain_som.sim.world.MATERIALS` (CIELAB L* 13 against the floor's 58, the same a*,
b* and texture), so shape and a*, b* -- the paper's d_sa -- cannot tell it from the floor;
only lightness can.  The route is a serpentine of seven passes, one of them along the
mat, so the robot learns both terrains; the demo pair (start, goal) is on the mat's axis,
where the cheapest path under the true costs goes round the mat.
"""

from __future__ import annotations

import numpy as np

from terrain_som.sim.camera import CameraModel
from terrain_som.sim.robot import CostModel, RobotModel, Route
from terrain_som.sim.scenarios.walk import WalkSimulation, serpentine, smoothed_route
from terrain_som.sim.world import PatchSpec, World, build_world

MATS_EXTENT = (0.0, 0.0, 6.0, 4.0)  # x0, y0, x1, y1 [m] in odom
#: The dark mat: 4 m along the start-goal line, 0.8 m across it.
MATS_PATCHES: tuple[PatchSpec, ...] = (
    PatchSpec('black_fabric_floor', 1.0, 1.6, 5.0, 2.4, ('floor', None, 'dark_mat')),
)
#: Serpentine route [m]: seven passes (x_from, x_to, y) across the world, the fourth along the
#: mat's axis; the others keep 0.3 m from its edges, farther than the footprint (0.15 m)
#: sweeps, so no cycle on the floor pairs its cost with mat cells.
MATS_ROUTE = serpentine(
    (
        (0.3, 5.7, 0.4),
        (5.7, 0.3, 0.85),
        (0.3, 5.7, 1.3),
        (5.7, 0.3, 2.0),
        (0.3, 5.7, 2.7),
        (5.7, 0.3, 3.15),
        (0.3, 5.7, 3.6),
    )
)
MATS_DEMO_START = (0.3, 2.0)  # [m] odom
MATS_DEMO_GOAL = (5.7, 2.0)  # [m] odom


def mats_world(seed: int) -> World:
    """Build the lightness scenario's world for ``seed``."""
    return build_world(list(MATS_PATCHES), MATS_EXTENT, np.random.default_rng([seed, 0]))


def mats_route() -> Route:
    """Build the lightness scenario's smoothed serpentine route."""
    return smoothed_route(MATS_ROUTE)


class MatsSimulation(WalkSimulation):
    """The lightness scenario: the mats world, its serpentine route, the RGB-D camera."""

    scenario = 'mats'
    demo_pair = (MATS_DEMO_START, MATS_DEMO_GOAL)


def generate_mats(
    seed: int = 0,
    duration_s: float | None = None,
    camera: CameraModel | None = None,
    robot: RobotModel | None = None,
    cost_model: CostModel | None = None,
) -> MatsSimulation:
    """Create the ``mats`` scenario for ``seed``; ``duration_s`` [s] cuts the route short."""
    return MatsSimulation(
        seed,
        mats_world(seed),
        mats_route(),
        duration_s,
        camera or CameraModel(),
        robot,
        cost_model,
    )
