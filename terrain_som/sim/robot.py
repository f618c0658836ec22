"""Hexapod gait and proprioceptive signals: power, odometry and IMU attitude.

Per 10 s gait cycle the cost targets (c1 [W], c2 [m/s], c3 [rad^2]) are drawn from
Table 1, and the instantaneous signals are rescaled so that aggregating the streams
reproduces them.  Frames: base_link in odom (origin on the ground under the body
centre, x forward, z up); roll/pitch/yaw are ZYX.  See docs/design/sim.md.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from terrain_som.core.table1 import TABLE1, TERRAINS

GAIT_CYCLE_S = 10.0  # [s] length of one gait cycle (the paper's 10 s window)
GRAVITY = 9.80665  # [m/s^2]


def _lognormal_params(mean: float, sd: float) -> tuple[float, float]:
    s2 = np.log1p((sd / mean) ** 2)
    return float(np.log(mean) - 0.5 * s2), float(np.sqrt(s2))


class CostModel:
    """Per-gait-cycle cost distribution of every terrain, from Table 1 (SI units)."""

    def __init__(self, scale_sd: float = 1.0) -> None:
        if scale_sd < 0:
            raise ValueError(f'scale_sd must be >= 0, got {scale_sd}')
        self.scale_sd = float(scale_sd)

    def draw(self, terrain: str, rng: np.random.Generator, n: int | None = None) -> np.ndarray:
        """(3,) or (n, 3) cycle targets (c1 W, c2 m/s, c3 rad^2) for ``terrain``."""
        if terrain not in TABLE1:
            raise ValueError(f'unknown terrain {terrain!r}; expected one of {TERRAINS}')
        row = TABLE1[terrain]
        size = 1 if n is None else n
        out = np.empty((size, 3))
        out[:, 0] = rng.normal(row.c1, row.sd_c1 * self.scale_sd, size)
        for col, (m, sd) in ((1, (row.c2, row.sd_c2)), (2, (row.c3, row.sd_c3))):
            sd = sd * self.scale_sd
            if sd == 0:
                out[:, col] = m
            else:
                mu, sig = _lognormal_params(m, sd)
                out[:, col] = rng.lognormal(mu, sig, size)
        return out[0] if n is None else out

    def describe(self) -> dict:
        """JSON-able description for the ground-truth sidecar."""
        return {
            'source': 'terrain_som.core.table1.TABLE1 (SI units)',
            'distributions': {
                'c1': 'normal(mean, sd)',
                'c2': 'lognormal(mean, sd)',
                'c3': 'lognormal(mean, sd)',
            },
            'scale_sd': self.scale_sd,
            'window_s': GAIT_CYCLE_S,
            'terrains': {
                t: {'mean': TABLE1[t].mean.tolist(), 'sd': TABLE1[t].std.tolist()}
                for t in TERRAINS
            },
        }


@dataclass(frozen=True)
class RobotModel:
    """Hexapod body, gait and sensor-rate parameters (defaults documented inline)."""

    imu_rate: float = 100.0  # [Hz] sensor_msgs/Imu
    odom_rate: float = 50.0  # [Hz] nav_msgs/Odometry
    battery_rate: float = 10.0  # [Hz] sensor_msgs/BatteryState
    gait_frequency: float = 1.2  # [Hz] tripod step frequency
    half_width: float = 0.15  # [m] lateral foot offset from the body axis
    half_length: float = 0.20  # [m] longitudinal foot offset
    power_oscillation: float = 1.2  # [W] amplitude of the step-synchronous power ripple
    power_noise: float = 0.35  # [W] white noise sd
    speed_oscillation: float = 0.35  # relative amplitude of the forward-speed ripple
    speed_noise: float = 0.10  # relative white noise sd of the forward speed
    roll_oscillation: float = 0.02  # [rad] gait sway amplitude before rescaling
    roll_noise: float = 0.01  # [rad]
    pitch_oscillation: float = 0.01  # [rad]
    gyro_noise: float = 0.002  # [rad/s]
    accel_noise: float = 0.03  # [m/s^2]
    voltage_full: float = 12.6  # [V] open-circuit voltage at t0
    voltage_drop_rate: float = 2e-5  # [V/s] slow discharge of the open-circuit voltage
    internal_resistance: float = 0.08  # [ohm]
    voltage_noise: float = 0.004  # [V]
    capacity_ah: float = 5.0  # [Ah]
    odom_drift: bool = False  # add a random-walk heading/position drift to /odom
    drift_heading_rate: float = 2e-4  # [rad/sqrt(s)] heading random walk when drifting
    drift_scale_error: float = 0.02  # relative odometric scale error when drifting

    def __post_init__(self) -> None:
        for name in ('imu_rate', 'odom_rate', 'battery_rate', 'gait_frequency'):
            if getattr(self, name) <= 0:
                raise ValueError(f'{name} must be positive, got {getattr(self, name)}')


class Route:
    """A smooth planar path parameterised by arc length s [m] (world/odom frame)."""

    def __init__(self, waypoints: np.ndarray, smoothing: int = 4, spacing: float = 0.01):
        pts = np.asarray(waypoints, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 2:
            raise ValueError(f'waypoints must be (N>=2, 2), got {pts.shape}')
        for _ in range(smoothing):  # Chaikin corner cutting, ends kept
            q = 0.75 * pts[:-1] + 0.25 * pts[1:]
            r = 0.25 * pts[:-1] + 0.75 * pts[1:]
            pts = np.vstack([pts[:1], np.stack([q, r], 1).reshape(-1, 2), pts[-1:]])
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        n = max(2, int(np.ceil(s[-1] / spacing)) + 1)
        self.s = np.linspace(0.0, s[-1], n)
        self.xy = np.stack([np.interp(self.s, s, pts[:, 0]), np.interp(self.s, s, pts[:, 1])], 1)
        d = np.gradient(self.xy, axis=0)
        self.heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
        self.waypoints = np.asarray(waypoints, dtype=np.float64)

    @property
    def length(self) -> float:
        """Total arc length [m]."""
        return float(self.s[-1])

    def pose(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """x, y [m] and heading [rad] at arc lengths ``s`` (clamped to the route)."""
        s = np.asarray(s, dtype=np.float64)
        return (
            np.interp(s, self.s, self.xy[:, 0]),
            np.interp(s, self.s, self.xy[:, 1]),
            np.interp(s, self.s, self.heading),
        )


@dataclass
class CycleSignals:
    """Instantaneous signals of one gait cycle (stamps in seconds from the bag start)."""

    t_odom: np.ndarray  # (No,) [s]
    pos: np.ndarray  # (No, 3) base_link position in odom [m]
    yaw: np.ndarray  # (No,) [rad]
    roll_o: np.ndarray  # (No,) roll at odom stamps [rad]
    pitch_o: np.ndarray  # (No,) [rad]
    v_forward: np.ndarray  # (No,) [m/s]
    yaw_rate: np.ndarray  # (No,) [rad/s]
    t_imu: np.ndarray  # (Ni,) [s]
    roll: np.ndarray  # (Ni,) [rad]
    pitch: np.ndarray  # (Ni,) [rad]
    yaw_imu: np.ndarray  # (Ni,) [rad]
    gyro: np.ndarray  # (Ni, 3) [rad/s] body frame
    accel: np.ndarray  # (Ni, 3) [m/s^2] body frame (specific force)
    t_batt: np.ndarray  # (Nb,) [s]
    voltage: np.ndarray  # (Nb,) [V]
    current: np.ndarray  # (Nb,) [A], negative = discharging (BatteryState convention)
    power: np.ndarray  # (Nb,) [W] = |V * I|
    s_odom: np.ndarray  # (No,) true arc length along the route [m]
    s_end: float  # arc length at the end of the cycle [m]


def _times(t_start: float, rate: float) -> np.ndarray:
    n = int(round(GAIT_CYCLE_S * rate))
    return t_start + (np.arange(n) + 0.5) / rate


def terrain_attitude(
    height_at, x: np.ndarray, y: np.ndarray, yaw: np.ndarray, model: RobotModel
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Roll, pitch [rad] and base height [m] of the body standing on the height field.

    Feet at (+-half_length, +-half_width) in the body frame; roll > 0 when the left side
    is higher, pitch > 0 when the front is lower (ROS conventions).
    """
    c, s = np.cos(yaw), np.sin(yaw)
    feet = {}
    for fx, fy in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
        bx, by = fx * model.half_length, fy * model.half_width
        feet[(fx, fy)] = height_at(x + c * bx - s * by, y + s * bx + c * by)
    left = 0.5 * (feet[(1, 1)] + feet[(-1, 1)])
    right = 0.5 * (feet[(1, -1)] + feet[(-1, -1)])
    front = 0.5 * (feet[(1, 1)] + feet[(1, -1)])
    back = 0.5 * (feet[(-1, 1)] + feet[(-1, -1)])
    roll = np.arctan2(left - right, 2 * model.half_width)
    pitch = np.arctan2(back - front, 2 * model.half_length)
    z = 0.25 * (left + right + front + back)
    return roll, pitch, z


