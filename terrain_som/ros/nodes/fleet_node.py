"""fleet_node: one model learned from the samples of several namespaced robots (issue 24).

Subscribes <robot>/terrain_som/samples of every robot of ``robots``, keeps them once in a
durable fleet trail (:class:`terrain_som.core.learning.fleet_learner.FleetLearner`), asks
<robot>/terrain_som/samples_since for what it lacks (at start, on a gap, until answered)
and publishes, transient local, in its namespace (/fleet by default) terrain_som/model,
model_info, umatrix and umatrix_types as the learner node does.  Another descriptor
profile is refused by name; robots not in ``robots`` are logged once.  docs/design/fleet.md.
"""

from __future__ import annotations

import functools
import logging
import os
import time

from sensor_msgs.msg import PointCloud2
from std_msgs.msg import UInt64

from terrain_som.core.learning.fleet_learner import FleetLearner
from terrain_som.core.som.settings import SomSettings
from terrain_som.ros import topics
from terrain_som.ros.conversions import ConversionError
from terrain_som.ros.nodes.base import TerrainSomNode, run_node
from terrain_som.ros.nodes.health import OK, WARN
from terrain_som.ros.nodes.learner_node import ModelOutputs, RosLogHandler
from terrain_som.ros.samples import decode_samples

#: The fleet core's Python logger: its records (refits) go to this node's ROS log only.
CORE_LOGGER = 'terrain_som.core.learning.fleet_learner'
#: Seconds (steady clock) after which an unanswered samples_since is asked again, and
#: between two looks at the graph for robots not in ``robots``.
ASK_S = 2.0
#: Seconds (node clock: bag time under a local bus) between two asks of a robot that
#: seems up to date: a lost last batch (the link dropped as the robot stopped) shows no
#: gap, since no later batch comes; the poll finds it.
POLL_S = 30.0


def robot_of(topic: str) -> str:
    """Return the namespace of a samples topic: '/hexapod1/terrain_som/samples' -> '/hexapod1'."""
    ns = topic[: -len(topics.SAMPLES)].rstrip('/')
    return ns or '/'


