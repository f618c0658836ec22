"""Frame rates of a sensor stream: frames lost in transport, and a cap on integration.

:class:`StampThrottle` keeps frames at most ``rate`` Hz apart by their stamps [s].
:class:`FrameLossCheck` compares the rate the publisher produces (from DDS sequence
numbers, or the short end of the stamp gaps) with the rate received, both over the
span of the frames' stamps (not an arrival clock); a stamp going backwards or a
sequence number that does not increase starts afresh.  Details:
docs/design/features.md.
"""

from __future__ import annotations

from collections import deque
from typing import NamedTuple

import numpy as np

#: Frames the stamp gaps need before they tell a rate (no sequence numbers).
GAP_FRAMES = 10


class FrameRates(NamedTuple):
    """Rates of one stream over ``span`` [s] of stamps.

    received [Hz], produced (stamps) [Hz], ``frames`` received; ``from_sequence``: the
    produced rate comes from sequence numbers.
    """

    received: float
    stamps: float
    span: float
    frames: int
    from_sequence: bool

    @property
    def share(self) -> float:
        """Share of the produced frames received (1: none lost)."""
        return min(1.0, self.received / self.stamps) if self.stamps > 0 else 1.0


class FrameLossCheck:
    """Rates of one stream from (stamp [s], publication sequence number or None) pairs.

    ``window`` [s of stamps]: the span the rates are taken over (at least; older frames
    are dropped once ``min_frames`` are held and the rest still span it).
    :meth:`losing` needs at least ``min_expected`` produced frames and ``min_span`` [s]
    of stamps (the first frames after a writer matches are often lost while the reader
    settles: no warning for that) and tells whether fewer than ``min_share`` of them
    were received.
    """

    def __init__(
        self,
        window: float = 5.0,
        min_frames: int = 3,
        min_expected: int = 5,
        min_share: float = 0.75,
        max_age: float = 60.0,
        min_span: float = 2.0,
    ) -> None:
        self.window = float(window)
        self.min_frames = int(min_frames)
        self.min_expected = int(min_expected)
        self.min_share = float(min_share)
        self.max_age = float(max_age)
        self.min_span = float(min_span)
        self._frames: deque[tuple[float, int | None]] = deque()
        self.resets = 0

    def reset(self) -> None:
        """Forget every frame (e.g. the node was deactivated)."""
        self._frames.clear()

    def add(self, stamp: float, sequence: int | None = None) -> None:
        """Note a received frame: its header stamp [s] and publication sequence number."""
        stamp = float(stamp)
        if not np.isfinite(stamp):
            return
        if self._frames:
            last_stamp, last_seq = self._frames[-1]
            if stamp == last_stamp and (sequence is None or sequence == last_seq):
                return  # the same frame again
            if (
                stamp < last_stamp
                or (sequence is None) != (last_seq is None)
                or (sequence is not None and sequence <= last_seq)
            ):
                self._frames.clear()
                self.resets += 1
        self._frames.append((stamp, sequence))
        f = self._frames
        while len(f) > self.min_frames and f[1][0] <= stamp - self.window:
            f.popleft()  # the oldest frame kept is at or before (newest - window)
        while len(f) > 1 and f[0][0] < stamp - self.max_age:
            f.popleft()

    def rates(self) -> FrameRates | None:
        """Return the received and produced rates, or None with fewer than 2 frames."""
        f = self._frames
        if len(f) < 2:
            return None
        span = f[-1][0] - f[0][0]
        if span <= 0:
            return None
        received = (len(f) - 1) / span
        if f[0][1] is not None:
            return FrameRates(received, (f[-1][1] - f[0][1]) / span, span, len(f), True)
        gaps = np.diff([s for s, _ in f])
        short = float(np.percentile(gaps, 10))
        return FrameRates(received, max(received, 1.0 / short), span, len(f), False)

    def losing(self) -> FrameRates | None:
        """Return the rates while fewer than ``min_share`` of the frames arrive, else None."""
        r = self.rates()
        if r is None or r.stamps * r.span < self.min_expected or r.span < self.min_span:
            return None
        if not r.from_sequence and r.frames < GAP_FRAMES:
            return None  # the stamp gaps say little with few of them
        return r if r.share < self.min_share else None


class StampThrottle:
    """Pass frames at most ``rate`` [Hz] by their header stamps (0: pass every frame).

    A frame passes when its stamp is at least 0.9 / rate after the last one passed (the
    slack keeps a 30 Hz stream with jittery stamps at 10 Hz under rate 10, not 7.5 Hz);
    a stamp going backwards (a replay restarting) passes and starts afresh.
    """

    SLACK = 0.9

    def __init__(self, rate: float = 0.0) -> None:
        self.rate = float(rate)
        self._last: float | None = None

    def accept(self, stamp: float) -> bool:
        """Tell whether the frame stamped ``stamp`` [s] is to be integrated (and note it)."""
        if self.rate > 0 and self._last is not None:
            if self._last <= stamp < self._last + self.SLACK / self.rate:
                return False
        self._last = float(stamp)
        return True