def _rescale_mean(x: np.ndarray, target: float) -> np.ndarray:
    return x + (target - x.mean())


def _rescale_var(x: np.ndarray, target: float) -> np.ndarray:
    m = x.mean()
    sd = x.std()
    if sd <= 0:
        raise ValueError('cannot rescale a constant signal to a variance')
    return m + (x - m) * np.sqrt(target / sd**2)


def cycle_signals(
    targets: np.ndarray,
    t_start: float,
    s_start: float,
    route: Route,
    height_at,
    model: RobotModel,
    rng: np.random.Generator,
    drift_state: dict | None = None,
) -> CycleSignals:
    """Generate the signals of one gait cycle with the given (c1, c2, c3) targets.

    ``t_start`` [s] is the cycle start relative to the bag start, ``s_start`` [m] the
    arc length along ``route`` there; ``height_at(x, y)`` gives the ground height [m].
    """
    c1, c2, c3 = (float(v) for v in targets)
    if c2 <= 0 or c3 <= 0:
        raise ValueError(f'c2 and c3 targets must be positive, got {c2}, {c3}')
    w = 2 * np.pi * model.gait_frequency
    phase = rng.uniform(0, 2 * np.pi, 6)

    # Forward speed at the odometry rate: ripple + noise, sample mean exactly c2.
    t_o = _times(t_start, model.odom_rate)
    dt_o = 1.0 / model.odom_rate
    v = c2 * (
        1
        + model.speed_oscillation * np.sin(w * t_o + phase[0])
        + model.speed_noise * rng.standard_normal(t_o.size)
    )
    v = _rescale_mean(v, c2)
    s_o = s_start + dt_o * (np.cumsum(v) - 0.5 * v)
    s_end = s_start + dt_o * float(v.sum())
    x, y, yaw = route.pose(s_o)
    yaw = yaw + 0.01 * np.sin(0.5 * w * t_o + phase[1])  # gait yaw wobble

    # Attitude at the IMU rate.
    t_i = _times(t_start, model.imu_rate)
    s_i = np.interp(t_i, t_o, s_o)
    xi, yi, yawi = route.pose(s_i)
    yawi = yawi + 0.01 * np.sin(0.5 * w * t_i + phase[1])
    roll_t, pitch_t, _ = terrain_attitude(height_at, xi, yi, yawi, model)
    roll = (
        roll_t
        + model.roll_oscillation * np.sin(0.5 * w * t_i + phase[2])
        + model.roll_noise * rng.standard_normal(t_i.size)
    )
    roll = _rescale_var(roll, c3)
    pitch = (
        pitch_t
        + model.pitch_oscillation * np.sin(w * t_i + phase[3])
        + 0.3 * model.roll_noise * rng.standard_normal(t_i.size)
    )
    dt_i = 1.0 / model.imu_rate
    gyro = np.stack(
        [np.gradient(roll, dt_i), np.gradient(pitch, dt_i), np.gradient(yawi, dt_i)], 1
    )
    gyro += model.gyro_noise * rng.standard_normal(gyro.shape)
    cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    accel = GRAVITY * np.stack([-sp, sr * cp, cr * cp], 1)
    accel[:, 0] += np.gradient(np.interp(t_i, t_o, v), dt_i)
    accel += model.accel_noise * rng.standard_normal(accel.shape)

    # Roll/pitch/z at the odometry stamps (from the IMU-rate attitude).
    roll_o = np.interp(t_o, t_i, roll)
    pitch_o = np.interp(t_o, t_i, pitch)
    _, _, z = terrain_attitude(height_at, x, y, yaw, model)
    yaw_rate = np.gradient(yaw, dt_o)

    # Power at the battery rate: ripple + second harmonic + noise, sample mean exactly c1.
    t_b = _times(t_start, model.battery_rate)
    p = (
        c1
        + model.power_oscillation * np.sin(w * t_b + phase[4])
        + 0.4 * model.power_oscillation * np.sin(2 * w * t_b + phase[5])
        + model.power_noise * rng.standard_normal(t_b.size)
    )
    p = _rescale_mean(p, c1)
    v_oc = model.voltage_full - model.voltage_drop_rate * t_b
    disc = np.maximum(v_oc**2 - 4 * model.internal_resistance * p, 0.0)
    volt = 0.5 * (v_oc + np.sqrt(disc)) + model.voltage_noise * rng.standard_normal(t_b.size)
    current = -p / volt

    pos = np.stack([x, y, z], 1)
    if model.odom_drift and drift_state is not None:
        pos, yaw = _apply_drift(pos, yaw, v, dt_o, model, rng, drift_state)
    return CycleSignals(
        t_o,
        pos,
        yaw,
        roll_o,
        pitch_o,
        v,
        yaw_rate,
        t_i,
        roll,
        pitch,
        yawi,
        gyro,
        accel,
        t_b,
        volt,
        current,
        np.abs(volt * current),
        s_o,
        s_end,
    )


def _apply_drift(
    pos: np.ndarray,
    yaw: np.ndarray,
    v: np.ndarray,
    dt: float,
    model: RobotModel,
    rng: np.random.Generator,
    state: dict,
) -> tuple[np.ndarray, np.ndarray]:
    """Dead-reckoned odometry with a heading random walk and a scale error."""
    if not state:
        state.update(x=float(pos[0, 0]), y=float(pos[0, 1]), bias=0.0)
    bias = state['bias'] + np.cumsum(
        model.drift_heading_rate * np.sqrt(dt) * rng.standard_normal(v.size)
    )
    yaw_d = yaw + bias
    step = (1 + model.drift_scale_error) * v * dt
    xd = state['x'] + np.cumsum(step * np.cos(yaw_d))
    yd = state['y'] + np.cumsum(step * np.sin(yaw_d))
    state.update(x=float(xd[-1]), y=float(yd[-1]), bias=float(bias[-1]))
    return np.stack([xd, yd, pos[:, 2]], 1), yaw_d
