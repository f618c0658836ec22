"""The transport of a node (terrain_som.ros.nodes.transport): which one, and the bus's."""

import itertools

from hypothesis import given, settings
from hypothesis import strategies as st

from terrain_som.ros.bus import BusPublisher, LocalBus
from terrain_som.ros.nodes.transport import (
    BusTransport,
    DdsTransport,
    Periodic,
    Subscription,
    transport_for,
)


class FakeNode:
    """What a transport asks of its node, without rclpy."""

    def __init__(self):
        self.timers = []

    def resolve_topic_name(self, topic):
        return topic if topic.startswith('/') else '/ns/' + topic

    def create_timer(self, period, callback, clock=None):
        self.timers.append((period, callback, clock))
        return len(self.timers)


class FakePublisher:
    is_activated = True

    def __init__(self):
        self.sent = []

    def publish(self, msg):
        self.sent.append(msg)


def test_transport_for_chooses_the_bus_when_given_and_dds_otherwise():
    node, bus = FakeNode(), LocalBus()
    assert isinstance(transport_for(node, None), DdsTransport)
    chosen = transport_for(node, bus)
    assert isinstance(chosen, BusTransport) and chosen.bus is bus
    assert DdsTransport.serialized and not BusTransport.serialized


def test_bus_transport_subscribes_ticks_retimes_and_stops():
    node, bus = FakeNode(), LocalBus()
    t = BusTransport(node, bus)
    got, ticks = [], []
    sub = Subscription(object, 'odom', got.append, None, 'odom')
    per = Periodic(0.5, lambda: ticks.append(1), 'publish_rate')
    t.start([sub], [per])
    bus.dispatch('/ns/odom', 'm1')
    assert got == ['m1'] and sub.handle is True
    assert t.rate(per) == 2.0
    per.period = 0.25
    t.retime(per)
    assert t.rate(per) == 4.0
    for now in (0.0, 0.25, 0.5):
        bus.tick(now)
    assert len(ticks) == 2
    t.stop([sub], [per])
    bus.dispatch('/ns/odom', 'm2')
    assert got == ['m1'] and sub.handle is None and per.handle is None and not bus.periodic


def test_bus_publisher_feeds_the_bus_with_the_resolved_topic():
    node, bus = FakeNode(), LocalBus()
    got = []
    bus.subscribe('/ns/features', got.append)
    pub = BusTransport(node, bus).publisher(FakePublisher(), 'features')
    assert isinstance(pub, BusPublisher)
    pub.publish('f')
    assert got == ['f'] and pub.sent == ['f']
    plain = FakePublisher()
    assert DdsTransport(node).publisher(plain, 'features') is plain


def test_dds_transport_makes_timers_on_the_requested_clock():
    node = FakeNode()
    t = DdsTransport(node)
    t.start([], [Periodic(0.5, print, None), Periodic(0.1, print, None, steady=True)])
    (p1, _, c1), (p2, _, c2) = node.timers
    assert (p1, c1) == (0.5, None) and p2 == 0.1 and c2 is not None  # the steady clock
    assert t.qos_timer is None  # no adaptive subscription: no QoS polling


def _naive_ticks(periods, times):
    """The bus's firing rule checked entry by entry at every tick (no shortcut)."""
    entries = [[p, k, None] for k, p in enumerate(periods)]
    fired = []
    for i, now in enumerate(times):
        for e in entries:
            period, k, due = e
            if due is None or now >= due or now < due - 2 * period:
                e[2] = now + period
                if due is not None:
                    fired.append((i, k))
    return fired


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.sampled_from([0.05, 0.1, 0.5, 1.0, 2.0, 5.0]), min_size=1, max_size=5),
    st.lists(
        st.one_of(st.floats(0.0, 0.3), st.floats(-30.0, -0.01), st.floats(5.0, 50.0)),
        min_size=1,
        max_size=300,
    ),
)
def test_bus_tick_fires_as_the_entry_by_entry_rule(periods, steps) -> None:
    """Ticks between due times are skipped, yet every firing, jumps back included, is kept."""
    times = list(itertools.accumulate(steps, initial=1.7e9))
    bus, fired, position = LocalBus(), [], [0]
    for k, period in enumerate(periods):
        bus.add_periodic(period, lambda k=k: fired.append((position[0], k)))
    for i, now in enumerate(times):
        position[0] = i
        bus.tick(now)
    assert fired == _naive_ticks(periods, times)
    assert bus.now == times[-1]


