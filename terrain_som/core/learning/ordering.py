"""One stamp order for the learner's three input streams, whatever order they arrive in.

Poses, feature grids and gait costs (stamps [s], positions [m] in the map frame) are
released to the pairing in stamp order; a gait cost waits (bounded) for the poses of its
window.  docs/design/learner.md (input order).
"""

from __future__ import annotations

import dataclasses
import enum
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

import numpy as np

from terrain_som.core.grid import cell_offset
from terrain_som.core.learning.pairing import MAX_POSITION_M, TIME_JUMP_S, Pairing, PoseOutcome

#: Default bounded wait of the arrival clock [s]: longer than the gap between two
#: features messages of a 0.2 Hz camera (5 s) plus their publication.
DEFAULT_WAIT_S = 10.0
#: Features messages held at most (each can be a whole grid: memory stays bounded when
#: the poses stop); the oldest beyond it applies at once.
MAX_HELD_FEATURES = 16


class CycleOutcome(enum.Enum):
    """How a gait cycle was paired."""

    PAIRED = 'paired'  # with every pose of its window (a pose at or after its end seen)
    SHORT_OF_POSES = 'short_of_poses'  # the poses stopped before its end (bounded wait,
    # end of input, or the time line left: time jumped back)


@dataclass(frozen=True)
class PairedCycle:
    """A paired gait cycle: window [start, end) [s], costs, descriptors X (n, 8).

    costs: c1 [W], c2 [m/s], c3 [rad^2]; ``not_stored`` is None when the learner stored
    X, else why it did not ('paused', or the storage error).
    """

    start: float
    end: float
    costs: tuple[float, float, float]
    X: np.ndarray
    outcome: CycleOutcome
    not_stored: str | None = None


class Released(list):
    """The cycles an input completed (a list of :class:`PairedCycle`) and the input's outcome."""

    def __init__(self, outcome: Any = None, cycles: list | None = None) -> None:
        super().__init__(cycles or ())
        self.outcome = outcome


