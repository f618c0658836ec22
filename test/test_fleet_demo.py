"""``terrain_som demo --fleet``: namespaced suites and the fleet node on the fleet's bags."""

from __future__ import annotations

import re

import numpy as np
import pytest

from terrain_som.core.table1 import TABLE1


def test_bags_merged_by_stamp_keep_each_topic_and_the_bag_order_on_ties(tmp_path) -> None:
    from terrain_som.ros.bus import LocalBus
    from terrain_som.ros.replay.in_process import replay_bags_into_graph
    from terrain_som.ros.simulate import write_fleet_bags

    summaries = write_fleet_bags(tmp_path, seed=0, robots=2, duration_s=10.0)
    total = sum(sum(s['messages'].values()) for s in summaries.values())
    bus, got = LocalBus(), []
    for r in ('hexapod1', 'hexapod2'):
        for t in ('odom', 'imu/data', 'battery_state', 'camera/points'):
            name = f'/{r}/{t}'
            bus.subscribe(name, lambda m, name=name: got.append((name, m.header.stamp)))
    stats = replay_bags_into_graph([tmp_path / 'hexapod1', tmp_path / 'hexapod2'], bus)
    ns = np.array([s.sec * 10**9 + s.nanosec for _, s in got])
    assert len(got) == total > 3000 and np.all(np.diff(ns) >= 0)
    assert stats.bag_time == pytest.approx(10.0, abs=0.02)
    first = [n for n, s in got if s == got[0][1]]  # the first stamp: robot 1's, then 2's
    assert first.index('/hexapod1/imu/data') < first.index('/hexapod2/imu/data')


@pytest.mark.slow
def test_fleet_demo_learns_every_robots_samples_once(tmp_path) -> None:
    from terrain_som.apps.fleet_demo import fleet_bags, fleet_markdown, run_fleet_demo

    bags = fleet_bags(tmp_path / 'data', robots=2, seed=0, duration_s=120.0)
    assert list(bags) == ['hexapod1', 'hexapod2']
    res = run_fleet_demo(tmp_path / 'out', bags, progress=False)
    # the fleet holds what each robot stored, each sample once
    assert res.samples['fleet'] == res.samples['hexapod1'] + res.samples['hexapod2'] > 100
    assert 'black_fabric_floor' in res.walked['hexapod2']
    assert 'black_fabric_floor' not in res.walked['hexapod1']
    for r in res.robots:
        for model in ('own', 'fleet'):
            s = res.scores[r][model]
            seen = {t: v for t, (v, n) in s.interior_c1.items() if n}
            assert seen and all(9.0 < v < 15.0 for v in seen.values()), (r, model, seen)
    text = fleet_markdown(res)
    assert text.startswith('# terrain_som demo --fleet 2')
    assert re.search(r'\| hexapod1 \| flat floor \| 10\.6 \| [\d.]+ \([\d.]+\) \|', text)
    assert f'| hexapod1 | {TABLE1["black_fabric_floor"].name} * |' in text
    png = (tmp_path / 'out' / 'fleet_costmaps.png').read_bytes()
    assert png[:8] == b'\x89PNG\r\n\x1a\n' and len(png) > 20_000
