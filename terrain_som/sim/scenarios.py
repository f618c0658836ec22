"""Scenarios: the ``yard`` walk (sensor streams), ``trails`` and ``zigzag`` (descriptors).

yard
    An 8 m x 6 m flat floor with six 1.6 m x 1.4 m / 2.4 m x 1.2 m patches (the seventh
    terrain is the floor itself) and a serpentine route through every patch's interior
    (:data:`YARD_PATCHES`, :data:`YARD_ROUTE`).  :func:`generate_yard` returns a
    :class:`YardSimulation`; iterating it yields ``(topic, stamp_ns, record)`` in stamp
    order (records from :mod:`terrain_som.sim.records`), and ``ground_truth()`` gives the
    sidecar dict.  Stamps start at :data:`STAMP_ORIGIN_NS` (a multiple of 10 s, so gait
    cycle k is exactly the aggregator window [t0 + 10 k, t0 + 10 (k + 1))).  The demo pair
    :data:`YARD_DEMO_START` -> :data:`YARD_DEMO_GOAL` (odom frame, m) has a straight line
    over both hard patches; the detour through the 0.5 m floor corridor below them is
    about 10 % cheaper under eq. (4) with the Table 1 c1.

trails
    Descriptor-level labelled trails: T_all (2177 descriptors, the seven terrains in
    Table 1 order) and the test set G (4355 descriptors, 1153 labelled).  Each descriptor
    d = (s1, s2, s3, a1, a2, c1, c2, c3): d_sa from ``core.features.points_descriptor``
    on simulated camera points of one ``patch_size`` cell of a terrain strip built with
    the world's geometry/appearance models; costs drawn from the per-cycle cost model.
    Files (see :func:`save_trails`): ``trails.npz`` and ``T_all.csv`` / ``G.csv`` with
    columns ``s1,s2,s3,a1,a2,c1,c2,c3,label,true_label`` (label = terrain index in
    ``terrain_som.core.table1.TERRAINS`` or -1 when unlabelled; true_label = the simulated
    terrain, -1 if unknown for external data).  Any external dataset in this layout can
    be loaded with :func:`load_trails`.

zigzag
    The 30 x 380 cell grid of the paper's Fig. 3 (rows, cols; start (10, 0), goal
    (15, 379) as (row, col)): flat floor with two 200 x 20 hard areas (black-fabric floor
    and wooden slope, overlapping into a zig-zag) and patches of wooden blocks and
    black-fabric blocks - the same rectangles as ``terrain_som.apps.bench.planner``.  Each of
    ``n_grids`` (20) grids is filled with descriptors drawn at random from T_all of the
    cell's true terrain.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from terrain_som import contract as topics
from terrain_som.core.poses import rpy_to_quaternion
from terrain_som.core.table1 import TABLE1, TERRAINS, terrain_index
from terrain_som.sim import SIM_VERSION
from terrain_som.sim.camera import BASE_FRAME, CAMERA_FRAME, ODOM_FRAME, CameraModel, render
from terrain_som.sim.records import BatteryRecord, CloudRecord, ImuRecord, OdomRecord
from terrain_som.sim.robot import GAIT_CYCLE_S, CostModel, RobotModel, Route, cycle_signals
from terrain_som.sim.world import (
    MATERIALS,
    TERRAIN_MODELS,
    PatchSpec,
    World,
    build_world,
    lab_to_rgb,
    make_terrain_patch,
)

#: Stamp of the bag start [ns]; a multiple of the 10 s gait window.
STAMP_ORIGIN_NS = 1_700_000_000 * 1_000_000_000
IMU_FRAME = 'imu_link'
BATTERY_FRAME = 'battery'

YARD_EXTENT = (0.0, 0.0, 8.0, 6.0)  # x0, y0, x1, y1 [m] in odom
YARD_PATCHES: tuple[PatchSpec, ...] = (
    PatchSpec('turf_floor', 0.6, 0.5, 2.2, 1.9),
    PatchSpec('wooden_blocks', 3.2, 0.5, 4.8, 1.9),
    PatchSpec('turf_blocks', 5.8, 0.5, 7.4, 1.9),
    PatchSpec('black_fabric_floor', 1.0, 2.4, 3.4, 3.6),
    PatchSpec('wooden_slope', 4.6, 2.4, 7.0, 3.6),
    PatchSpec('black_fabric_blocks', 3.2, 4.1, 4.8, 5.5),
)
#: Serpentine route waypoints [m]: two passes through every patch row.
YARD_ROUTE = np.array(
    [
        (0.3, 0.85),
        (7.7, 0.85),
        (7.7, 1.55),
        (0.3, 1.55),
        (0.3, 2.75),
        (7.7, 2.75),
        (7.7, 3.25),
        (2.6, 3.25),
        (2.6, 4.45),
        (5.4, 4.45),
        (5.4, 5.15),
        (2.6, 5.15),
    ]
)
YARD_DEMO_START = (0.3, 2.7)  # [m] odom
YARD_DEMO_GOAL = (7.7, 2.7)  # [m] odom
LAYOUT_RES = 0.1  # [m] ground-truth layout cell


def densify(points: np.ndarray, spacing: float) -> np.ndarray:
    out = [points[0]]
    for a, b in zip(points[:-1], points[1:]):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / spacing)))
        out.extend(a + (b - a) * (np.arange(1, n + 1)[:, None] / n))
    return np.asarray(out)


def yard_world(seed: int) -> World:
    """Build the yard's world (geometry and appearance) for ``seed``."""
    return build_world(list(YARD_PATCHES), YARD_EXTENT, np.random.default_rng([seed, 0]))


