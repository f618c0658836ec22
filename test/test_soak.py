"""Short sustained-load run (CI version of ``terrain_som bench soak``).

In its own module so that no other test graph shares its process and ROS domain: the
module-scoped fuzzing graph of test_reliability is gone before this runs.
"""

import pytest

pytestmark = pytest.mark.ros


def test_short_soak_loses_no_gait_costs_and_keeps_memory_bounded():
    """CI version of ``terrain_som bench soak``: behaviour only, timings are figures."""
    from terrain_som.apps.bench.soak import run
    from terrain_som.core.features.placement import WAITING_CLOUDS

    r = run(15.0, warmup=5.0)
    assert r['cloud_errors'] == 0
    assert r['clouds_integrated'] > 0
    # none lost
    assert r['gait_costs_received'] >= r['gait_costs_published']
    assert r['max_waiting_clouds'] <= WAITING_CLOUDS  # frames are not queued
    assert r['clouds_received'] <= r['published']['cloud']
    lo, hi = r['rss_after_warmup']
    assert hi < lo + 300.0  # MB: 15 s of 147 MB/s of clouds would be far more if queued
    assert r['imu_received'] == r['published']['imu']
