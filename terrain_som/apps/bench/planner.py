"""Benchmark of eq. (4) planning: 1000 x 1000 random grids and the paper's 380 x 30 grid.

Targets: a 1000 x 1000 grid in < 1 s; the 380 x 30 grid of section 4.1 in milliseconds.
The 380 x 30 scenario also prints the Table 4 style evaluation (path found on noisy
predicted c1 priced with the reference c1, W * cells) on an approximation of the Fig. 3
zig-zag map (flat floor with 200 x 20 hard blocks; the exact layout is only in a figure).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from terrain_som.core.planner import (
    PAPER_GOAL,
    PAPER_GRID_SHAPE,
    PAPER_START,
    evaluate_on_reference,
    plan,
)
from terrain_som.core.table1 import TABLE1


def zigzag_c1() -> np.ndarray:
    """Fig. 3-like (30, 380) reference c1 grid [W]: flat floor and 200 x 20 hard areas."""
    ny, nx = PAPER_GRID_SHAPE
    c1 = np.full((ny, nx), TABLE1['flat_floor'].c1)
    c1[0:20, 20:220] = TABLE1['black_fabric_floor'].c1
    c1[10:30, 160:360] = TABLE1['wooden_slope'].c1
    c1[22:30, 40:120] = TABLE1['wooden_blocks'].c1
    c1[0:8, 250:330] = TABLE1['black_fabric_blocks'].c1
    return c1


def _time(fn, runs: int) -> tuple[float, float, object]:
    times = []
    out = None
    for _ in range(runs):
        t0 = time.perf_counter()
        out = fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times), min(times), out


def main(argv: list[str] | None = None) -> int:
    """Print a Markdown table of median planning times [ms]; return 0."""
    parser = argparse.ArgumentParser(prog='terrain_som bench planner')
    parser.add_argument('--runs', type=int, default=5, help='timed runs per case')
    parser.add_argument('--size', type=int, default=1000, help='side of the large grid')
    parser.add_argument('--seed', type=int, default=0)
    args = parser.parse_args(argv or [])
    rng = np.random.default_rng(args.seed)
    n = args.size
    plan(np.ones((8, 8)), (0, 0), (7, 7))  # warm-up (imports)

    random_grid = rng.uniform(9.0, 15.0, (n, n))
    blocked = random_grid.copy()
    blocked[rng.random((n, n)) < 0.2] = np.nan
    blocked[0, 0] = blocked[-1, -1] = 12.0
    ref = zigzag_c1()
    cases = [
        (f'{n}x{n} uniform 9..15 W, corner to corner', random_grid, (0, 0), (n - 1, n - 1)),
        (f'{n}x{n} with 20 % unknown (impassable)', blocked, (0, 0), (n - 1, n - 1)),
        ('380x30 zig-zag c1 (paper 4.1), (0,10)->(379,15)', ref, PAPER_START, PAPER_GOAL),
    ]
    print('| case | median [ms] | min [ms] | path cells | cost |')
    print('|---|---:|---:|---:|---:|')
    for name, grid, start, goal in cases:
        med, best, result = _time(lambda g=grid, s=start, e=goal: plan(g, s, e), args.runs)
        print(f'| {name} | {med:.1f} | {best:.1f} | {len(result.cells)} | {result.cost:.1f} |')

    print(
        '\nTable 4 style: path found on predicted c1 (reference + Gaussian noise), '
        'priced with the reference c1 [W * cells], 20 grids'
    )
    print('\n| noise sd [W] | mean C | sd C | mean delta [%] | sd delta [%] |')
    print('|---:|---:|---:|---:|---:|')
    for sd in (0.0, 0.5, 1.0, 2.0):
        evals = [
            evaluate_on_reference(ref + rng.normal(0.0, sd, ref.shape), ref) for _ in range(20)
        ]
        c = np.array([e.cost for e in evals])
        d = np.array([e.delta_percent for e in evals])
        print(f'| {sd:.1f} | {c.mean():.1f} | {c.std():.1f} | {d.mean():.2f} | {d.std():.2f} |')
    print(
        f'\nreference optimum C_ref = {evals[0].reference_cost:.1f} W * cells '
        '(paper Table 4: 4259.2 for M_GP, on its own map)'
    )
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
