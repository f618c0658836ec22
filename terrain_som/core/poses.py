"""Poses and quaternions: rigid transforms, Euler angles and a short odometry buffer.

Quaternions are (x, y, z, w) as in geometry_msgs.  Roll, pitch, yaw are fixed-axis
(extrinsic X, then Y, then Z) angles in radians, the URDF/tf2 convention, so
``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``.  Every quaternion formula of terrain_som lives
here; the message layer only copies the four numbers into geometry_msgs.
"""

from __future__ import annotations

import math
from bisect import bisect_left
from collections import deque
from dataclasses import dataclass

import numpy as np


def quaternion_to_matrix(quaternion) -> np.ndarray:
    """Unit-normalised quaternion (x, y, z, w) -> 3x3 rotation matrix."""
    q = np.asarray(quaternion, dtype=np.float64).reshape(-1)
    if q.shape != (4,) or not np.all(np.isfinite(q)):
        raise ValueError(f'quaternion must be 4 finite numbers (x, y, z, w), got {quaternion}')
    n = np.linalg.norm(q)
    if n < 1e-12:
        raise ValueError('quaternion has zero norm')
    x, y, z, w = q / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def roll_from_quaternion(x, y, z, w) -> np.ndarray | float:
    """Roll [rad] of quaternion(s) (x, y, z, w); vectorised, NaN for zero-norm or non-finite.

    ZYX (yaw-pitch-roll, R = Rz(yaw) Ry(pitch) Rx(roll)) convention, as ROS/tf2 getRPY:
    roll = atan2(2 (w x + y z), w^2 - x^2 - y^2 + z^2), in (-pi, pi].  This form is
    invariant to the quaternion's scale, so non-unit quaternions need no normalisation.
    """
    if all(type(v) is float for v in (x, y, z, w)):  # one IMU sample: no numpy overhead
        n2 = x * x + y * y + z * z + w * w
        if not (math.isfinite(n2) and n2 > 1e-24):
            return math.nan
        return math.atan2(2.0 * (w * x + y * z), w * w - x * x - y * y + z * z)
    x, y, z, w = (np.asarray(v, dtype=np.float64) for v in (x, y, z, w))
    n2 = x * x + y * y + z * z + w * w
    with np.errstate(invalid='ignore'):
        r = np.arctan2(2.0 * (w * x + y * z), w * w - x * x - y * y + z * z)
        bad = ~(np.isfinite(n2) & (n2 > 1e-24))
    r = np.where(bad, np.nan, r)
    return float(r) if r.ndim == 0 else r


def body_orientation(q_world_sensor, R_body_sensor: np.ndarray) -> np.ndarray:
    """Orientation (x, y, z, w) of the body in the world, from a sensor's on the body.

    ``q_world_sensor``: orientation an IMU reports (its frame in the world);
    ``R_body_sensor``: rotation of the IMU's frame in the body frame (body <- sensor, as TF
    gives it).  R_world_body = R_world_sensor R_body_sensor^T.
    """
    R = quaternion_to_matrix(q_world_sensor) @ np.asarray(R_body_sensor, dtype=np.float64).T
    T = np.eye(4)
    T[:3, :3] = R
    return matrix_to_translation_quaternion(T)[1]


def yaw_from_quaternion(x: float, y: float, z: float, w: float) -> float:
    """Yaw [rad] in [-pi, pi] of a quaternion (x, y, z, w); need not be normalised.

    For a tilted orientation this is the z-y-x Euler yaw (heading of the rotated x axis
    projected on the xy plane).
    """
    x, y, z, w = float(x), float(y), float(z), float(w)
    return math.atan2(2.0 * (w * z + x * y), w * w + x * x - y * y - z * z)


