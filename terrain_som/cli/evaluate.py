"""``terrain_som evaluate``: reproduce Faigl and Prágr's evaluation (Tables 2-6, Figs 2, 4, 5).

Data: the simulator's data sets (cached under ``OUT/data``) or ``--trails PATH`` in the
layout of :mod:`terrain_som.eval.datasets`; ``--zigzag FILE`` takes a ``zigzag.npz``.
Writes ``report.md``, ``report.json`` and three figures under ``--out``.  Exit status:
0 when the sanity checks pass, 1 when one fails, 2 on bad input.
See docs/design/evaluation.md.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from terrain_som.eval.datasets import load_dataset, simulated_dataset, zigzag_grids
from terrain_som.eval.gp import SELECT_RULES
from terrain_som.eval.protocol import EvalConfig, quick_config, run_evaluation
from terrain_som.eval.report import render_markdown, write_report


def _positive(v: str) -> int:
    i = int(v)
    if i < 1:
        raise argparse.ArgumentTypeError(f'must be >= 1, got {v}')
    return i


def build_parser() -> argparse.ArgumentParser:
    """Argument parser of ``terrain_som evaluate``."""
    ap = argparse.ArgumentParser(
        prog='terrain_som evaluate',
        description='Reproduce the evaluation of Faigl and Pragr (Tables 2-6, Figs. 2, 4, 5) '
        "on the simulator's data sets or on a data set in the documented layout.",
    )
    ap.add_argument('--out', required=True, type=Path, help='output directory')
    ap.add_argument(
        '--quick',
        action='store_true',
        help='CI mode: 3 trials, 5 grids, GP subsets 300/100 (< 2 min)',
    )
    ap.add_argument(
        '--trails',
        type=Path,
        default=None,
        help='external data set: trails.npz, or a directory with T_all.csv + G.csv',
    )
    ap.add_argument(
        '--zigzag',
        type=Path,
        default=None,
        help="zigzag.npz of 'terrain_som simulate zigzag' (default: drawn from the trail)",
    )
    ap.add_argument('--trials', type=_positive, help='SOM trials (full 20, quick 3)')
    ap.add_argument('--grids', type=_positive, help='zig-zag grids (full 20, quick 5)')
    ap.add_argument('--lattices', type=_positive, nargs='+', help='SOM sizes (10 20 30)')
    ap.add_argument('--epochs', type=_positive, help='SOM epochs (300)')
    ap.add_argument('--gp-subset', type=_positive, help='M_GP training size (1000 / 300)')
    ap.add_argument(
        '--gp-tt-subset', type=_positive, help='per-terrain M_GP^tt training size (all / 100)'
    )
    ap.add_argument('--kernel', choices=('rbf', 'matern'), help='GP kernel (rbf)')
    ap.add_argument('--gp-max-iter', type=_positive, help='L-BFGS-B iterations per GP (200 / 30)')
    ap.add_argument(
        '--gp-tt-select',
        choices=SELECT_RULES,
        help='M_GP^tt rule: lowest relative (default), latent or predictive variance',
    )
    ap.add_argument('--cluster-n-init', type=_positive, help='k-means restarts (10 / 3)')
    ap.add_argument('--minisom-epochs', type=_positive, help='MiniSom epochs run (5 / 1)')
    ap.add_argument('--seed', type=int, default=0, help='simulator and model seed')
    ap.add_argument('--n-trail', type=_positive, help='simulated T_all size (2177)')
    ap.add_argument('--n-test', type=_positive, help='simulated G size (4355)')
    ap.add_argument('--n-test-labelled', type=_positive, help='labelled part of G (1153)')
    ap.add_argument('--no-progress', action='store_true', help='no progress bars')
    ap.add_argument('--no-figures', action='store_true', help='skip the PNG figures')
    ap.add_argument(
        '--no-profiles',
        action='store_true',
        help='skip the side-by-side section of the descriptor profiles (paper, extended)',
    )
    return ap


def config_from_args(args: argparse.Namespace) -> EvalConfig:
    """EvalConfig of the parsed CLI arguments (quick or full defaults, then overrides)."""
    cfg = quick_config() if args.quick else EvalConfig()
    for attr, val in (
        ('trials', args.trials),
        ('n_grids', args.grids),
        ('lattices', tuple(args.lattices) if args.lattices else None),
        ('epochs', args.epochs),
        ('gp_subset', args.gp_subset),
        ('gp_tt_subset', args.gp_tt_subset),
        ('gp_kernel', args.kernel),
        ('gp_max_iter', args.gp_max_iter),
        ('gp_tt_select', args.gp_tt_select),
        ('cluster_n_init', args.cluster_n_init),
        ('minisom_epochs', args.minisom_epochs),
        ('n_trail', args.n_trail),
        ('n_test', args.n_test),
        ('n_test_labelled', args.n_test_labelled),
    ):
        if val is not None:
            setattr(cfg, attr, val)
    cfg.seed = args.seed
    cfg.progress = not args.no_progress
    cfg.figures = not args.no_figures
    return cfg


def add_profiles(out: Path, text: str, scores: dict) -> str:
    """Append the profiles section to report.md and a 'profiles' key to report.json.

    The paper's tables above it are unchanged (the runtime line counts them only).
    """
    import json

    from terrain_som.eval.profiles import profiles_markdown, scores_to_json

    text = text.rstrip('\n') + '\n\n' + profiles_markdown(scores)
    (out / 'report.md').write_text(text)
    data = json.loads((out / 'report.json').read_text())
    data['profiles'] = scores_to_json(scores)
    (out / 'report.json').write_text(json.dumps(data, indent=1, allow_nan=True))
    return text


def main(argv: list[str] | None = None) -> int:
    """Run ``terrain_som evaluate``; 0 if all sanity checks pass, 1 otherwise, 2 on bad input."""
    args = build_parser().parse_args(argv)
    cfg = config_from_args(args)
    t0 = time.perf_counter()
    try:
        if args.trails is not None:
            ds = load_dataset(args.trails)
        else:
            ds = simulated_dataset(
                cfg.seed, cfg.n_trail, cfg.n_test, cfg.n_test_labelled, args.out / 'data'
            )
        zz = zigzag_grids(ds, cfg.n_grids, cfg.seed, args.zigzag)
        res, art = run_evaluation(ds, zz, cfg)
        res.runtime_s = time.perf_counter() - t0  # including data generation / loading
        scores = None
        if not args.no_profiles:
            from terrain_som.eval.profiles import compare_profiles

            scores = compare_profiles(ds, zz, cfg, simulated=args.trails is None)
    except ValueError as exc:
        print(f'terrain_som evaluate: {exc}', file=sys.stderr)
        return 2
    paths = write_report(res, art, args.out, cfg.figures)
    text = render_markdown(res)
    if scores is not None:
        text = add_profiles(args.out, text, scores)
    print(text)
    print(f'wrote {", ".join(str(p) for p in paths)}', file=sys.stderr)
    failed = [k for k, ok in res.checks.items() if not ok]
    if failed:
        print('sanity checks failed: ' + '; '.join(failed), file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
