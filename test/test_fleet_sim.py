"""``terrain_som simulate fleet``: robots on the one yard, each walking a different part."""

from __future__ import annotations

import json

import numpy as np
import pytest

from terrain_som.sim.scenarios.fleet import FLEET_ROBOTS, FleetRobotSimulation, generate_fleet
from terrain_som.sim.scenarios.yard import generate_yard

#: What each robot must never set foot on (issue 24: each has terrain it only sees).
NEVER = {
    'hexapod1': {'black_fabric_floor', 'black_fabric_blocks'},
    'hexapod2': {'wooden_slope', 'turf_floor', 'turf_blocks'},
    'hexapod3': {'wooden_slope', 'black_fabric_floor'},
}


def test_each_robot_walks_its_part_and_together_they_walk_everything() -> None:
    fleet = generate_fleet(0)
    assert [s.robot_name for s in fleet] == list(FLEET_ROBOTS)
    walked_by = {}
    for sim in fleet:
        # every terrain under the body along every cycle (41 samples each), not the label
        walked = {t for c in sim.cycles for t, f in c.fractions.items() if f > 0}
        assert not walked & NEVER[sim.robot_name], (sim.robot_name, walked)
        assert sim.duration_s >= 600 and len(walked) >= 3
        walked_by[sim.robot_name] = walked
    yard = generate_yard(0)
    assert set.union(*walked_by.values()) == {c.terrain for c in yard.cycles}
    # the fabric floor is robot 2's alone: what robot 1 has to learn from the fleet
    assert [r for r, w in walked_by.items() if 'black_fabric_floor' in w] == ['hexapod2']


def test_one_world_own_noise() -> None:
    a, b = FleetRobotSimulation('hexapod1', 3), FleetRobotSimulation('hexapod2', 3)
    ta, tb = a.ground_truth(), b.ground_truth()
    assert ta['layout'] == tb['layout'] == generate_yard(3).ground_truth()['layout']
    assert ta['patches'] == tb['patches'] and ta['demo'] == tb['demo']
    assert (ta['seed'], tb['seed']) == (3000, 3001)
    assert ta['fleet'] == {
        'robot': 'hexapod1',
        'world_seed': 3,
        'walked': sorted({c.terrain for c in a.cycles}),
    }
    with pytest.raises(ValueError, match='unknown fleet robot'):
        FleetRobotSimulation('hexapod9')
    with pytest.raises(ValueError, match='robots must be 1..3'):
        generate_fleet(0, robots=4)


def test_fleet_bags_have_the_robots_namespaces(tmp_path) -> None:
    from terrain_som.ros.bag import bag_info, iter_bag
    from terrain_som.ros.simulate import write_fleet_bags

    summaries = write_fleet_bags(tmp_path / 'fleet', seed=0, robots=2, duration_s=20.0)
    assert list(summaries) == ['hexapod1', 'hexapod2']
    for robot, s in summaries.items():
        bag = tmp_path / 'fleet' / robot
        info = bag_info(bag)
        want = {f'/{robot}/{t}' for t in ('camera/points', 'imu/data', 'odom', 'battery_state')}
        assert set(info['topics']) == want == set(s['messages'])
        truth = json.loads((bag / 'ground_truth.json').read_text())
        assert set(truth['topics'].values()) == want and truth['fleet']['robot'] == robot
        stamps = [m.stamp_ns for m in iter_bag(bag) if m.topic.endswith('/odom')]
        assert len(stamps) == 1000 and np.all(np.diff(stamps) > 0)
