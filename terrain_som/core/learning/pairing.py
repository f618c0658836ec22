"""Pairing of gait-cycle costs with the features of the cells the robot walked on.

The footprint (a disc of ``footprint_radius`` [m] on base_link's (x, y), map frame) is
swept along the poses of a gait cycle [start, end) [s]; every swept cell with features
gives one descriptor (d_sa, c1 [W], c2 [m/s], c3 [rad^2]).  docs/design/learner.md (pairing).
"""

from __future__ import annotations

import enum
import math
from typing import Any

import numpy as np

from terrain_som.core.descriptor import FEATURE_FIELDS, DescriptorProfile, get_profile
from terrain_som.core.grid import FootprintSweep, GridGeometry, cell_offset, shift_grid

#: Poses closer than this share of a cell to the last kept pose are skipped ...
POSE_STEP = 0.25
#: ... unless they are this much later [s] (so a standing robot's pose stays fresh).
POSE_STEP_S = 1.0
#: Positions farther than this from the map origin [m] are refused (the footprint sweep
#: overflows on absurd coordinates such as 1e300 m).
MAX_POSITION_M = 1e7
#: A pose stamp this much older than the last one [s] is a jump back in time.
TIME_JUMP_S = 1.0


class PoseOutcome(enum.Enum):
    """What :meth:`Pairing.observe_pose` did with a pose."""

    ACCEPTED = 'accepted'
    NOT_NEWER = 'not_newer'  # stamp not after the last pose: ignored
    INVALID = 'invalid'  # NaN/inf, or beyond MAX_POSITION_M: refused
    TIME_RESET = 'time_reset'  # time jumped back: pairing state reset, pose accepted


