"""The ``fleet`` scenario: robots on the one yard, each walking a different part (issue 24).

The world is the yard's for ``seed`` (the same surfaces for every robot); each robot has
its own route, so each has terrain it only sees: hexapod1 never walks the black fabric,
hexapod2 never the slope nor the turf, hexapod3 never the slope nor the fabric floor.
hexapod1's route also looks at the fabric floor it must not walk as a robot about to
walk it would: head-on, from 0.3 m off its edges (the camera sees the ground 0.23 to
1.1 m ahead), from below, from the right and from above.  Positions [m] in the shared
odom frame (== world); a robot's walk noise is seeded with ``1000 * seed + its index``.
docs/design/fleet.md.
"""

from __future__ import annotations

import hashlib

import numpy as np

from terrain_som.sim.camera import CameraModel
from terrain_som.sim.robot import Route
from terrain_som.sim.scenarios.walk import WalkSimulation, densify, serpentine
from terrain_som.sim.scenarios.yard import YARD

#: hexapod1 among the yard's first two rows, with two 0.55 m "teeth" up to 0.25 m below
#: the fabric floor, then the slope's row up to 0.3 m right of the fabric floor, then
#: round the fabric blocks and down two legs that end 0.3 m above the fabric floor.
_HEXAPOD1 = (
    (7.7, 0.85), (0.3, 0.85), (0.3, 1.55), (1.2, 1.55), (1.2, 2.15), (1.6, 2.15),
    (1.6, 1.55), (2.4, 1.55), (2.4, 2.15), (2.8, 2.15), (2.8, 1.55), (7.7, 1.55),
    (7.7, 2.75), (3.7, 2.75), (3.7, 3.25), (7.7, 3.25), (7.7, 4.0), (5.2, 4.0),
    (5.2, 5.8), (2.8, 5.8), (2.8, 3.9), (2.2, 3.9), (2.2, 5.2), (1.4, 5.2),
    (1.4, 3.9), (0.6, 3.9), (0.6, 5.5),
)  # fmt: skip


def _passes(*passes: tuple[float, float, float]) -> tuple[tuple[float, float], ...]:
    """Waypoints of serpentine passes (x_from, x_to, y) [m], as the yard's route has."""
    return tuple((float(x), float(y)) for x, y in serpentine(passes))


#: Each robot's route waypoints [m] over the yard (smoothed as the yard's serpentine); the
#: turns run along floor only, 0.25 m or more from the patches a robot must not walk.
#: hexapod2 walks the fabric floor three times (more of the fleet's prototypes on it).
FLEET_ROUTES: dict[str, tuple[tuple[float, float], ...]] = {
    'hexapod1': _HEXAPOD1,
    'hexapod2': _passes(
        (0.3, 4.0, 2.6), (4.0, 0.3, 3.0), (0.3, 3.9, 3.4), (2.6, 5.4, 4.45), (5.4, 2.6, 5.15)
    ),
    'hexapod3': _passes((5.4, 0.3, 5.15), (0.3, 7.7, 1.55), (7.7, 0.3, 0.85)),
}
#: The robots, in order (``--robots N`` takes the first N).
FLEET_ROBOTS: tuple[str, ...] = tuple(FLEET_ROUTES)
#: Names the routes in the fleet's bag cache: a changed route is a new set of bags.
FLEET_ROUTES_TAG = hashlib.sha1(repr(sorted(FLEET_ROUTES.items())).encode()).hexdigest()[:8]


def fleet_route(robot: str) -> Route:
    """Build ``robot``'s smoothed route (waypoints densified to 0.2 m, as the yard's)."""
    return Route(densify(np.asarray(FLEET_ROUTES[robot], dtype=np.float64), 0.2), smoothing=3)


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
        if robot not in FLEET_ROUTES:
            raise ValueError(f'unknown fleet robot {robot!r}; the fleet is {FLEET_ROBOTS}')
        super().__init__(
            1000 * int(seed) + FLEET_ROBOTS.index(robot),
            YARD.world(seed),
            fleet_route(robot),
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