def yard_route() -> Route:
    """Build the yard's smoothed serpentine route."""
    return Route(densify(YARD_ROUTE, 0.2), smoothing=3)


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
        charge_used = 0.0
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
            out: list[tuple[int, int, str, object]] = []
            q_o = rpy_to_quaternion(sig.roll_o, sig.pitch_o, sig.yaw)
            for i, t in enumerate(sig.t_odom):
                ns = STAMP_ORIGIN_NS + int(round(t * 1e9))
                out.append(
                    (
                        ns,
                        1,
                        topics.absolute(topics.ODOM),
                        OdomRecord(
                            ns,
                            ODOM_FRAME,
                            BASE_FRAME,
                            tuple(map(float, sig.pos[i])),
                            tuple(map(float, q_o[i])),
                            float(sig.v_forward[i]),
                            float(sig.yaw_rate[i]),
                        ),
                    )
                )
            q_i = rpy_to_quaternion(sig.roll, sig.pitch, sig.yaw_imu)
            for i, t in enumerate(sig.t_imu):
                ns = STAMP_ORIGIN_NS + int(round(t * 1e9))
                out.append(
                    (
                        ns,
                        2,
                        topics.absolute(topics.IMU),
                        ImuRecord(
                            ns,
                            IMU_FRAME,
                            tuple(map(float, q_i[i])),
                            tuple(map(float, sig.gyro[i])),
                            tuple(map(float, sig.accel[i])),
                        ),
                    )
                )
            dt_b = 1.0 / self.robot.battery_rate
            for i, t in enumerate(sig.t_batt):
                ns = STAMP_ORIGIN_NS + int(round(t * 1e9))
                charge_used += abs(float(sig.current[i])) * dt_b / 3600.0
                pct = max(0.0, 1.0 - charge_used / self.robot.capacity_ah)
                out.append(
                    (
                        ns,
                        3,
                        topics.absolute(topics.BATTERY),
                        BatteryRecord(
                            ns,
                            BATTERY_FRAME,
                            float(sig.voltage[i]),
                            float(sig.current[i]),
                            pct,
                            self.robot.capacity_ah,
                        ),
                    )
                )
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
                ns = STAMP_ORIGIN_NS + int(round(t * 1e9))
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


class YardSimulation(WalkSimulation):
    """The yard scenario: the yard world, the serpentine route, the RGB-D camera."""

    scenario = 'yard'
    demo_pair = (YARD_DEMO_START, YARD_DEMO_GOAL)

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
            yard_world(seed),
            yard_route(),
            duration_s,
            camera or CameraModel(),
            robot,
            cost_model,
        )


def generate_yard(
    seed: int = 0,
    duration_s: float | None = None,
    camera: CameraModel | None = None,
    robot: RobotModel | None = None,
) -> YardSimulation:
    """Create the yard scenario for ``seed``; ``duration_s`` [s] cuts the route short."""
    return YardSimulation(seed, duration_s, camera, robot)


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


