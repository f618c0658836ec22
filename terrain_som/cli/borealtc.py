"""``terrain_som borealtc``: a real Husky's raw IMU, currents, wheel speeds through the nodes.

Writes the BorealTC fixture into a temporary bag, replays it through the proprioception
node (:mod:`terrain_som.ros.borealtc`) and prints the per-terrain gait costs
(:mod:`terrain_som.eval.borealtc`).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from terrain_som.eval.borealtc import format_table, terrain_table
from terrain_som.ros.borealtc import gait_costs, write_borealtc_bag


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
