"""A node run in another process during an in-process replay (terrain_som.ros.replay.split).

A toy node that publishes on its own inputs, on a topic others also take and from its
periodic: what the other callbacks see must be the same, in the same order, whether the
node shares their bus or runs on a LoggingBus whose log a StandIn plays back.
"""

from __future__ import annotations

import pickle

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from terrain_som.ros.bus import LocalBus
from terrain_som.ros.replay.split import LoggingBus, Registration, StandIn

TOPICS = ('/imu', '/odom', '/cloud')


class ToyNode:
    """Takes /imu and /odom, publishes /out every third input and from a 0.5 s periodic."""

    def __init__(self, bus: LocalBus) -> None:
        self.bus, self.n = bus, 0
        bus.subscribe('/imu', self.on_input)
        bus.subscribe('/odom', self.on_input)
        bus.add_periodic(0.5, self.tick)

    def on_input(self, msg) -> None:
        self.n += 1
        if self.n % 3 == 0:
            self.bus.dispatch('/out', ('input', msg))

    def tick(self) -> None:
        if self.n % 2:
            self.bus.dispatch('/out', ('tick', self.n))


def build(bus: LocalBus, seen: list, middle) -> None:
    """Nodes before and after the toy one: a logger of /odom and /out, and a periodic."""
    bus.subscribe('/odom', lambda m: seen.append(('first', m)))
    middle(bus)
    bus.subscribe('/odom', lambda m: seen.append(('last', m)))
    bus.subscribe('/out', lambda m: seen.append(('out', m)))
    bus.add_periodic(0.3, lambda: seen.append(('periodic', bus.now)))


def replay(bus: LocalBus, records, stand_in=None) -> None:
    """What the in-process replay does per record, and its final flush."""
    position = -1
    for position, (topic, t, msg) in enumerate(records):
        if stand_in is not None:
            stand_in.position = position
        bus.tick(t)
        bus.dispatch(topic, msg)
    if stand_in is not None:
        stand_in.position = position + 1
    bus.flush()


records_strategy = st.lists(
    st.tuples(st.sampled_from(TOPICS), st.floats(0.0, 0.4)), min_size=1, max_size=200
)


@settings(max_examples=150, deadline=None)
@given(records_strategy)
def test_a_stand_in_puts_the_outputs_where_the_node_would(steps) -> None:
    t, records = 100.0, []
    for i, (topic, dt) in enumerate(steps):
        t += dt
        records.append((topic, t, f'm{i}'))
    # one process
    together: list = []
    bus = LocalBus()
    build(bus, together, ToyNode)
    replay(bus, records)
    # the toy node in a "child": its inputs only, its outputs logged with their positions
    child = LoggingBus()
    ToyNode(child)
    registration = pickle.loads(pickle.dumps(child.registration()))
    for position, (topic, t, msg) in enumerate(records):
        child.feed(position, topic, msg if topic in registration.inputs else None, t)
    child.finish(len(records))
    events = pickle.loads(pickle.dumps(child.take()))
    # the "parent": everyone else, and a stand-in where the toy node was built
    apart: list = []
    bus = LocalBus()
    stand_ins = []
    build(bus, apart, lambda b: stand_ins.append(StandIn(b, registration)))
    stand_in = stand_ins[0]
    assert stand_in.shared_topics() == ('/odom',)  # /imu is the toy node's alone
    stand_in.add(events)
    replay(bus, [(tp, t, m if tp != '/imu' else None) for tp, t, m in records], stand_in)
    stand_in.check_done()
    assert apart == together
    assert stand_in.published == sum(1 for e in together if e[0] == 'out')


def test_registration_lists_topics_and_periods_and_refuses_two_callbacks() -> None:
    bus = LoggingBus()
    ToyNode(bus)
    assert bus.registration() == Registration(('/imu', '/odom'), (0.5,))
    bus.subscribe('/imu', lambda m: None)
    with pytest.raises(ValueError, match='/imu: 2 callbacks'):
        bus.registration()


def test_outputs_left_over_mean_the_runs_diverged() -> None:
    bus = LocalBus()
    stand_in = StandIn(bus, Registration(('/imu',), ()))
    stand_in.add([(5, ('msg',), '/out', 'late')])
    stand_in.position = 3
    bus.dispatch('/imu', None)  # position 3: nothing of its own
    with pytest.raises(RuntimeError, match=r'1 outputs .* on /out at record 5'):
        stand_in.check_done()