class FleetNode(TerrainSomNode):
    """The fleet learner: every robot's stored samples, each once, one shared model."""

    NODE_NAME = 'fleet_node'

    def __init__(self, bus=None, **kwargs) -> None:
        kwargs.setdefault('namespace', topics.FLEET_NAMESPACE)
        super().__init__(bus, **kwargs)

    def setup(self) -> None:
        p = self.params
        self.robots = tuple('/' + r.strip('/') for r in p['robots'])
        state_dir = os.path.expanduser(p['state_dir'])
        self._log_handler = RosLogHandler(self.get_logger())
        core = logging.getLogger(CORE_LOGGER)
        core.addHandler(self._log_handler)
        core.setLevel(logging.INFO)
        core.propagate = False  # not also under a learner node's name in the same process
        self.fleet = FleetLearner(
            state_dir,
            self.robots,
            SomSettings.from_mapping(p),
            p['descriptor'],
            background=self.bus is None,  # in-process: refits inline, the same each run
        )
        self.get_logger().info(
            f'fleet of {", ".join(self.robots)} in {state_dir}: '
            f'{self.fleet.trail.counts()} samples held'
        )
        self._published_version = -1
        self._published_at = -float('inf')  # transport time [s] of the last publication
        self._asked: dict[str, float] = {}  # robot -> steady time of the unanswered ask
        self._polled: dict[str, float] = {}  # robot -> node time [s] of the last ask
        self.unknown_robots: set[str] = set()  # on the graph, not in robots (logged once)
        self.outputs = ModelOutputs(self)
        self.ask_pubs = {
            r: self.publisher(
                UInt64, topics.absolute(topics.SAMPLES_SINCE, r), topics.reliable_qos()
            )
            for r in self.robots
        }
        for r in self.robots:
            self.subscribe(
                PointCloud2,
                topics.absolute(topics.SAMPLES, r),
                functools.partial(self.on_samples, r),
                topics.samples_qos(),
                name='samples',
            )
        self.periodic(0.5, self.publish_model)
        self.periodic(ASK_S, self.follow_up, steady=True)
        self.set_status(WARN, 'waiting for samples')

    def activated(self) -> None:
        for r in self.robots:
            self.ask(r, self.fleet.trail.next_seq(r))
        self.publish_model(force=True)

    def teardown(self) -> None:
        fleet = getattr(self, 'fleet', None)  # None: setup failed before it was made
        if fleet is not None:
            fleet.close()
        core = logging.getLogger(CORE_LOGGER)
        core.removeHandler(self._log_handler)
        core.propagate = not core.handlers

    # -- samples in --------------------------------------------------------------------
    def on_samples(self, robot: str, msg: PointCloud2) -> None:
        """Take a batch of ``robot``'s samples: new ones stored and learned, a gap asked for."""
        try:
            batch = decode_samples(msg)
        except (ConversionError, ValueError) as exc:
            self.warn_throttled('samples.malformed', f'{robot}: samples dropped: {exc}')
            return
        mine = self.fleet.profile.name
        if batch.profile != mine:
            self.warn_throttled(
                f'samples.other_profile.{robot.strip("/")}',
                f'{robot}: samples of descriptor profile {batch.profile!r} refused: the fleet '
                f'learns {mine!r} (parameter descriptor)',
            )
            self.counters['samples.other_profile'] += 1
            return
        self.accept('samples')
        offer = self.fleet.offer(robot, batch.first_seq, batch.stamps, batch.X)
        self.counters['samples.stored'] += offer.accepted
        self.counters['samples.duplicates'] += offer.duplicates
        if offer.missing_from is not None:
            self.counters['samples.gaps'] += 1
            self.ask(robot, offer.missing_from)
        else:
            self._asked.pop(robot, None)  # answered: the fleet holds this robot's sequence
            self._polled[robot] = self.transport.now()  # it is talking: no poll needed
        if offer.accepted:
            self.publish_model()

    def ask(self, robot: str, seq: int) -> None:
        """Publish samples_since(seq) to ``robot`` (again every ASK_S s until answered)."""
        self._asked[robot] = time.monotonic()  # before: a local bus answers at once
        self._polled[robot] = self.transport.now()
        self.counters['samples_since.asked'] += 1
        self.ask_pubs[robot].publish(UInt64(data=int(seq)))

    def follow_up(self) -> None:
        """Ask again where no answer came, poll the others; log robots not in ``robots``."""
        now, node_now = time.monotonic(), self.transport.now()
        for robot in self.robots:
            when = self._asked.get(robot)
            if when is not None and now - when >= ASK_S * 0.9:
                self.ask(robot, self.fleet.trail.next_seq(robot))
            elif when is None and node_now - self._polled.get(robot, node_now) >= POLL_S:
                self.counters['samples_since.polled'] += 1
                self.ask(robot, self.fleet.trail.next_seq(robot))
        self.scan_robots()

    def scan_robots(self) -> list[str]:
        """Log, once each, the robots whose samples topic is on the graph but not in robots."""
        new = []
        for name, _ in self.get_topic_names_and_types():
            if not name.endswith('/' + topics.SAMPLES):
                continue
            robot = robot_of(name)
            if robot in self.robots or robot in self.unknown_robots:
                continue
            self.unknown_robots.add(robot)
            new.append(robot)
            self.get_logger().info(
                f'{robot}: publishes {name} but is not in robots ({", ".join(self.robots)}): '
                'ignored'
            )
        self.counters['robots.unknown'] = len(self.unknown_robots)
        return new

    # -- model out ---------------------------------------------------------------------
    def publish_model(self, force: bool = False) -> None:
        """Publish a model newer than the last one, at most once a ``model_period``.

        The periodic call (every 0.5 s) publishes the one that waited; ``force``: now.
        """
        fleet = self.fleet
        som = fleet.model
        if not som.is_fitted or fleet.version == self._published_version:
            return
        now = self.transport.now()  # bag time under a local bus: the same each replay
        if not force and now < self._published_at + self.params['model_period']:
            return
        self._published_version, self._published_at = fleet.version, now
        self.outputs.publish(som, fleet.model_info())
        self.set_status(OK, f'{fleet.n_samples} samples of {len(self.robots)} robots learned')

    def diagnostic_values(self) -> dict:
        return {
            'fleet.samples': self.fleet.n_samples,
            **{f'fleet.samples{r}': n for r, n in self.fleet.trail.counts().items()},
            **{f'fleet.{k}': v for k, v in self.fleet.counters.items()},
        }


def main(args: list[str] | None = None) -> int:
    """Run fleet_node alone."""
    return run_node(FleetNode, args)
