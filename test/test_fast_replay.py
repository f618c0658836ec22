"""A fast DDS replay into ``terrain_som run`` under use_sim_time (issue 22).

At a high rate the nodes fall behind the replay: the streams must still all be taken
(every gait cycle of the in-process replay) and the planner must plan from the robot's
newest pose, not work through a backlog of old odometry (docs/fast_replay.md).  The
measurement is the harness of ``terrain_som bench replay``.
"""

from __future__ import annotations

import pytest

from terrain_som.apps.bench.replay import measure
from terrain_som.ros.params import load_defaults

SECONDS = 40.0  # bag time [s]: 4,000 IMU samples, below Fast DDS's 5,000-sample history
RATE = 15.0
#: A model after 10 descriptors (the first gait cycle); unknown cells plannable: a
#: short walk has not seen the demo's goal area.
RUN_ARGS = (
    *('-p', 'learner_node:min_samples:=10', '-p', 'learner_node:retrain_every:=10'),
    *('-p', 'planner_node:unknown_policy:=max'),
)


@pytest.fixture(scope='module')
def short_yard(tmp_path_factory):
    from terrain_som.ros.simulate import write_yard_bag

    bag = tmp_path_factory.mktemp('fast_replay') / 'yard'
    write_yard_bag(bag, seed=1, duration_s=SECONDS)
    return bag


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.timeout(400)
def test_fast_dds_replay_gives_every_cycle_and_plans_from_the_current_pose(
    short_yard, tmp_path
) -> None:
    r = measure(short_yard, RATE, work=tmp_path, run_args=RUN_ARGS)
    print(
        f'[fast replay] {RATE:g}x: {r["cycles"]} of {r["reference_cycles"]} cycles, '
        f'replay {r["replay_wall_s"]:.1f} s, path start to robot '
        f'{r.get("path_start_error_m")} m (after the nudge '
        f'{r.get("path_after_nudge_error_m")} m), planner took {r["planner_odom"]} odometry'
    )
    assert r['replay_status'] == 0, r['replay_stderr']
    assert r['reference_cycles'] >= 3
    assert r['cycles'] == r['cycles_counter'] == r['reference_cycles']
    assert r['learner_received'] == r['reference_cycles']
    resolution = load_defaults('costmap_node')['resolution']
    # the first pose is a cell centre: within two cells of the robot's last odometry.
    # A 40 s walk has its first costmap only at the end: the path then is the one planned
    # when the harness moves /clock past the bag's end (the planner keeps the newest pose)
    error = r.get('path_start_error_m', r.get('path_after_nudge_error_m'))
    assert error is not None, 'no path'
    assert error <= 2 * resolution * 2**0.5
