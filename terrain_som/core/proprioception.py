"""Proprioceptive traversal costs (c1, c2, c3) per gait cycle from stamped sensor streams.

Battery, odometry and IMU samples are cut into windows of ``window_length`` seconds
aligned to multiples of it by their *header stamps* (never arrival time, so any replay
speed or interleaving gives the same result).  Per complete window: c1 [W] mean
|voltage * current|, c2 [m/s] mean twist.linear.x, c3 [rad^2] population variance of
the body roll.  Silent streams, drops, late samples and time jumps:
docs/design/proprioception.md.
"""

from __future__ import annotations

import enum
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from terrain_som.core.poses import roll_from_quaternion

_LOG = logging.getLogger(__name__)

#: Default gait-cycle window [s] (the paper: one 10 s gait cycle).
DEFAULT_WINDOW_LENGTH = 10.0
#: Default largest tolerated gap between samples of one stream [s].
DEFAULT_MAX_GAP = 1.0
#: Default minimum net displacement per window [m] (robot walks ~0.2 m per cycle).
DEFAULT_MIN_DISTANCE = 0.02
#: Default largest tolerated fraction of invalid samples per stream and window.
DEFAULT_MAX_INVALID_FRACTION = 0.05
#: Default backwards step of a stream's stamps treated as a time reset [s].
DEFAULT_TIME_JUMP = 1.0
#: Default arrival-time silence after which a stream is given up for the open windows [s].
DEFAULT_STREAM_TIMEOUT = 5.0
#: Default cap on the samples buffered over all streams (about 30 MB).
DEFAULT_MAX_BUFFERED = 200_000

#: Stream names, also used in drop reasons.
STREAMS: tuple[str, str, str] = ('power', 'odometry', 'imu')
#: What an invalid sample of each stream is, for the drop reasons.
INVALID_WHAT: dict[str, str] = {
    'power': 'power samples unknown (BatteryState voltage or current NaN/inf: not measured)',
    'odometry': 'odometry samples with NaN/inf position or velocity',
    'imu': 'imu samples with NaN/inf or zero-norm orientation',
}


class SampleOutcome(enum.Enum):
    """What the aggregator did with one sample."""

    ACCEPTED = 'accepted'  # buffered, valid
    INVALID = 'invalid'  # buffered as invalid (NaN/inf values, zero quaternion)
    LATE = 'late'  # older than the open window, or from the old time line
    BAD_STAMP = 'bad_stamp'  # the stamp itself is not finite


class Intake(list):
    """The gait cycles a sample completed (a list), and the sample's :class:`SampleOutcome`."""

    def __init__(self, outcome: SampleOutcome, cycles: list | None = None) -> None:
        super().__init__(cycles or ())
        self.outcome = outcome


@dataclass(frozen=True)
class GaitCycle:
    """Costs of one gait-cycle window [start, end) in stamp time [s].

    c1 [W] mean power, c2 [m/s] mean forward velocity, c3 [rad^2] roll variance;
    n_power, n_velocity, n_roll valid samples used; distance [m] net displacement.
    """

    start: float
    end: float
    c1: float
    c2: float
    c3: float
    n_power: int
    n_velocity: int
    n_roll: int
    distance: float

    @property
    def costs(self) -> np.ndarray:
        """(c1, c2, c3) [W, m/s, rad^2]."""
        return np.array([self.c1, self.c2, self.c3])


