"""The ``yard`` scenario: an 8 m x 6 m floor with six terrain patches and a serpentine route.

The seventh terrain is the floor itself.  The demo pair :data:`YARD_DEMO_START` ->
:data:`YARD_DEMO_GOAL` (odom frame, m) has a straight line over both hard patches; the
detour through the 0.5 m floor corridor below them is about 10 % cheaper under eq. (4)
with the Table 1 c1.  See docs/design/sim.md.
"""

from __future__ import annotations

from terrain_som.sim.camera import CameraModel
from terrain_som.sim.robot import RobotModel, Route
from terrain_som.sim.scenarios.walk import Layout, LayoutSimulation
from terrain_som.sim.world import PatchSpec, World

#: The yard; the route's passes (x_from, x_to, y) go twice through every patch row.
YARD = Layout(
    extent=(0.0, 0.0, 8.0, 6.0),
    patches=(
        PatchSpec('turf_floor', 0.6, 0.5, 2.2, 1.9),
        PatchSpec('wooden_blocks', 3.2, 0.5, 4.8, 1.9),
        PatchSpec('turf_blocks', 5.8, 0.5, 7.4, 1.9),
        PatchSpec('black_fabric_floor', 1.0, 2.4, 3.4, 3.6),
        PatchSpec('wooden_slope', 4.6, 2.4, 7.0, 3.6),
        PatchSpec('black_fabric_blocks', 3.2, 4.1, 4.8, 5.5),
    ),
    passes=(
        (0.3, 7.7, 0.85),
        (7.7, 0.3, 1.55),
        (0.3, 7.7, 2.75),
        (7.7, 2.6, 3.25),
        (2.6, 5.4, 4.45),
        (5.4, 2.6, 5.15),
    ),
    demo_start=(0.3, 2.7),
    demo_goal=(7.7, 2.7),
)
YARD_DEMO_START = YARD.demo_start
YARD_DEMO_GOAL = YARD.demo_goal


def yard_world(seed: int) -> World:
    """Build the yard's world (geometry and appearance) for ``seed``."""
    return YARD.world(seed)


def yard_route() -> Route:
    """Build the yard's smoothed serpentine route."""
    return YARD.route()


class YardSimulation(LayoutSimulation):
    """The yard scenario: the yard world, the serpentine route, the RGB-D camera."""

    scenario = 'yard'
    layout = YARD


def generate_yard(
    seed: int = 0,
    duration_s: float | None = None,
    camera: CameraModel | None = None,
    robot: RobotModel | None = None,
) -> YardSimulation:
    """Create the yard scenario for ``seed``; ``duration_s`` [s] cuts the route short."""
    return YardSimulation(seed, duration_s, camera, robot)