def test_bus_tick_sees_a_periodic_added_or_retimed_between_ticks() -> None:
    bus, fired = LocalBus(), []
    bus.add_periodic(10.0, lambda: fired.append('slow'))
    for t in (0.0, 1.0, 2.0):
        bus.tick(t)
    fast = bus.add_periodic(1.0, lambda: fired.append('fast'))
    for t in (3.0, 4.0, 5.0):
        bus.tick(t)
    assert fired == ['fast', 'fast']
    bus.set_period(fast, 0.25)  # the next firing (due at 6.0) comes first
    for t in (5.5, 6.0, 6.25, 6.5):
        bus.tick(t)
    assert fired == ['fast', 'fast', 'fast', 'fast', 'fast']


def test_has_readers_counts_dds_readers_and_bus_callbacks() -> None:
    """A costly output (the legend's markers) is built only for a reader (DDS or the bus)."""
    bus = LocalBus()
    transport = BusTransport(FakeNode(), bus)
    dds = FakePublisher()
    dds.get_subscription_count = lambda: 0
    pub = transport.publisher(dds, 'terrain_som/legend')
    assert not transport.has_readers(pub)
    bus.subscribe('/ns/terrain_som/legend', lambda m: None)
    assert transport.has_readers(pub)
    other = transport.publisher(FakePublisher(), 'terrain_som/other')
    other.publisher.get_subscription_count = lambda: 2  # a DDS reader, nobody on the bus
    assert transport.has_readers(other)


def test_an_external_topic_comes_over_dds_and_waits_in_the_inbox_for_drain() -> None:
    """A bus's external topic (the fleet's model): a DDS subscription, not a bus callback."""

    class DdsNode(FakeNode):
        def __init__(self):
            super().__init__()
            self.subscriptions, self.destroyed = [], []

        def create_subscription(self, msg_type, topic, callback, qos):
            self.subscriptions.append((msg_type, topic, callback, qos))
            return len(self.subscriptions)

        def destroy_subscription(self, handle):
            self.destroyed.append(handle)

    bus = LocalBus(external=['/fleet/model'])
    node = DdsNode()
    transport = BusTransport(node, bus)
    got = []
    subs = [
        Subscription(str, '/fleet/model', lambda m: got.append(('fleet', m)), 'qos', 'model'),
        Subscription(str, 'odom', lambda m: got.append(('odom', m)), 'qos', 'odom'),
    ]
    transport.start(subs, [])
    assert [s[1] for s in node.subscriptions] == ['/fleet/model']  # only the external one
    assert bus.is_external('/fleet/model') and not bus.is_external('/ns/odom')
    bus.dispatch('/fleet/model', 'from the bus')  # a node of this process: not taken
    assert got == []
    dds_callback = node.subscriptions[0][2]
    dds_callback('m1')  # DDS, from the executor's thread
    dds_callback('m2')
    bus.dispatch('/ns/odom', 'o1')
    assert got == [('odom', 'o1')] and len(bus.inbox) == 2  # waits for the replay
    assert bus.drain() == 2 and bus.drain() == 0
    assert got == [('odom', 'o1'), ('fleet', 'm1'), ('fleet', 'm2')]
    transport.stop(subs, [])
    assert node.destroyed == [1] and subs[0].handle is None and subs[1].handle is None
    bus.dispatch('/ns/odom', 'o2')
    assert len(got) == 3
