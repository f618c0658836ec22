"""A fleet learns from what its robots stored (issue 24), on the in-process bus.

- each learner publishes every sample it stores on <ns>/terrain_som/samples, equal to its
  trail bit for bit, and again from a seq on <ns>/terrain_som/samples_since;
- the fleet node keeps every robot's samples once: a resent batch is counted as
  duplicates, a gap (the link was down) is filled through samples_since, a restart of
  the fleet loses and repeats nothing; another profile is refused by name, a robot not
  in ``robots`` is ignored with one log line; a costmap node with ``model_topic`` takes
  the fleet's model.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from fleet_walk import Walk, fleet, joined, learner
from std_msgs.msg import Float32MultiArray, UInt64

from terrain_som.ros import topics
from terrain_som.ros.bus import LocalBus
from terrain_som.ros.conversions import data_checksum

pytestmark = pytest.mark.ros


@pytest.fixture
def graph():
    """(bus, context, nodes list): the nodes are closed and destroyed at the end."""
    import rclpy

    context = rclpy.Context()
    rclpy.init(context=context)
    nodes: list = []
    try:
        yield LocalBus(), context, nodes
    finally:
        for n in reversed(nodes):
            n.close()
            n.destroy_node()
        rclpy.shutdown(context=context)


def samples_topic(ns: str) -> str:
    return topics.absolute(topics.SAMPLES, ns)


def held(fleet_node, robot: str) -> tuple[np.ndarray, np.ndarray]:
    """The fleet's samples of ``robot``, in seq order: stamps, X."""
    f = fleet_node.fleet.trail
    stamps, X, who = f.load()
    mine = who == f.robots.index(robot)
    order = np.lexsort((stamps[mine],))  # one robot's stamps rise with its seq
    return stamps[mine][order], X[mine][order]


