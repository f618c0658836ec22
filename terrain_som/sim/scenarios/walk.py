"""The walk engine: a scripted gait-cycle walk over a world, streamed as sensor records.

:class:`WalkSimulation` plans whole gait cycles along a route and yields
``(topic, stamp_ns, record)`` in stamp order (records of :mod:`terrain_som.sim.records`);
``ground_truth()`` is the JSON sidecar.  Positions [m] in the odom frame (== world);
stamps [ns] start at :data:`STAMP_ORIGIN_NS`.  See docs/design/sim.md.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from terrain_som import contract as topics
from terrain_som.core.poses import rpy_to_quaternion
from terrain_som.core.table1 import TABLE1, TERRAINS
from terrain_som.sim import SIM_VERSION
from terrain_som.sim.camera import BASE_FRAME, CAMERA_FRAME, ODOM_FRAME, CameraModel, render
from terrain_som.sim.records import BatteryRecord, CloudRecord, ImuRecord, OdomRecord
from terrain_som.sim.robot import GAIT_CYCLE_S, CostModel, RobotModel, Route, cycle_signals
from terrain_som.sim.world import PatchSpec, World, build_world

#: Stamp of the bag start [ns]; a multiple of the 10 s gait window.
STAMP_ORIGIN_NS = 1_700_000_000 * 1_000_000_000
IMU_FRAME = 'imu_link'
BATTERY_FRAME = 'battery'
LAYOUT_RES = 0.1  # [m] ground-truth layout cell


def stamp_ns(t: float) -> int:
    """Bag stamp [ns] of walk time ``t`` [s]."""
    return STAMP_ORIGIN_NS + int(round(t * 1e9))


def densify(points: np.ndarray, spacing: float) -> np.ndarray:
    """``points`` (N, 2) with points inserted so that no step exceeds ``spacing`` [m]."""
    out = [points[0]]
    for a, b in zip(points[:-1], points[1:]):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / spacing)))
        out.extend(a + (b - a) * (np.arange(1, n + 1)[:, None] / n))
    return np.asarray(out)


def serpentine(passes: tuple[tuple[float, float, float], ...]) -> np.ndarray:
    """Waypoints (2 N, 2) [m] of straight passes ``(x_from, x_to, y)`` walked in order."""
    return np.array([p for x0, x1, y in passes for p in ((x0, y), (x1, y))])


@dataclass(frozen=True)
class Layout:
    """A walk scenario's floor plan in odom [m]: extent, patches, route passes, demo pair.

    ``extent`` is (x0, y0, x1, y1); ``passes`` are the serpentine's (x_from, x_to, y).
    """

    extent: tuple[float, float, float, float]
    patches: tuple[PatchSpec, ...]
    passes: tuple[tuple[float, float, float], ...]
    demo_start: tuple[float, float]
    demo_goal: tuple[float, float]

    @property
    def waypoints(self) -> np.ndarray:
        """The route's waypoints (2 N, 2) [m]."""
        return serpentine(self.passes)

    def world(self, seed: int) -> World:
        """Build the world (geometry and appearance) for ``seed``."""
        return build_world(list(self.patches), self.extent, np.random.default_rng([seed, 0]))

    def route(self) -> Route:
        """Build the smoothed serpentine route (waypoints densified to 0.2 m)."""
        return Route(densify(self.waypoints, 0.2), smoothing=3)


@dataclass(frozen=True)
class CyclePlan:
    """One planned gait cycle: index, terrain, (c1, c2, c3) targets, arc lengths [m]."""

    index: int
    terrain: str
    targets: tuple[float, float, float]
    s_start: float
    s_end: float
    fractions: dict[str, float]


def plan_cycles(
    world: World, route: Route, seed: int, cost_model: CostModel, duration_s: float | None = None
) -> list[CyclePlan]:
    """Plan every complete gait cycle along ``route`` (cheap: no signals are generated).

    A cycle's terrain is the one under the body centre half-way through the cycle
    (predicted with the terrain's mean speed); its targets are drawn from that terrain.
    """
    rng = np.random.default_rng([seed, 1])
    plans: list[CyclePlan] = []
    s = 0.0
    k = 0
    while duration_s is None or (k + 1) * GAIT_CYCLE_S <= duration_s + 1e-9:
        x, y, _ = route.pose(s)
        here = TERRAINS[int(world.terrain_at(x, y))]
        xm, ym, _ = route.pose(s + 0.5 * GAIT_CYCLE_S * TABLE1[here].c2)
        terrain = TERRAINS[int(world.terrain_at(xm, ym))]
        targets = cost_model.draw(terrain, rng)
        s_end = s + GAIT_CYCLE_S * float(targets[1])
        if s_end > route.length:
            break
        xs, ys, _ = route.pose(np.linspace(s, s_end, 41))
        ids, counts = np.unique(world.terrain_at(xs, ys), return_counts=True)
        fr = {TERRAINS[int(i)]: float(c) / float(counts.sum()) for i, c in zip(ids, counts)}
        plans.append(CyclePlan(k, terrain, tuple(float(v) for v in targets), s, s_end, fr))
        s = s_end
        k += 1
    return plans