def write_ground_truth(path: str | Path, truth: dict) -> Path:
    """Write the sidecar as JSON (``ground_truth.json`` inside a directory ``path``)."""
    path = Path(path)
    if path.is_dir():
        path = path / 'ground_truth.json'
    path.write_text(json.dumps(truth, indent=1))
    return path


# --------------------------------------------------------------------------- trails

DATASET_COLUMNS: tuple[str, ...] = (
    's1',
    's2',
    's3',
    'a1',
    'a2',
    'c1',
    'c2',
    'c3',
    'label',
    'true_label',
)


def sample_cell_points(
    patch,
    cx: float,
    cy: float,
    size: float,
    range_m: float,
    rng: np.random.Generator,
    camera: CameraModel | None = None,
    cam_height: float = 0.25,
) -> tuple[np.ndarray, np.ndarray]:
    """Camera-like points (xyz (N, 3) m, rgb (N, 3) uint8) of a size x size cell at (cx, cy).

    The count follows the pixel footprint of ``camera`` seen from ``range_m`` [m] and
    ``cam_height`` [m]; each point gets the depth noise along its viewing ray, the
    material's colour noise and a lighting gain.
    """
    camera = camera or CameraModel()
    alpha = 1.0 / camera.fx  # [rad] per pixel
    sin_b = min(1.0, cam_height / range_m)
    n = int(np.clip(round(size * size * sin_b / (range_m * alpha) ** 2), 8, 800))
    x = cx + rng.uniform(-0.5, 0.5, n) * size
    y = cy + rng.uniform(-0.5, 0.5, n) * size
    from terrain_som.sim.world import bilinear

    z = bilinear(patch.height, patch.x0, patch.y0, patch.res, x, y)
    az = rng.uniform(0, 2 * np.pi)
    cos_b = np.sqrt(1 - sin_b**2)
    ray = np.array([cos_b * np.cos(az), cos_b * np.sin(az), -sin_b])
    sd = camera.depth_noise_a + camera.depth_noise_b * range_m**2
    xyz = np.stack([x, y, z], 1) + sd * rng.standard_normal(n)[:, None] * ray
    ix = np.clip(((x - patch.x0) / patch.res).astype(int), 0, patch.height.shape[1] - 1)
    iy = np.clip(((y - patch.y0) / patch.res).astype(int), 0, patch.height.shape[0] - 1)
    lab = patch.lab[iy, ix].astype(np.float64)
    lab[:, 0] *= 1.0 + camera.light_sd * rng.standard_normal()
    lab += rng.standard_normal(lab.shape) * MATERIALS[TERRAIN_MODELS[patch.terrain][2]].point_sd
    return xyz, lab_to_rgb(lab)


def terrain_descriptors(
    terrain: str,
    n: int,
    rng: np.random.Generator,
    patch_size: float = 0.1,
    cost_model: CostModel | None = None,
    range_m: tuple[float, float] = (0.5, 1.5),
    profile: str | None = None,
) -> np.ndarray:
    """(n, dim) descriptors of consecutive cells along one simulated trail of ``terrain``.

    ``profile`` (default ``paper``: (n, 8) d_sa + costs) chooses the features; the random
    draws do not depend on it, so every profile describes the same cells and costs.
    """
    from terrain_som.core.descriptor import get_profile
    from terrain_som.core.features import points_descriptor, points_features

    prof = get_profile(profile)
    if n < 0 or patch_size <= 0:
        raise ValueError(f'need n >= 0 and patch_size > 0, got {n}, {patch_size}')
    cost_model = cost_model or CostModel()
    nf = prof.n_features
    out = np.empty((n, prof.dim))
    if n == 0:
        return out
    margin = 0.1
    strip = make_terrain_patch(
        terrain, 0.0, 0.0, patch_size + 2 * margin, n * patch_size + 2 * margin, rng
    )
    out[:, nf:] = cost_model.draw(terrain, rng, n)
    for i in range(n):
        r = rng.uniform(*range_m)
        xyz, rgb = sample_cell_points(
            strip, margin + (i + 0.5) * patch_size, margin + 0.5 * patch_size, patch_size, r, rng
        )
        if prof.name == 'paper':
            out[i, :5] = points_descriptor(xyz, rgb)
        else:
            out[i, :nf] = prof.select(points_features(xyz, rgb))
    return out