class Pairing:
    """Snapshots of cell features at first contact, and the descriptors of a gait cycle.

    ``geometry`` is the feature grid's (cells are (row, col)); ``history_s`` [s] is how
    long poses and superseded snapshots are kept; ``profile`` the descriptor profile
    whose features are paired (default ``paper``: d_sa).
    """

    def __init__(
        self,
        geometry: GridGeometry,
        footprint_radius: float = 0.15,
        max_cells_per_cycle: int = 20,
        seed: int = 0,
        allow_post_contact: bool = True,
        history_s: float = 60.0,
        profile: str | DescriptorProfile | None = None,
    ) -> None:
        self.profile = get_profile(profile)
        if int(max_cells_per_cycle) != max_cells_per_cycle or max_cells_per_cycle < 1:
            raise ValueError(
                f'max_cells_per_cycle must be a positive integer, got {max_cells_per_cycle}'
            )
        if not history_s > 0:
            raise ValueError(f'history_s must be positive [s], got {history_s}')
        self.sweep = FootprintSweep(footprint_radius, geometry)
        self.max_cells_per_cycle = int(max_cells_per_cycle)
        self.seed = int(seed)
        self.allow_post_contact = bool(allow_post_contact)
        self.history_s = float(history_s)
        #: Keep, for cells entered without features, the features they got later, dated
        #: (what :meth:`form_cycle`'s post-contact fallback reads); off unless the stamp
        #: order asks for it (InputOrder with ``features_by_stamp``), so that the features
        #: callback does no bookkeeping nobody reads.
        self.track_late = False
        self.counters: dict[str, int] = {
            'post_contact_cells': 0,
            'poses_ignored': 0,
            'poses_decimated': 0,
            'poses_invalid': 0,
            'time_resets': 0,
        }
        self._last_stamp: float | None = None  # last pose stamp received (any outcome)
        self.reset()

    @property
    def nbytes(self) -> int:
        """Memory of the latest features of every cell [bytes]."""
        return int(self._dsa.nbytes)

    @property
    def geometry(self) -> GridGeometry:
        """The grid the cells belong to."""
        return self.sweep.geometry

    def move_to(self, geometry: GridGeometry) -> None:
        """Follow a rolling window: re-index everything onto ``geometry`` (moved by whole cells).

        Cells still inside keep their features and snapshots; cells that leave are
        forgotten; poses are map coordinates and stay as they are.
        """
        drow, dcol = cell_offset(self.geometry, geometry)
        if (drow, dcol) == (0, 0):
            return
        ny, nx = geometry.shape

        def moved(cells):
            for r, c in cells:
                r2, c2 = r - drow, c - dcol
                if 0 <= r2 < ny and 0 <= c2 < nx:
                    yield (r, c), (r2, c2)

        self._dsa = shift_grid(self._dsa, drow, dcol, np.nan)
        self._dsa_seq = shift_grid(self._dsa_seq, drow, dcol, 0)
        self._unresolved = {new for _, new in moved(self._unresolved)}
        self._late = {new: self._late[old] for old, new in moved(list(self._late))}
        self._entries = {new: self._entries[old] for old, new in moved(list(self._entries))}
        self._covered = {new for _, new in moved(self._covered)}
        self.sweep = FootprintSweep(self.sweep.radius, geometry)

    def reset(self, forget_time: bool = False) -> None:
        """Forget features, snapshots and poses (counters are kept).

        ``forget_time`` also forgets the last pose stamp (a new time line begins, so the
        next pose is not taken for a jump back in time).
        """
        if forget_time:
            self._last_stamp = None
        nf = self.profile.n_features
        self._dsa = np.full((*self.geometry.shape, nf), np.nan)  # latest complete
        self._dsa_seq = np.zeros(self.geometry.shape, dtype=np.int64)  # features call that set it
        # Cells whose snapshot at some entry was None (no features at contact), and the
        # complete features they got afterwards: [(stamp [s], d_sa)], for the
        # post-contact fallback of cycles formed later than their end (form_cycle).
        self._unresolved: set[tuple[int, int]] = set()
        self._late: dict[tuple[int, int], list[tuple[float, np.ndarray]]] = {}
        self._entries: dict[tuple[int, int], list[tuple[float, np.ndarray | None]]] = {}
        self._covered: set[tuple[int, int]] = set()
        self._poses: list[tuple[float, float, float]] = []  # (stamp [s], x [m], y [m])
        self._n_poses = 0
        self._features_seen = 0  # observe_features calls so far
        self._features_at_pose = -1  # ... at the last kept pose
        self._pending = (-math.inf, 0.0, 0.0)  # newest pose skipped by decimation

    # -- features -------------------------------------------------------------------
    def observe_features(self, feature_set: Any, stamp: float | None = None) -> None:
        """Take the latest feature grid (indices (K, 2) (row, col), d_sa (K, 5), complete (K,)).

        Complete cells replace the stored d_sa of the cell; cells missing from the set or
        incomplete keep their last complete d_sa.  They apply to the poses observed from
        now on; ``stamp`` [s] (the features' data time, default: the newest pose's) only
        dates them for the post-contact fallback of :meth:`form_cycle`.
        """
        idx = np.asarray(feature_set.indices).reshape(-1, 2)
        if self.profile.feature_fields == FEATURE_FIELDS:
            feats = feature_set.d_sa
        else:
            feats = feature_set.features(self.profile)
        dsa = np.asarray(feats, dtype=np.float64).reshape(-1, self.profile.n_features)
        complete = np.asarray(feature_set.complete, dtype=bool).reshape(-1)
        if not (len(idx) == len(dsa) == len(complete)):
            raise ValueError(
                f'feature set fields disagree: {len(idx)} indices, {len(dsa)} '
                f'd_sa rows, {len(complete)} complete flags'
            )
        ok = complete & np.all(np.isfinite(dsa), axis=1) & self.geometry.contains(idx)
        self._flush_pending()  # cells touched so far see the features before this
        self._dsa[idx[ok, 0], idx[ok, 1]] = dsa[ok]
        self._features_seen += 1
        if self._unresolved:
            self._dsa_seq[idx[ok, 0], idx[ok, 1]] = self._features_seen
            if stamp is None:
                stamp = self._poses[-1][0] if self._poses else -math.inf
                stamp = max(stamp, self._pending[0])
            for cell in self._unresolved:
                if self._dsa_seq[cell] == self._features_seen:
                    self._late.setdefault(cell, []).append((float(stamp), self._dsa[cell].copy()))

    def _feature(self, cell: tuple[int, int]) -> np.ndarray | None:
        d = self._dsa[cell]
        return d.copy() if np.isfinite(d[0]) else None

    # -- poses ----------------------------------------------------------------------
    def observe_pose(self, stamp: float, x: float, y: float) -> PoseOutcome:
        """Take a base_link pose (stamp [s], x, y [m] in the map frame); see the module doc.

        Cells entering the footprint get a snapshot of their current d_sa (pre-contact
        features).
        """
        stamp, x, y = float(stamp), float(x), float(y)
        if (
            not (math.isfinite(stamp) and math.isfinite(x) and math.isfinite(y))
            or max(abs(x), abs(y)) > MAX_POSITION_M
        ):
            self.counters['poses_invalid'] += 1
            return PoseOutcome.INVALID
        outcome = PoseOutcome.ACCEPTED
        last, self._last_stamp = self._last_stamp, stamp
        if last is not None and stamp < last - TIME_JUMP_S:
            # Poses not newer than the last one are ignored: after a jump back in time
            # (bag restarted, or one absurd stamp) nothing would ever pair again.
            self.reset()
            self.counters['time_resets'] += 1
            outcome = PoseOutcome.TIME_RESET
        if self._poses and stamp <= max(self._poses[-1][0], self._pending[0]):
            self.counters['poses_ignored'] += 1
            return PoseOutcome.NOT_NEWER
        self._keep_pose(stamp, x, y, decimate=True)
        return outcome

    def _flush_pending(self) -> None:
        """Sweep up to the newest pose if decimation skipped it."""
        if self._pending[0] > -math.inf:
            self._keep_pose(*self._pending, decimate=False)

    def _keep_pose(self, stamp: float, x: float, y: float, decimate: bool) -> None:
        """Sweep from the last kept pose to (x, y); see observe_pose."""
        if self._poses:
            pt, px, py = self._poses[-1]
            # The hexapod moves ~0.4 mm between 50 Hz odometry poses: sweeping every
            # one is wasted work.  A pose closer than POSE_STEP of the cell size to
            # the last kept one (and less than POSE_STEP_S later) is skipped unless
            # features changed since that pose, so every snapshot holds exactly the
            # features a per-pose sweep would have taken (new features first sweep up
            # to the skipped pose); only the entry stamps of cells touched in between
            # are those of the next kept pose.
            step = POSE_STEP * self.geometry.resolution
            if (
                decimate
                and self._features_seen == self._features_at_pose
                and (x - px) ** 2 + (y - py) ** 2 < step * step
                and stamp - pt < POSE_STEP_S
            ):
                self.counters['poses_decimated'] += 1
                self._pending = (stamp, x, y)
                return
            touched, _ = self.sweep.segment((px, py), (x, y))
        else:
            touched = self.sweep.disc(x, y)
        for cell in map(tuple, touched.tolist()):
            if cell not in self._covered:
                snap = self._feature(cell)
                self._entries.setdefault(cell, []).append((stamp, snap))
                if snap is None and self.track_late:
                    self._unresolved.add(cell)
        self._covered = set(map(tuple, self.sweep.disc(x, y).tolist()))
        self._poses.append((stamp, x, y))
        self._pending = (-math.inf, 0.0, 0.0)
        self._features_at_pose = self._features_seen
        self._prune(stamp - self.history_s)

    def _prune(self, cutoff: float) -> None:
        """Forget poses and superseded snapshots older than ``cutoff`` [s]."""
        if self._poses[0][0] < cutoff:
            keep = next((i for i, p in enumerate(self._poses) if p[0] >= cutoff), len(self._poses))
            del self._poses[: max(0, keep - 1)]  # keep one pose before the cutoff
        self._n_poses += 1
        if self._n_poses % 500 == 0:
            for entries in self._entries.values():
                while len(entries) > 1 and entries[1][0] < cutoff:
                    entries.pop(0)
            for cell in list(self._unresolved):
                if all(snap is not None for _, snap in self._entries.get(cell, ())):
                    self._unresolved.discard(cell)
                    self._late.pop(cell, None)
                    continue
                late = self._late.get(cell)
                while late and len(late) > 1 and late[1][0] < cutoff:
                    late.pop(0)

    def _window(self, start: float, end: float) -> tuple[np.ndarray, np.ndarray]:
        """Polyline (P, 2) [m] of the window [start, end) and, per segment, its end pose stamp.

        The points are the poses with stamps in [start, end) plus the positions linearly
        interpolated at ``start`` and ``end`` where poses exist on both sides of them.  The
        "end pose stamp" of a segment is the stamp of the first pose at or after its end,
        i.e. of the observe_pose call that swept it (the reference for the snapshots).
        """
        if not self._poses:
            return np.empty((0, 2)), np.empty(0)
        poses = np.array(self._poses, dtype=np.float64)
        t = poses[:, 0]
        i0 = int(np.searchsorted(t, start, side='left'))  # first pose >= start
        i1 = int(np.searchsorted(t, end, side='left'))  # first pose >= end
        taus = list(t[i0:i1])
        if 0 < i0 < len(t) and t[i0] > start:
            taus.insert(0, start)
        if taus and 0 < i1 < len(t):
            taus.append(end)
        if not taus:
            return np.empty((0, 2)), np.empty(0)
        taus_a = np.array(taus)
        xy = np.stack(
            [np.interp(taus_a, t, poses[:, 1]), np.interp(taus_a, t, poses[:, 2])], axis=1
        )
        ends = taus_a[1:] if len(taus_a) > 1 else taus_a
        seg_end = t[np.minimum(np.searchsorted(t, ends, side='left'), len(t) - 1)]
        return xy, seg_end

    def _snapshot(self, cell: tuple[int, int], t_ref: float) -> np.ndarray | None:
        for stamp, snap in reversed(self._entries.get(cell, [])):
            if stamp <= t_ref:
                return snap
        return None

    # -- descriptors ------------------------------------------------------------------
    @property
    def newest_kept(self) -> float:
        """Stamp [s] of the newest pose swept (-inf before the first); see form_cycle."""
        return self._poses[-1][0] if self._poses else -math.inf

    def flush_pending(self) -> None:
        """Sweep up to the newest pose if decimation skipped it (end of the pose stream)."""
        self._flush_pending()

    def form_descriptors(
        self, start: float, end: float, c1: float, c2: float, c3: float
    ) -> np.ndarray:
        """Training descriptors (n, 8) of the gait cycle [start, end) [s] (nothing stored).

        Formed now from what has been observed (a pose skipped by decimation is swept
        first; the post-contact fallback takes the latest features).  See form_cycle for
        the form that does not depend on when it is called.
        """
        return self._form(start, end, (c1, c2, c3), ordered=False)

    def form_cycle(self, start: float, end: float, c1: float, c2: float, c3: float) -> np.ndarray:
        """Training descriptors (n, 8) of [start, end) [s], the same whenever it is called.

        For the stamp-ordered input of :class:`terrain_som.core.learning.ordering.InputOrder`:
        call it once a pose at or after ``end`` has been swept (:attr:`newest_kept` >=
        ``end``).  It only reads the history (poses, entry snapshots, and for the
        post-contact fallback the features stamped before the first swept pose at or
        after ``end``), so the result is the same right after that pose or many poses
        later (within ``history_s``).  Nothing stored; the state is not changed.  The
        fallback needs :attr:`track_late` (InputOrder sets it).
        """
        return self._form(start, end, (c1, c2, c3), ordered=True)

    def _form(self, start: float, end: float, costs_in: tuple, ordered: bool) -> np.ndarray:
        start, end = float(start), float(end)
        costs = np.array(costs_in, dtype=np.float64)
        if not (math.isfinite(start) and math.isfinite(end) and start < end):
            raise ValueError(f'gait cycle needs finite start < end [s], got [{start}, {end})')
        if not np.all(np.isfinite(costs)):
            raise ValueError(f'gait cycle costs must be finite, got {costs}')
        if not ordered:
            self._flush_pending()
        xy, seg_end = self._window(start, end)
        ref = math.inf
        if ordered and self._poses:
            t = [p[0] for p in self._poses]
            i1 = int(np.searchsorted(t, end, side='left'))
            ref = t[i1] if i1 < len(t) else math.inf
        cells, seg = self.sweep.path(xy)
        rows: list[np.ndarray] = []
        for (row, col), k in zip(cells.tolist(), seg.tolist()):
            snap = self._snapshot((row, col), float(seg_end[k]))
            if snap is None and self.allow_post_contact:
                cell = (row, col)
                snap = self._late_feature(cell, ref) if ordered else self._feature(cell)
                if snap is not None:
                    self.counters['post_contact_cells'] += 1
            if snap is not None:
                rows.append(snap)
        n, m = len(rows), self.max_cells_per_cycle
        if n > m:
            rng = np.random.default_rng([self.seed, int(round(start * 1e6)) & (2**63 - 1)])
            stride = n / m
            pick = np.floor(rng.uniform(0.0, stride) + stride * np.arange(m)).astype(int)
            rows = [rows[i] for i in np.minimum(pick, n - 1)]
        X = np.empty((len(rows), self.profile.dim))
        if rows:
            X[:, self.profile.feature_slice] = np.array(rows)
            X[:, self.profile.cost_slice] = costs
        return X

    def _late_feature(self, cell: tuple[int, int], ref: float) -> np.ndarray | None:
        """Return the latest complete features stamped before ``ref`` [s] after a None entry."""
        for stamp, d in reversed(self._late.get(cell, ())):
            if stamp < ref:
                return d.copy()
        return None