class GaitCycleAggregator:
    """Cut power, odometry and IMU streams into gait-cycle windows by stamp; see module doc.

    Parameters [s, m, fraction]: ``window_length``, ``max_gap``, ``min_distance``,
    ``max_invalid_fraction``, ``time_jump``, ``stream_timeout`` (arrival time, see
    :meth:`tick`); ``max_buffered`` samples; ``on_drop(reason, message)`` is called for
    each dropped window (reason: 'gap', 'silent', 'still' or 'invalid').
    """

    def __init__(
        self,
        window_length: float = DEFAULT_WINDOW_LENGTH,
        max_gap: float = DEFAULT_MAX_GAP,
        min_distance: float = DEFAULT_MIN_DISTANCE,
        max_invalid_fraction: float = DEFAULT_MAX_INVALID_FRACTION,
        time_jump: float = DEFAULT_TIME_JUMP,
        stream_timeout: float = DEFAULT_STREAM_TIMEOUT,
        max_buffered: int = DEFAULT_MAX_BUFFERED,
        on_drop: Callable[[str, str], None] | None = None,
    ) -> None:
        checks = {
            'window_length': window_length,
            'max_gap': max_gap,
            'time_jump': time_jump,
            'stream_timeout': stream_timeout,
        }
        for name, v in checks.items():
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f'{name} must be a positive number of seconds, got {v}')
        if not (math.isfinite(min_distance) and min_distance >= 0):
            raise ValueError(f'min_distance must be >= 0 m, got {min_distance}')
        if int(max_buffered) != max_buffered or max_buffered < 1:
            raise ValueError(f'max_buffered must be a positive integer, got {max_buffered}')
        if not (0.0 <= max_invalid_fraction <= 1.0):
            raise ValueError(f'max_invalid_fraction must be in [0, 1], got {max_invalid_fraction}')
        self.window_length = float(window_length)
        self.max_gap = float(max_gap)
        self.min_distance = float(min_distance)
        self.max_invalid_fraction = float(max_invalid_fraction)
        self.time_jump = float(time_jump)
        self.stream_timeout = float(stream_timeout)
        self.max_buffered = int(max_buffered)
        self.on_drop = on_drop
        self.counters: dict[str, int] = {
            'windows_published': 0,
            'windows_dropped': 0,
            'dropped_gap': 0,
            'dropped_still': 0,
            'dropped_invalid': 0,
            'dropped_silent': 0,
            'late_samples': 0,
            'time_resets': 0,
            'invalid_stamps': 0,
            'silent_closures': 0,
            'overflow_closures': 0,
            'samples_power': 0,
            'samples_odometry': 0,
            'samples_imu': 0,
        }
        self.last_drop_reason: str | None = None
        self._stale: dict[str, float] = {}
        self.reset()

    # -- state ------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget buffered samples and windows (counters are kept)."""
        self._clear()
        self._stale = {}

    def _clear(self) -> None:
        self._buf: dict[str, list[tuple]] = {s: [] for s in STREAMS}
        self._first: dict[str, float | None] = {s: None for s in STREAMS}
        self._last: dict[str, float | None] = {s: None for s in STREAMS}
        self._k: int | None = None
        # arrival time [s of tick()] since each stream's last sample (None: nothing yet)
        self._quiet: dict[str, float] | None = None
        self._n_buffered = 0

    @property
    def open_window(self) -> tuple[float, float] | None:
        """[start, end) [s] of the oldest window still open, or None before all streams start."""
        if self._k is None:
            return None
        return (self._k * self.window_length, (self._k + 1) * self.window_length)

    def buffered(self) -> dict[str, int]:
        """Count the samples currently buffered, per stream."""
        return {s: len(b) for s, b in self._buf.items()}

    # -- inputs -----------------------------------------------------------------------
    def add_power(self, stamp: float, voltage: float, current: float) -> Intake:
        """BatteryState sample: voltage [V], current [A]; returns completed cycles."""
        v, i = float(voltage), float(current)
        return self._add('power', stamp, (abs(v * i),), math.isfinite(v * i))

    def add_odometry(self, stamp: float, x: float, y: float, vx: float) -> Intake:
        """Odometry sample: position x, y [m] (odom frame), twist.linear.x [m/s]."""
        x, y, vx = float(x), float(y), float(vx)
        ok = math.isfinite(x) and math.isfinite(y) and math.isfinite(vx)
        return self._add('odometry', stamp, (x, y, vx), ok)

    def add_imu(self, stamp: float, qx: float, qy: float, qz: float, qw: float) -> Intake:
        """Imu orientation quaternion (x, y, z, w); zero-norm or non-finite is invalid."""
        r = roll_from_quaternion(qx, qy, qz, qw)
        return self._add('imu', stamp, (r,), math.isfinite(r))

    def _add(self, stream: str, stamp: float, values: tuple, valid: bool) -> Intake:
        stamp = float(stamp)
        if not math.isfinite(stamp):
            self.counters['invalid_stamps'] += 1
            return Intake(SampleOutcome.BAD_STAMP)
        self.counters['samples_' + stream] += 1
        if self._quiet is None:
            self._quiet = {s: 0.0 for s in STREAMS}
        self._quiet[stream] = 0.0
        stale = self._stale.get(stream)
        if stale is not None:
            if stamp >= stale - self.time_jump:
                self.counters['late_samples'] += 1  # old time line after a reset
                return Intake(SampleOutcome.LATE)
            del self._stale[stream]
        last = self._last[stream]
        if last is not None and stamp < last - self.time_jump:
            self._time_reset(stream, stamp, last)
            last = None
        if self._k is not None and stamp < self._k * self.window_length:
            self.counters['late_samples'] += 1
            return Intake(SampleOutcome.LATE)
        outcome = SampleOutcome.ACCEPTED if valid else SampleOutcome.INVALID
        self._buf[stream].append((stamp, values, valid))
        self._n_buffered += 1
        if last is None or stamp > last:
            self._last[stream] = stamp
        first = self._first[stream]
        if first is None or stamp < first:
            self._first[stream] = stamp
        if self._k is None and not self._start():
            return Intake(outcome)
        return Intake(outcome, self._advance(force_all=False))

    def _start(self) -> bool:
        """Fix the first window once every stream has started or the missing ones are silent."""
        firsts = [f for f in self._first.values() if f is not None]
        if not firsts:
            return False
        missing = [s for s in STREAMS if self._first[s] is None]
        if any(not self._silent(s) for s in missing) and self._n_buffered <= self.max_buffered:
            return False
        self._k = math.floor(min(firsts) / self.window_length)
        return True

    def tick(self, elapsed: float) -> list[GaitCycle]:
        """Advance the arrival clock by ``elapsed`` seconds; return the cycles this closes.

        Called periodically by the node (every 0.5 s of wall time, or of bag time in the
        in-process replay); see "Silent streams" in the module docstring.
        """
        elapsed = float(elapsed)
        if not (math.isfinite(elapsed) and elapsed >= 0):
            raise ValueError(f'elapsed must be a non-negative number of seconds, got {elapsed}')
        if self._quiet is None:
            return []
        for s in STREAMS:
            self._quiet[s] += elapsed
        if self._k is None and not self._start():
            return []
        return self._advance(force_all=False)

    def _silent(self, stream: str) -> bool:
        return self._quiet is not None and self._quiet[stream] > self.stream_timeout

    def _time_reset(self, stream: str, stamp: float, last: float) -> None:
        self.counters['time_resets'] += 1
        _LOG.info('time jumped back on %s from %.3f to %.3f s: windows reset', stream, last, stamp)
        stale = {s: t for s, t in self._last.items() if t is not None and s != stream}
        quiet = self._quiet  # the arrival clock is not stamp time: it goes on
        self._clear()
        self._stale, self._quiet = stale, quiet

    # -- windows ----------------------------------------------------------------------
    def flush(self) -> list[GaitCycle]:
        """Evaluate all windows holding data (a truncated last window drops), then reset."""
        out: list[GaitCycle] = []
        if self._k is not None:
            out = self._advance(force_all=True)
        self.reset()
        return out

    def _horizon(self) -> float:
        """Stamp [s] up to which windows may close: every stream passed it, or is silent."""
        lasts = [-math.inf if t is None else t for t in self._last.values()]
        heard = [t for s, t in zip(STREAMS, lasts) if not self._silent(s)]
        return min(min(heard, default=math.inf), max(lasts))

    def _ready(self, end: float) -> bool:
        if end <= self._horizon():
            if any(t is None or t < end for t in self._last.values()):
                self.counters['silent_closures'] += 1  # a silent stream did not pass it
            return True
        if self._n_buffered > self.max_buffered:
            self.counters['overflow_closures'] += 1
            return True
        return False

    def _ready_until(self) -> int:
        """Index one past the last window that is ready (complete or closed by silence)."""
        h = self._horizon()
        return math.floor(h / self.window_length) if math.isfinite(h) else self._k + 1

    def _advance(self, force_all: bool) -> list[GaitCycle]:
        out: list[GaitCycle] = []
        L = self.window_length
        while True:
            end = (self._k + 1) * L
            nxt = min((b[0][0] for b in self._buf.values() if b), default=math.inf)
            if force_all:
                if not math.isfinite(nxt):
                    break
            elif not self._ready(end):
                break
            if nxt >= end:
                # Skip a run of windows without any sample in one step.
                k_to = math.floor(nxt / L) if force_all else self._ready_until()
                if math.isfinite(nxt):
                    k_to = min(k_to, math.floor(nxt / L))
                n = max(k_to - self._k, 1)
                self._drop('gap', f'no samples in {n} window(s) from {self._k * L:.3f} s', n)
                self._k += n
                continue
            cycle = self._evaluate(self._k * L, end)
            if cycle is not None:
                out.append(cycle)
            self._k += 1
        return out

    def _take(self, stream: str, end: float) -> list[tuple]:
        buf = self._buf[stream]
        inside = [s for s in buf if s[0] < end]
        self._buf[stream] = [s for s in buf if s[0] >= end]
        self._n_buffered -= len(inside)
        inside.sort(key=lambda s: (s[0], s[1]))
        return inside

    def _evaluate(self, start: float, end: float) -> GaitCycle | None:
        samples = {s: self._take(s, end) for s in STREAMS}
        where = f'window [{start:.3f}, {end:.3f}) s'
        for s, smp in samples.items():
            n_bad = sum(1 for _, _, ok in smp if not ok)
            if smp and n_bad / len(smp) > self.max_invalid_fraction:
                self._drop(
                    'invalid',
                    f'{where}: {n_bad}/{len(smp)} {INVALID_WHAT[s]} '
                    f'> {self.max_invalid_fraction:.0%}',
                )
                return None
        valid = {s: [(t, v) for t, v, ok in smp if ok] for s, smp in samples.items()}
        for s, smp in valid.items():
            stamps = [start] + [t for t, _ in smp] + [end]
            gap = max(b - a for a, b in zip(stamps[:-1], stamps[1:]))
            if smp and gap <= self.max_gap:
                continue
            last = self._last[s]
            if self._silent(s) and (last is None or last < end):
                since = 'never started' if last is None else f'last sample at {last:.3f} s'
                self._drop(
                    'silent',
                    f'{where}: {s} silent for {self._quiet[s]:.1f} s ({since}); the '
                    'other streams passed the window',
                )
            elif not smp:
                self._drop('gap', f'{where}: no valid {s} samples')
            else:
                self._drop(
                    'gap',
                    f'{where}: {s} gap {gap:.3f} s > max_gap {self.max_gap:.3f} s'
                    + (
                        ' (samples too sparse: power is never interpolated)'
                        if s == 'power'
                        else ''
                    ),
                )
            return None
        odo = np.array([v for _, v in valid['odometry']], dtype=np.float64)
        distance = float(math.hypot(odo[-1, 0] - odo[0, 0], odo[-1, 1] - odo[0, 1]))
        if distance < self.min_distance:
            self._drop(
                'still',
                f'{where}: travelled {distance:.4f} m < min_distance {self.min_distance:.4f} m',
            )
            return None
        power = np.array([v[0] for _, v in valid['power']], dtype=np.float64)
        roll = np.array([v[0] for _, v in valid['imu']], dtype=np.float64)
        self.counters['windows_published'] += 1
        return GaitCycle(
            start=start,
            end=end,
            c1=float(np.mean(power)),
            c2=float(np.mean(odo[:, 2])),
            c3=float(np.var(roll)),
            n_power=int(power.size),
            n_velocity=int(odo.shape[0]),
            n_roll=int(roll.size),
            distance=distance,
        )

    def _drop(self, reason: str, message: str, n: int = 1) -> None:
        self.counters['dropped_' + reason] += n
        self.counters['windows_dropped'] += n
        self.last_drop_reason = f'{reason}: {message}'
        _LOG.info('gait cycle dropped (%s)', self.last_drop_reason)
        if self.on_drop is not None:
            self.on_drop(reason, message)
