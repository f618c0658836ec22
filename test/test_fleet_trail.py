"""The fleet's trail keeps every robot's samples once, in sequence, across restarts."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from terrain_som.core.learning.fleet import FleetTrail, trail_file_name

DIM = 8
ROBOTS = ('/hexapod1', '/hexapod2', '/site/hexapod3')


def robot_trail(i: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Robot i's own trail of n samples: stamps [s] and distinct descriptors."""
    stamps = 10.0 * np.arange(n) + 0.5 * i
    X = np.arange(n * DIM, dtype=float).reshape(n, DIM) + 1000.0 * i
    return stamps, X


def deliver(fleet: FleetTrail, robot: int, start: int, length: int, n: int):
    stamps, X = robot_trail(robot, n)
    stop = min(n, start + length)
    return fleet.offer(ROBOTS[robot], start, stamps[start:stop], X[start:stop])


def test_in_order_duplicates_and_gaps(tmp_path):
    with FleetTrail(tmp_path, ROBOTS, DIM) as fleet:
        assert deliver(fleet, 0, 0, 5, 20).accepted == 5
        dup = deliver(fleet, 0, 3, 4, 20)  # 3, 4 held; 5, 6 new
        assert (dup.accepted, dup.duplicates, dup.missing_from) == (2, 2, None)
        gap = deliver(fleet, 0, 10, 3, 20)  # 7..9 never arrived
        assert (gap.accepted, gap.duplicates, gap.missing_from) == (0, 0, 7)
        assert fleet.next_seq(ROBOTS[0]) == 7 and fleet.next_seq(ROBOTS[1]) == 0
        stamps, X, who = fleet.load()
    assert len(stamps) == 7 and set(who) == {0}
    np.testing.assert_array_equal(X, robot_trail(0, 7)[1])


batches = st.lists(
    st.tuples(st.integers(0, 2), st.integers(0, 30), st.integers(1, 8), st.booleans()),
    min_size=1,
    max_size=60,
)


@settings(max_examples=40, deadline=None)
@given(batches=batches, sizes=st.tuples(*(st.integers(0, 30) for _ in ROBOTS)))
def test_any_arrival_order_with_restarts_keeps_each_sample_once(tmp_path_factory, batches, sizes):
    """Batches in any order, repeated, with gaps and restarts; then each robot catches up."""
    directory = tmp_path_factory.mktemp('fleet')
    fleet = FleetTrail(directory, ROBOTS, DIM)
    for robot, start, length, restart in batches:
        if start < sizes[robot]:
            deliver(fleet, robot, start, length, sizes[robot])
        if restart:
            fleet.close()
            fleet = FleetTrail(directory, ROBOTS, DIM)
    for robot in range(len(ROBOTS)):  # samples_since(next_seq) after reconnection
        nxt = fleet.next_seq(ROBOTS[robot])
        deliver(fleet, robot, nxt, sizes[robot], sizes[robot])
    assert fleet.counts() == dict(zip(ROBOTS, sizes, strict=True))
    stamps, X, who = fleet.load()
    fleet.close()
    assert np.all(np.diff(stamps) >= 0)
    for robot in range(len(ROBOTS)):
        s, x = robot_trail(robot, sizes[robot])
        np.testing.assert_array_equal(X[who == robot], x)
        np.testing.assert_array_equal(stamps[who == robot], s)


def test_order_does_not_depend_on_arrival(tmp_path):
    a, b = FleetTrail(tmp_path / 'a', ROBOTS, DIM), FleetTrail(tmp_path / 'b', ROBOTS, DIM)
    for r in (0, 1, 2):
        deliver(a, r, 0, 10, 10)
    for r in (2, 0, 1):
        deliver(b, r, 0, 10, 10)
    for x, y in zip(a.load(), b.load(), strict=True):
        np.testing.assert_array_equal(x, y)


def test_wrong_dimension_and_bad_names_are_refused(tmp_path):
    with FleetTrail(tmp_path, ROBOTS, DIM) as fleet:
        with pytest.raises(ValueError, match='11 dimensions, the fleet learns 8'):
            fleet.offer(ROBOTS[0], 0, np.zeros(1), np.zeros((1, 11)))
        assert not fleet.knows('/hexapod9')
    assert trail_file_name('/site/hexapod3') == 'site__hexapod3.trail'
    with pytest.raises(ValueError, match='not a ROS namespace'):
        trail_file_name('/bad name')
    with pytest.raises(ValueError, match='distinct'):
        FleetTrail(tmp_path / 'x', ['/a', '/a'], DIM)


def test_fleet_model_after_a_refit_is_the_schedule_on_the_trail_whatever_the_order(tmp_path):
    """Two arrival orders (with resends and gaps) of the same samples: the same model."""
    from terrain_som.core.learning.fleet_learner import FleetLearner
    from terrain_som.core.learning.schedule import reconstruct
    from terrain_som.core.som.settings import SomSettings

    settings = SomSettings(rows=4, cols=4, epochs=15, min_samples=20, retrain_every=20)
    n = 20  # per robot: 60 samples, refits at 20, 40 and 60: the last on the whole trail
    orders = {
        'robot by robot': [(r, s, 10) for r in range(3) for s in range(0, n, 5)],
        'interleaved, resent, gaps': [
            (r, s, L) for s, L in ((0, 7), (5, 4), (12, 8), (9, 4)) for r in (2, 0, 1)
        ],
    }
    models = {}
    for name, order in orders.items():
        with FleetLearner(tmp_path / name, ROBOTS, settings, 'paper', background=False) as f:
            for robot, start, length in order:
                stamps, X = robot_trail(robot, n)
                offer = f.offer(
                    ROBOTS[robot], start, stamps[start : start + length], X[start : start + length]
                )
                if offer.missing_from is not None:  # what samples_since would send
                    m = offer.missing_from
                    f.offer(ROBOTS[robot], m, stamps[m : start + length], X[m : start + length])
            assert f.trail.counts() == {r: n for r in ROBOTS} and f.n_samples == 3 * n
            assert f.wait_for_refit() and f.model_info()['refit_point'] == 60
            models[name] = f.model.raw_prototypes
            expected = reconstruct(f.trail.load()[1], settings, profile='paper')
        np.testing.assert_array_equal(models[name], expected.raw_prototypes)
    a, b = models.values()
    np.testing.assert_array_equal(a, b)
    # a restart rebuilds the model from the durable trail: the same model again
    with FleetLearner(tmp_path / name, ROBOTS, settings, 'paper', background=False) as f:
        assert f.n_samples == 3 * n
        np.testing.assert_array_equal(f.model.raw_prototypes, b)
