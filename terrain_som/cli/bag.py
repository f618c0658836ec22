"""``terrain_som bag``: look into rosbag2 bags without ros2cli.

``terrain_som bag info PATH [--json]`` prints what ``ros2 bag info`` prints, plus the
metadata version, the compression and each topic's offered QoS.  PATH is a bag directory
or one .mcap / .db3 file (also without metadata.yaml).  Counts, start and end are what
the storage files hold (every message is scanned); a note says where metadata.yaml
disagrees.  Service events are listed apart, as Jazzy does, but counted in ``Messages``.

Exit status: 0; 1 if the bag cannot be read or a storage file is damaged (the summary
of what could be read is still printed); 2 for a usage error.
"""

from __future__ import annotations

import argparse
import json
import sys

from terrain_som.ros.bag.info_text import format_info, info_json


def cmd_info(args: argparse.Namespace) -> int:
    """``bag info``: print the summary (text or JSON); 1 if unreadable or damaged."""
    from terrain_som.ros.bag import BagError, bag_info

    try:
        info = bag_info(args.path, tolerant=True)
    except BagError as exc:
        print(f'terrain_som bag info: {exc}', file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(info_json(info), indent=2))
    else:
        print(format_info(info))
    if info['damage']:
        print(f'terrain_som bag info: {info["damage"]}', file=sys.stderr)
        return 1
    return 0


#: Subcommand -> (function(args) -> exit status, one-line help, argument set-up).
SUBCOMMANDS = {
    'info': (
        cmd_info,
        'storage, duration, counts, types and QoS of a bag',
        lambda p: (
            p.add_argument('path', help='bag directory, or one .mcap / .db3 (.zstd) file'),
            p.add_argument('--json', action='store_true', help='one JSON object on stdout'),
        ),
    ),
}


def main(argv: list[str] | None = None) -> int:
    """Command line of ``terrain_som bag SUBCOMMAND ...``."""
    parser = argparse.ArgumentParser(prog='terrain_som bag', description=__doc__.split('\n')[0])
    sub = parser.add_subparsers(dest='subcommand', metavar='SUBCOMMAND')
    for name, (func, what, setup) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=what, description=what)
        setup(p)
        p.set_defaults(func=func)
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    if args.subcommand is None:
        parser.print_help(sys.stderr)
        return 2
    return int(args.func(args))
