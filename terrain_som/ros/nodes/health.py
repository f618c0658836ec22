"""A node's health without rclpy: status, counters, callback timing and input silence.

Times are seconds of the caller's clock (the node clock: bag time under ``use_sim_time``),
passed in as ``now``.  The levels are those of diagnostic_msgs/DiagnosticStatus.  See
docs/design/nodes.md (health).
"""

from __future__ import annotations

import functools
import time
from collections import Counter
from typing import Any, Callable

#: Levels of diagnostic_msgs/DiagnosticStatus (OK, WARN, ERROR, STALE).
OK, WARN, ERROR, STALE = 0, 1, 2, 3
LEVEL_NAMES = {OK: 'OK', WARN: 'WARN', ERROR: 'ERROR', STALE: 'STALE'}

#: Seconds between two log lines of the same kind (warnings about bad input).
THROTTLE_S = 5.0
#: An input is silent after this many of its observed periods ...
SILENT_PERIODS = 5.0
#: ... and at least this long [s] (node clock).
MIN_SILENCE_S = 2.0
#: No input at all for this long [s] (since activation or the last one) is STALE.
STALE_S = 10.0


class Health:
    """What /diagnostics reports of one node; ``warn`` logs a warning line."""

    def __init__(self, warn: Callable[[str], None]) -> None:
        self.warn = warn
        self.counters: Counter[str] = Counter()
        self.timing: dict[str, list[float]] = {}  # callback -> [n, total s, max s]
        self.inputs: dict[str, list[float]] = {}  # name -> [last t, mean period]
        self.watched: tuple[str, ...] = ()
        self.active_since: float | None = None
        self.status: tuple[int, str] = (OK, 'unconfigured')
        self.last_log: dict[str, float] = {}  # key -> time.monotonic() of its last line
        self._accepted: dict[str, str] = {}  # input name -> its "<name>.accepted" key

    def warn_throttled(self, key: str, message: str) -> None:
        """Count ``key`` and log ``message`` at most once per THROTTLE_S per key."""
        self.counters[key] += 1
        now = time.monotonic()
        if now - self.last_log.get(key, -1e9) >= THROTTLE_S:
            self.last_log[key] = now
            self.warn(f'{message} [{key}: {self.counters[key]} so far]')

    def set_status(self, level: int | bytes, message: str) -> None:
        """Set the node's own status (a level as an int or DiagnosticStatus bytes)."""
        if isinstance(level, bytes):
            level = int.from_bytes(level, 'little')
        self.status = (int(level), message)

    def accept(self, name: str, now: float) -> None:
        """Count input ``name`` as accepted at ``now`` [s] and update its mean period."""
        key = self._accepted.get(name)
        if key is None:
            key = self._accepted[name] = f'{name}.accepted'
        self.counters[key] += 1
        entry = self.inputs.get(name)
        if entry is None:
            self.inputs[name] = [now, 0.0]
            return
        dt = now - entry[0]
        if dt >= 0:
            entry[1] = dt if entry[1] == 0.0 else 0.9 * entry[1] + 0.1 * dt
        entry[0] = now

    def guarded(self, name: str) -> Callable:
        """Decorate a callback: time it, count it, and never let an exception escape."""
        received, counters, clock = f'{name}.received', self.counters, time.perf_counter

        def wrap(fn: Callable) -> Callable:
            @functools.wraps(fn)
            def inner(*args, **kwargs):
                counters[received] += 1
                t0 = clock()
                try:
                    return fn(*args, **kwargs)
                except Exception as exc:  # noqa: BLE001 - a node never dies on a message
                    self.warn_throttled(
                        f'{name}.error', f'{name}: dropped a message: {type(exc).__name__}: {exc}'
                    )
                    return None
                finally:
                    dt = clock() - t0
                    st = self.timing.get(name)
                    if st is None:
                        st = self.timing[name] = [0, 0.0, 0.0]
                    st[0] += 1
                    st[1] += dt
                    if dt > st[2]:
                        st[2] = dt

            return inner

        return wrap

    def level(self, now: float, active: bool) -> tuple[int, str]:
        """(level, message) from the status and, while ``active``, the inputs' silence."""
        level, message = self.status
        if not active or self.active_since is None or not self.watched:
            return level, message
        ages = {}
        for name in self.watched:
            entry = self.inputs.get(name)
            ages[name] = (now - self.active_since) if entry is None else (now - entry[0])
        if all(age > STALE_S for age in ages.values()):
            return max(level, STALE), 'no input for ' + ', '.join(
                f'{n} ({a:.0f} s)' for n, a in ages.items()
            )
        silent = []
        for name, age in ages.items():
            entry = self.inputs.get(name)
            period = 0.0 if entry is None else entry[1]
            if age > max(SILENT_PERIODS * period, MIN_SILENCE_S) and (entry or age > STALE_S):
                silent.append(f'{name} silent for {age:.1f} s' if entry else f'no {name} yet')
        if silent:
            return max(level, WARN), '; '.join(silent) + f' ({message})'
        return level, message

    def values(self, now: float) -> dict[str, Any]:
        """Counters, callback times [ms] and input ages and periods [s], sorted by kind."""
        values: dict[str, Any] = dict(sorted(self.counters.items()))
        for name, (n, total, worst) in sorted(self.timing.items()):
            values[f'{name}.time_mean_ms'] = f'{1e3 * total / max(n, 1):.3f}'
            values[f'{name}.time_max_ms'] = f'{1e3 * worst:.3f}'
        for name, (t, period) in sorted(self.inputs.items()):
            values[f'{name}.age_s'] = f'{now - t:.3f}'
            values[f'{name}.period_s'] = f'{period:.4f}'
        return values
