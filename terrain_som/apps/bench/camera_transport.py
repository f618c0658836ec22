"""What a camera driver's Fast DDS transport lets through: 640 x 480 clouds at 30 Hz.

``terrain_som bench camera_transport [--seconds S] [--remedy NAME ...]``: a feature node
here, a driver per remedy (none, profile, large_data) in a child process; frames
published, received, integrated and dropped. Specification: docs/design/benchmarks.md.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time

from terrain_som.apps.bench import report
from terrain_som.apps.bench.soak import ground_cloud_xyz_rgb

RATE = 30.0  # [Hz] clouds
ODOM_RATE = 50.0  # [Hz]
PROFILE_VARIABLES = ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE')
REMEDIES = ('none', 'profile', 'large_data')


def driver_environment(remedy: str, environ: dict | None = None) -> dict:
    """Return the child's environment for ``remedy``: no Fast DDS set-up but the remedy's."""
    from terrain_som.ros.compose import fastdds_profile

    env = dict(os.environ if environ is None else environ)
    for var in (*PROFILE_VARIABLES, 'FASTDDS_BUILTIN_TRANSPORTS'):
        env.pop(var, None)
    if remedy == 'profile':
        path = fastdds_profile()
        if path is None:
            raise SystemExit('config/fastdds_large_data.xml not found')
        env['FASTRTPS_DEFAULT_PROFILES_FILE'] = path
    elif remedy == 'large_data':
        env['FASTDDS_BUILTIN_TRANSPORTS'] = 'LARGE_DATA'
    elif remedy != 'none':
        raise ValueError(f'remedy {remedy!r} is not one of {", ".join(REMEDIES)}')
    return env


def driver_main(seconds: float, rate: float = RATE, wait_s: float = 30.0) -> int:
    """Child: a camera driver publishing clouds (best effort) and odometry; print counts."""
    import rclpy
    from nav_msgs.msg import Odometry

    from terrain_som.ros import topics
    from terrain_som.ros.conversions import seconds_to_stamp
    from terrain_som.ros.pointcloud import xyz_rgb_to_pointcloud2

    rclpy.init()
    node = rclpy.create_node('camera_transport_driver')
    xyz, rgb = ground_cloud_xyz_rgb()
    cloud = xyz_rgb_to_pointcloud2(xyz, rgb, frame_id='camera_color_optical_frame')
    points = node.create_publisher(type(cloud), topics.CAMERA_POINTS, topics.sensor_qos())
    odom = node.create_publisher(Odometry, topics.ODOM, topics.stream_qos())
    end = time.monotonic() + wait_s
    while time.monotonic() < end and (
        points.get_subscription_count() == 0 or odom.get_subscription_count() == 0
    ):
        time.sleep(0.05)
    counts = {'cloud': 0, 'odom': 0}
    due = {'cloud': time.monotonic(), 'odom': time.monotonic()}
    period = {'cloud': 1.0 / rate, 'odom': 1.0 / ODOM_RATE}
    m0 = time.monotonic()
    while time.monotonic() - m0 < seconds:
        kind = min(due, key=due.get)
        now = time.monotonic()
        if due[kind] > now:
            time.sleep(due[kind] - now)
        stamp = seconds_to_stamp(time.time())
        if kind == 'cloud':
            cloud.header.stamp = stamp
            points.publish(cloud)
        else:
            msg = Odometry()
            msg.header.stamp, msg.header.frame_id = stamp, 'odom'
            msg.child_frame_id = 'base_link'
            msg.pose.pose.orientation.w = 1.0
            odom.publish(msg)
        counts[kind] += 1
        due[kind] += period[kind]
        if due[kind] < time.monotonic() - 1.0:  # fell behind by a second: do not burst
            due[kind] = time.monotonic()
    time.sleep(0.5)
    print(json.dumps(counts), flush=True)
    node.destroy_node()
    rclpy.shutdown()
    return 0


def driver_command(seconds: float, rate: float = RATE) -> list[str]:
    """Return the command line of a driver child (run it with cwd = the repository)."""
    return [
        sys.executable,
        '-m',
        'terrain_som.apps.bench.camera_transport',
        '--driver',
        '--seconds',
        str(seconds),
        '--rate',
        str(rate),
    ]


def measure(seconds: float, remedy: str) -> dict:
    """One feature node here, one driver child with ``remedy``: what got through."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from terrain_som.ros.nodes.feature_node import FeatureNode

    context = rclpy.Context()
    rclpy.init(context=context)
    node = FeatureNode(context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    stop = threading.Event()

    def spin() -> None:
        while not stop.is_set() and context.ok():
            executor.spin_once(timeout_sec=0.05)

    spinner = threading.Thread(target=spin, daemon=True)
    spinner.start()
    child = subprocess.Popen(
        driver_command(seconds),
        stdout=subprocess.PIPE,
        text=True,
        env=driver_environment(remedy),
    )
    first_cloud = warned_at = warning = None
    t0 = time.monotonic()
    while child.poll() is None:
        now = time.monotonic() - t0
        if first_cloud is None and node.counters['cloud.received']:
            first_cloud = now
        if warning is None and node.frame_loss() is not None:
            warning, warned_at = node.frame_loss(), now
        time.sleep(0.2)
    out = child.stdout.read().strip().splitlines()
    published = json.loads(out[-1]) if out else {}
    node.wait_integrated(10.0)
    rates = node.loss.rates()
    c = node.counters
    result = {
        'remedy': remedy,
        'seconds': seconds,
        'published': published.get('cloud', 0),
        'received': c['cloud.received'],
        'integrated': c['cloud.integrated'],
        'superseded': c['cloud.superseded'],
        'unplaced': c['cloud.unplaced'],
        'stale': c['cloud.stale'],
        'integrated_per_s': c['cloud.integrated'] / seconds,
        'warning': warning,
        'warning_after_first_cloud_s': None
        if warned_at is None or first_cloud is None
        else warned_at - first_cloud,
        'received_hz_last_window': None if rates is None else rates.received,
        'stamps_hz_last_window': None if rates is None else rates.stamps,
        'integrate_ms_mean': 1e3
        * node.timing.get('integrate', [0, 0.0])[1]
        / max(node.timing.get('integrate', [1])[0], 1),
        'callback_ms_mean': 1e3
        * node.timing.get('cloud', [0, 0.0])[1]
        / max(node.timing.get('cloud', [1])[0], 1),
    }
    stop.set()
    spinner.join(timeout=10.0)
    executor.shutdown(timeout_sec=5.0)
    node.shutdown()
    node.destroy_node()
    rclpy.shutdown(context=context)
    return result


def table(results: list[dict]) -> str:
    """Markdown table of :func:`measure` results."""
    out = [
        '| driver Fast DDS set-up | published | received | integrated (/s) | superseded '
        '| stale | integration [ms] | WARN (after first cloud) |',
        '|---|---|---|---|---|---|---|---|',
    ]
    names = {
        'none': 'defaults (no profile)',
        'profile': 'config/fastdds_large_data.xml',
        'large_data': 'FASTDDS_BUILTIN_TRANSPORTS=LARGE_DATA',
    }
    for r in results:
        warn = (
            'none'
            if r['warning'] is None
            else f'{r["warning"].split(": the")[0]} ({r["warning_after_first_cloud_s"]:.1f} s)'
        )
        out.append(
            f'| {names[r["remedy"]]} | {r["published"]} | {r["received"]} | '
            f'{r["integrated"]} ({r["integrated_per_s"]:.1f}) | {r["superseded"]} | '
            f'{r["stale"]} | {r["integrate_ms_mean"]:.0f} | {warn} |'
        )
    return '\n'.join(out)


def main(argv: list[str] | None = None) -> int:
    """``terrain_som bench camera_transport [--seconds S] [--remedy ...] [--json FILE]``."""
    parser = argparse.ArgumentParser(
        prog='terrain_som bench camera_transport', description=__doc__.split('\n')[0]
    )
    parser.add_argument('--seconds', type=float, default=60.0, help='per remedy (default 60)')
    parser.add_argument(
        '--remedy', action='append', choices=REMEDIES, help='driver set-up (default: all)'
    )
    parser.add_argument(
        '--node',
        choices=REMEDIES,
        default='profile',
        help="the feature node's (this process's) set-up: profile (default, as terrain_som "
        'run), large_data or none',
    )
    parser.add_argument('--json', help='also write the figures to this JSON file')
    parser.add_argument('--rate', type=float, default=RATE, help=argparse.SUPPRESS)
    parser.add_argument('--driver', action='store_true', help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.driver:
        return driver_main(args.seconds, args.rate)
    if args.node == 'profile':
        from terrain_som.ros.compose import use_fastdds_profile

        use_fastdds_profile()  # this process as terrain_som run is (before rclpy starts)
    else:  # before rclpy starts: Fast DDS reads these once
        env = driver_environment(args.node)
        os.environ.clear()
        os.environ.update(env)
    results = [measure(args.seconds, remedy) for remedy in args.remedy or REMEDIES]
    for r in results:
        r['node'] = args.node
    return report(table(results), results, args.json)


if __name__ == '__main__':
    sys.exit(main())
