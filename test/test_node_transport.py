"""The transport of a node (terrain_som.ros.nodes.transport): which one, and the bus's."""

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
