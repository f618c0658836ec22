"""BorealTC (a Husky's raw IMU, motor currents, wheel speeds) as a bag, and its gait costs.

The fixture ``proprioception/borealtc`` (CC0, LaRocque et al., IROS 2024) has, per
terrain (ASPHALT, FLOORING, SNOW) and run, ``imu_NN.csv`` (100 Hz: time, wx, wy, wz
[rad/s], ax, ay, az [m/s^2]) and ``pro_NN.csv`` (6.5 Hz: time, curL, curR [A], velL,
velR [m/s]).  :func:`write_borealtc_bag` lays every run one after another in one bag
(each run starts at a multiple of the 10 s window, :data:`RUN_SPACING` after the last
one ends) as the nodes' inputs:

- ``sensor_msgs/Imu`` without orientation (``orientation_covariance[0] = -1``, REP-145,
  the quaternion zero), frame ``base_link``: the raw IMU;
- ``nav_msgs/Odometry``: vx = (velL + velR) / 2, yaw rate (velR - velL) / track with the
  Husky A200's track :data:`HUSKY_TRACK` 0.555 m (Clearpath's ``wheel_separation``); the
  pose is integrated from them (x, y, yaw by the step to each sample);
- ``sensor_msgs/BatteryState``: 24 V nominal (no voltage is recorded) and current
  curL + curR: the two sides' motor drivers draw from the one 24 V battery in parallel, so
  the battery current is their sum (less the electronics' share, not recorded).

:func:`gait_costs` replays the bag through the proprioception node (in process,
deterministic); :func:`terrain_table` gives per terrain the windows, mean c1, c2, c3
and, for contrast, c3 of the accelerometer-only roll (``terrain_som borealtc``).
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

TERRAINS: tuple[str, str, str] = ('ASPHALT', 'FLOORING', 'SNOW')
#: Husky A200 track (left-right wheel separation) [m].
HUSKY_TRACK = 0.555
#: Nominal battery voltage of the Husky [V].
NOMINAL_VOLTAGE = 24.0
#: Bag time of the first run's start [s].
FIRST_START = 1000.0
#: Bag time between the end of one run and the start of the next [s] (at least).
RUN_SPACING = 30.0
WINDOW = 10.0


@dataclass(frozen=True)
class Run:
    """One run: terrain, number, bag time of its start [s] and its two CSV tables."""

    terrain: str
    number: str
    start: float
    imu: np.ndarray  # time, wx, wy, wz, ax, ay, az
    pro: np.ndarray  # time, curL, curR, velL, velR

    @property
    def end(self) -> float:
        """Bag time of the run's last sample [s]."""
        return self.start + max(self.imu[-1, 0], self.pro[-1, 0])


def load_runs(root: str | Path) -> list[Run]:
    """Every run under ``root`` (the fixture folder), terrains in :data:`TERRAINS` order."""
    root = Path(root)
    runs, start = [], FIRST_START
    for terrain in TERRAINS:
        for imu_path in sorted((root / terrain).glob('imu_*.csv')):
            number = imu_path.stem.split('_')[1]
            imu = np.loadtxt(imu_path, delimiter=',', skiprows=1, ndmin=2)
            pro = np.loadtxt(root / terrain / f'pro_{number}.csv', delimiter=',', skiprows=1)
            run = Run(terrain, number, start, imu, pro)
            runs.append(run)
            start = math.ceil((run.end + RUN_SPACING) / WINDOW) * WINDOW
    if not runs:
        raise FileNotFoundError(f'{root}: no BorealTC runs (TERRAIN/imu_NN.csv)')
    return runs


def stamp_ns(t: np.ndarray) -> np.ndarray:
    """Bag times [s] -> int64 nanoseconds (the header stamps and bag times written)."""
    return np.round(np.asarray(t, dtype=np.float64) * 1e9).astype(np.int64)


