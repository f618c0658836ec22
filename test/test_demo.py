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


def demo(*args: str) -> subprocess.CompletedProcess:
    """Run ``terrain_som demo ARGS --no-progress`` in a subprocess."""
    return subprocess.run(
        [sys.executable, '-m', 'terrain_som', 'demo', *args, '--no-progress'],
        cwd=REPO,
        env=dict(os.environ),
        capture_output=True,
        text=True,
        timeout=180,
    )


def without_wall_times(summary: str) -> str:
    return re.sub(r'replayed in .*|Total wall time.*', '', summary)


def test_demo_on_a_short_bag(tmp_path) -> None:
    """The streamed run (simulator process with the proprioception node) writes the bag;
    its replay into the five nodes in one process gives the same summary and state."""
    from terrain_som.core.table1 import TABLE1, TERRAINS

    cache, out = tmp_path / 'data', tmp_path / 'out'
    t0 = time.perf_counter()
    res = demo('--data', str(cache), '--duration', '60', '--out', str(out))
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
    assert re.search(r'replayed in [\d.]+ s \([\d.]+x real time; [\d.]+ s waiting', text)
    (bag,) = cache.iterdir()
    again = demo('--bag', str(bag), '--out', str(tmp_path / 'again'))
    assert again.returncode == 0, again.stderr[-3000:]
    assert without_wall_times((tmp_path / 'again' / 'summary.md').read_text()) == (
        without_wall_times(text)
    )
    for name in ('state/trail.bin', 'state/model.npz', 'prediction.npz'):
        assert (tmp_path / 'again' / name).read_bytes() == (out / name).read_bytes(), name
