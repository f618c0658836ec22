"""One node of an in-process replay run in another process, its outputs put back in place.

The child runs the node on a :class:`LoggingBus` over the same records and logs each
message it publishes with the record's position and phase (periodic k, or the input);
the parent's :class:`StandIn` takes the node's place on its bus (same topics, same
periodics, registered at the same point) and publishes the logged messages exactly where
the node would have: the others see what one process would give them.  docs/design/demo.md.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

from terrain_som.ros.bus import LocalBus

#: (record position, phase, topic, message): phase is ('tick', k) or ('msg',)
Event = tuple[int, tuple, str, Any]


@dataclass(frozen=True)
class Registration:
    """What a node put on its bus: input topics (resolved) and periodic periods [s]."""

    inputs: tuple[str, ...]
    periods: tuple[float, ...]


class LoggingBus(LocalBus):
    """The child's bus: feeds one node and logs what it publishes, with its position."""

    def __init__(self) -> None:
        super().__init__()
        self.position = 0
        self.phase: tuple = ('tick', 0)
        self.log: list[Event] = []

    def registration(self) -> Registration:
        """Return the node's topics and periodics; call after the node is active.

        Raises ValueError for a node with two callbacks on one topic (its outputs could
        not be put back between them).
        """
        for topic, callbacks in self.callbacks.items():
            if len(callbacks) > 1:
                raise ValueError(f'{topic}: {len(callbacks)} callbacks, a stand-in needs one')
        for k, entry in enumerate(self.periodic):
            entry[1] = self._in_phase(('tick', k), entry[1])
        return Registration(
            tuple(t for t, cbs in self.callbacks.items() if cbs),
            tuple(float(e[0]) for e in self.periodic),
        )

    def _in_phase(self, phase: tuple, callback: Callable) -> Callable:
        def run() -> None:
            self.phase = phase
            callback()

        return run

    def dispatch(self, topic: str, msg: Any) -> None:
        """Log a message the node published, then deliver it as usual."""
        self.log.append((self.position, self.phase, topic, msg))
        super().dispatch(topic, msg)

    def feed(self, position: int, topic: str, msg: Any, t: float) -> None:
        """Record ``position`` (bag time ``t`` [s]): fire the periodics, deliver ``msg``.

        ``msg`` None: only the periodics (a topic the node does not take).
        """
        self.position = position
        self.tick(t)
        if msg is not None:
            self.phase = ('msg',)
            LocalBus.dispatch(self, topic, msg)

    def finish(self, position: int) -> None:
        """End of the records (``position`` = their number): the end-of-replay flush."""
        self.position = position
        self.flush()

    def take(self) -> list[Event]:
        """Return the events logged since the last call."""
        out, self.log = self.log, []
        return out


class StandIn:
    """In the parent, the node that runs in the child: publishes its outputs in place.

    Build it where the node would be built (the bus's callbacks and periodics run in
    registration order); set :attr:`position` to each record's position before the
    record is delivered and to their number before the final flush; :meth:`add` the
    child's events as they arrive; :meth:`check_done` at the end.
    """

    def __init__(self, bus: LocalBus, registration: Registration) -> None:
        self.bus = bus
        self.position = 0
        self.inputs = registration.inputs
        self.pending: deque[Event] = deque()
        self.published = 0
        for topic in registration.inputs:
            bus.subscribe(topic, self._on_input)
        for k, period in enumerate(registration.periods):
            bus.add_periodic(period, lambda k=k: self._emit(('tick', k)))

    def shared_topics(self) -> tuple[str, ...]:
        """Return the node's topics another callback on the bus takes too (sent whole)."""
        mine = self._on_input
        return tuple(
            t for t in self.inputs if any(cb != mine for cb in self.bus.callbacks.get(t, ()))
        )

    def add(self, events: Iterable[Event]) -> None:
        self.pending.extend(events)

    def _on_input(self, _msg: Any) -> None:
        self._emit(('msg',))

    def _emit(self, phase: tuple) -> None:
        pending = self.pending
        while pending and pending[0][0] == self.position and pending[0][1] == phase:
            _, _, topic, msg = pending.popleft()
            self.bus.dispatch(topic, msg)
            self.published += 1

    def check_done(self) -> None:
        """Raise RuntimeError if an output was not put back (the two runs diverged)."""
        if self.pending:
            position, phase, topic, _ = self.pending[0]
            raise RuntimeError(
                f'{len(self.pending)} outputs of the remote node not delivered; the first '
                f'on {topic} at record {position} {phase}, the stand-in is at {self.position}'
            )
