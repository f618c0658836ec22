"""Smoke test of ``terrain_som demo`` on a short generated yard bag (60 s, 6 gait cycles)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # generates a bag and runs the demo in a subprocess

REPO = Path(__file__).resolve().parents[1]
PNG = b'\x89PNG\r\n\x1a\n'


def test_demo_on_a_short_bag(tmp_path) -> None:
    from terrain_som.core.table1 import TABLE1, TERRAINS
    from terrain_som.ros.simulate import write_yard_bag

    bag, out = tmp_path / 'yard', tmp_path / 'out'
    write_yard_bag(bag, seed=0, duration_s=60.0)
    t0 = time.perf_counter()
    res = subprocess.run(
        [
            sys.executable,
            '-m',
            'terrain_som',
            'demo',
            '--bag',
            str(bag),
            '--out',
            str(out),
            '--no-progress',
        ],
        cwd=REPO,
        env=dict(os.environ),
        capture_output=True,
        text=True,
        timeout=180,
    )
    print(f'\n[demo] 60 s bag: {time.perf_counter() - t0:.1f} s (process included)')
    assert res.returncode == 0, res.stderr[-3000:]
    for name in ('costmap.png', 'umatrix.png', 'learning.png'):
        data = (out / name).read_bytes()
        assert data[:8] == PNG and len(data) > 10_000, name
        w, h = int.from_bytes(data[16:20], 'big'), int.from_bytes(data[20:24], 'big')
        assert w >= 300 and h >= 200, (name, w, h)
    text = (out / 'summary.md').read_text()
    assert text in res.stdout
    assert text.startswith('# terrain_som demo: the simulated yard')
    cycles, samples = map(
        int, re.search(r'gait cycles: (\d+); training descriptors learned: (\d+)', text).groups()
    )
    assert 4 <= cycles <= 6 and samples >= 50  # >= min_samples: a refit model
    assert re.search(r'bag time 60 s replayed in [\d.]+ s', text)
    for t in TERRAINS:
        assert f'| {TABLE1[t].name} | {TABLE1[t].c1:.1f} |' in text
    for heading in (
        '| planned on the predicted costmap |',
        '| true optimum |',
        '| Delta |',
        'Hard-terrain cells',
    ):
        assert heading in text
    optimum = float(re.search(r'\| true optimum \| ([\d.]+) \|', text)[1])
    assert optimum > 0
    assert not (out / 'state').exists() or (out / 'state' / 'trail.bin').is_file()
