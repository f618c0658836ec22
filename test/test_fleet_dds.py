"""Over DDS: two namespaced learners feed a fleet; it ends with every sample once.

- in one process: the learners store samples before the fleet has matched (lost on the
  volatile topic), while it runs, and while it is deactivated (the link down);
- the fleet as ``terrain_som fleet`` in its own process, SIGKILLed mid-walk and started
  again while one robot is cut off (its learner inactive: nothing sent, nothing answered).
samples_since, asked at activation and again until answered, brings each robot's part
back: the fleet's trail equals each robot's own, bit for bit.
"""

from __future__ import annotations

import contextlib
import json
import signal
import threading

import numpy as np
import pytest
from rclpy.parameter import Parameter
from rosgraph import RosGraph
from runproc import run_output, start_run, stop_run
from std_msgs.msg import Float32MultiArray, String

from terrain_som.ros import topics

pytestmark = pytest.mark.ros

ROBOTS = ('/hexapod1', '/hexapod2')


wait_for = RosGraph.wait_for  # (predicate, timeout [s], what)


#: The length of a gait cycle [s]: each store() is one, 10 s of bag time after the last.
CYCLE_S = 10.0


def store(node, rng, n: int) -> None:
    """The learner stores n samples (as a paired gait cycle would) and shares them."""
    ln = node.learner
    before = ln.trail()[0]
    stamps = np.full(n, before[-1] + CYCLE_S if len(before) else 100.0)
    ln.add_descriptors(stamps, rng.uniform(0.0, 1.0, (n, ln.profile.dim)))
    node.share_samples()


def same_samples(stamps, X, who, learners) -> None:
    """The fleet's trail (load()) holds each learner's trail once, bit for bit."""
    assert len(stamps) == sum(ln.learner.n_samples for ln in learners)
    for i, ln in enumerate(learners):
        mine = np.flatnonzero(who == i)
        own_stamps, own = ln.learner.trail()
        order = np.argsort(stamps[mine], kind='stable')
        np.testing.assert_array_equal(X[mine][order], own)
        np.testing.assert_array_equal(stamps[mine][order], own_stamps)


@contextlib.contextmanager
def graph(tmp_path, extra=lambda context: []):
    """(learners, extra nodes, probe): two namespaced learners spun in a thread.

    ``extra(context)`` makes more nodes to spin (the fleet); all are destroyed at the end.
    """
    import rclpy

    from terrain_som.ros.compose import executor_for, spin
    from terrain_som.ros.nodes.learner_node import LearnerNode

    context = rclpy.Context()
    rclpy.init(context=context)
    nodes: list = []
    stop = threading.Event()
    spinner = None
    try:
        for r in ROBOTS:
            over = [Parameter('state_dir', value=str(tmp_path / r.strip('/')))]
            over.append(Parameter('min_samples', value=10**6))
            nodes.append(LearnerNode(context=context, namespace=r, parameter_overrides=over))
        learners = list(nodes)
        nodes += extra(context)
        nodes.append(probe := rclpy.create_node('fleet_probe', context=context))
        executor = executor_for(1, context=context)
        for n in nodes:
            executor.add_node(n)
        spinner = threading.Thread(target=spin, args=(executor, context, stop), daemon=True)
        spinner.start()
        yield learners, nodes[len(learners) : -1], probe
    finally:
        stop.set()
        if spinner is not None:
            spinner.join(timeout=10.0)
        for n in reversed(nodes):
            getattr(n, 'close', lambda: None)()
            n.destroy_node()
        rclpy.shutdown(context=context)


