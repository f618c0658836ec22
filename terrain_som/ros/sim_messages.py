"""ROS messages of the simulator's records: one builder per message type (needs rclpy).

The ROS side of :mod:`terrain_som.sim`, which stays numpy-only.
"""

from __future__ import annotations

import struct

import numpy as np
from nav_msgs.msg import Odometry
from sensor_msgs.msg import BatteryState, Imu, PointCloud2

from terrain_som.ros.conversions import ns_to_stamp
from terrain_som.ros.pointcloud import xyz_rgb_to_pointcloud2
from terrain_som.sim.records import BatteryRecord, CloudRecord, ImuRecord, OdomRecord

#: Diagonal covariances published with the simulated sensors.
ORIENTATION_VAR = 1e-6  # [rad^2]
GYRO_VAR = 4e-6  # [(rad/s)^2]
ACCEL_VAR = 9e-4  # [(m/s^2)^2]
POSE_VAR = 1e-4  # [m^2], [rad^2]
TWIST_VAR = 1e-5  # [(m/s)^2], [(rad/s)^2]


def _diag(n: int, v: float) -> list[float]:
    """Row-major n x n covariance with ``v`` on the diagonal."""
    out = [0.0] * (n * n)
    for i in range(n):
        out[(n + 1) * i] = v
    return out


#: The covariances as arrays: a message takes a copy (an array skips the per-element check)
_COV = {
    'orientation': np.array(_diag(3, ORIENTATION_VAR)),
    'gyro': np.array(_diag(3, GYRO_VAR)),
    'accel': np.array(_diag(3, ACCEL_VAR)),
    'pose': np.array(_diag(6, POSE_VAR)),
    'twist': np.array(_diag(6, TWIST_VAR)),
}


def _f32(v: float) -> float:
    """``v`` rounded to float32, as a float32 field holds it after a CDR round trip."""
    return float(np.float32(v))


def _stamped(cls, rec):
    """Return a message of ``cls`` with the record's stamp and frame in its header."""
    msg = cls()
    msg.header.stamp = ns_to_stamp(rec.stamp_ns)
    msg.header.frame_id = rec.frame_id
    return msg


def cloud_message(rec: CloudRecord) -> PointCloud2:
    """Organized PointCloud2 (x, y, z float32 + packed rgb, point_step 16, NaN = no return)."""
    return xyz_rgb_to_pointcloud2(
        rec.xyz, rec.rgb, rec.frame_id, ns_to_stamp(rec.stamp_ns), point_step=16
    )


def imu_message(rec: ImuRecord) -> Imu:
    """sensor_msgs/Imu with orientation, angular velocity, linear acceleration."""
    msg = _stamped(Imu, rec)
    o, w, a = rec.orientation, rec.angular_velocity, rec.linear_acceleration
    msg.orientation.x, msg.orientation.y, msg.orientation.z, msg.orientation.w = o
    msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z = w
    msg.linear_acceleration.x, msg.linear_acceleration.y, msg.linear_acceleration.z = a
    msg.orientation_covariance = _COV['orientation'].copy()
    msg.angular_velocity_covariance = _COV['gyro'].copy()
    msg.linear_acceleration_covariance = _COV['accel'].copy()
    return msg


def odometry_message(rec: OdomRecord) -> Odometry:
    """nav_msgs/Odometry of base_link in odom (twist in base_link)."""
    msg = _stamped(Odometry, rec)
    msg.child_frame_id = rec.child_frame_id
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    p.x, p.y, p.z = rec.position
    q.x, q.y, q.z, q.w = rec.orientation
    msg.twist.twist.linear.x = rec.linear_x
    msg.twist.twist.angular.z = rec.angular_z
    msg.pose.covariance = _COV['pose'].copy()
    msg.twist.covariance = _COV['twist'].copy()
    return msg


def battery_message(rec: BatteryRecord) -> BatteryState:
    """sensor_msgs/BatteryState; |voltage * current| is the instantaneous power [W]."""
    msg = _stamped(BatteryState, rec)
    # float32 fields: rounded here so that the message equals the one its CDR decodes to
    msg.voltage = _f32(rec.voltage)
    msg.current = _f32(rec.current)
    msg.percentage = _f32(rec.percentage)
    msg.capacity = _f32(rec.capacity_ah)
    msg.design_capacity = _f32(rec.capacity_ah)
    msg.charge = _f32(rec.capacity_ah * rec.percentage)
    msg.temperature = float('nan')
    msg.power_supply_status = BatteryState.POWER_SUPPLY_STATUS_DISCHARGING
    msg.power_supply_health = BatteryState.POWER_SUPPLY_HEALTH_GOOD
    msg.power_supply_technology = BatteryState.POWER_SUPPLY_TECHNOLOGY_LIPO
    msg.present = True
    return msg


_BUILDERS = {
    CloudRecord: cloud_message,
    ImuRecord: imu_message,
    OdomRecord: odometry_message,
    BatteryRecord: battery_message,
}


_ENCAPSULATION = b'\x00\x01\x00\x00'  # CDR, little endian
_COV_CDR = {k: v.astype('<f8').tobytes() for k, v in _COV.items()}  # little endian


def _cdr_string(out: bytearray, text: str) -> None:
    """Append a CDR string (uint32 length with the NUL, the bytes, NUL) at 4-alignment."""
    out += bytes(-(len(out) - 4) % 4)
    data = text.encode()
    out += struct.pack('<I', len(data) + 1) + data + b'\x00'


def _cdr_header(rec) -> bytearray:
    """Return the encapsulation and the std_msgs/Header of a record, as CDR."""
    sec, nanosec = divmod(int(rec.stamp_ns), 1_000_000_000)
    out = bytearray(_ENCAPSULATION + struct.pack('<iI', sec, nanosec))
    _cdr_string(out, rec.frame_id)
    return out


def _pad8(out: bytearray) -> None:
    out += bytes(-(len(out) - 4) % 8)


def imu_cdr(rec: ImuRecord) -> bytes:
    """Pack the canonical CDR (zero padding) of :func:`imu_message` (rec) directly."""
    out = _cdr_header(rec)
    _pad8(out)
    out += struct.pack('<4d', *rec.orientation) + _COV_CDR['orientation']
    out += struct.pack('<3d', *rec.angular_velocity) + _COV_CDR['gyro']
    out += struct.pack('<3d', *rec.linear_acceleration) + _COV_CDR['accel']
    return bytes(out)


def odometry_cdr(rec: OdomRecord) -> bytes:
    """Pack the canonical CDR (zero padding) of :func:`odometry_message` (rec) directly."""
    out = _cdr_header(rec)
    _cdr_string(out, rec.child_frame_id)
    _pad8(out)
    out += struct.pack('<3d', *rec.position) + struct.pack('<4d', *rec.orientation)
    out += _COV_CDR['pose']
    out += struct.pack('<6d', rec.linear_x, 0.0, 0.0, 0.0, 0.0, rec.angular_z)
    out += _COV_CDR['twist']
    return bytes(out)


#: Records whose canonical CDR is packed without building the ROS message (the bulk).
CDR_ENCODERS = {ImuRecord: imu_cdr, OdomRecord: odometry_cdr}


def to_message(rec):
    """Build the ROS message of any simulator record."""
    try:
        return _BUILDERS[type(rec)](rec)
    except KeyError:
        raise ValueError(f'no ROS message builder for {type(rec).__name__}') from None