def _split(total: int, parts: int) -> list[int]:
    base, extra = divmod(total, parts)
    return [base + (1 if i < extra else 0) for i in range(parts)]


@dataclass
class TrailsDataset:
    """Labelled trail T (n, 8) with labels, and the test set G with labels (-1 unlabelled)."""

    T: np.ndarray
    T_labels: np.ndarray
    G: np.ndarray
    G_labels: np.ndarray
    G_true: np.ndarray
    seed: int
    patch_size: float


def generate_trails(
    seed: int = 0,
    n_trail: int = 2177,
    n_test: int = 4355,
    n_test_labelled: int = 1153,
    patch_size: float = 0.1,
    profile: str | None = None,
) -> TrailsDataset:
    """T_all (the seven terrains' trails concatenated in Table 1 order) and the test set G.

    ``profile`` (default ``paper``) chooses the descriptor layout (same cells and costs).

    G holds ``n_test`` descriptors (terrain blocks in Table 1 order, from trails distinct
    from T_all) of which ``n_test_labelled`` (random, split evenly per terrain) keep
    their label; the others have label -1 but their true terrain in ``G_true``.
    """
    if not 0 <= n_test_labelled <= n_test:
        raise ValueError(f'need 0 <= n_test_labelled <= n_test, got {n_test_labelled}, {n_test}')
    rng = np.random.default_rng([seed, 10])
    t_parts, t_labels = [], []
    for t, n in zip(TERRAINS, _split(n_trail, len(TERRAINS))):
        t_parts.append(terrain_descriptors(t, n, rng, patch_size, profile=profile))
        t_labels.append(np.full(n, terrain_index(t)))
    g_parts, g_true, g_labels = [], [], []
    for t, n, m in zip(
        TERRAINS, _split(n_test, len(TERRAINS)), _split(n_test_labelled, len(TERRAINS))
    ):
        if m > n:
            raise ValueError('too many labelled test descriptors for the per-terrain split')
        g_parts.append(terrain_descriptors(t, n, rng, patch_size, profile=profile))
        g_true.append(np.full(n, terrain_index(t)))
        lab = np.full(n, -1)
        lab[rng.choice(n, m, replace=False)] = terrain_index(t)
        g_labels.append(lab)
    return TrailsDataset(
        np.concatenate(t_parts),
        np.concatenate(t_labels),
        np.concatenate(g_parts),
        np.concatenate(g_labels),
        np.concatenate(g_true),
        seed,
        patch_size,
    )


def _write_csv(path: Path, d: np.ndarray, label: np.ndarray, true: np.ndarray) -> None:
    with path.open('w', newline='') as f:
        w = csv.writer(f)
        w.writerow(DATASET_COLUMNS)
        for row, lab, tr in zip(d, label, true):
            w.writerow([repr(float(v)) for v in row] + [int(lab), int(tr)])


