"""What a replay did (:class:`ReplayStats`) and how it warns (one line on stderr)."""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from typing import Callable

from terrain_som.ros.replay.selection import TopicPlan


def warn_stderr(text: str) -> None:
    """Print a replay warning on its own line on stderr."""
    print(f'terrain_som replay: warning: {text}', file=sys.stderr, flush=True)


@dataclass
class ReplayStats:
    """What a replay did: messages per topic, bag span [s], wall time [s]."""

    messages: dict[str, int] = field(default_factory=dict)
    first_stamp: float | None = None
    last_stamp: float | None = None
    wall_time: float = 0.0
    error: str | None = None
    skipped: dict[str, str] = field(default_factory=dict)  # bag topic -> why
    unused: list[str] = field(default_factory=list)  # bag topics no node reads
    not_delivered: dict[str, str] = field(default_factory=dict)  # DDS: topic -> why
    no_reader: list[str] = field(default_factory=list)  # DDS: topics nobody subscribed to
    stalls: int = 0  # DDS: publishes that waited for the readers to make room

    def plan(self, plan: TopicPlan, warn: Callable[[str], None]) -> None:
        """Record a topic plan; one warning for each skipped topic."""
        if plan.action == 'skip' and plan.name not in self.skipped:
            self.skipped[plan.name] = plan.reason
            warn(f'skipping topic {plan.name!r} ({plan.msgtype}): {plan.reason}')
        elif plan.action == 'unused' and plan.name not in self.unused:
            self.unused.append(plan.name)

    @property
    def bag_time(self) -> float:
        if self.first_stamp is None:
            return 0.0
        return self.last_stamp - self.first_stamp

    def count(self, topic: str, stamp: float) -> None:
        self.messages[topic] = self.messages.get(topic, 0) + 1
        if self.first_stamp is None:
            self.first_stamp = stamp
        self.last_stamp = stamp
