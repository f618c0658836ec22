"""ROS-free, message-like records that the simulator streams (one class per topic type).

``terrain_som.ros.sim_messages`` turns each record into its ROS message; everything
here is plain numpy so the simulator runs without ROS.  Stamps are int nanoseconds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Stamped:
    """The header every record starts with: stamp [ns] and the frame of its data."""

    stamp_ns: int
    frame_id: str


@dataclass(frozen=True)
class CloudRecord(Stamped):
    """Organized RGB-D cloud: xyz (H, W, 3) float32 [m] in ``frame_id``, rgb (H, W, 3) uint8."""

    xyz: np.ndarray
    rgb: np.ndarray


@dataclass(frozen=True)
class ImuRecord(Stamped):
    """Body attitude quaternion (x, y, z, w) w.r.t. odom, gyro [rad/s], accel [m/s^2]."""

    orientation: tuple[float, float, float, float]
    angular_velocity: tuple[float, float, float]
    linear_acceleration: tuple[float, float, float]


@dataclass(frozen=True)
class OdomRecord(Stamped):
    """base_link pose in odom (position [m], quaternion) and body twist (vx [m/s], wz [rad/s])."""

    child_frame_id: str
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]
    linear_x: float
    angular_z: float


@dataclass(frozen=True)
class BatteryRecord(Stamped):
    """Battery voltage [V], current [A] (negative = discharging) and charge percentage [0-1]."""

    voltage: float
    current: float
    percentage: float
    capacity_ah: float
