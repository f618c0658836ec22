"""Sustained load: 640 x 480 clouds at 30 Hz, IMU 200 Hz, odometry 50 Hz, battery 10 Hz.

``terrain_som bench soak [--minutes M | --seconds S]``: the five composed nodes here, a
publisher in a child process (wall-clock stamps); throughput, drops, latency [ms],
resident memory [MB], costmap rate and lost gait costs. Figures, not thresholds.
Specification: docs/design/benchmarks.md.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import threading
import time

import numpy as np

from terrain_som.apps.bench import report

RATES = {'cloud': 30.0, 'imu': 200.0, 'odom': 50.0, 'battery': 10.0}  # [Hz]
WIDTH, HEIGHT = 640, 480
SPEED = 0.02  # [m/s] forward walking speed of the simulated robot
ACK_WAIT_S = 60.0  # [s] the publisher waits this long for its reliable samples to be taken


def rss_mb() -> float:
    """Resident set size of this process [MB] (VmRSS of /proc/self/status)."""
    with open('/proc/self/status') as f:
        for line in f:
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) / 1024.0
    return math.nan


def ground_cloud_xyz_rgb() -> tuple[np.ndarray, np.ndarray]:
    """(480, 640, 3) points of the ground 0.3..1.5 m ahead in the default camera frame."""
    from terrain_som.core.poses import apply_transform, pose_matrix_xyz_rpy
    from terrain_som.ros.params import load_defaults

    p = load_defaults('feature_node')
    T = pose_matrix_xyz_rpy(
        (p['camera_x'], p['camera_y'], p['camera_z']),
        (p['camera_roll'], p['camera_pitch'], p['camera_yaw']),
    )
    x, y = np.meshgrid(np.linspace(0.3, 1.5, WIDTH), np.linspace(-0.6, 0.6, HEIGHT))
    rng = np.random.default_rng(0)
    z = rng.normal(0.0, 0.005, x.shape)
    base = np.stack([x, y, z], axis=-1).reshape(-1, 3)
    cam = apply_transform(np.linalg.inv(T), base).reshape(HEIGHT, WIDTH, 3)
    rgb = rng.integers(60, 200, (HEIGHT, WIDTH, 3)).astype(np.uint8)
    return cam.astype(np.float32), rgb


def publisher_main(
    seconds: float, cloud_reliability: str = 'best_effort', rates: dict | None = None
) -> int:
    """Child process: publish the four streams for ``seconds``; print counts as JSON.

    ``rates`` [Hz] per stream (default :data:`RATES`); the JSON also holds the first and
    last stamp [s] sent (``t_first``, ``t_last``) and this process's CPU time [s].
    """
    rates = dict(RATES if rates is None else rates)
    import rclpy
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import BatteryState, Imu

    from terrain_som.ros import topics
    from terrain_som.ros.conversions import seconds_to_stamp
    from terrain_som.ros.pointcloud import xyz_rgb_to_pointcloud2

    rclpy.init()
    node = rclpy.create_node('soak_publisher')
    xyz, rgb = ground_cloud_xyz_rgb()
    cloud = xyz_rgb_to_pointcloud2(xyz, rgb, frame_id='camera_color_optical_frame')
    cloud_qos = (
        topics.sensor_qos() if cloud_reliability == 'best_effort' else topics.reliable_qos(2)
    )
    pubs = {
        'cloud': node.create_publisher(type(cloud), topics.CAMERA_POINTS, cloud_qos),
        # keep-all writers: what is lost is then lost by the nodes, not by this driver
        'imu': node.create_publisher(Imu, topics.IMU, topics.stream_qos()),
        'odom': node.create_publisher(Odometry, topics.ODOM, topics.stream_qos()),
        'battery': node.create_publisher(BatteryState, topics.BATTERY, topics.stream_qos()),
    }
    end = time.monotonic() + 30.0
    while time.monotonic() < end and any(p.get_subscription_count() == 0 for p in pubs.values()):
        time.sleep(0.05)
    counts = dict.fromkeys(rates, 0)
    failed = dict.fromkeys(rates, 0)
    t_start = time.time()
    due = {k: time.monotonic() for k, hz in rates.items() if hz > 0}
    m0 = time.monotonic()
    while time.monotonic() - m0 < seconds:
        now_m = time.monotonic()
        kind = min(due, key=due.get)
        if due[kind] > now_m:
            time.sleep(due[kind] - now_m)
        t = time.time()
        stamp = seconds_to_stamp(t)
        x = SPEED * (t - t_start)
        if kind == 'cloud':
            cloud.header.stamp = stamp
            msg = cloud
        elif kind == 'imu':
            msg = Imu()
            msg.header.stamp = stamp
            r = 0.05 * math.sin(2 * math.pi * 1.3 * t)
            msg.orientation.x, msg.orientation.w = math.sin(r / 2), math.cos(r / 2)
        elif kind == 'odom':
            msg = Odometry()
            msg.header.stamp, msg.header.frame_id = stamp, 'odom'
            msg.pose.pose.position.x = x
            msg.pose.pose.orientation.w = 1.0
            msg.twist.twist.linear.x = SPEED
        else:
            msg = BatteryState(voltage=12.0, current=11.5 / 12.0)
            msg.header.stamp = stamp
        try:
            pubs[kind].publish(msg)
        except RuntimeError:  # rclpy's RCLError: a reliable writer's history stays full
            failed[kind] += 1
        else:
            counts[kind] += 1
        due[kind] += 1.0 / rates[kind]
        if due[kind] < time.monotonic() - 1.0:  # fell behind by a second: do not burst
            due[kind] = time.monotonic()
    for kind, pub in pubs.items():  # a reliable sample still unacknowledged dies with us
        if kind != 'cloud':
            # (a backlog of the nodes' executor is not a loss: a driver that stays up
            # delivers it, so this one waits for it, bounded)
            pub.wait_for_all_acked(rclpy.duration.Duration(seconds=ACK_WAIT_S))
    time.sleep(1.0)
    out = dict(counts, t_first=t_start, t_last=t, cpu_s=time.process_time(), failed=failed)
    print(json.dumps(out), flush=True)
    node.destroy_node()
    rclpy.shutdown()
    return 0


class _TimedPublisher:
    """A publisher that notes the monotonic time [s] of every publish (costmap gaps)."""

    def __init__(self, pub, times: list[float]) -> None:
        self._pub, self._times = pub, times

    def publish(self, msg) -> None:
        self._times.append(time.monotonic())
        self._pub.publish(msg)

    def __getattr__(self, name: str):
        return getattr(self._pub, name)


def expected_windows(t_first: float, t_last: float, window_length: float = 10.0) -> int:
    """Gait windows [kL, (k+1)L) that lie wholly inside the stamps [t_first, t_last] [s]."""
    return max(math.floor(t_last / window_length) - math.ceil(t_first / window_length), 0)


def run(
    seconds: float,
    warmup: float | None = None,
    sample_s: float = 1.0,
    threads: int = 1,
    cloud_reliability: str = 'best_effort',
    rates: dict | None = None,
    profile: str | None = None,
    executor_kind: str | None = None,
) -> dict:
    """Run the soak for ``seconds``; return the figures (see the module docstring).

    ``threads`` selects the executor as ``terrain_som run --threads`` does;
    ``cloud_reliability`` is the QoS of the cloud stream (publisher and feature_node's
    subscription): 'best_effort' as camera drivers publish, or 'reliable'; ``rates``
    [Hz] overrides :data:`RATES` per stream (0: not published); ``profile``: write the
    executor thread's cProfile statistics to this file (``python -m pstats FILE``).
    """
    rates = {**RATES, **(rates or {})}
    import rclpy
    from rclpy.parameter import Parameter

    from terrain_som.ros import compose
    from terrain_som.ros.compose import destroy_nodes, executor_for, node_classes
    from terrain_som.ros.conversions import stamp_to_seconds

    warmup = min(30.0, seconds / 3) if warmup is None else warmup
    latencies: list[float] = []
    classes = node_classes()
    feature_cls = classes['feature_node']
    original = feature_cls.integrate
    assert list(classes)[0] == 'feature_node'

    def timed_integrate(self, msg, placement):
        before = self.counters['cloud.accepted']
        original(self, msg, placement)
        if self.counters['cloud.accepted'] > before:
            latencies.append(time.time() - stamp_to_seconds(msg.header.stamp))

    state = tempfile.mkdtemp(prefix='terrain_som_soak_')
    context = rclpy.Context()
    rclpy.init(context=context)
    nodes = []
    for name, cls in classes.items():
        over = [Parameter('state_dir', value=state)] if name == 'learner_node' else []
        if name == 'feature_node':
            over = [Parameter('cloud_reliability', value=cloud_reliability)]
        nodes.append(cls(context=context, parameter_overrides=over))
    nodes[0].integrate = timed_integrate.__get__(nodes[0])  # this instance only
    by_name = {n.get_name(): n for n in nodes}
    executor = executor_for(threads, context=context, kind=executor_kind)
    for n in nodes:
        executor.add_node(n)
    stop = threading.Event()

    def spin_until_stopped() -> None:
        profiler = None
        if profile:
            import cProfile

            profiler = cProfile.Profile()
            profiler.enable()
        compose.spin(executor, context, stop)
        if profiler is not None:
            profiler.disable()
            profiler.dump_stats(profile)

    spin = threading.Thread(target=spin_until_stopped, daemon=True)
    spin.start()
    # the nodes must have discovered each other before the streams start, or the first
    # gait cost goes to no one (a start-up race, not a loss under load)
    deadline = time.monotonic() + 20.0
    while (
        time.monotonic() < deadline
        and by_name['proprioception_node'].pub.get_subscription_count() < 1
    ):
        time.sleep(0.05)
    child = subprocess.Popen(
        [
            sys.executable,
            '-m',
            'terrain_som.apps.bench.soak',
            '--publisher',
            '--seconds',
            str(seconds),
            '--cloud-reliability',
            cloud_reliability,
            '--rates',
            json.dumps(rates),
        ],
        stdout=subprocess.PIPE,
        text=True,
        env=dict(os.environ),
    )
    samples = []  # (t [s], rss [MB], clouds accepted, costmaps published, waiting clouds)
    fn, cn = by_name['feature_node'], by_name['costmap_node']
    pn, ln = by_name['proprioception_node'], by_name['learner_node']
    costmap_times: list[float] = []
    cn.pub = _TimedPublisher(cn.pub, costmap_times)  # this instance only
    t0 = time.monotonic()
    cpu0 = time.process_time()
    imu_on_time = None  # IMU samples taken by the end of publishing (before any backlog)
    while child.poll() is None:
        now = time.monotonic() - t0
        samples.append(
            (
                now,
                rss_mb(),
                fn.counters['cloud.accepted'],
                cn.counters['costmap.published'],
                fn.placer.held,
            )
        )
        if imu_on_time is None and now >= seconds + 1.0:
            imu_on_time = pn.counters['imu.received']
        time.sleep(sample_s)
    cpu_nodes = time.process_time() - cpu0
    wall = time.monotonic() - t0
    counts = json.loads(child.stdout.read().strip().splitlines()[-1])
    timing = {k: counts.pop(k) for k in ('t_first', 't_last', 'cpu_s', 'failed')}
    end = time.monotonic() + ACK_WAIT_S + 10.0  # reliable streams still queued arrive late
    while time.monotonic() < end and any(
        pn.counters[f'{k}.received'] < counts[k] for k in ('imu', 'odom', 'battery')
    ):
        time.sleep(0.1)
    end = time.monotonic() + 10.0  # ... and so is the last gait cost to the learner
    while (
        time.monotonic() < end
        and ln.counters['gait_costs.received'] < pn.counters['gait_costs.published']
    ):
        time.sleep(0.1)
    result = {
        'seconds': seconds,
        'published': counts,
        'executor': type(executor).__name__,
        'cloud_reliability': cloud_reliability,
        'clouds_received': fn.counters['cloud.received'],
        'clouds_integrated': fn.counters['cloud.accepted'],
        'cloud_errors': fn.counters['cloud.error'],
        'cloud_time_mean_ms': 1e3
        * fn.timing.get('cloud', [0, 0.0])[1]
        / max(fn.timing.get('cloud', [1])[0], 1),
        'latency_ms': [1e3 * float(np.percentile(latencies, q)) for q in (50, 95, 100)]
        if latencies
        else [math.nan] * 3,
        'gait_costs_published': pn.counters['gait_costs.published'],
        'gait_costs_received': ln.counters['gait_costs.received'],
        'imu_received': pn.counters['imu.received'],
        'odom_received': pn.counters['odom.received'],
        'battery_received': pn.counters['battery.received'],
        'imu_received_on_time': pn.counters['imu.received']
        if imu_on_time is None
        else imu_on_time,
        'taken_per_node': {
            n.get_name(): {
                k: n.counters[f'{k}.received']
                for k in ('cloud', 'imu', 'odom', 'battery')
                if f'{k}.received' in n.counters
            }
            for n in nodes
        },
        'gait_windows_expected': expected_windows(timing['t_first'], timing['t_last']),
        'costmap_max_gap_s': max(np.diff(costmap_times), default=math.nan)
        if len(costmap_times) > 1
        else math.nan,
        'costmap_period_s': 1.0 / float(cn.params['publish_rate']),
        # CPU [cores] over the run: this process (the nodes), the driver child process
        'cpu_nodes': cpu_nodes / wall,
        'cpu_driver': timing['cpu_s'] / max(timing['t_last'] - timing['t_first'], 1e-9),
        'rates': rates,
        'publish_failed': timing['failed'],
        'clouds_stale': fn.counters['cloud.stale'],
        'max_waiting_clouds': max((s[4] for s in samples), default=0),
        'samples': samples,
        'warmup': warmup,
    }
    stop.set()
    spin.join(timeout=10.0)
    executor.shutdown(timeout_sec=5.0)
    destroy_nodes(nodes)
    rclpy.shutdown(context=context)
    after = [s for s in samples if s[0] >= warmup]
    result['rss_mb'] = [s[1] for s in samples]
    if len(after) >= 2:
        t, r = np.array([s[0] for s in after]), np.array([s[1] for s in after])
        result['rss_after_warmup'] = (float(r.min()), float(r.max()))
        result['rss_slope_mb_per_min'] = float(np.polyfit(t, r, 1)[0] * 60.0)
        result['costmap_rate_hz'] = (after[-1][3] - after[0][3]) / (after[-1][0] - after[0][0])
        result['cloud_rate_hz'] = (after[-1][2] - after[0][2]) / (after[-1][0] - after[0][0])
    sent = counts['cloud']
    result['cloud_drop_share'] = 1.0 - result['clouds_integrated'] / max(sent, 1)
    return result


def _percent(part: float, whole: float) -> str:
    return f'{100.0 * part / whole:.2f} %' if whole else 'n/a'


def table(r: dict) -> str:
    """Markdown table of a soak result."""
    lat = r['latency_ms']
    rows = [
        ('duration', f'{r["seconds"] / 60:.1f} min (warm-up {r["warmup"]:.0f} s excluded)'),
        ('executor / cloud QoS', f'{r["executor"]} / {r["cloud_reliability"]}'),
        ('Fast DDS profile', os.path.basename(str(r.get('fastdds_profile', 'not recorded')))),
        (
            'rates cloud / IMU / odometry / battery',
            '{cloud:g} / {imu:g} / {odom:g} / {battery:g} Hz'.format(**r.get('rates', RATES)),
        ),
        ('clouds published (640 x 480)', f'{r["published"]["cloud"]}'),
        (
            'clouds received by the feature node (reader cloud_queue_depth deep)',
            f'{r.get("clouds_received", "not recorded")}',
        ),
        (
            'clouds integrated / share dropped',
            f'{r["clouds_integrated"]} / {100 * r["cloud_drop_share"]:.1f} %',
        ),
        (
            'feature-node throughput',
            f'{r.get("cloud_rate_hz", math.nan):.1f} clouds/s, '
            f'{r["cloud_time_mean_ms"]:.1f} ms per cloud',
        ),
        (
            'latency stamp -> grid (p50 / p95 / max)',
            f'{lat[0]:.0f} / {lat[1]:.0f} / {lat[2]:.0f} ms',
        ),
        (
            'IMU / odometry / battery received',
            f'{r["imu_received"]}/{r["published"]["imu"]}, '
            f'{r["odom_received"]}/{r["published"]["odom"]}, '
            f'{r["battery_received"]}/{r["published"]["battery"]}',
        ),
        (
            'IMU samples taken by the end of publishing',
            f'{r.get("imu_received_on_time", math.nan)}/{r["published"]["imu"]} '
            f'({_percent(r.get("imu_received_on_time", math.nan), r["published"]["imu"])})',
        ),
        (
            'odometry taken per node',
            ', '.join(
                f'{n.removesuffix("_node")} {c["odom"]}'
                for n, c in r.get('taken_per_node', {}).items()
                if 'odom' in c
            ),
        ),
        (
            'gait windows published / spanned by the stamps',
            f'{r["gait_costs_published"]} / {r.get("gait_windows_expected", "?")}',
        ),
        (
            'gait costs published / received by the learner',
            f'{r["gait_costs_published"]} / {r["gait_costs_received"]} '
            f'(lost {r["gait_costs_published"] - r["gait_costs_received"]})',
        ),
        ('costmap publication rate', f'{r.get("costmap_rate_hz", math.nan):.2f} Hz'),
        (
            'longest costmap gap',
            f'{r.get("costmap_max_gap_s", math.nan):.2f} s '
            f'({r.get("costmap_max_gap_s", math.nan) / r.get("costmap_period_s", 1.0):.1f} '
            'publish periods)',
        ),
        (
            'CPU: nodes process / driver process',
            f'{r.get("cpu_nodes", math.nan):.2f} / {r.get("cpu_driver", math.nan):.2f} cores',
        ),
        (
            'resident memory after warm-up (min..max)',
            '{:.0f}..{:.0f} MB'.format(*r.get('rss_after_warmup', (math.nan, math.nan))),
        ),
        (
            'resident memory slope after warm-up',
            f'{r.get("rss_slope_mb_per_min", math.nan):+.2f} MB/min',
        ),
    ]
    out = ['| soak | value |', '|---|---|']
    out += [f'| {k} | {v} |' for k, v in rows]
    return '\n'.join(out)


def add_cloud_reliability(parser: argparse.ArgumentParser, default: str, help: str) -> None:
    """Add ``--cloud-reliability`` (the QoS of the soak's cloud stream) to ``parser``."""
    parser.add_argument(
        '--cloud-reliability', choices=('best_effort', 'reliable'), default=default, help=help
    )


def main(argv: list[str] | None = None) -> int:
    """``terrain_som bench soak [--minutes M | --seconds S] [--json FILE]``."""
    parser = argparse.ArgumentParser(
        prog='terrain_som bench soak', description=__doc__.split('\n')[0]
    )
    parser.add_argument('--minutes', type=float, default=10.0, help='duration (default 10)')
    parser.add_argument('--seconds', type=float, help='duration in seconds (overrides)')
    parser.add_argument('--json', help='also write the figures to this JSON file')
    parser.add_argument(
        '--threads',
        type=int,
        default=1,
        help='executor threads, as terrain_som run --threads (default 1)',
    )
    add_cloud_reliability(
        parser,
        'best_effort',
        'QoS of the cloud stream (default: best_effort, as camera drivers publish)',
    )
    parser.add_argument(
        '--fastdds-profile',
        choices=('package', 'none'),
        default='package',
        help="Fast DDS profile of both processes: the package's large-data profile (default, "
        'as terrain_som run uses it) or none (Fast DDS defaults); a profile already named '
        'by FASTRTPS_DEFAULT_PROFILES_FILE wins',
    )
    for stream, hz in RATES.items():
        parser.add_argument(
            f'--{stream}-hz',
            type=float,
            default=hz,
            metavar='HZ',
            help=f'rate of the {stream} stream (default {hz:g} Hz; 0: not published)',
        )
    parser.add_argument(
        '--executor',
        choices=('single', 'multi', 'events'),
        help='executor, as terrain_som run --executor (default: single)',
    )
    parser.add_argument(
        '--profile',
        metavar='FILE',
        help="write cProfile statistics of the nodes' executor thread to FILE",
    )
    parser.add_argument('--publisher', action='store_true', help=argparse.SUPPRESS)
    parser.add_argument('--rates', default='{}', help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    seconds = args.seconds if args.seconds is not None else 60.0 * args.minutes
    if not seconds > 0:
        parser.error('the duration must be > 0')
    if args.publisher:
        return publisher_main(seconds, args.cloud_reliability, json.loads(args.rates))
    if args.threads < 1:
        parser.error('--threads must be >= 1')
    from terrain_som.ros.compose import FASTDDS_PROFILE_VARIABLES, use_fastdds_profile

    if args.fastdds_profile == 'none':
        for var in FASTDDS_PROFILE_VARIABLES:
            os.environ.pop(var, None)
        profile = None
    else:
        profile = use_fastdds_profile()  # before rclpy starts; the publisher inherits it
    rates = {k: getattr(args, f'{k}_hz') for k in RATES}
    if any(not (hz >= 0 and math.isfinite(hz)) for hz in rates.values()):
        parser.error('rates must be finite and >= 0 Hz')
    result = run(
        seconds,
        threads=args.threads,
        cloud_reliability=args.cloud_reliability,
        rates=rates,
        profile=args.profile,
        executor_kind=args.executor,
    )
    result['fastdds_profile'] = profile or 'none (Fast DDS defaults)'
    return report(table(result), result, args.json)


if __name__ == '__main__':
    sys.exit(main())
