"""A pause that pauses: once set_learning(False) has returned, nothing is stored.

Core (no DDS): a window open at the pause, a cycle still waiting for its poses, a store in
progress in another thread, and any pause/resume moment in a walk (hypothesis).  Over
DDS: the learner node's ``set_learning`` service while the simulated robot walks on.
"""

from __future__ import annotations

import threading

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from terrain_som.core.grid import GridGeometry
from terrain_som.core.learning import OnlineLearner
from terrain_som.core.som import SelfOrganizingMap

SHAPE = (10, 40)  # 1 m x 4 m at 0.1 m
FAST = dict(epochs=5, min_samples=30, retrain_every=40, seed=3)


class FS:
    """Minimal FeatureSet: every cell of the grid, complete."""

    def __init__(self) -> None:
        ny, nx = SHAPE
        self.indices = np.array([(r, c) for r in range(ny) for c in range(nx)], dtype=np.int64)
        self.d_sa = np.array([[r, c, 0.5, 1.0, 2.0] for r, c in self.indices], dtype=np.float64)
        self.complete = np.ones(len(self.indices), dtype=bool)


def _learner(tmp_path, **kw) -> OnlineLearner:
    args = dict(FAST, background=False, geometry=GridGeometry(0.1, (0.0, 0.0), SHAPE))
    args.update(kw)
    return OnlineLearner(tmp_path / 'state', **args)


def _x(t: float) -> float:
    return 0.2 + 0.05 * t  # 0.05 m/s along the grid (3.95 m at 75 s)


def _poses(learner: OnlineLearner, t0: float, t1: float, rate: float = 50.0) -> None:
    for t in np.arange(t0, t1, 1.0 / rate):
        learner.submit_pose(float(t), _x(t), 0.5)


def test_window_open_at_the_pause_is_not_stored_and_resume_stores_again(tmp_path):
    with _learner(tmp_path) as learner:
        learner.submit_features(FS(), None)
        _poses(learner, 0.0, 12.0)
        assert learner.submit_gait_cycle(0.0, 10.0, 10.0, 0.1, 0.01)[0].not_stored is None
        n = learner.n_samples
        assert n > 0
        _poses(learner, 12.0, 15.0)
        # pause at t = 15 s: the window [10, 20) is open, nothing waits
        assert learner.set_learning(False) == 0
        trail_before, version = learner.trail()[1].copy(), learner.version
        _poses(learner, 15.0, 25.0)
        released = learner.submit_gait_cycle(10.0, 20.0, 11.0, 0.1, 0.01)
        assert released.outcome == 'paused' and list(released) == []
        _poses(learner, 25.0, 31.0)
        assert learner.add_gait_cycle(20.0, 30.0, 12.0, 0.1, 0.01).shape == (0, 8)
        assert learner.add_descriptors([30.0], np.ones((1, 8))) == n  # the storing point too
        assert learner.n_samples == n and learner.version == version
        np.testing.assert_array_equal(learner.trail()[1], trail_before)
        c = learner.counters
        assert c['cycles_paused'] == 2 and c['descriptors_paused'] == 1
        assert c['cycles_discarded_at_pause'] == 0

        learner.set_learning(True)
        _poses(learner, 31.0, 32.0)
        stored = learner.submit_gait_cycle(21.0, 31.0, 13.0, 0.1, 0.01)
        assert stored[0].not_stored is None and len(stored[0].X) > 0
        assert learner.n_samples == n + len(stored[0].X)
        assert np.all(learner.trail()[1][n:, 5] == 13.0)  # only the cycle after resuming


def test_cycle_waiting_for_its_poses_at_the_pause_is_discarded(tmp_path):
    with _learner(tmp_path) as learner:
        learner.submit_features(FS(), None)
        _poses(learner, 0.0, 9.5)
        # its window ended (t = 10 s) but no pose at or after its end has come yet
        assert list(learner.submit_gait_cycle(0.0, 10.0, 10.0, 0.1, 0.01)) == []
        assert learner.order.held['cycles'] == 1
        assert learner.set_learning(False) == 1
        _poses(learner, 9.5, 14.0)  # its poses come: still nothing stored
        assert list(learner.tick(60.0)) == []
        assert learner.n_samples == 0
        learner.set_learning(True)
        _poses(learner, 14.0, 16.0)
        learner.tick(60.0)
        assert learner.n_samples == 0  # the discarded cycle does not come back on resume
        assert learner.counters['cycles_discarded_at_pause'] == 1


class _GatedSOM(SelfOrganizingMap):
    """A SOM whose partial_fit waits for a gate: holds a store open in another thread."""

    gate = threading.Event()
    entered = threading.Event()

    def partial_fit(self, x):
        type(self).entered.set()
        assert type(self).gate.wait(30.0)
        return super().partial_fit(x)


def test_a_store_in_progress_finishes_before_the_pause_returns(tmp_path):
    """The pause takes the learner's lock: a store cannot complete after it has returned."""
    _GatedSOM.gate.clear()
    _GatedSOM.entered.clear()
    with _learner(tmp_path, som_class=_GatedSOM) as learner:
        storing = threading.Thread(
            target=learner.add_descriptors, args=([1.0, 2.0], np.ones((2, 8)))
        )
        storing.start()
        assert _GatedSOM.entered.wait(30.0)  # inside add_descriptors, lock held
        pausing = threading.Thread(target=learner.set_learning, args=(False,))
        pausing.start()
        pausing.join(0.3)
        paused_early = not pausing.is_alive()
        _GatedSOM.gate.set()
        pausing.join(30.0)
        storing.join(30.0)
        assert not paused_early  # it waited for the store in progress
        n = learner.n_samples
        assert n == 2
        assert learner.add_descriptors([3.0], np.ones((1, 8))) == 2
        assert learner.n_samples == n


