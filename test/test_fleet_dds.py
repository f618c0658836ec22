"""Over DDS: two namespaced learners feed a fleet node; it ends with every sample once.

The learners store samples before the fleet has matched (lost on the volatile topic), while
it runs, and while it is deactivated (the link down): samples_since, asked at activation
and again until answered, brings each robot's part back, and the fleet's trail equals each
robot's own, bit for bit.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from rclpy.parameter import Parameter
from std_msgs.msg import Float32MultiArray

from terrain_som.ros import topics

pytestmark = pytest.mark.ros

ROBOTS = ('/hexapod1', '/hexapod2')


def wait_for(predicate, timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return
        time.sleep(0.02)
    raise AssertionError(f'timed out after {timeout} s waiting for {what}')


def store(node, rng, n: int) -> None:
    """The learner stores n samples (as a paired gait cycle would) and shares them."""
    ln = node.learner
    stamps = np.full(n, 100.0 + 10.0 * ln.n_samples)
    ln.add_descriptors(stamps, rng.uniform(0.0, 1.0, (n, ln.profile.dim)))
    node.share_samples()


def test_two_namespaced_learners_feed_a_fleet_over_dds(tmp_path):
    import rclpy

    from terrain_som.ros.compose import executor_for
    from terrain_som.ros.nodes.fleet_node import FleetNode
    from terrain_som.ros.nodes.learner_node import LearnerNode

    context = rclpy.Context()
    rclpy.init(context=context)
    rng = np.random.default_rng(0)
    nodes = []
    stop = threading.Event()
    spinner = None
    try:
        for r in ROBOTS:
            over = [Parameter('state_dir', value=str(tmp_path / r.strip('/')))]
            over.append(Parameter('min_samples', value=10**6))
            nodes.append(LearnerNode(context=context, namespace=r, parameter_overrides=over))
        learners = list(nodes)
        store(learners[0], rng, 30)  # no fleet yet: nobody gets these
        fleet_params = {'robots': list(ROBOTS), 'state_dir': str(tmp_path / 'fleet')}
        fleet_params.update(min_samples=40, retrain_every=40, epochs=10, rows=4, cols=4)
        over = [Parameter(k, value=v) for k, v in fleet_params.items()]
        nodes.append(fleet := FleetNode(context=context, parameter_overrides=over))
        nodes.append(probe := rclpy.create_node('fleet_probe', context=context))
        models: list = []
        probe.create_subscription(
            Float32MultiArray,
            topics.absolute(topics.MODEL, topics.FLEET_NAMESPACE),
            models.append,
            topics.latched_qos(),
        )
        executor = executor_for(1, context=context)
        for n in nodes:
            executor.add_node(n)
        spinner = threading.Thread(
            target=lambda: [executor.spin_once(0.05) for _ in iter(stop.is_set, True)],
            daemon=True,
        )
        spinner.start()

        def matched() -> bool:
            return all(
                ln.samples_pub.get_subscription_count() >= 1
                and fleet.ask_pubs[r].get_subscription_count() >= 1
                for r, ln in zip(ROBOTS, learners)
            )

        def caught_up() -> bool:
            counts = fleet.fleet.trail.counts()
            total = sum(ln.learner.n_samples for ln in learners)
            return fleet.counters['samples.stored'] == total and all(
                counts[r] == ln.learner.n_samples for r, ln in zip(ROBOTS, learners)
            )  # the counter last: it counts a batch once the fleet has learned it

        wait_for(matched, 30, 'the samples and samples_since topics to match')
        wait_for(caught_up, 30, 'the samples stored before the fleet matched')
        for _ in range(3):  # live, while the fleet listens
            for ln in learners:
                store(ln, rng, 20)
        wait_for(caught_up, 30, 'the live samples')

        # the link down: the fleet inactive while robot 2 stores on; back up, it catches up
        fleet.trigger_deactivate()
        store(learners[1], rng, 25)
        store(learners[1], rng, 25)
        assert not caught_up()
        fleet.trigger_activate()
        wait_for(caught_up, 30, 'the samples stored while the link was down')
        total = sum(ln.learner.n_samples for ln in learners)
        assert fleet.fleet.n_samples == total == fleet.counters['samples.stored']
        stamps, X, who = fleet.fleet.trail.load()
        for i, ln in enumerate(learners):
            mine = np.flatnonzero(who == i)
            own_stamps, own = ln.learner.trail()
            order = np.argsort(stamps[mine], kind='stable')
            np.testing.assert_array_equal(X[mine][order], own)
            np.testing.assert_array_equal(stamps[mine][order], own_stamps)
        wait_for(lambda: fleet.counters['model.published'] > 0 and models, 30, 'the fleet model')
        assert models[-1].layout.dim[2].size == learners[0].learner.profile.dim
    finally:
        stop.set()
        if spinner is not None:
            spinner.join(timeout=10.0)
        for n in reversed(nodes):
            getattr(n, 'close', lambda: None)()
            n.destroy_node()
        rclpy.shutdown(context=context)
