"""Benchmark of the SOM engine against the paper's C++ timings and MiniSom.

The paper's workload (2177 8-D synthetic descriptors, 300 epochs, 10x10 / 20x20 / 30x30)
and k = 3 prediction of 1,000,000 features and of a 1000 x 1000 costmap; medians of
``--repeat`` runs. Specification: docs/design/benchmarks.md.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from terrain_som.core.som import SelfOrganizingMap, knn_predict
from terrain_som.core.table1 import reference_means, reference_stds

PAPER_TRAIN_S = {10: 1.1, 20: 3.9, 30: 8.6}
PAPER_PREDICT_US = {10: 0.5, 20: 2.0, 30: 4.5}
TARGET_S = {10: 0.15, 20: 0.5, 30: 1.0}


def synthetic_descriptors(n: int = 2177, seed: int = 0) -> np.ndarray:
    """(n, 8) descriptors from 7 blobs; c1 [W], c2 [m/s], c3 [rad^2] follow Table 1."""
    rng = np.random.default_rng(seed)
    feat_c = np.column_stack([rng.uniform(0.2, 0.9, (7, 3)), rng.uniform(-15, 25, (7, 2))])
    feat_s = np.array([0.05, 0.05, 0.05, 2.0, 2.0])
    lab = rng.integers(0, 7, n)
    feats = feat_c[lab] + feat_s * rng.normal(size=(n, 5))
    costs = reference_means()[lab] + reference_stds()[lab] * rng.normal(size=(n, 3))
    return np.column_stack([feats, costs])


def _median_time(fn, repeat: int) -> float:
    return _median_times(fn, repeat)[0]


def _median_times(fn, repeat: int) -> tuple[float, float]:
    """Median wall and median process CPU time [s] of ``repeat`` calls of fn."""
    wall, cpu = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return statistics.median(wall), statistics.median(cpu)


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print a Markdown table; return 0."""
    ap = argparse.ArgumentParser(prog='terrain_som bench som', description=__doc__)
    ap.add_argument('--repeat', type=int, default=5, help='runs per measurement (median)')
    ap.add_argument('--epochs', type=int, default=300)
    ap.add_argument(
        '--minisom-epochs',
        type=int,
        default=3,
        help='MiniSom epochs actually run (scaled to --epochs)',
    )
    ap.add_argument('--predict-n', type=int, default=1_000_000)
    ap.add_argument('--lattices', type=int, nargs='+', default=[10, 20, 30])
    ap.add_argument('--no-minisom', action='store_true')
    args = ap.parse_args(argv)

    X = synthetic_descriptors()
    rng = np.random.default_rng(1)
    F = X[rng.integers(0, X.shape[0], args.predict_n), :5] + 0.01 * rng.normal(
        size=(args.predict_n, 5)
    )
    t0 = time.perf_counter()
    SelfOrganizingMap(2, 2, 8).fit(X[:10], epochs=1).predict(F[:10])
    warm = time.perf_counter() - t0
    print(f'numba warm-up (cache load or compile): {warm:.2f} s\n')
    try:
        from minisom import MiniSom
    except ImportError:  # pragma: no cover - benchmark peer only
        MiniSom = None

    print(
        f'Training: {X.shape[0]} x 8 descriptors, {args.epochs} epochs, median of {args.repeat}\n'
    )
    print(
        '| lattice | paper C++ [s] | target [s] | ours [s] (median wall) | ours CPU [s] | '
        'MiniSom [s] | speed-up vs MiniSom | ours QE |'
    )
    print('|---|---|---|---|---|---|---|---|')
    fitted = {}
    for n in args.lattices:
        som = SelfOrganizingMap(n, n, 8, seed=0)
        ours, ours_cpu = _median_times(lambda som=som: som.fit(X, args.epochs), args.repeat)
        fitted[n] = som
        mini_txt, speed_txt = '-', '-'
        if MiniSom is not None and not args.no_minisom:

            def run_minisom(n=n):
                ms = MiniSom(
                    n,
                    n,
                    8,
                    sigma=10.0,
                    learning_rate=0.99,
                    neighborhood_function='gaussian',
                    random_seed=0,
                )
                ms.random_weights_init(X)
                ms.train(X, args.minisom_epochs * X.shape[0], random_order=True)

            mini = _median_time(run_minisom, 3) * args.epochs / args.minisom_epochs
            mini_txt = f'{mini:.1f} (scaled from {args.minisom_epochs} epochs)'
            speed_txt = f'{mini / ours:.0f}x'
        print(
            f'| {n}x{n} | {PAPER_TRAIN_S.get(n, float("nan")):.1f} | '
            f'{TARGET_S.get(n, float("nan")):.2f} | {ours:.3f} | {ours_cpu:.3f} | {mini_txt} | '
            f'{speed_txt} | '
            f'{som.quantization_error(X):.3f} |'
        )

    print(f'\nPrediction: k = 3 IDW on {args.predict_n} features, median of {args.repeat}\n')
    print('| lattice | paper [us/feature] | ours [us/feature] | ours total [s] |')
    print('|---|---|---|---|')
    for n, som in fitted.items():
        P = som.prototypes
        t = _median_time(lambda P=P: knn_predict(P, F, k=3), args.repeat)
        print(
            f'| {n}x{n} | {PAPER_PREDICT_US.get(n, float("nan")):.1f} | '
            f'{1e6 * t / args.predict_n:.3f} | {t:.3f} |'
        )

    from terrain_som.core.costmap import predict_cost_grid

    side = max(fitted) if fitted else 30
    P = fitted[side].prototypes if fitted else SelfOrganizingMap(30, 30, 8).fit(X, 5).prototypes
    image = (
        F[:1_000_000].reshape(-1, 1000, 5)
        if args.predict_n >= 1_000_000
        else (X[rng.integers(0, X.shape[0], 1_000_000), :5].reshape(1000, 1000, 5))
    )
    t, t_cpu = _median_times(lambda: predict_cost_grid(image, P, k=3), args.repeat)
    print(
        f'\nCostmap: predict_cost_grid of {image.shape[0]}x{image.shape[1]} cells, '
        f'{side}x{side} SOM, k = 3 (target < 1 s)\n'
    )
    print('| cells | SOM | wall [s] (median) | CPU [s] (both threads) |')
    print('|---|---|---|---|')
    print(f'| {image.shape[0]}x{image.shape[1]} | {side}x{side} | {t:.3f} | {t_cpu:.3f} |')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