def save_trails(out_dir: str | Path, ds: TrailsDataset) -> list[Path]:
    """Write ``trails.npz``, ``T_all.csv``, ``G.csv`` and ``ground_truth.json`` to ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(
        out / 'trails.npz',
        T=ds.T,
        T_labels=ds.T_labels,
        G=ds.G,
        G_labels=ds.G_labels,
        G_true=ds.G_true,
        terrains=np.array(TERRAINS),
        columns=np.array(DATASET_COLUMNS[:8]),
    )
    _write_csv(out / 'T_all.csv', ds.T, ds.T_labels, ds.T_labels)
    _write_csv(out / 'G.csv', ds.G, ds.G_labels, ds.G_true)
    truth = {
        'format': 'terrain_som ground truth v1',
        'scenario': 'trails',
        'sim_version': SIM_VERSION,
        'seed': ds.seed,
        'patch_size': ds.patch_size,
        'terrains': list(TERRAINS),
        'columns': list(DATASET_COLUMNS),
        'cost_model': CostModel().describe(),
        'counts': {
            'T_all': int(len(ds.T)),
            'G': int(len(ds.G)),
            'G_labelled': int((ds.G_labels >= 0).sum()),
        },
    }
    return [
        out / 'trails.npz',
        out / 'T_all.csv',
        out / 'G.csv',
        write_ground_truth(out / 'ground_truth.json', truth),
    ]


def load_trails(path: str | Path) -> TrailsDataset:
    """Read a trails dataset: a ``trails.npz`` file, or a directory with it or the CSVs."""
    path = Path(path)
    if path.is_dir() and (path / 'trails.npz').exists():
        path = path / 'trails.npz'
    if path.suffix == '.npz':
        z = np.load(path)
        return TrailsDataset(
            z['T'], z['T_labels'], z['G'], z['G_labels'], z['G_true'], -1, float('nan')
        )

    def read(p: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        with p.open() as f:
            rows = list(csv.reader(f))
        if not rows or tuple(rows[0]) != DATASET_COLUMNS:
            raise ValueError(f'{p}: header must be {",".join(DATASET_COLUMNS)}')
        a = np.array(rows[1:], dtype=np.float64).reshape(-1, len(DATASET_COLUMNS))
        return a[:, :8], a[:, 8].astype(int), a[:, 9].astype(int)

    T, tl, _ = read(path / 'T_all.csv')
    G, gl, gt = read(path / 'G.csv')
    return TrailsDataset(T, tl, G, gl, gt, -1, float('nan'))


# --------------------------------------------------------------------------- zigzag

ZIGZAG_SHAPE = (30, 380)  # (rows, cols)
ZIGZAG_START = (10, 0)  # (row, col)
ZIGZAG_GOAL = (15, 379)
#: (terrain, row0, row1, col0, col1) rectangles painted in order on flat floor.
ZIGZAG_AREAS: tuple[tuple[str, int, int, int, int], ...] = (
    ('black_fabric_floor', 0, 20, 20, 220),
    ('wooden_slope', 10, 30, 160, 360),
    ('wooden_blocks', 22, 30, 40, 120),
    ('black_fabric_blocks', 0, 8, 250, 330),
)


def zigzag_terrain() -> np.ndarray:
    """(30, 380) int8 true terrain index of the Fig. 3-like grid."""
    grid = np.full(ZIGZAG_SHAPE, terrain_index('flat_floor'), dtype=np.int8)
    for t, r0, r1, c0, c1 in ZIGZAG_AREAS:
        grid[r0:r1, c0:c1] = terrain_index(t)
    return grid


def generate_zigzag(
    seed: int = 0, trails: TrailsDataset | None = None, n_grids: int = 20
) -> dict[str, np.ndarray]:
    """``n_grids`` descriptor grids (n, 30, 380, dim) float32 sampled from T_all per terrain.

    ``dim`` is the trail's (8 for the paper's descriptors); the cells drawn do not depend
    on it, so trails of two profiles of the same cells give the same grids.
    """
    if n_grids < 1:
        raise ValueError(f'n_grids must be >= 1, got {n_grids}')
    trails = trails if trails is not None else generate_trails(seed)
    terrain = zigzag_terrain()
    rng = np.random.default_rng([seed, 20])
    out = np.empty((n_grids,) + ZIGZAG_SHAPE + (trails.T.shape[1],), dtype=np.float32)
    for k in range(len(TERRAINS)):
        pool = trails.T[trails.T_labels == k]
        mask = terrain == k
        if not mask.any():
            continue
        if len(pool) == 0:
            raise ValueError(f'no T_all descriptors of terrain {TERRAINS[k]!r}')
        for g in range(n_grids):
            out[g][mask] = pool[rng.integers(0, len(pool), int(mask.sum()))]
    return {
        'descriptors': out,
        'terrain': terrain,
        'start': np.array(ZIGZAG_START),
        'goal': np.array(ZIGZAG_GOAL),
        'terrains': np.array(TERRAINS),
    }


def save_zigzag(out_dir: str | Path, zz: dict[str, np.ndarray], seed: int) -> list[Path]:
    """Write ``zigzag.npz`` and ``ground_truth.json`` (true terrain, costs) to ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(out / 'zigzag.npz', **zz)
    truth = {
        'format': 'terrain_som ground truth v1',
        'scenario': 'zigzag',
        'sim_version': SIM_VERSION,
        'seed': seed,
        'terrains': list(TERRAINS),
        'shape': list(ZIGZAG_SHAPE),
        'start_row_col': list(ZIGZAG_START),
        'goal_row_col': list(ZIGZAG_GOAL),
        'areas': [list(a) for a in ZIGZAG_AREAS],
        'terrain': zz['terrain'].tolist(),
        'cost_model': CostModel().describe(),
    }
    return [out / 'zigzag.npz', write_ground_truth(out / 'ground_truth.json', truth)]
