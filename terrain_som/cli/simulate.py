"""``terrain_som simulate yard|mats|fleet|trails|zigzag --out PATH [--seed N] [--storage ...]``.

yard, mats
    Write a rosbag2 directory PATH (MCAP with zstd chunks by default, sqlite3 on request)
    with /camera/points, /imu/data, /odom and /battery_state and the ground-truth sidecar
    PATH/ground_truth.json (:mod:`terrain_som.ros.simulate`); mats is the lightness
    scenario (:mod:`terrain_som.sim.scenarios.mats`).
fleet
    Write one such bag per robot, PATH/<robot>, topics in the robot's namespace
    (``/hexapod1/odom``, ...): robots walking different parts of the one yard.
trails / zigzag
    Write the descriptor datasets into the directory PATH (``terrain_som.sim.scenarios``).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from terrain_som.ros.simulate import write_scenario_bag, write_yard_bag

#: The options of ``terrain_som simulate``: (flags, add_argument keywords).
OPTIONS = (
    (('--out',), {'required': True, 'help': 'output bag (yard) or directory'}),
    (('--seed',), {'type': int, 'default': 0}),
    (
        ('--storage',),
        {
            'choices': ('mcap', 'sqlite3'),
            'default': 'mcap',
            'help': 'rosbag2 storage of the yard bag (default mcap)',
        },
    ),
    (
        ('--duration',),
        {
            'type': float,
            'default': None,
            'help': 'cut the yard route after this many seconds of bag time',
        },
    ),
    (('--no-progress',), {'action': 'store_true', 'help': 'no progress bar'}),
    (('--robots',), {'type': int, 'default': 3, 'help': 'fleet: how many robots (1-3)'}),
)


def main(argv: list[str] | None = None) -> int:
    """Run the simulate CLI; return the exit code."""
    p = argparse.ArgumentParser(
        prog='terrain_som simulate', description="Generate the simulator's datasets."
    )
    p.add_argument('scenario', choices=('yard', 'mats', 'fleet', 'trails', 'zigzag'))
    for flags, options in OPTIONS:
        p.add_argument(*flags, **options)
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
    elif args.scenario == 'fleet':
        if out.exists():
            print(f'error: {out} exists; the bags are written to a new path', file=sys.stderr)
            return 2
        from terrain_som.ros.simulate import write_fleet_bags

        summaries = write_fleet_bags(
            out, args.seed, args.robots, args.duration, args.storage, not args.no_progress
        )
        for robot, s in summaries.items():
            walked = ', '.join(f'{t} {n}' for t, n in sorted(s['cycles'].items()))
            print(f'{robot}: {out / robot}, {s["duration_s"]:.0f} s, gait cycles: {walked}')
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
