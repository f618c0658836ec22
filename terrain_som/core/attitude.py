"""Body attitude from a raw IMU (gyro + accelerometer), for c3 when an Imu has no orientation.

The roll is fused from gyro [rad/s] and accelerometer [m/s^2] by the x-io Fusion AHRS
(``imufusion``, a complementary filter with proportional ``gain``), one filter per IMU
frame; NWU world (z up), quaternions (x, y, z, w).  A filter restarts when its stamps go
backwards or leave a gap longer than ``max_dt`` seconds.  Details: docs/raw_imu.md and
docs/design/proprioception.md.
"""

from __future__ import annotations

import math

import numpy as np

#: Values of the proprioception node's ``imu_orientation`` parameter.
ORIENTATION_SOURCES: tuple[str, str, str] = ('auto', 'message', 'estimate')
#: Default proportional gain of the filter (Fusion's default).
DEFAULT_GAIN = 0.5
#: Default longest step between two samples of one IMU before its filter restarts [s].
DEFAULT_MAX_DT = 1.0
#: Standard gravity [m/s^2] (accelerometer -> g).
STANDARD_GRAVITY = 9.80665
_DEG = 180.0 / math.pi
_NAN_QUATERNION = (math.nan, math.nan, math.nan, math.nan)


def has_orientation(covariance0: float, quaternion) -> bool:
    """Whether an Imu carries an orientation (x, y, z, w).

    Not when ``orientation_covariance[0] == -1`` (REP-145: no estimate) or the quaternion
    is zero.
    """
    if covariance0 == -1.0:
        return False
    n2 = sum(float(v) * float(v) for v in quaternion)
    return not (math.isfinite(n2) and n2 < 1e-24)


def estimates_attitude(source: str, covariance0: float, quaternion) -> bool:
    """Whether the roll of this Imu comes from the filter, not the message's orientation.

    ``source`` 'estimate': always; 'auto': when the message has no orientation.
    """
    if source not in ORIENTATION_SOURCES:
        raise ValueError(f'source must be one of {ORIENTATION_SOURCES}, got {source!r}')
    if source == 'auto':
        return not has_orientation(covariance0, quaternion)
    return source == 'estimate'


def _quaternion_from_gravity(accel: tuple[float, float, float]) -> np.ndarray:
    """(w, x, y, z) with the roll and pitch of the measured gravity, yaw 0 (Fusion's order)."""
    ax, ay, az = accel
    roll = math.atan2(ay, az)
    pitch = math.atan2(-ax, math.hypot(ay, az))
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    return np.array([cr * cp, sr * cp, cr * sp, -sr * sp])


class AttitudeFilter:
    """Gyro + accelerometer attitude of one IMU (Fusion AHRS, no magnetometer).

    :meth:`update` takes the stamp [s], gyro [rad/s] and accelerometer [m/s^2], both in
    the frame whose attitude is wanted, and returns its orientation (x, y, z, w) in an
    NWU world (yaw drifts, roll and pitch do not).
    """

    def __init__(self, gain: float = DEFAULT_GAIN, max_dt: float = DEFAULT_MAX_DT) -> None:
        import imufusion

        if not (math.isfinite(gain) and gain > 0):
            raise ValueError(f'gain must be a positive number, got {gain}')
        if not (math.isfinite(max_dt) and max_dt > 0):
            raise ValueError(f'max_dt must be a positive number of seconds, got {max_dt}')
        self.gain = float(gain)
        self.max_dt = float(max_dt)
        self._ahrs = imufusion.Ahrs()
        self._ahrs.set_settings(
            imufusion.AhrsSettings(convention=imufusion.CONVENTION_NWU, gain=self.gain)
        )
        self._last: float | None = None
        self._q = _NAN_QUATERNION
        #: Restarts after the first sample (backwards stamps or gaps > max_dt).
        self.restarts = 0

    def update(self, stamp: float, gyro, accel) -> tuple[float, float, float, float]:
        """Orientation (x, y, z, w) after this sample; NaN for a sample it cannot use.

        Unusable: a non-finite stamp, gyro or accelerometer, or a zero accelerometer;
        such a sample leaves the filter as it was.
        """
        gx, gy, gz = (float(v) for v in gyro)
        ax, ay, az = (float(v) for v in accel)
        stamp = float(stamp)
        # plain floats, not numpy: this runs for every sample of a 400 Hz IMU
        if not math.isfinite(stamp + gx + gy + gz + ax + ay + az):
            return _NAN_QUATERNION
        if ax == 0.0 and ay == 0.0 and az == 0.0:
            return _NAN_QUATERNION
        last = self._last
        if last is not None and stamp == last:
            return self._q  # a repeated stamp: nothing to integrate
        if last is None or stamp < last or stamp - last > self.max_dt:
            if last is not None:
                self.restarts += 1
            self._ahrs.restart()
            self._ahrs.set_quaternion(_quaternion_from_gravity((ax, ay, az)))
        else:
            self._ahrs.set_sample_period(stamp - last)
            self._ahrs.update_no_magnetometer(
                np.array((gx * _DEG, gy * _DEG, gz * _DEG)),
                np.array((ax / STANDARD_GRAVITY, ay / STANDARD_GRAVITY, az / STANDARD_GRAVITY)),
            )
        self._last = stamp
        w, x, y, z = self._ahrs.get_quaternion().tolist()
        self._q = (x, y, z, w)
        return self._q

    @property
    def starting(self) -> bool:
        """True during Fusion's start-up (3 s of a ramped gain after a (re)start)."""
        return bool(self._ahrs.get_flags().startup)


class AttitudeEstimator:
    """One :class:`AttitudeFilter` per IMU frame; gyro/accelerometer rotated into the body.

    ``update(frame, stamp, gyro, accel, R_body_sensor)``: ``R_body_sensor`` (3x3,
    body <- sensor, as TF gives it) rotates both vectors into the body frame before they
    reach the filter, so the estimate is the body's attitude; None when the IMU is the
    body frame.  (An IMU rigidly on the body sees the body's rate; its lever arm adds
    centripetal acceleration, negligible for roll.)
    """

    def __init__(self, gain: float = DEFAULT_GAIN, max_dt: float = DEFAULT_MAX_DT) -> None:
        AttitudeFilter(gain, max_dt)  # validate now, not at the first sample
        self.gain = float(gain)
        self.max_dt = float(max_dt)
        self.filters: dict[str, AttitudeFilter] = {}

    def update(
        self, frame: str, stamp: float, gyro, accel, R_body_sensor=None
    ) -> tuple[float, float, float, float]:
        """Body orientation (x, y, z, w) from this IMU sample (NaN if unusable)."""
        f = self.filters.get(frame)
        if f is None:
            f = self.filters[frame] = AttitudeFilter(self.gain, self.max_dt)
        f.max_dt = self.max_dt
        if R_body_sensor is not None:
            (a, b, c), (d, e, g), (h, i, j) = np.asarray(R_body_sensor, dtype=np.float64).tolist()
            x, y, z = (float(v) for v in gyro)
            gyro = (a * x + b * y + c * z, d * x + e * y + g * z, h * x + i * y + j * z)
            x, y, z = (float(v) for v in accel)
            accel = (a * x + b * y + c * z, d * x + e * y + g * z, h * x + i * y + j * z)
        return f.update(stamp, gyro, accel)

    @property
    def restarts(self) -> int:
        """Restarts of all filters (backwards stamps or gaps > max_dt)."""
        return sum(f.restarts for f in self.filters.values())