class WalkSimulation:
    """A scripted walk along ``route`` over ``world``: iterate for ``(topic, stamp_ns, record)``.

    ``camera=None`` leaves out /camera/points (proprioception only).
    """

    scenario = 'walk'
    #: The demo's (start, goal) pair [m] in the odom frame, written to the sidecar; or None.
    demo_pair: tuple[tuple[float, float], tuple[float, float]] | None = None

    def __init__(
        self,
        seed: int,
        world: World,
        route: Route,
        duration_s: float | None = None,
        camera: CameraModel | None = None,
        robot: RobotModel | None = None,
        cost_model: CostModel | None = None,
    ) -> None:
        self.seed = int(seed)
        self.camera = camera
        self.robot = robot or RobotModel()
        self.cost_model = cost_model or CostModel()
        self.world = world
        self.route = route
        self.cycles = plan_cycles(self.world, self.route, self.seed, self.cost_model, duration_s)
        self.on_cycle: Callable[[int], None] | None = None

    @property
    def duration_s(self) -> float:
        """Bag length [s] (whole gait cycles)."""
        return len(self.cycles) * GAIT_CYCLE_S

    def __iter__(self) -> Iterator[tuple[str, int, object]]:
        """Yield every message record of the run in stamp order."""
        drift: dict = {}
        period = 1.0 / self.camera.rate if self.camera is not None else float('inf')
        charge = [0.0]  # charge drawn so far [Ah], carried across cycles
        for plan in self.cycles:
            t_start = plan.index * GAIT_CYCLE_S
            rng = np.random.default_rng([self.seed, 2, plan.index])
            sig = cycle_signals(
                np.array(plan.targets),
                t_start,
                plan.s_start,
                self.route,
                self.world.height_at,
                self.robot,
                rng,
                drift,
            )
            out = self._proprioception(sig, charge)
            j0 = int(np.ceil(t_start / period - 0.5 - 1e-9)) if self.camera else 0
            while self.camera is not None and (j0 + 0.5) * period < t_start + GAIT_CYCLE_S - 1e-9:
                t = (j0 + 0.5) * period
                # True pose (the camera sees the world, odometry may drift).
                s_t = float(np.interp(t, sig.t_odom, sig.s_odom))
                x, y, yaw = self.route.pose(s_t)
                z = float(np.interp(t, sig.t_odom, sig.pos[:, 2]))
                base_rpy = (
                    float(np.interp(t, sig.t_odom, sig.roll_o)),
                    float(np.interp(t, sig.t_odom, sig.pitch_o)),
                    float(yaw),
                )
                frng = np.random.default_rng([self.seed, 3, j0])
                xyz, rgb = render(
                    self.world, np.array([x, y, z]), np.array(base_rpy), self.camera, frng
                )
                ns = stamp_ns(t)
                out.append(
                    (
                        ns,
                        0,
                        topics.absolute(topics.CAMERA_POINTS),
                        CloudRecord(ns, CAMERA_FRAME, xyz, rgb),
                    )
                )
                j0 += 1
            out.sort(key=lambda r: (r[0], r[1]))
            for ns, _, topic, rec in out:
                yield topic, ns, rec
            if self.on_cycle is not None:
                self.on_cycle(plan.index)

    def _proprioception(self, sig, charge: list[float]) -> list[tuple[int, int, str, object]]:
        """(stamp_ns, order, topic, record) of one cycle's odometry, IMU and battery."""
        q_o = rpy_to_quaternion(sig.roll_o, sig.pitch_o, sig.yaw)
        odom = [
            OdomRecord(
                stamp_ns(t),
                ODOM_FRAME,
                BASE_FRAME,
                tuple(map(float, sig.pos[i])),
                tuple(map(float, q_o[i])),
                float(sig.v_forward[i]),
                float(sig.yaw_rate[i]),
            )
            for i, t in enumerate(sig.t_odom)
        ]
        q_i = rpy_to_quaternion(sig.roll, sig.pitch, sig.yaw_imu)
        imu = [
            ImuRecord(
                stamp_ns(t),
                IMU_FRAME,
                tuple(map(float, q_i[i])),
                tuple(map(float, sig.gyro[i])),
                tuple(map(float, sig.accel[i])),
            )
            for i, t in enumerate(sig.t_imu)
        ]
        dt_b = 1.0 / self.robot.battery_rate
        battery = []
        for i, t in enumerate(sig.t_batt):
            charge[0] += abs(float(sig.current[i])) * dt_b / 3600.0
            pct = max(0.0, 1.0 - charge[0] / self.robot.capacity_ah)
            battery.append(
                BatteryRecord(
                    stamp_ns(t),
                    BATTERY_FRAME,
                    float(sig.voltage[i]),
                    float(sig.current[i]),
                    pct,
                    self.robot.capacity_ah,
                )
            )
        out = []
        for order, name, records in (
            (1, topics.ODOM, odom),
            (2, topics.IMU, imu),
            (3, topics.BATTERY, battery),
        ):
            out.extend((r.stamp_ns, order, topics.absolute(name), r) for r in records)
        return out

    def ground_truth(self) -> dict:
        """Return the JSON-able ground-truth sidecar (see :func:`write_ground_truth`)."""
        out = self._ground_truth()
        if self.demo_pair is not None:
            start, goal = self.demo_pair
            out['demo'] = {'start': list(start), 'goal': list(goal), 'frame': ODOM_FRAME}
        return out

    def _ground_truth(self) -> dict:
        layout = self.world.layout(LAYOUT_RES)
        return {
            'format': 'terrain_som ground truth v1',
            'scenario': self.scenario,
            'sim_version': SIM_VERSION,
            'seed': self.seed,
            'stamp_origin_ns': STAMP_ORIGIN_NS,
            'duration_s': self.duration_s,
            'frames': {
                'odom': ODOM_FRAME,
                'base_link': BASE_FRAME,
                'camera': CAMERA_FRAME,
                'imu': IMU_FRAME,
                'note': 'world frame == odom (no drift by default)',
            },
            'terrains': list(TERRAINS),
            'layout': {
                'origin': [self.world.x0, self.world.y0],
                'resolution': LAYOUT_RES,
                'shape': list(layout.shape),
                'indexing': 'labels[row][col], row = floor((y - y0)/res), '
                "col = floor((x - x0)/res); values index 'terrains'",
                'labels': layout.tolist(),
            },
            'patches': [asdict(p) for p in self.world.patches],
            'route': {'waypoints': self.route.waypoints.tolist(), 'length_m': self.route.length},
            'cost_model': self.cost_model.describe(),
            'cycles': [
                {
                    'index': c.index,
                    'terrain': c.terrain,
                    'start_ns': STAMP_ORIGIN_NS + int(c.index * GAIT_CYCLE_S * 1e9),
                    'end_ns': STAMP_ORIGIN_NS + int((c.index + 1) * GAIT_CYCLE_S * 1e9),
                    'targets': list(c.targets),
                    'fractions': c.fractions,
                    'pure': max(c.fractions.values()) == 1.0,
                }
                for c in self.cycles
            ],
            'camera': None if self.camera is None else self.camera.describe(),
            'robot': asdict(self.robot),
            'topics': {
                'points': topics.absolute(topics.CAMERA_POINTS),
                'imu': topics.absolute(topics.IMU),
                'odom': topics.absolute(topics.ODOM),
                'battery': topics.absolute(topics.BATTERY),
            },
        }


def write_ground_truth(path: str | Path, truth: dict) -> Path:
    """Write the sidecar as JSON (``ground_truth.json`` inside a directory ``path``)."""
    path = Path(path)
    if path.is_dir():
        path = path / 'ground_truth.json'
    path.write_text(json.dumps(truth, indent=1))
    return path


class LayoutSimulation(WalkSimulation):
    """The walk over a scenario's :attr:`layout` with the RGB-D camera (default model)."""

    layout: Layout

    def __init__(
        self,
        seed: int = 0,
        duration_s: float | None = None,
        camera: CameraModel | None = None,
        robot: RobotModel | None = None,
        cost_model: CostModel | None = None,
    ) -> None:
        super().__init__(
            seed,
            self.layout.world(seed),
            self.layout.route(),
            duration_s,
            camera or CameraModel(),
            robot,
            cost_model,
        )
        self.demo_pair = (self.layout.demo_start, self.layout.demo_goal)
