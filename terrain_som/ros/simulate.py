"""``terrain_som simulate yard|mats|trails|zigzag --out PATH [--seed N] [--storage ...]``.

yard
    Writes a rosbag2 directory PATH (metadata version 9, MCAP with zstd chunk compression
    by default, sqlite3 on request) with /camera/points, /imu/data, /odom and
    /battery_state (offered QoS: sensor data, volatile) and the ground-truth sidecar
    PATH/ground_truth.json.
mats
    The same for the lightness scenario (:mod:`terrain_som.sim.mats`: a flat dark mat,
    13.2 W, of the floor's hue across a light floor, 10.6 W).
trails / zigzag
    Write the descriptor datasets into the directory PATH (see
    ``terrain_som.sim.scenarios``).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter
from pathlib import Path

from terrain_som.ros import topics


def write_yard_bag(
    out: str | Path,
    seed: int = 0,
    storage: str = 'mcap',
    duration_s: float | None = None,
    progress: bool = False,
    camera=None,
    robot=None,
) -> dict:
    """Generate the yard scenario into the bag ``out``; return a summary dict.

    See :func:`write_scenario_bag` for the summary.
    """
    from terrain_som.sim.scenarios import generate_yard

    return write_scenario_bag(
        out, generate_yard(seed, duration_s, camera, robot), storage, progress
    )


def write_scenario_bag(
    out: str | Path, sim, storage: str = 'mcap', progress: bool = False
) -> dict:
    """Write the walk ``sim`` (yard, mats, ...) into the bag ``out``; return a summary dict.

    Summary keys: path, size_bytes, messages (per topic), cycles (per terrain),
    pure_cycles (per terrain), duration_s, seconds (wall time).
    """
    from terrain_som.ros.bag import BagWriter
    from terrain_som.ros.sim_messages import (
        battery_message,
        cloud_message,
        imu_message,
        odometry_message,
    )
    from terrain_som.sim.records import BatteryRecord, CloudRecord, ImuRecord, OdomRecord
    from terrain_som.sim.scenarios import write_ground_truth

    t0 = time.perf_counter()
    build = {
        CloudRecord: cloud_message,
        ImuRecord: imu_message,
        OdomRecord: odometry_message,
        BatteryRecord: battery_message,
    }
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(sim.cycles), unit='cycle', desc=sim.scenario, file=sys.stderr)
        sim.on_cycle = lambda _k: bar.update(1)
    from rclpy.serialization import serialize_message

    with BagWriter(out, storage) as bag:
        for name in (topics.CAMERA_POINTS, topics.IMU, topics.ODOM, topics.BATTERY):
            bag.add_topic(topics.absolute(name), topics.TYPES[name], qos='sensor')
        for topic, ns, rec in sim:
            bag.write(topic, serialize_message(build[type(rec)](rec)), ns)
        counts = dict(bag.counts)
    if bar is not None:
        bar.close()
    write_ground_truth(out, sim.ground_truth())
    size = sum(f.stat().st_size for f in Path(out).rglob('*') if f.is_file())
    return {
        'path': str(out),
        'size_bytes': size,
        'messages': counts,
        'cycles': dict(Counter(c.terrain for c in sim.cycles)),
        'pure_cycles': dict(
            Counter(c.terrain for c in sim.cycles if max(c.fractions.values()) == 1.0)
        ),
        'duration_s': sim.duration_s,
        'seconds': time.perf_counter() - t0,
    }


def main(argv: list[str] | None = None) -> int:
    """Run the simulate CLI; return the exit code."""
    p = argparse.ArgumentParser(
        prog='terrain_som simulate', description="Generate the simulator's datasets."
    )
    p.add_argument('scenario', choices=('yard', 'mats', 'trails', 'zigzag'))
    p.add_argument('--out', required=True, help='output bag (yard) or directory')
    p.add_argument('--seed', type=int, default=0)
    p.add_argument(
        '--storage',
        choices=('mcap', 'sqlite3'),
        default='mcap',
        help='rosbag2 storage of the yard bag (default mcap)',
    )
    p.add_argument(
        '--duration',
        type=float,
        default=None,
        help='cut the yard route after this many seconds of bag time',
    )
    p.add_argument('--no-progress', action='store_true', help='no progress bar')
    args = p.parse_args(argv)
    out = Path(args.out)
    t0 = time.perf_counter()
    if args.scenario in ('yard', 'mats'):
        if out.exists():
            print(f'error: {out} exists; the bag is written to a new path', file=sys.stderr)
            return 2
        if args.scenario == 'yard':
            s = write_yard_bag(
                out, args.seed, args.storage, args.duration, progress=not args.no_progress
            )
        else:
            from terrain_som.sim.scenarios import generate_mats

            sim = generate_mats(args.seed, args.duration)
            s = write_scenario_bag(out, sim, args.storage, progress=not args.no_progress)
        print(
            f'bag: {out} ({args.storage}), {s["size_bytes"] / 1e6:.1f} MB, '
            f'{s["duration_s"]:.0f} s of bag time'
        )
        for name, n in s['messages'].items():
            print(f'  {name:16s} {n:8d} messages')
        print(
            f'gait cycles: {sum(s["cycles"].values())} '
            f'({sum(s["pure_cycles"].values())} on a single terrain)'
        )
        for name, n in sorted(s['cycles'].items()):
            print(f'  {name:20s} {n:4d} (pure {s["pure_cycles"].get(name, 0)})')
    elif args.scenario == 'trails':
        from terrain_som.sim.scenarios import generate_trails, save_trails

        ds = generate_trails(args.seed)
        files = save_trails(out, ds)
        print(
            f'trails: T_all {len(ds.T)} descriptors, G {len(ds.G)} '
            f'({int((ds.G_labels >= 0).sum())} labelled)'
        )
        for f in files:
            print(f'  {f}')
    else:
        from terrain_som.sim.scenarios import generate_zigzag, save_zigzag

        zz = generate_zigzag(args.seed)
        files = save_zigzag(out, zz, args.seed)
        print(
            f'zigzag: {zz["descriptors"].shape[0]} grids of '
            f'{zz["terrain"].shape[0]} x {zz["terrain"].shape[1]} cells'
        )
        for f in files:
            print(f'  {f}')
    print(f'time: {time.perf_counter() - t0:.1f} s')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