def quaternion_from_yaw(yaw: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation by ``yaw`` [rad] about +z (roll = pitch = 0)."""
    half = 0.5 * float(yaw)
    return 0.0, 0.0, math.sin(half), math.cos(half)


def rpy_to_quaternion(roll, pitch, yaw) -> np.ndarray:
    """(x, y, z, w) of R = Rz(yaw) Ry(pitch) Rx(roll) [rad]; arrays give (..., 4)."""
    roll, pitch, yaw = (np.asarray(a, dtype=np.float64) for a in (roll, pitch, yaw))
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    return np.stack(
        [
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy,
        ],
        -1,
    )


def rpy_to_matrix(roll, pitch, yaw) -> np.ndarray:
    """Rotation matrix R = Rz(yaw) Ry(pitch) Rx(roll) [rad]: (3, 3), or (..., 3, 3)."""
    roll, pitch, yaw = np.broadcast_arrays(
        *(np.asarray(a, dtype=np.float64) for a in (roll, pitch, yaw))
    )
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    r = np.empty(roll.shape + (3, 3))
    r[..., 0, 0] = cy * cp
    r[..., 0, 1] = cy * sp * sr - sy * cr
    r[..., 0, 2] = cy * sp * cr + sy * sr
    r[..., 1, 0] = sy * cp
    r[..., 1, 1] = sy * sp * sr + cy * cr
    r[..., 1, 2] = sy * sp * cr - cy * sr
    r[..., 2, 0] = -sp
    r[..., 2, 1] = cp * sr
    r[..., 2, 2] = cp * cr
    return r


def pose_matrix(translation, quaternion) -> np.ndarray:
    """4x4 homogeneous transform child -> parent from translation (3,) [m] and (x, y, z, w)."""
    t = np.asarray(translation, dtype=np.float64).reshape(-1)
    if t.shape != (3,) or not np.all(np.isfinite(t)):
        raise ValueError(f'translation must be 3 finite numbers, got {translation}')
    T = np.eye(4)
    T[:3, :3] = quaternion_to_matrix(quaternion)
    T[:3, 3] = t
    return T


def pose_matrix_xyz_rpy(xyz, rpy) -> np.ndarray:
    """4x4 transform from xyz [m] + roll/pitch/yaw [rad] (URDF/static-extrinsic style)."""
    return pose_matrix(xyz, rpy_to_quaternion(*np.asarray(rpy, dtype=np.float64)))


def compose(*transforms: np.ndarray) -> np.ndarray:
    """Multiply 4x4 transforms left to right (map_T_base, base_T_cam -> map_T_cam)."""
    out = np.eye(4)
    for T in transforms:
        T = np.asarray(T, dtype=np.float64)
        if T.shape != (4, 4):
            raise ValueError(f'transforms must be 4x4, got {T.shape}')
        out = out @ T
    return out


def matrix_to_translation_quaternion(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """4x4 transform -> (translation (3,), quaternion (x, y, z, w) with w >= 0)."""
    T = np.asarray(T, dtype=np.float64)
    R = T[:3, :3]
    tr = np.trace(R)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, s / 4]
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + R[i, i] - R[j, j] - R[k, k])
        q = [0.0, 0.0, 0.0, (R[k, j] - R[j, k]) / s]
        q[i] = s / 4
        q[j] = (R[j, i] + R[i, j]) / s
        q[k] = (R[k, i] + R[i, k]) / s
    q = np.asarray(q)
    q /= np.linalg.norm(q)
    if q[3] < 0:
        q = -q
    return T[:3, 3].copy(), q


def apply_transform(T: np.ndarray, xyz: np.ndarray, dtype=np.float32) -> np.ndarray:
    """Points (N, 3) [m] of the child frame of the 4x4 transform T, in its parent frame."""
    R = T[:3, :3].astype(dtype)
    return (xyz.astype(dtype, copy=False) @ R.T + T[:3, 3].astype(dtype)).astype(dtype, copy=False)


def transform_points(xyz: np.ndarray, translation, quaternion) -> np.ndarray:
    """Points (..., 3) in a child frame -> (N, 3) float64 in the parent frame.

    ``translation`` (3,) [m] and ``quaternion`` (x, y, z, w) are the pose of the child
    frame in the parent frame (as in a TransformStamped or an Odometry pose).
    """
    p = np.asarray(xyz)
    if p.shape[-1:] != (3,):
        raise ValueError(f'points must have shape (..., 3), got {p.shape}')
    return apply_transform(
        pose_matrix(translation, quaternion), p.reshape(-1, 3), dtype=np.float64
    )


def nlerp(q0: np.ndarray, q1: np.ndarray, a: float) -> np.ndarray:
    """Rotation a of the way from unit quaternion q0 to q1 (normalised lerp, shorter arc)."""
    if np.dot(q0, q1) < 0:
        q1 = -q1
    q = (1 - a) * q0 + a * q1  # nlerp: odometry at 50 Hz rotates little between samples
    return q / np.linalg.norm(q)


@dataclass(frozen=True)
class Pose:
    """Position [m] and orientation (x, y, z, w) of base_link in the odometry frame."""

    stamp: float
    position: np.ndarray
    orientation: np.ndarray

    def matrix(self) -> np.ndarray:
        return pose_matrix(self.position, self.orientation)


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
        finite = math.isfinite  # per odometry message: cheaper than np.isfinite on 3 or 4
        n = math.hypot(*q) if all(map(finite, q)) else 0.0  # hypot: no overflow
        if not (finite(stamp) and all(map(finite, p)) and n > 1e-9):
            return False
        if self._stamps and stamp < self._stamps[-1] - self.span:
            self.clear()
        if self._stamps and stamp <= self._stamps[-1]:
            if stamp == self._stamps[-1]:
                return True
            i = bisect_left(self._stamps, stamp)  # slightly out of order: insert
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
        return Pose(
            stamp,
            (1 - a) * p0.position + a * p1.position,
            nlerp(p0.orientation, p1.orientation, a),
        )