@settings(max_examples=10, deadline=None, database=None)
@given(
    pause=st.floats(0.5, 50.0),
    paused_for=st.floats(0.0, 25.0),
    lag=st.floats(-3.0, 3.0),
)
def test_any_pause_moment_freezes_the_count_until_resume(tmp_path_factory, pause, paused_for, lag):
    """Cycles every 10 s, their costs submitted ``lag`` s after their end (< 0: they wait)."""
    resume = pause + paused_for
    with _learner(tmp_path_factory.mktemp('walk')) as learner:
        learner.submit_features(FS(), None)
        due = [(end + lag, end) for end in np.arange(10.0, 70.0, 10.0)]
        submitted: dict[float, float] = {}  # cycle end -> pose time it was submitted at
        counts_paused, at_pause = [], None
        for t in np.arange(0.0, 75.0, 0.1):
            if at_pause is None and t >= pause:
                learner.set_learning(False)
                at_pause = learner.n_samples
            if t >= resume and not learner.learning:
                learner.set_learning(True)
            if not learner.learning:
                counts_paused.append(learner.n_samples)
            learner.submit_pose(float(t), _x(t), 0.5)
            while due and due[0][0] <= t:
                _, end = due.pop(0)
                submitted[end] = t
                learner.submit_gait_cycle(end - 10.0, end, end, 0.1, 0.01)
        assert set(counts_paused) <= {at_pause}
        stored = set(np.unique(learner.trail()[1][:, 5]).tolist())  # c1 = the cycle's end
        for end, t in submitted.items():
            # paired (a pose at or after its end) before the pause, or received after resume
            expected = max(t, end) < pause or t >= resume
            assert (end in stored) == expected, (end, t, pause, resume, lag)


# -- over DDS ---------------------------------------------------------------------------


@pytest.fixture(scope='module')
def walk(tmp_path_factory):
    """70 s of the simulated yard (6 gait cycles) as a bag."""
    from terrain_som.ros.simulate import write_yard_bag

    bag = tmp_path_factory.mktemp('bags') / 'yard70'
    write_yard_bag(bag, seed=0, duration_s=70.0)
    return bag


@pytest.mark.ros
@pytest.mark.slow
def test_set_learning_false_stores_nothing_more_while_the_robot_walks_on(walk, tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import Vector3Stamped
    from rosgraph import RosGraph, feed_bag
    from std_srvs.srv import SetBool
    from test_ros_native import call, pacing, settle

    from terrain_som.ros import topics
    from terrain_som.ros.nodes.feature_node import FeatureNode
    from terrain_som.ros.nodes.learner_node import LearnerNode
    from terrain_som.ros.nodes.proprioception_node import ProprioceptionNode

    nodes = {
        FeatureNode: {'publish_rate': 5.0},
        ProprioceptionNode: {},
        LearnerNode: {'state_dir': str(tmp_path / 'state'), 'min_samples': 10, 'epochs': 30},
    }
    with RosGraph(nodes) as g:
        feature, proprio, node = (g.node(c) for c in nodes)
        learner = node.learner
        costs = g.collect(Vector3Stamped, topics.GAIT_COSTS, topics.reliable_qos(100))
        diags = g.collect(DiagnosticArray, topics.DIAGNOSTICS, topics.reliable_qos(50))
        g.wait_matched_publishers(topics.GAIT_COSTS)
        g.wait_matched_publishers(topics.DIAGNOSTICS, n=3)

        def learner_diag(after: int = 0) -> list[dict]:
            out = []
            for msg in list(diags)[after:]:
                for s in msg.status:
                    if s.name.endswith('learner_node'):
                        out.append({v.key: v.value for v in s.values})
            return out

        def walk_on(start, end, wait=True):
            feed_bag(g, walk, pacing(feature, proprio), start_s=start, end_s=end)
            if wait:
                settle(g, lambda: (len(costs), node.counters['gait_costs.received']))

        # 2.5 gait cycles, then the pause while the last costs and poses are in flight
        walk_on(0.0, 25.0, wait=False)
        g.wait_for(lambda: learner.n_samples > 0, 60, 'descriptors before the pause')
        seen = len(diags)
        r = call(g, SetBool, 'learner_node/set_learning', SetBool.Request(data=False))
        at_answer = learner.n_samples
        assert r.success and 'paused' in r.message
        assert f'{at_answer} descriptors' in r.message
        g.wait_for(
            lambda: any(d['learner.learning'] == 'False' for d in learner_diag(seen)),
            20,
            '/diagnostics of the paused learner',
        )
        first = next(d for d in learner_diag(seen) if d['learner.learning'] == 'False')
        assert int(first['learner.samples']) == at_answer
        received = node.counters['gait_costs.received']

        walk_on(25.0, 52.0)  # at least two more gait cycles (ends at 30, 40, 50 s)
        assert node.counters['gait_costs.received'] - received >= 2
        assert learner.n_samples == at_answer
        seen = len(diags)
        g.wait_for(lambda: learner_diag(seen), 20, 'a later /diagnostics of the learner')
        assert int(learner_diag(seen)[-1]['learner.samples']) == at_answer
        c = node.counters
        print(
            f'\n[pause] {at_answer} descriptors at the answer; received while paused '
            f'{c["gait_costs.paused"]}, discarded waiting {c["gait_costs.paused_waiting"]}'
        )
        assert c['gait_costs.paused'] >= 2

        r = call(g, SetBool, 'learner_node/set_learning', SetBool.Request(data=True))
        assert r.success and 'resumed' in r.message
        walk_on(52.0, 70.0)
        g.wait_for(lambda: learner.n_samples > at_answer, 30, 'storing after resuming')
