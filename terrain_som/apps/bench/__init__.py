"""Benchmarks: ``terrain_som bench NAME`` prints a table to compare with the paper.

Each benchmark is a module ``terrain_som.apps.bench.NAME`` with ``main(argv) -> int``.
Timings are medians of several runs; they are figures, never test thresholds.
"""

from __future__ import annotations

import importlib
import json
import time
from pathlib import Path
from typing import Callable

import numpy as np

#: Benchmark name -> what it measures.
BENCHMARKS: dict[str, str] = {
    'som': 'SOM learning (paper: 1.1/3.9/8.6 s) and prediction vs MiniSom',
    'features': 'point-cloud integration into the feature grid (target <= 16 ms/frame)',
    'conversions': 'PointCloud2/OccupancyGrid <-> numpy (target < 5 ms for 640x480)',
    'costmap': 'predicting and scaling a 1000x1000 costmap (target < 1 s)',
    'planner': 'equation (4) planning on 1000x1000 and 380x30 grids (target < 1 s)',
    'soak': 'sustained load: 640x480 clouds at 30 Hz + IMU 200 Hz, odometry 50 Hz, battery '
    '10 Hz into the composed nodes (default 10 min)',
    'reliability': 'the reliability table: a soak (default 10 min) with the fuzz and kill '
    'counts the tests recorded',
    'walk': 'the rolling grid on a 500 m walk: memory and time per cloud, costmap and path',
    'camera_transport': '640x480 clouds at 30 Hz from a driver process with and without the '
    'Fast DDS large-data remedies: frames received and integrated (default 60 s each)',
    'executors': "CPU per small-message callback of rclpy's executors (1 and 5 subscriptions)",
    'replay': 'a DDS replay of the demo yard at --rate R (default 15) into terrain_som run '
    'under use_sim_time: gait cycles vs the in-process replay, the path start vs the robot',
}
#: Long runs that ``bench all`` leaves out (run them by name).
LONG = ('soak', 'reliability', 'walk', 'camera_transport', 'executors', 'replay')


def median_ms(fn: Callable[[], object], runs: int) -> float:
    """Median wall time [ms] of ``runs`` calls of ``fn`` after one warm-up call."""
    fn()  # warm-up: numba compilation, caches
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def report(text: str, figures: object, json_path: str | None) -> int:
    """Print a benchmark's table ``text``; with ``json_path``, write ``figures`` there as JSON."""
    print(text)
    if json_path:
        Path(json_path).write_text(json.dumps(figures, indent=1))
    return 0


def run(name: str, argv: list[str] | None = None) -> int:
    """Run benchmark ``name`` (or every one for ``all``); return the exit code."""
    names = [n for n in BENCHMARKS if n not in LONG] if name == 'all' else [name]
    code = 0
    for n in names:
        if n not in BENCHMARKS:
            raise SystemExit(
                f'unknown benchmark {n!r}; choose from: all, ' + ', '.join(BENCHMARKS)
            )
        print(f'\n## bench {n}: {BENCHMARKS[n]}\n', flush=True)
        module = importlib.import_module(
            'terrain_som.apps.reliability' if n == 'reliability' else f'terrain_som.apps.bench.{n}'
        )
        code = max(code, int(module.main(argv or []) or 0))
    return code
