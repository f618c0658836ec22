"""``terrain_som params``: the parameter reference, generated from the declarations.

Every parameter of every node with its default, range or choices and whether it can
change at run time, as Markdown (:mod:`terrain_som.ros.params_reference`).
``docs/parameters.md`` is this output; a test keeps the two equal.
"""

from __future__ import annotations

import argparse
import sys

from terrain_som.ros.params_reference import markdown


def main(argv: list[str] | None = None) -> int:
    """Print the parameter reference (Markdown) to stdout."""
    parser = argparse.ArgumentParser(prog='terrain_som params', description=__doc__.split('\n')[0])
    parser.parse_args(argv)
    sys.stdout.write(markdown())
    return 0