def odometry_pose(pro: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """x, y [m], yaw [rad] integrated from the wheel speeds, and vx [m/s], per row."""
    t, vl, vr = pro[:, 0], pro[:, 3], pro[:, 4]
    vx, wz = (vl + vr) / 2.0, (vr - vl) / HUSKY_TRACK
    dt = np.diff(t, prepend=t[0])
    yaw = np.cumsum(wz * dt)
    return np.cumsum(vx * np.cos(yaw) * dt), np.cumsum(vx * np.sin(yaw) * dt), yaw, vx


def _time(ns: int):
    from builtin_interfaces.msg import Time

    return Time(sec=int(ns // 10**9), nanosec=int(ns % 10**9))


def messages(run: Run):
    """(bag time [ns], topic, message) of one run: Imu, Odometry, BatteryState."""
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import BatteryState, Imu

    from terrain_som.core.geometry import quaternion_from_yaw
    from terrain_som.ros import topics

    out = []
    for ns, row in zip(stamp_ns(run.start + run.imu[:, 0]), run.imu):
        m = Imu()
        m.header.stamp, m.header.frame_id = _time(ns), 'base_link'
        m.orientation.w = 0.0  # no orientation (REP-145)
        m.orientation_covariance[0] = -1.0
        m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z = map(float, row[1:4])
        a = m.linear_acceleration
        a.x, a.y, a.z = map(float, row[4:7])
        out.append((int(ns), topics.IMU, m))
    x, y, yaw, vx = odometry_pose(run.pro)
    for i, ns in enumerate(stamp_ns(run.start + run.pro[:, 0])):
        o = Odometry()
        o.header.stamp, o.header.frame_id, o.child_frame_id = _time(ns), 'odom', 'base_link'
        o.pose.pose.position.x, o.pose.pose.position.y = float(x[i]), float(y[i])
        q = o.pose.pose.orientation
        q.x, q.y, q.z, q.w = quaternion_from_yaw(float(yaw[i]))
        o.twist.twist.linear.x = float(vx[i])
        o.twist.twist.angular.z = float((run.pro[i, 4] - run.pro[i, 3]) / HUSKY_TRACK)
        b = BatteryState(voltage=NOMINAL_VOLTAGE, current=float(run.pro[i, 1] + run.pro[i, 2]))
        b.header.stamp = _time(ns)
        out += [(int(ns), topics.ODOM, o), (int(ns), topics.BATTERY, b)]
    return out


def write_borealtc_bag(root: str | Path, out: str | Path, storage: str = 'mcap') -> list[Run]:
    """Write every run under ``root`` into the new bag ``out``; return the runs."""
    from rclpy.serialization import serialize_message

    from terrain_som.ros import topics
    from terrain_som.ros.bag import BagWriter

    runs = load_runs(root)
    # canonical=False: 80k messages, byte-identical payloads are not needed to replay them
    with BagWriter(out, storage, canonical=False) as bag:
        for name in (topics.IMU, topics.ODOM, topics.BATTERY):
            bag.add_topic(topics.absolute(name), topics.TYPES[name], qos='sensor')
        for run in runs:
            for ns, name, msg in sorted(messages(run), key=lambda m: m[0]):
                bag.write(topics.absolute(name), serialize_message(msg), ns)
    return runs


def gait_costs(bag: str | Path, parameters: dict | None = None) -> tuple[np.ndarray, dict]:
    """Replay ``bag`` into a proprioception node; (n, 4) end [s], c1, c2, c3 and counters."""
    import rclpy
    from rclpy.parameter import Parameter

    from terrain_som.ros import topics
    from terrain_som.ros.bus import LocalBus
    from terrain_som.ros.nodes.proprioception_node import ProprioceptionNode
    from terrain_som.ros.replay import replay_into_graph

    context = rclpy.Context()
    rclpy.init(context=context)
    bus = LocalBus()
    node = None
    try:
        overrides = [Parameter(k, value=v) for k, v in (parameters or {}).items()]
        node = ProprioceptionNode(bus=bus, context=context, parameter_overrides=overrides)
        costs = []
        bus.subscribe(topics.GAIT_COSTS, costs.append)
        replay_into_graph(str(bag), bus, warn=lambda _t: None)
        rows = [
            (
                m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec,
                m.vector.x,
                m.vector.y,
                m.vector.z,
            )
            for m in costs
        ]
        counters = {**node.counters, **node.diagnostic_values()}
        return np.array(rows, dtype=np.float64).reshape(-1, 4), counters
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.shutdown(context=context)


def accelerometer_roll_c3(run: Run, end: float) -> float:
    """c3 [rad^2] of the roll atan2(ay, az) of the accelerometer alone in [end - L, end)."""
    t = stamp_ns(run.start + run.imu[:, 0]) * 1e-9
    inside = (t >= end - WINDOW) & (t < end)
    return float(np.var(np.arctan2(run.imu[inside, 5], run.imu[inside, 6])))


def terrain_table(runs: list[Run], costs: np.ndarray) -> list[dict]:
    """Per terrain: windows, mean c1 [W], c2 [m/s], c3 [rad^2], accelerometer-only c3."""
    rows = []
    for terrain in TERRAINS:
        c, acc = [], []
        for run in (r for r in runs if r.terrain == terrain):
            for row in costs[(costs[:, 0] > run.start) & (costs[:, 0] <= run.end + WINDOW)]:
                c.append(row)
                acc.append(accelerometer_roll_c3(run, row[0]))
        c = np.array(c).reshape(-1, 4)
        rows.append(
            {
                'terrain': terrain,
                'windows': len(c),
                'c1': float(np.mean(c[:, 1])) if len(c) else math.nan,
                'c2': float(np.mean(c[:, 2])) if len(c) else math.nan,
                'c3': float(np.mean(c[:, 3])) if len(c) else math.nan,
                'c3_accelerometer': float(np.mean(acc)) if acc else math.nan,
            }
        )
    return rows


def format_table(rows: list[dict]) -> str:
    """Format the per-terrain rows of :func:`terrain_table` as a Markdown table."""
    lines = [
        '| terrain | windows | mean c1 [W] | mean c2 [m/s] | mean c3 [rad^2] | '
        'c3 accelerometer only [rad^2] | ratio |',
        '|---|---:|---:|---:|---:|---:|---:|',
    ]
    for r in rows:
        ratio = r['c3_accelerometer'] / r['c3'] if r['c3'] > 0 else math.nan
        lines.append(
            f'| {r["terrain"]} | {r["windows"]} | {r["c1"]:.1f} | {r["c2"]:.3f} | '
            f'{r["c3"]:.2e} | {r["c3_accelerometer"]:.2e} | {ratio:.0f}x |'
        )
    return '\n'.join(lines)


def main(argv: list[str] | None = None) -> int:
    """``terrain_som borealtc [FIXTURE_DIR]``: print the per-terrain table."""
    p = argparse.ArgumentParser(
        prog='terrain_som borealtc',
        description='Replay the BorealTC fixture (raw IMU, currents, wheel speeds) through '
        'the proprioception node and print per-terrain gait costs.',
    )
    p.add_argument(
        'fixture',
        nargs='?',
        default='../shared/fixtures/proprioception/borealtc',
        help='the BorealTC fixture folder (TERRAIN/imu_NN.csv, pro_NN.csv)',
    )
    p.add_argument('--attitude-gain', type=float, default=None, help='attitude_gain')
    args = p.parse_args(argv)
    if not Path(args.fixture).is_dir():
        print(f'terrain_som borealtc: {args.fixture}: no such folder', file=sys.stderr)
        return 2
    params = {} if args.attitude_gain is None else {'attitude_gain': args.attitude_gain}
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / 'borealtc'
        runs = write_borealtc_bag(args.fixture, bag)
        costs, _ = gait_costs(bag, params)
    print(format_table(terrain_table(runs, costs)))
    return 0
