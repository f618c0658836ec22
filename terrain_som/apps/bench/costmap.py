"""Benchmark of costmap re-prediction: SOM k-NN per cell plus scaling to OccupancyGrid values.

Target: a 1000 x 1000 cell map with a 30 x 30 SOM (900 prototypes) and k = 3
in < 1 s; the 380 x 30 grid of the paper in a few milliseconds.  Prototypes and features
are random (uniform in [0, 1]^5 for d_sa, c1 in 10..14 W): the k-NN cost does not depend
on the values.  The fraction of cells without features is a parameter (those cells are
skipped, so the all-valid map is the worst case).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from terrain_som.core.costmap import CostGridPredictor, CostScale, predict_cost_grid


def random_prototypes(rng: np.random.Generator, m: int) -> np.ndarray:
    """(m, 8) prototypes: d_sa uniform in [0, 1], c1 10..14 W, c2 ~0.02 m/s, c3 ~0.02 rad^2."""
    protos = rng.random((m, 8))
    protos[:, 5] = rng.uniform(10.0, 14.0, m)
    protos[:, 6:] = rng.uniform(0.005, 0.03, (m, 2))
    return protos


def random_features(rng: np.random.Generator, ny: int, nx: int, p_nan: float) -> np.ndarray:
    """(ny, nx, 5) d_sa image with a fraction ``p_nan`` of cells without features."""
    image = rng.random((ny, nx, 5))
    image[rng.random((ny, nx)) < p_nan] = np.nan
    return image


def main(argv: list[str] | None = None) -> int:
    """Print a Markdown table of median predict + scale times [ms]; return 0."""
    parser = argparse.ArgumentParser(prog='terrain_som bench costmap')
    parser.add_argument('--runs', type=int, default=5, help='timed runs per case')
    parser.add_argument('--k', type=int, default=3)
    parser.add_argument('--seed', type=int, default=0)
    args = parser.parse_args(argv or [])
    rng = np.random.default_rng(args.seed)
    scale = CostScale()
    cases = [  # (name, ny, nx, som side, fraction of cells without features)
        ('1000x1000, SOM 30x30, all cells with features', 1000, 1000, 30, 0.0),
        ('1000x1000, SOM 30x30, 50 % cells without features', 1000, 1000, 30, 0.5),
        ('1000x1000, SOM 10x10, all cells with features', 1000, 1000, 10, 0.0),
        ('380x30 (paper 4.1), SOM 30x30', 30, 380, 30, 0.0),
        ('380x30 (paper 4.1), SOM 10x10', 30, 380, 10, 0.0),
    ]
    # Warm-up: numba compilation / caches of the k-NN engine.
    predict_cost_grid(random_features(rng, 4, 4, 0.0), random_prototypes(rng, 9), k=args.k)
    print('| case | k | predict [ms] | to int8 [ms] | total median [ms] | total min [ms] |')
    print('|---|---:|---:|---:|---:|---:|')
    for name, ny, nx, side, p_nan in cases:
        protos = random_prototypes(rng, side * side)
        image = random_features(rng, ny, nx, p_nan)
        t_pred, t_occ, t_all = [], [], []
        for _ in range(args.runs):
            t0 = time.perf_counter()
            grid = predict_cost_grid(image, protos, k=args.k, scale=scale)
            t1 = time.perf_counter()
            values = grid.occupancy()
            t2 = time.perf_counter()
            assert values.dtype == np.int8 and values.shape == (ny, nx)
            t_pred.append((t1 - t0) * 1e3)
            t_occ.append((t2 - t1) * 1e3)
            t_all.append((t2 - t0) * 1e3)
        print(
            f'| {name} | {args.k} | {statistics.median(t_pred):.1f} | '
            f'{statistics.median(t_occ):.1f} | {statistics.median(t_all):.1f} | '
            f'{min(t_all):.1f} |'
        )

    # Incremental re-prediction between SOM updates: a 100 x 100 window of new features.
    protos = random_prototypes(rng, 900)
    image = random_features(rng, 1000, 1000, 0.0)
    inc = CostGridPredictor(k=args.k, scale=scale)
    inc.predict(image, protos)
    times = []
    for _ in range(args.runs):
        r0, c0 = rng.integers(0, 900, 2)
        image[r0 : r0 + 100, c0 : c0 + 100] = rng.random((100, 100, 5))
        t0 = time.perf_counter()
        inc.predict(image, protos).occupancy()
        times.append((time.perf_counter() - t0) * 1e3)
    print(
        f'| 1000x1000, SOM 30x30, incremental: 100x100 cells changed '
        f'({inc.last_predicted} predicted) | {args.k} | | | '
        f'{statistics.median(times):.1f} | {min(times):.1f} |'
    )
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