class InputOrder:
    """Stamp order of poses, features and gait cycles in front of a Pairing; see module doc.

    ``wait_s`` [s of arrival clock] bounds every wait; ``history_s`` [s of stamps] defaults
    to the pairing's; ``on_pose(x, y)`` is called before each pose is released to the
    pairing (the learner moves a rolling grid there).  Not thread-safe (the learner holds
    its lock around every call).
    """

    def __init__(
        self,
        pairing: Pairing,
        wait_s: float = DEFAULT_WAIT_S,
        history_s: float | None = None,
        on_pose: Callable[[float, float], None] | None = None,
        features_by_stamp: bool = False,
    ) -> None:
        if not (math.isfinite(wait_s) and wait_s > 0):
            raise ValueError(f'wait_s must be a positive number of seconds, got {wait_s}')
        self.pairing = pairing
        self.wait_s = float(wait_s)
        self.history_s = float(pairing.history_s if history_s is None else history_s)
        self.on_pose = on_pose
        self.features_by_stamp = bool(features_by_stamp)
        if self.features_by_stamp:
            pairing.track_late = True  # form_cycle's post-contact fallback reads it
        self.counters: dict[str, int] = {
            'poses_held_max': 0,
            'poses_released_unordered': 0,
            'features_unordered': 0,
            'cycles_short_of_poses': 0,
        }
        self._clear()

    def _clear(self) -> None:
        self._poses: deque[tuple[float, float, float]] = deque()  # held (stamp, x, y)
        self._features: deque[tuple[float, Any]] = deque()  # held (stamp, (set, its grid))
        self._cycles: list[tuple[float, float, tuple[float, float, float]]] = []
        self._newest_pose = -math.inf  # newest pose stamp submitted
        self._features_passed = -math.inf  # newest stamp of an ordered features message
        self._quiet_features = 0.0  # arrival clock [s] since the last ordered features
        self._quiet_poses = 0.0  # ... since the last pose

    @property
    def held(self) -> dict[str, int]:
        """Inputs waiting: poses, features, cycles."""
        return {
            'poses': len(self._poses),
            'features': len(self._features),
            'cycles': len(self._cycles),
        }

    # -- inputs ---------------------------------------------------------------------
    def submit_pose(self, stamp: float, x: float, y: float) -> Released:
        """Take a base_link pose (stamp [s], x, y [m], map frame); outcome a PoseOutcome."""
        stamp, x, y = float(stamp), float(x), float(y)
        if (
            not (math.isfinite(stamp) and math.isfinite(x) and math.isfinite(y))
            or max(abs(x), abs(y)) > MAX_POSITION_M
        ):
            self.pairing.counters['poses_invalid'] += 1
            return Released(PoseOutcome.INVALID)
        outcome = PoseOutcome.ACCEPTED
        out: list[PairedCycle] = []
        if stamp < self._newest_pose - TIME_JUMP_S:
            # a new time line (bag restarted): finish the old one with what it has
            out = list(self.flush())
            self._clear()
            self.pairing.reset(forget_time=True)
            self.pairing.counters['time_resets'] += 1
            outcome = PoseOutcome.TIME_RESET
        elif stamp <= self._newest_pose:
            self.pairing.counters['poses_ignored'] += 1
            return Released(PoseOutcome.NOT_NEWER)
        if not math.isfinite(self._newest_pose):
            self._reclassify(stamp)
        self._newest_pose = stamp
        self._quiet_poses = 0.0
        self._poses.append((stamp, x, y))
        self.counters['poses_held_max'] = max(self.counters['poses_held_max'], len(self._poses))
        return Released(outcome, out + self._release())

    def submit_features(self, feature_set: Any, stamp: float | None) -> Released:
        """Take a feature grid with its data time ``stamp`` [s] (None or 0: not stamped)."""
        unordered = (
            stamp is None
            or stamp == 0.0
            or not math.isfinite(stamp)
            or (
                math.isfinite(self._newest_pose)
                and abs(float(stamp) - self._newest_pose) > self.history_s
            )
        )
        if not self.features_by_stamp:  # applies to the poses from now on, as it arrives
            self._apply_features((feature_set, self.pairing.geometry), None)
            return Released('arrival', self._form_ready())
        if unordered:
            self.counters['features_unordered'] += 1
            out = self._release()  # what may go before it does, then it applies from here
            self._apply_features((feature_set, self.pairing.geometry), None)
            return Released('unordered', out)
        stamp = float(stamp)
        out = []
        if stamp < self._features_passed - TIME_JUMP_S:  # the features' time line jumped back
            out = self._release()
            while self._features:  # the old time line's held ones apply from here
                self.counters['features_unordered'] += 1
                self._apply_features(self._features.popleft()[1], None)
            self._features_passed = -math.inf
        self._features.append((stamp, (feature_set, self.pairing.geometry)))
        self._features_passed = max(self._features_passed, stamp)
        self._quiet_features = 0.0
        return Released('ordered', out + self._release())

    def submit_cycle(self, start: float, end: float, c1: float, c2: float, c3: float) -> Released:
        """Take a gait cycle [start, end) [s] with costs c1 [W], c2 [m/s], c3 [rad^2].

        Raises ValueError for a non-finite or empty window, or non-finite costs.
        """
        start, end = float(start), float(end)
        costs = (float(c1), float(c2), float(c3))
        if not (math.isfinite(start) and math.isfinite(end) and start < end):
            raise ValueError(f'gait cycle needs finite start < end [s], got [{start}, {end})')
        if not all(map(math.isfinite, costs)):
            raise ValueError(f'gait cycle costs must be finite, got {costs}')
        self._cycles.append((start, end, costs))
        self._cycles.sort(key=lambda c: c[1])
        return Released('waiting', self._form_ready())

    def tick(self, elapsed: float) -> Released:
        """Advance the arrival clock by ``elapsed`` [s]; release what waited too long."""
        elapsed = float(elapsed)
        if not (math.isfinite(elapsed) and elapsed >= 0):
            raise ValueError(f'elapsed must be a non-negative number of seconds, got {elapsed}')
        self._quiet_features += elapsed
        self._quiet_poses += elapsed
        out = self._release()
        if self._cycles and not self._poses and self._quiet_poses > self.wait_s:
            out += self._form_short()
        return Released(None, out)

    def flush(self) -> Released:
        """End of input: release every held pose and features, pair every waiting cycle."""
        out = self._release(force=True)
        while self._features:
            s, fs = self._features.popleft()
            self._apply_features(fs, s)
        out += self._form_short()
        return Released(None, out)

    def discard_cycles(self) -> int:
        """Forget the gait cycles waiting for their poses (a pause); return how many."""
        n = len(self._cycles)
        self._cycles.clear()
        return n

    # -- ordering -------------------------------------------------------------------
    def _reclassify(self, first_pose: float) -> None:
        """At the first pose: features held before it from another clock apply now."""
        keep = deque()
        for s, fs in self._features:
            if abs(s - first_pose) > self.history_s:
                self.counters['features_unordered'] += 1
                self._apply_features(fs, None)
            else:
                keep.append((s, fs))
        self._features = keep
        self._features_passed = max((s for s, _ in keep), default=-math.inf)

    def _apply_features(self, held: tuple[Any, Any], stamp: float | None) -> None:
        """Apply a (feature set, grid it was indexed on) to the pairing, re-indexed."""
        feature_set, geometry = held
        if geometry != self.pairing.geometry:  # the rolling grid moved meanwhile
            drow, dcol = cell_offset(geometry, self.pairing.geometry)
            idx = np.asarray(feature_set.indices).reshape(-1, 2) - np.array([drow, dcol])
            if dataclasses.is_dataclass(feature_set):  # a FeatureSet: keeps every profile
                feature_set = dataclasses.replace(feature_set, indices=idx)
            else:
                feature_set = SimpleNamespace(
                    indices=idx, d_sa=feature_set.d_sa, complete=feature_set.complete
                )
        self.pairing.observe_features(feature_set, stamp)

    def _release(self, force: bool = False) -> list[PairedCycle]:
        """Hand the held poses to the pairing in stamp order, as far as it is known."""
        out: list[PairedCycle] = []
        no_features = self._quiet_features > self.wait_s
        while self._poses:
            t = self._poses[0][0]
            if not (force or not self.features_by_stamp or t <= self._features_passed):
                if no_features:
                    self.counters['poses_released_unordered'] += 1
                elif self._newest_pose - t > self.history_s:
                    self.counters['poses_released_unordered'] += 1
                else:
                    break
            while self._features and self._features[0][0] < t:
                s, fs = self._features.popleft()
                self._apply_features(fs, s)
            stamp, x, y = self._poses.popleft()
            if self.on_pose is not None:
                self.on_pose(x, y)
            self.pairing.observe_pose(stamp, x, y)
            out += self._form_ready()
        # A features message stamped before the newest pose submitted applies before any
        # pose still to come: apply it now (the same result, less memory held).
        while self._features and (
            (not self._poses and self._features[0][0] < self._newest_pose)
            or len(self._features) > MAX_HELD_FEATURES
        ):
            if not self._features[0][0] < self._newest_pose:
                self.counters['features_unordered'] += 1
            s, fs = self._features.popleft()
            self._apply_features(fs, s)
        return out

    def _form_ready(self) -> list[PairedCycle]:
        out = []
        if self.features_by_stamp:
            kept, form = self.pairing.newest_kept, self.pairing.form_cycle
        else:  # every pose is released at once; the pairing sweeps a skipped one first
            kept, form = self._newest_pose, self.pairing.form_descriptors
        while self._cycles and self._cycles[0][1] <= kept:
            start, end, costs = self._cycles.pop(0)
            X = form(start, end, *costs)
            out.append(PairedCycle(start, end, costs, X, CycleOutcome.PAIRED))
        return out

    def _form_short(self) -> list[PairedCycle]:
        """Pair every waiting cycle with the poses there are (the pose stream stopped)."""
        self.pairing.flush_pending()
        out = self._form_ready()
        while self._cycles:
            start, end, costs = self._cycles.pop(0)
            X = self.pairing.form_descriptors(start, end, *costs)
            self.counters['cycles_short_of_poses'] += 1
            out.append(PairedCycle(start, end, costs, X, CycleOutcome.SHORT_OF_POSES))
        return out
