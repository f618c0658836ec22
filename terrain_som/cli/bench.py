"""``terrain_som bench NAME``: run one benchmark (or ``all`` short ones) and print its table.

The benchmarks are :data:`terrain_som.apps.bench.BENCHMARKS`; options after NAME go to the
benchmark itself. What each measures: docs/design/benchmarks.md.
"""

from __future__ import annotations

import argparse
import sys

from terrain_som.apps import bench


def main(argv: list[str] | None = None) -> int:
    """Command line of ``terrain_som bench``."""
    rest = list(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(
        prog='terrain_som bench',
        epilog='Run "terrain_som bench NAME --help" for the options of a benchmark.',
        description='\n'.join(f'{n}: {what}' for n, what in bench.BENCHMARKS.items()),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument('name', choices=['all', *bench.BENCHMARKS])
    if rest and not rest[0].startswith('-'):
        # the benchmark's own options (--help included) go to the benchmark
        known, extra = parser.parse_args(rest[:1]), rest[1:]
    else:
        known, extra = parser.parse_known_args(rest)
    return bench.run(known.name, extra)


if __name__ == '__main__':
    sys.exit(main())
