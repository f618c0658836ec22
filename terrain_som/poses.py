"""Rigid transforms and a short odometry buffer, so clouds can be placed without tf2.

Quaternions are (x, y, z, w) as in geometry_msgs.  Roll, pitch, yaw are fixed-axis
(extrinsic X, then Y, then Z) angles in radians, the URDF/tf2 convention, so
``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``.
"""

from __future__ import annotations

from bisect import bisect_left
from collections import deque
from dataclasses import dataclass

import numpy as np


def quaternion_from_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """(x, y, z, w) of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    return np.array([sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy,
                     cr * cp * sy - sr * sp * cy,
                     cr * cp * cy + sr * sp * sy])


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """3x3 rotation matrix of a (x, y, z, w) quaternion (normalised first)."""
    x, y, z, w = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def transform_matrix(translation: np.ndarray, quaternion: np.ndarray) -> np.ndarray:
    """4x4 homogeneous transform from a translation [m] and a (x, y, z, w) quaternion."""
    T = np.eye(4)
    T[:3, :3] = quaternion_to_matrix(quaternion)
    T[:3, 3] = translation
    return T


def apply_transform(T: np.ndarray, xyz: np.ndarray) -> np.ndarray:
    """Points (N, 3) [m] expressed in the parent frame of the 4x4 transform T (float32)."""
    R = T[:3, :3].astype(np.float32)
    return (xyz @ R.T + T[:3, 3].astype(np.float32)).astype(np.float32, copy=False)


def _slerp(q0: np.ndarray, q1: np.ndarray, a: float) -> np.ndarray:
    if np.dot(q0, q1) < 0:
        q1 = -q1
    q = (1 - a) * q0 + a * q1   # nlerp: odometry at 50 Hz rotates little between samples
    return q / np.linalg.norm(q)


@dataclass(frozen=True)
class Pose:
    """Position [m] and orientation (x, y, z, w) of base_link in the odometry frame."""

    stamp: float
    position: np.ndarray
    orientation: np.ndarray

    def matrix(self) -> np.ndarray:
        return transform_matrix(self.position, self.orientation)


class PoseBuffer:
    """Odometry poses of the last ``span`` seconds, interpolated at a query stamp.

    Stamps are header stamps in seconds.  A pose older than the newest one by more than
    ``span`` is forgotten; a time jump backwards (bag restarted) clears the buffer.
    """

    def __init__(self, span: float = 5.0) -> None:
        if not span > 0:
            raise ValueError(f'PoseBuffer span must be > 0 s, got {span!r}')
        self.span = float(span)
        self._stamps: deque[float] = deque()
        self._poses: deque[Pose] = deque()

    def __len__(self) -> int:
        return len(self._poses)

    def add(self, stamp: float, position, orientation) -> bool:
        """Add a pose; returns False (and stores nothing) for a non-finite one."""
        p = np.asarray(position, dtype=float)
        q = np.asarray(orientation, dtype=float)
        n = np.linalg.norm(q) if np.all(np.isfinite(q)) else 0.0
        if not (np.isfinite(stamp) and np.all(np.isfinite(p)) and n > 1e-9):
            return False
        if self._stamps and stamp < self._stamps[-1] - self.span:
            self.clear()
        if self._stamps and stamp <= self._stamps[-1]:
            if stamp == self._stamps[-1]:
                return True
            i = bisect_left(self._stamps, stamp)     # slightly out of order: insert
            self._stamps.insert(i, stamp)
            self._poses.insert(i, Pose(stamp, p, q / n))
        else:
            self._stamps.append(stamp)
            self._poses.append(Pose(stamp, p, q / n))
        while self._stamps[-1] - self._stamps[0] > self.span:
            self._stamps.popleft()
            self._poses.popleft()
        return True

    def clear(self) -> None:
        self._stamps.clear()
        self._poses.clear()

    def latest(self) -> Pose | None:
        return self._poses[-1] if self._poses else None

    def at(self, stamp: float, tolerance: float = 0.1) -> Pose | None:
        """Pose at ``stamp`` interpolated between neighbours, or None if not covered.

        A stamp up to ``tolerance`` seconds past either end uses the end pose.
        """
        if not self._poses:
            return None
        s = self._stamps
        if stamp <= s[0]:
            return self._poses[0] if s[0] - stamp <= tolerance else None
        if stamp >= s[-1]:
            return self._poses[-1] if stamp - s[-1] <= tolerance else None
        i = bisect_left(s, stamp)
        p0, p1 = self._poses[i - 1], self._poses[i]
        a = (stamp - s[i - 1]) / (s[i] - s[i - 1])
        return Pose(stamp, (1 - a) * p0.position + a * p1.position,
                    _slerp(p0.orientation, p1.orientation, a))
