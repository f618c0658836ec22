"""``terrain_som compile``: compile the numba kernels into their on-disk cache, once.

numba compiles a kernel at its first call (about 90 s for the demo's on 2 cores) and
caches it beside the sources; ``make venv`` runs this so that the first ``make demo``
does not wait for it.  It runs the demo on 60 s of the yard, both descriptor profiles
(so a refit, the prediction and the planner run), in a temporary directory.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import sys
import tempfile
import time


def main(argv: list[str] | None = None) -> int:
    """Command line of ``terrain_som compile``."""
    parser = argparse.ArgumentParser(
        prog='terrain_som compile', description=__doc__.split('\n')[0]
    )
    parser.parse_args(argv)
    from terrain_som.cli import demo

    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix='terrain_som_compile_') as tmp:
        args = ['--duration', '60', '--compare', '--out', f'{tmp}/out', '--data', f'{tmp}/data']
        with contextlib.redirect_stdout(io.StringIO()):
            code = demo.main([*args, '--no-progress'])
    print(f'terrain_som: numba kernels compiled and cached in {time.perf_counter() - t0:.0f} s')
    return code


if __name__ == '__main__':
    sys.exit(main())