def test_two_namespaced_learners_feed_a_fleet_over_dds(tmp_path):
    from terrain_som.ros.nodes.base import SUCCESS
    from terrain_som.ros.nodes.fleet_node import FleetNode

    rng = np.random.default_rng(0)
    fleet_params = {'robots': list(ROBOTS), 'state_dir': str(tmp_path / 'fleet')}
    fleet_params.update(min_samples=40, retrain_every=40, epochs=10, rows=4, cols=4)
    over = [Parameter(k, value=v) for k, v in fleet_params.items()]
    # the fleet starts inactive: the learners store before it listens
    over.append(Parameter('autostart', value=False))

    def make_fleet(context) -> list:
        return [FleetNode(context=context, parameter_overrides=over)]

    with graph(tmp_path, make_fleet) as (learners, (fleet,), probe):
        store(learners[0], rng, 30)  # no fleet yet: nobody gets these
        assert fleet.trigger_configure() == SUCCESS and fleet.trigger_activate() == SUCCESS
        models: list = []
        probe.create_subscription(
            Float32MultiArray,
            topics.absolute(topics.MODEL, topics.FLEET_NAMESPACE),
            models.append,
            topics.latched_qos(),
        )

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
        same_samples(*fleet.fleet.trail.load(), learners)
        wait_for(lambda: fleet.counters['model.published'] > 0 and models, 30, 'the fleet model')
        assert models[-1].layout.dim[2].size == learners[0].learner.profile.dim


@pytest.mark.timeout(300)
def test_fleet_process_sigkilled_and_a_robot_cut_off_loses_nothing(tmp_path):
    from terrain_som.core.learning.fleet import FleetTrail

    rng = np.random.default_rng(1)
    state = tmp_path / 'fleet'
    cmd = ['--robots', *ROBOTS, '--state-dir', str(state), '--ros-args']
    cmd += ['-p', 'min_samples:=1000000']  # no refits: this is about the trail

    with graph(tmp_path) as (learners, _, probe):
        infos: list = []
        probe.create_subscription(
            String,
            topics.absolute(topics.MODEL_INFO, topics.FLEET_NAMESPACE),
            lambda m: infos.append(json.loads(m.data)),
            topics.latched_qos(),
        )

        def matched() -> bool:
            return all(ln.samples_pub.get_subscription_count() >= 1 for ln in learners)

        def fleet_holds(counts: dict) -> bool:
            return bool(infos) and infos[-1]['fleet'] == counts

        proc = start_run(*cmd, command='fleet')
        try:
            wait_for(matched, 60, 'the fleet process to subscribe')
            for _ in range(3):
                for ln in learners:
                    store(ln, rng, 20)
            wait_for(lambda: fleet_holds({r: 60 for r in ROBOTS}), 60, 'the first samples')
            for ln in learners:  # mid-walk: one batch in flight as the fleet dies
                store(ln, rng, 20)
            proc.send_signal(signal.SIGKILL)
            proc.wait(timeout=30)
            for ln in learners:
                store(ln, rng, 20)  # nobody listens
            # robot 2 cut off for 60 s of bag time (six gait cycles): it sends nothing and
            # answers nothing; robot 1 walks on
            learners[1].trigger_deactivate()
            cut_from = learners[1].learner.trail()[0][-1]
            for _ in range(6):
                store(learners[1], rng, 20)
            assert learners[1].learner.trail()[0][-1] - cut_from == 60.0
            infos.clear()
            proc = start_run(*cmd, command='fleet')
            store(learners[0], rng, 20)  # the dead reader may still match: samples_since
            n1 = learners[0].learner.n_samples
            wait_for(lambda: infos and infos[-1]['fleet']['/hexapod1'] == n1, 60, 'robot 1')
            assert infos[-1]['fleet']['/hexapod2'] < learners[1].learner.n_samples
            learners[1].trigger_activate()  # the link back: the fleet's asks are answered
            counts = {r: ln.learner.n_samples for r, ln in zip(ROBOTS, learners)}
            wait_for(lambda: fleet_holds(counts), 60, 'robot 2 to be caught up')
            rc, _, err = stop_run(proc)
            assert rc == 0, err[-2000:]
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        assert 'Traceback' not in run_output(proc)[1]
        with FleetTrail(state, ROBOTS, learners[0].learner.profile.dim) as trail:
            same_samples(*trail.load(), learners)
