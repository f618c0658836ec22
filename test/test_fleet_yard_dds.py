"""Issue 24's acceptance over DDS: three robots on the yard, ``terrain_som fleet`` beside them.

Each robot's suite (its five nodes, in its namespace) replays its own walk of the yard in
a process of its own; the fleet learner is another process; they are linked by DDS only
(``terrain_som demo --fleet 3 --over-dds``). Robot 1 never walks the black fabric floor
(robot 2 does, robot 3 does not): its costmap under the fleet's model must predict that
floor within 0.4 W of Table 1 over its interior cells, where its own model is off by
more, and the fleet model's planned path must be no worse than the best single robot's.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from terrain_som.core.table1 import TABLE1

pytestmark = [pytest.mark.ros, pytest.mark.slow]

ONLY_ROBOT2 = 'black_fabric_floor'


@pytest.mark.timeout(1500)
def test_three_robots_and_the_fleet_over_dds_on_the_yard(tmp_path) -> None:
    from terrain_som.apps.fleet_dds import run_fleet_over_dds
    from terrain_som.apps.fleet_demo import fleet_bags, fleet_markdown
    from terrain_som.core.descriptor import get_profile
    from terrain_som.core.learning.fleet import FleetTrail
    from terrain_som.core.learning.state import TRAIL_FILE
    from terrain_som.core.learning.trail import TrailStore
    from terrain_som.ros.params import default_descriptor

    bags = fleet_bags(tmp_path / 'data', robots=3, seed=0)
    out = tmp_path / 'out'
    res = run_fleet_over_dds(out, bags, seed=0, progress=False)
    print(fleet_markdown(res))  # the numbers, in the test log
    robots = ['hexapod1', 'hexapod2', 'hexapod3']
    assert res.robots == robots and res.processes == 4

    # the fleet's trail holds every sample every robot stored, each once, bit for bit
    dim = get_profile(default_descriptor()).dim
    with FleetTrail(out / 'fleet_state', ['/' + r for r in robots], dim) as trail:
        stamps, X, who = trail.load()
    assert res.samples['fleet'] == len(X) == sum(res.samples[r] for r in robots)
    for i, r in enumerate(robots):
        with TrailStore(out / r / 'state' / TRAIL_FILE, dim) as own:
            own_stamps, own_X = own.load()
        assert len(own_X) == res.samples[r] > 500
        mine = np.flatnonzero(who == i)
        order = np.argsort(stamps[mine], kind='stable')
        np.testing.assert_array_equal(X[mine][order], own_X)
        np.testing.assert_array_equal(stamps[mine][order], own_stamps)

    # the terrain only robot 2 walked, in robot 1's costmap
    assert [r for r in robots if ONLY_ROBOT2 in res.walked[r]] == ['hexapod2']
    own, fleet = res.scores['hexapod1']['own'], res.scores['hexapod1']['fleet']
    assert fleet.interior_c1[ONLY_ROBOT2][1] >= 150  # interior cells robot 1 has seen
    assert fleet.error(ONLY_ROBOT2) < 0.4 < own.error(ONLY_ROBOT2), (
        TABLE1[ONLY_ROBOT2].c1,
        own.interior_c1[ONLY_ROBOT2],
        fleet.interior_c1[ONLY_ROBOT2],
    )
    # robot 1's path under the fleet's model against the best robot's under its own
    singles = [res.scores[r]['own'].delta_percent for r in robots]
    best = min(d for d in singles if math.isfinite(d))
    assert fleet.delta_percent <= best + 0.05, (fleet.delta_percent, singles)

    # what crossed the network, measured where it was sent and received
    for r in robots:
        assert 50 < res.rate(r) < 1000  # samples [B/s] over the robot's walk
    assert res.traffic['model'] > 0 and res.traffic['model_info'] > 0
    png = (out / 'fleet_costmaps.png').read_bytes()
    assert png[:8] == b'\x89PNG\r\n\x1a\n'
