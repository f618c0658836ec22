"""The ``fleet`` scenario: robots on the one yard, each walking a different part (issue 24).

The world is the yard's for ``seed`` (the same surfaces for every robot); each robot has
its own route, so each has terrain it only sees: hexapod1 never walks the black fabric,
hexapod2 never the slope nor the turf, hexapod3 never the slope nor the fabric floor.
Positions [m] in the shared odom frame (== world); a robot's walk noise is seeded with
``1000 * seed + its index``.  docs/design/fleet.md.
"""

from __future__ import annotations

from dataclasses import replace

from terrain_som.sim.camera import CameraModel
from terrain_som.sim.scenarios.walk import WalkSimulation
from terrain_som.sim.scenarios.yard import YARD

#: Each robot's serpentine passes (x_from, x_to, y) [m] over the yard; the turns between
#: passes run along floor only (0.3 m or more from the patches a robot must not walk).
FLEET_PASSES: dict[str, tuple[tuple[float, float, float], ...]] = {
    'hexapod1': ((7.7, 0.3, 0.85), (0.3, 7.7, 1.55), (7.7, 4.0, 2.75), (4.0, 7.7, 3.25)),
    'hexapod2': ((0.3, 4.0, 2.75), (4.0, 0.3, 3.25), (2.6, 5.4, 4.45), (5.4, 2.6, 5.15)),
    'hexapod3': ((5.4, 0.3, 5.15), (0.3, 7.7, 1.55), (7.7, 0.3, 0.85)),
}
#: The robots, in order (``--robots N`` takes the first N).
FLEET_ROBOTS: tuple[str, ...] = tuple(FLEET_PASSES)


class FleetRobotSimulation(WalkSimulation):
    """One robot of the fleet: the yard's world, the robot's own route, the RGB-D camera."""

    scenario = 'yard'

    def __init__(
        self,
        robot: str,
        seed: int = 0,
        duration_s: float | None = None,
        camera: CameraModel | None = None,
    ) -> None:
        if robot not in FLEET_PASSES:
            raise ValueError(f'unknown fleet robot {robot!r}; the fleet is {FLEET_ROBOTS}')
        layout = replace(YARD, passes=FLEET_PASSES[robot])
        super().__init__(
            1000 * int(seed) + FLEET_ROBOTS.index(robot),
            layout.world(seed),
            layout.route(),
            duration_s,
            camera or CameraModel(),
        )
        self.robot_name, self.world_seed = robot, int(seed)
        self.demo_pair = (YARD.demo_start, YARD.demo_goal)

    def ground_truth(self) -> dict:
        """Return the yard's sidecar plus the robot's name, world seed and what it walked."""
        out = super().ground_truth()
        out['fleet'] = {
            'robot': self.robot_name,
            'world_seed': self.world_seed,
            'walked': sorted({c.terrain for c in self.cycles}),
        }
        return out


def generate_fleet(
    seed: int = 0, robots: int = len(FLEET_ROBOTS), duration_s: float | None = None
) -> list[FleetRobotSimulation]:
    """Return the first ``robots`` robots of the fleet on the yard of ``seed``."""
    if not 1 <= robots <= len(FLEET_ROBOTS):
        raise ValueError(f'robots must be 1..{len(FLEET_ROBOTS)}, got {robots}')
    return [FleetRobotSimulation(r, seed, duration_s) for r in FLEET_ROBOTS[:robots]]
