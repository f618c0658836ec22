"""``terrain_som demo`` (``make demo``): the whole mission on the simulated yard, with pictures.

Replays the generated yard bag (or ``--bag``) into the composed nodes with the nodes'
default descriptor profile; ``--compare`` replays it again with the other profile and adds
a side-by-side table. What it writes: docs/design/demo.md.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import yaml

from terrain_som.apps.demo import DATA_DIR, REMOTE_NODE, run_profiles, yard_source

PROFILES = ('paper', 'extended')


def main(argv: list[str] | None = None) -> int:
    """Command line of ``terrain_som demo``."""
    parser = argparse.ArgumentParser(prog='terrain_som demo', description=__doc__.split('\n')[0])
    parser.add_argument('--out', default='out/demo', help='output directory (out/demo)')
    parser.add_argument('--data', default=str(DATA_DIR), help='cache of generated bags')
    parser.add_argument(
        '--bag',
        help='replay this simulator bag (yard or mats, with its ground_truth.json) '
        'instead of the generated yard',
    )
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--duration', type=float, help='cut the simulated route [s] (tests)')
    parser.add_argument('--no-progress', action='store_true')
    parser.add_argument(
        '--descriptor',
        choices=PROFILES,
        help="descriptor profile of the nodes (default: the nodes' default, "
        'config/terrain_som.yaml)',
    )
    parser.add_argument(
        '--compare',
        action='store_true',
        help='also replay the other descriptor profile (in OUT/<profile>) and add a '
        'side-by-side table to the summary',
    )
    parser.add_argument(
        '--fleet',
        type=int,
        metavar='N',
        help='N robots (1-3) walking different parts of the yard, each in its namespace, '
        "and one fleet learner; per robot its own and the fleet model's costmap",
    )
    parser.add_argument(
        '--over-dds',
        action='store_true',
        help='with --fleet: each robot in its own process and the fleet learner in '
        'another, linked over DDS only (the ROS_DOMAIN_ID of this shell)',
    )
    parser.add_argument(
        '--param',
        action='append',
        default=[],
        metavar='NODE:NAME=VALUE',
        help='override a node parameter (repeatable), e.g. feature_node:support_radius=1',
    )
    args = parser.parse_args(argv)
    params: dict[str, dict[str, Any]] = {}
    for item in args.param:
        node, sep, rest = item.partition(':')
        name, eq, value = rest.partition('=')
        if not (sep and eq and node and name):
            parser.error(f'--param wants NODE:NAME=VALUE, got {item!r}')
        params.setdefault(node, {})[name] = yaml.safe_load(value)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if args.over_dds and args.fleet is None:
        parser.error('--over-dds needs --fleet N')
    if args.fleet is not None:
        return _fleet(args, out, t0)
    if args.bag:
        bag, writing = Path(args.bag), None
    else:  # streamed from the simulator (the bag written on first use)
        remote = params.get(REMOTE_NODE)
        bag, writing = yard_source(Path(args.data), args.seed, args.duration, remote)
    from terrain_som.ros.params import default_descriptor

    first = args.descriptor or default_descriptor()
    profiles = (first, *(p for p in PROFILES if p != first)) if args.compare else (first,)
    text = run_profiles(
        out,
        bag,
        profiles,
        seed=args.seed,
        progress=not args.no_progress,
        params=params,
        writing=writing,
    )
    text += f'Total wall time of the demo: {time.perf_counter() - t0:.0f} s.\n'
    (out / 'summary.md').write_text(text)
    print(text)
    print(
        f'pictures: {out / "costmap.png"}, {out / "terrain_types.png"}, '
        f'{out / "umatrix.png"}, {out / "learning.png"}'
    )
    sys.stdout.flush()
    return 0


def _fleet(args, out: Path, t0: float) -> int:
    """``demo --fleet N``: the fleet's bags into N namespaced suites and the fleet node."""
    from terrain_som.apps.fleet_demo import fleet_bags, fleet_markdown, run_fleet_demo

    if not 1 <= args.fleet <= 3:
        print(f'error: --fleet takes 1 to 3 robots, got {args.fleet}', file=sys.stderr)
        return 2
    bags = fleet_bags(Path(args.data), args.fleet, args.seed, args.duration)
    if args.over_dds:
        from terrain_som.apps.fleet_dds import run_fleet_over_dds as run
    else:
        run = run_fleet_demo
    res = run(out, bags, seed=args.seed, progress=not args.no_progress, descriptor=args.descriptor)
    text = (
        fleet_markdown(res) + f'\nTotal wall time of the demo: {time.perf_counter() - t0:.0f} s.\n'
    )
    (out / 'summary.md').write_text(text)
    print(text)
    print(f'picture: {out / "fleet_costmaps.png"}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
