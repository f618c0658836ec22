"""The ``terrain_som`` command line: one subcommand per job (``terrain_som --help``).

``python -m terrain_som ...`` is the same program.  Each subcommand is the module
``terrain_som.cli.<subcommand>`` with ``main(argv) -> int``; this file only parses the
command and dispatches.
"""

from __future__ import annotations

import argparse
import importlib
import sys

#: Subcommand -> (module with ``main(argv) -> int``, one-line help).
COMMANDS: dict[str, tuple[str, str]] = {
    'run': ('terrain_som.cli.run', 'run all five nodes in one process'),
    'fleet': ('terrain_som.cli.fleet', 'learn one model from several robots: --robots /ns ...'),
    'simulate': ('terrain_som.cli.simulate', 'generate simulated data: yard bag, trails, zigzag'),
    'replay': ('terrain_som.cli.replay', 'replay a rosbag2 bag (MCAP or sqlite3) with /clock'),
    'bag': ('terrain_som.cli.bag', 'look into a rosbag2 bag: bag info PATH [--json]'),
    'demo': ('terrain_som.cli.demo', 'learn from the simulated yard bag and draw the results'),
    'evaluate': ('terrain_som.cli.evaluate', "reproduce the paper's evaluation (Tables 2-6)"),
    'bench': ('terrain_som.cli.bench', 'benchmarks that print tables to compare with the paper'),
    'inspect': ('terrain_som.cli.inspect', 'list topics, rates and the latest model/costmap'),
    'params': ('terrain_som.cli.params', 'print the parameter reference of every node'),
    'compile': (
        'terrain_som.cli.compile',
        'compile the numba kernels into their cache (make venv)',
    ),
    'borealtc': (
        'terrain_som.cli.borealtc',
        "a real Husky's raw IMU, currents, wheel speeds through the proprioception node",
    ),
}


def split_ros_args(argv: list[str] | None) -> tuple[list[str], list[str]]:
    """Return (the command's own arguments, ``--ros-args`` and all after it) of ``argv``."""
    argv = list(sys.argv[1:] if argv is None else argv)
    ros_args = argv[argv.index('--ros-args') :] if '--ros-args' in argv else []
    return argv[: len(argv) - len(ros_args)], ros_args


def main(argv: list[str] | None = None) -> int:
    """Parse ``argv`` (default: sys.argv[1:]) and run the chosen subcommand."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(
        prog='terrain_som',
        description='Online SOM learning of hexapod traversal cost (Faigl and Pragr).',
        epilog='Run "terrain_som COMMAND --help" for the options of a command.',
    )
    parser.add_argument(
        'command',
        choices=sorted(COMMANDS),
        help='; '.join(f'{k}: {v[1]}' for k, v in COMMANDS.items()),
    )
    if not argv or argv[0] in ('-h', '--help'):
        parser.print_help()
        return 0 if argv else 2
    if argv[0] == '--version':
        from terrain_som import __version__

        print(__version__)
        return 0
    args = parser.parse_args(argv[:1])
    module_name, _ = COMMANDS[args.command]
    rest = argv[1:]
    module = importlib.import_module(module_name)
    return int(module.main(rest) or 0)


if __name__ == '__main__':
    sys.exit(main())
