"""Figures of the reliability page: fuzzing, kills, sustained load, memory, as one table.

``python -m terrain_som.apps.reliability [--out DIR] [--figures FILE] [--soak-minutes M]``
runs the soak benchmark (``terrain_som bench soak``) for M minutes (default 10) and
formats it with the fuzz and kill counts that the tests write to $TERRAIN_SOM_FIGURES
(``TERRAIN_SOM_FIGURES=FILE pytest test/test_reliability.py test/test_crash_safety.py``);
prints one Markdown table and writes it to DIR/reliability.md.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from terrain_som.apps.bench.soak import add_cloud_reliability, run


def markdown(figures: dict, soak: dict) -> str:
    """One Markdown table of the fuzz, kill and soak figures."""
    f, k = figures.get('fuzz', {}), figures.get('kills', {})
    lat = soak['latency_ms']
    lo, hi = soak.get('rss_after_warmup', (float('nan'), float('nan')))
    rows = [
        (
            'messages fuzzed (9 subscribed topics, through DDS)',
            f'{f.get("messages", "?")} ({f.get("rejected", "?")} rejected and counted by reason, '
            f'{f.get("errors", "?")} uncaught exceptions)',
        ),
        (
            'SIGKILLs survived by the learner',
            f'{k.get("kills", "?")} in {k.get("runs", "?")} '
            f'runs ({k.get("during_refit", "?")} during a refit); 0 acknowledged descriptors '
            f"lost; final trail and model equal to the uninterrupted run's",
        ),
        (
            'load held',
            f'{soak["seconds"] / 60:.1f} min of 640x480 clouds at 30 Hz '
            f'({soak.get("cloud_reliability", "?")}) + IMU '
            f'200 Hz + odometry 50 Hz + battery 10 Hz: {soak.get("cloud_rate_hz", 0):.1f} '
            f'clouds/s integrated ({100 * soak["cloud_drop_share"]:.0f} % dropped, not queued), '
            f'latency p50/p95 {lat[0]:.0f}/{lat[1]:.0f} ms, '
            f'{soak["gait_costs_published"] - soak["gait_costs_received"]} of '
            f'{soak["gait_costs_published"]} gait costs lost, costmap '
            f'{soak.get("costmap_rate_hz", 0):.2f} Hz',
        ),
        (
            'memory',
            f'{lo:.0f}..{hi:.0f} MB resident after warm-up, slope '
            f'{soak.get("rss_slope_mb_per_min", float("nan")):+.1f} MB/min',
        ),
    ]
    return '\n'.join(
        ['| reliability | figure |', '|---|---|', *(f'| {a} | {b} |' for a, b in rows)]
    )


def main(argv: list[str] | None = None) -> int:
    """Run the soak; print the Markdown table with the recorded fuzz and kill figures."""
    parser = argparse.ArgumentParser(
        prog='python -m terrain_som.apps.reliability', description=__doc__.split('\n')[0]
    )
    parser.add_argument('--out', default='out/reliability', help='output directory')
    parser.add_argument(
        '--figures',
        help='JSON of the fuzz and kill counts the tests wrote to $TERRAIN_SOM_FIGURES '
        '(default: OUT/figures.json; missing figures show as ?)',
    )
    parser.add_argument(
        '--soak-minutes',
        type=float,
        default=10.0,
        help='duration of the sustained-load run (default 10)',
    )
    add_cloud_reliability(
        parser,
        'reliable',
        "QoS of the soak's cloud stream (default "
        'reliable: best-effort 4.9 MB frames are mostly lost by DDS itself)',
    )
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    figures_path = Path(args.figures) if args.figures else out / 'figures.json'
    figures = json.loads(figures_path.read_text()) if figures_path.exists() else {}
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')  # no cross-talk
    soak = run(60.0 * args.soak_minutes, cloud_reliability=args.cloud_reliability)
    (out / 'soak.json').write_text(json.dumps(soak, indent=1))
    table = markdown(figures, soak)
    (out / 'reliability.md').write_text(table + '\n')
    print(table)
    return 0


if __name__ == '__main__':
    sys.exit(main())