def test_samples_published_equal_the_trail_and_samples_since_resends(graph, tmp_path, monkeypatch):
    from terrain_som.ros.nodes import learner_node

    bus, context, nodes = graph
    got: list = []
    bus.subscribe(samples_topic('/hexapod1'), got.append)
    nodes.append(node := learner(bus, context, '/hexapod1', tmp_path / 'a'))
    walk = Walk(bus, '/hexapod1', node.params['descriptor'], seed=1)
    walk.cycles(4)
    stamps, X = node.learner.trail()
    assert len(X) >= 60
    seq, s, D = joined(got)
    np.testing.assert_array_equal(seq, np.arange(len(X)))
    np.testing.assert_array_equal(s, stamps)
    np.testing.assert_array_equal(D, X)  # float64 on the wire: the trail bit for bit
    assert {m.header.frame_id for m in got} == {node.params['descriptor']}
    assert node.counters['samples.published'] == len(X)

    # samples_since(7): samples 7.. again, in batches of at most BATCH
    monkeypatch.setattr(learner_node, 'BATCH', 16)
    got.clear()
    bus.dispatch(topics.absolute(topics.SAMPLES_SINCE, '/hexapod1'), UInt64(data=7))
    assert max(m.width for m in got) <= 16 and len(got) == -(-(len(X) - 7) // 16)
    seq, s, D = joined(got)
    np.testing.assert_array_equal(seq, np.arange(7, len(X)))
    np.testing.assert_array_equal(D, X[7:])
    # past the end: the last sample, so that the asker knows it is up to date
    got.clear()
    bus.dispatch(topics.absolute(topics.SAMPLES_SINCE, '/hexapod1'), UInt64(data=10**6))
    seq, _, D = joined(got)
    assert list(seq) == [len(X) - 1]
    np.testing.assert_array_equal(D, X[-1:])


def test_a_listening_fleet_changes_nothing_of_the_learner(graph, tmp_path):
    """The same walk with and without a fleet: the same trail and model, bit for bit."""
    bus, context, nodes = graph
    alone, listened = LocalBus(), bus
    a = learner(alone, context, '/hexapod1', tmp_path / 'alone', min_samples=30, epochs=10)
    b = learner(listened, context, '/hexapod1', tmp_path / 'listened', min_samples=30, epochs=10)
    nodes += [a, b]
    nodes.append(fleet(listened, context, ['/hexapod1'], tmp_path / 'fleet'))
    for bus_, node in ((alone, a), (listened, b)):
        Walk(bus_, '/hexapod1', node.params['descriptor'], seed=2).cycles(4)
        node.learner.wait_for_refit()
    np.testing.assert_array_equal(a.learner.trail()[1], b.learner.trail()[1])
    assert a.learner.base == b.learner.base > 0
    np.testing.assert_array_equal(a.learner.model.raw_prototypes, b.learner.model.raw_prototypes)
    assert nodes[-1].fleet.n_samples == b.learner.n_samples


def test_fleet_keeps_every_sample_once_through_resends_gaps_and_restarts(
    graph, tmp_path, monkeypatch
):
    import terrain_som.ros.nodes.fleet_node as fleet_node

    monkeypatch.setattr(fleet_node, 'POLL_S', 1e9)  # the gap path here, not the poll's
    bus, context, nodes = graph
    robots = ('/hexapod1', '/hexapod2')
    learners = [learner(bus, context, r, tmp_path / r.strip('/')) for r in robots]
    nodes += learners
    profile = learners[0].params['descriptor']
    walks = [Walk(bus, r, profile, seed=3 + i, y=2.0 * i) for i, r in enumerate(robots)]
    walks[0].cycles(2)  # before the fleet starts: it asks samples_since(0) at activation
    resent: list = []
    bus.subscribe(samples_topic('/hexapod2'), resent.append)
    nodes.append(f := fleet(bus, context, robots, tmp_path / 'fleet'))
    assert f.fleet.trail.counts()['/hexapod1'] == learners[0].learner.n_samples > 0
    walks[0].cycles(1)
    walks[1].cycles(2)

    # a batch delivered again: counted as duplicates, stored once
    before = f.fleet.trail.counts()
    bus.dispatch(samples_topic('/hexapod2'), resent[-1])
    assert f.fleet.trail.counts() == before
    assert f.counters['samples.duplicates'] == resent[-1].width

    # robot 2's link down for two cycles: the next batch shows the gap, samples_since fills it
    callbacks = bus.callbacks[samples_topic('/hexapod2')]
    bus.callbacks[samples_topic('/hexapod2')] = [c for c in callbacks if c == resent.append]
    walks[1].cycles(2)
    assert f.fleet.trail.counts()['/hexapod2'] < learners[1].learner.n_samples
    bus.callbacks[samples_topic('/hexapod2')] = callbacks
    walks[1].cycles(1)
    assert f.counters['samples.gaps'] >= 1
    for r, ln in zip(robots, learners):
        stamps, X = ln.learner.trail()
        np.testing.assert_array_equal(held(f, r)[1], X)
        np.testing.assert_array_equal(held(f, r)[0], stamps)

    # the fleet restarts (its trail is durable) while robot 1 walks on
    nodes.remove(f)
    f.close()
    f.destroy_node()
    n1 = learners[0].learner.n_samples
    walks[0].cycles(1)
    nodes.append(f := fleet(bus, context, robots, tmp_path / 'fleet'))
    assert f.fleet.trail.counts() == {r: ln.learner.n_samples for r, ln in zip(robots, learners)}
    # asked at activation: robot 1 sent what it stored meanwhile, robot 2 its last sample
    assert f.counters['samples.stored'] == learners[0].learner.n_samples - n1 > 0
    assert f.counters['samples.duplicates'] == 1
    total = sum(ln.learner.n_samples for ln in learners)
    assert f.fleet.n_samples == total and f.fleet.model_info()['fleet'] == f.fleet.trail.counts()

    # the fleet's model is published in /fleet with model_info, as the learner's
    models: list = []
    bus.subscribe(topics.absolute(topics.MODEL, topics.FLEET_NAMESPACE), models.append)
    walks[1].cycles(1)
    assert models and models[-1].layout.dim[2].size == learners[0].learner.profile.dim
    assert f.fleet.model_info()['refit_point'] >= 40


def test_another_profile_is_refused_by_name_and_an_unknown_robot_ignored(graph, tmp_path):
    import time

    bus, context, nodes = graph
    nodes.append(paper := learner(bus, context, '/hexapod3', tmp_path / 'p', descriptor='paper'))
    nodes.append(f := fleet(bus, context, ['/hexapod1', '/hexapod3'], tmp_path / 'fleet'))
    assert f.params['descriptor'] == 'extended'
    warnings: list[str] = []
    f.monitor.warn = warnings.append
    lines: list[str] = []
    logger = f.get_logger()
    f.get_logger = lambda: type('L', (), {'info': lines.append, 'warning': logger.warning})()
    sent: list = []
    bus.subscribe(samples_topic('/hexapod3'), sent.append)
    Walk(bus, '/hexapod3', 'paper', seed=5).cycles(3)
    assert paper.learner.n_samples > 0 and len(sent) >= 2
    assert f.fleet.n_samples == 0
    assert f.counters['samples.other_profile'] == len(sent)  # every batch refused ...
    assert len(warnings) == 1  # ... with one throttled warning naming the robot and both
    assert '/hexapod3' in warnings[0] and "'paper'" in warnings[0] and "'extended'" in warnings[0]

    # a robot not in robots: seen on the graph, logged once, never stored
    nodes.append(other := learner(bus, context, '/hexapod9', tmp_path / 'u'))
    Walk(bus, '/hexapod9', other.params['descriptor'], seed=6).cycles(2)
    assert other.learner.n_samples > 0
    end = time.monotonic() + 20.0
    while '/hexapod9' not in f.unknown_robots and time.monotonic() < end:
        f.scan_robots()
        time.sleep(0.05)
    assert f.scan_robots() == [] and f.unknown_robots == {'/hexapod9'}
    assert f.counters['robots.unknown'] == 1
    assert [m for m in lines if '/hexapod9' in m] == [
        '/hexapod9: publishes /hexapod9/terrain_som/samples but is not in robots '
        '(/hexapod1, /hexapod3): ignored'
    ]
    assert '/hexapod9' not in f.fleet.trail.counts() and f.fleet.n_samples == 0


def test_costmap_takes_the_fleet_model_with_model_topic(graph, tmp_path):
    from terrain_som.ros.nodes.costmap_node import CostmapNode
    from terrain_som.ros.params import load_defaults

    bus, context, nodes = graph
    assert load_defaults('costmap_node')['model_topic'] == topics.MODEL
    from rclpy.parameter import Parameter

    fleet_model = topics.absolute(topics.MODEL, topics.FLEET_NAMESPACE)
    over = [Parameter('model_topic', value=fleet_model)]
    nodes.append(ln := learner(bus, context, '/hexapod1', tmp_path / 'a', min_samples=30))
    nodes.append(own := CostmapNode(bus=bus, context=context, namespace='/hexapod1'))
    nodes.append(
        shared := CostmapNode(
            bus=bus, context=context, namespace='/hexapod2', parameter_overrides=over
        )
    )
    nodes.append(fleet(bus, context, ['/hexapod1'], tmp_path / 'fleet'))
    theirs: dict[str, list] = {fleet_model: [], topics.absolute(topics.MODEL, '/hexapod1'): []}
    for t, box in theirs.items():
        bus.subscribe(t, box.append)
    Walk(bus, '/hexapod1', ln.params['descriptor'], seed=7).cycles(4)
    assert theirs[fleet_model] and theirs[topics.absolute(topics.MODEL, '/hexapod1')]
    assert shared.counters['model.accepted'] == len(theirs[fleet_model])
    assert shared.counters['model_info.accepted'] == len(theirs[fleet_model])
    assert own.counters['model.accepted'] == len(
        theirs[topics.absolute(topics.MODEL, '/hexapod1')]
    )
    assert data_checksum(theirs[fleet_model][-1]) != data_checksum(
        theirs[topics.absolute(topics.MODEL, '/hexapod1')][-1]
    )
    assert isinstance(theirs[fleet_model][-1], Float32MultiArray)


def test_fleet_command_refuses_bad_robots_by_name(tmp_path):
    import subprocess
    import sys

    from terrain_som.ros.params import validate

    assert validate('fleet_node', {'robots': ['/hexapod1', 'hexapod2']}) == []
    assert 'twice' in validate('fleet_node', {'robots': ['/hexapod1', 'hexapod1/']})[0]
    assert 'non-empty' in validate('fleet_node', {'robots': []})[0]
    assert 'not a ROS namespace' in validate('fleet_node', {'robots': ['/hexa-pod']})[0]
    r = subprocess.run(
        [sys.executable, '-m', 'terrain_som', 'fleet', '--robots', '/hexapod1', '/hexapod1']
        + ['--state-dir', str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "names a robot twice: ['/hexapod1', '/hexapod1']" in r.stderr


def test_a_second_fleet_on_the_same_trail_does_not_start(graph, tmp_path):
    from terrain_som.ros.nodes.base import NodeStartError

    bus, context, nodes = graph
    nodes.append(fleet(bus, context, ['/hexapod1'], tmp_path / 'fleet'))
    with pytest.raises(NodeStartError, match='locked by another process'):
        fleet(bus, context, ['/hexapod1'], tmp_path / 'fleet')


@pytest.mark.parametrize('period', [0.0, 30.0])
def test_fleet_model_published_at_most_once_a_model_period(graph, tmp_path, period):
    bus, context, nodes = graph
    nodes.append(learner(bus, context, '/hexapod1', tmp_path / 'a'))
    nodes.append(fn := fleet(bus, context, ['/hexapod1'], tmp_path / 'fleet', model_period=period))
    when: list[float] = []
    infos: list[dict] = []
    model = topics.absolute(topics.MODEL, topics.FLEET_NAMESPACE)
    bus.subscribe(model, lambda m: when.append(bus.now))
    bus.subscribe(model + '_info', lambda m: infos.append(json.loads(m.data)))
    walk = Walk(bus, '/hexapod1', fn.params['descriptor'], seed=3)
    walk.cycles(12)  # 120 s of bag time, a batch of samples every 10 s
    batches_taken = fn.counters['samples.accepted']
    if period == 0.0:  # every change: each batch after the first fit
        assert len(when) >= batches_taken - 3 >= 8
    else:
        assert 2 <= len(when) <= 120 / period + 1
        assert np.all(np.diff(when) >= period - 1e-6)  # [s] of bag time
    # the newest model waits at most a period, then goes out (the 0.5 s periodic)
    if period:
        assert infos[-1]['version'] < fn.fleet.version
    bus.tick(bus.now + period + 1.0)
    assert infos[-1]['version'] == fn.fleet.version


def test_a_lost_last_batch_is_found_by_the_poll(graph, tmp_path):
    """The link drops as the robot stores its last cycle: no later batch shows the gap."""
    from terrain_som.ros.nodes.fleet_node import POLL_S

    bus, context, nodes = graph
    nodes.append(ln := learner(bus, context, '/hexapod1', tmp_path / 'a'))
    nodes.append(f := fleet(bus, context, ['/hexapod1'], tmp_path / 'fleet'))
    walk = Walk(bus, '/hexapod1', ln.params['descriptor'], seed=5)
    walk.cycles(3)
    topic = samples_topic('/hexapod1')
    callbacks = bus.callbacks[topic]
    bus.callbacks[topic] = []  # the link down for the last cycle, then the robot stops
    walk.cycles(1)
    bus.callbacks[topic] = callbacks
    n = ln.learner.n_samples
    assert f.fleet.trail.counts()['/hexapod1'] < n
    assert f.counters['samples_since.polled'] == 0  # it was talking until the cut
    bus.tick(bus.now + POLL_S + 2.0)  # quiet for a poll period: asked from where it is
    assert f.counters['samples_since.polled'] == 1
    assert f.fleet.trail.counts()['/hexapod1'] == n
    np.testing.assert_array_equal(held(f, '/hexapod1')[1], ln.learner.trail()[1])
