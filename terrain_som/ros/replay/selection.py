"""Which bag topics a replay plays, under which names: --topics, --exclude, --remap, QoS.

A topic whose type cannot be imported, service events and (over DDS) a recorded /clock
are skipped with one warning each.  docs/design/replay.md.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable

from terrain_som.ros import topics as contract
from terrain_som.ros.bag import message_class


def parse_remaps(items: Iterable[str]) -> dict[str, str]:
    """``['FROM:=TO', ...]`` -> {FROM: TO}; raises ValueError on a malformed item."""
    out = {}
    for item in items or ():
        src, sep, dst = item.partition(':=')
        if not sep or not src or not dst:
            raise ValueError(f'--remap takes FROM:=TO, got {item!r}')
        out[src] = dst
    return out


_PLAIN_NAME = re.compile(r'^[A-Za-z0-9_/~]+$')


def compile_excludes(items: Iterable[str] | None) -> Callable[[str], bool]:
    """``--exclude`` items -> predicate(topic name) -> excluded.

    An item made of name characters only ('/tf', '/camera/points') excludes exactly that
    topic; any other item is a regular expression searched in the name, as
    ``ros2 bag play --exclude-regex`` does ('/camera/.*', 'image|points').  Raises
    ValueError naming an item that is not a valid expression.
    """
    names, patterns = set(), []
    for item in items or ():
        if _PLAIN_NAME.match(item):
            names.add(item)
            continue
        try:
            patterns.append(re.compile(item))
        except re.error as exc:
            raise ValueError(
                f'--exclude: {item!r} is not a valid regular expression ({exc})'
            ) from None
    return lambda name: name in names or any(p.search(name) for p in patterns)


def load_qos_overrides(path: str | Path) -> dict[str, dict]:
    """Read a ``ros2 bag play --qos-profile-overrides-path`` YAML file.

    The file maps topic names to (partial) QoS profiles: ``reliability`` (reliable,
    best_effort, ...), ``durability`` (volatile, transient_local), ``history``
    (keep_last, keep_all), ``depth``, ``deadline`` / ``lifespan`` /
    ``liveliness_lease_duration`` ({sec, nsec} or seconds), ``liveliness``,
    ``avoid_ros_namespace_conventions``; enums as names or rmw's integers.  Returns
    {topic: normalized profile}; raises ValueError naming the file, topic and key.
    """
    import yaml

    from terrain_som.ros.bag import normalize_qos

    try:
        doc = yaml.safe_load(Path(path).read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise ValueError(f'{path}: cannot read QoS overrides ({exc})') from None
    if doc is None:
        return {}
    if not isinstance(doc, dict):
        raise ValueError(f'{path}: QoS overrides must map topic names to QoS profiles')
    out = {}
    for topic, profile in doc.items():
        where = f'{path}, topic {topic!r}'
        qos = normalize_qos(profile or {}, where, strict=True)
        bad = [k for k, v in qos.items() if v == 'unknown']
        if bad:
            raise ValueError(f'{where}: {bad[0]} must not be unknown')
        out[str(topic)] = qos
    return out


@dataclass
class TopicPlan:
    """What a replay does with one bag topic: 'deliver', 'tf', 'skip', 'filtered', 'unused'."""

    name: str  # in the bag
    out: str  # after remapping
    msgtype: str
    action: str
    reason: str = ''
    cls: type | None = None


class TopicSelector:
    """``--topics``, ``--exclude`` and ``--remap``: which bag topics play, under which names.

    ``topics`` and ``exclude`` match a topic by its bag name or its remapped name.
    """

    def __init__(
        self,
        topics: Iterable[str] | None = None,
        exclude: Iterable[str] | None = None,
        remap: dict[str, str] | None = None,
    ) -> None:
        self.topics = set(topics) if topics else None
        self.excluded = compile_excludes(exclude)
        self.remap = dict(remap or {})

    def out(self, name: str) -> str:
        """Return the name a bag topic is played under."""
        return self.remap.get(name, name)

    def selected(self, name: str) -> bool:
        """Whether the bag topic ``name`` passes --topics and --exclude."""
        out = self.out(name)
        if self.topics is not None and name not in self.topics and out not in self.topics:
            return False
        return not (self.excluded(name) or self.excluded(out))


#: Bus topics --into-graph delivers without --topics: the nodes' inputs and tf.
GRAPH_TOPICS = frozenset(
    {*map(contract.absolute, contract.INPUT_TOPICS), contract.TF, contract.TF_STATIC}
)


def plan_topic(
    name: str, msgtype: str, selector: TopicSelector, into_graph: bool, publish_clock: bool = False
) -> TopicPlan:
    """Decide what a replay does with the bag topic ``name`` of type ``msgtype``.

    Skipped (``action='skip'``, with the reason for the one warning): service events,
    types this machine cannot import (except /tf and /tf_static into the graph, read
    with rosbags' type store) and, over DDS with ``publish_clock``, a recorded /clock.
    Into the graph, importable topics no node reads are 'unused'.
    """
    from terrain_som.ros.bag import TF_TYPE, is_service_event, ros_type_name

    out = selector.out(name)
    plan = TopicPlan(name, out, msgtype, 'deliver')
    if not selector.selected(name):
        plan.action = 'filtered'
        return plan
    deliverable = selector.topics is not None or out in GRAPH_TOPICS
    if is_service_event(name, msgtype):
        plan.action, plan.reason = 'skip', 'service events are not replayed'
        return plan
    if (
        into_graph
        and out in (contract.TF, contract.TF_STATIC)
        and ros_type_name(msgtype) == TF_TYPE
    ):
        plan.action = 'tf' if deliverable else 'unused'
        return plan
    try:
        plan.cls = message_class(msgtype)
    except ValueError as exc:
        plan.action = 'skip'
        plan.reason = f'{exc}; install the package that defines it to replay this topic'
        return plan
    if not into_graph and publish_clock and out == contract.CLOCK:
        plan.action = 'skip'
        plan.reason = (
            'the replay publishes /clock from bag time itself (--no-clock plays the recorded one)'
        )
    elif into_graph and not deliverable:
        plan.action = 'unused'
    return plan
