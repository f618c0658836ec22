"""BorealTC (a Husky's raw IMU, motor currents, wheel speeds): runs, odometry, the table.

Reads the fixture ``proprioception/borealtc`` (per terrain and run ``imu_NN.csv`` and
``pro_NN.csv``); :func:`terrain_table` gives per terrain the windows and mean c1 [W],
c2 [m/s], c3 [rad^2] of the gait costs that ``terrain_som.ros.borealtc`` measures.
See docs/design/evaluation.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from terrain_som.eval.markdown import markdown_table

TERRAINS: tuple[str, str, str] = ('ASPHALT', 'FLOORING', 'SNOW')
#: Husky A200 track (left-right wheel separation) [m].
HUSKY_TRACK = 0.555
#: Nominal battery voltage of the Husky [V].
NOMINAL_VOLTAGE = 24.0
#: Bag time of the first run's start [s].
FIRST_START = 1000.0
#: Bag time between the end of one run and the start of the next [s] (at least).
RUN_SPACING = 30.0
WINDOW = 10.0


@dataclass(frozen=True)
class Run:
    """One run: terrain, number, bag time of its start [s] and its two CSV tables."""

    terrain: str
    number: str
    start: float
    imu: np.ndarray  # time, wx, wy, wz, ax, ay, az
    pro: np.ndarray  # time, curL, curR, velL, velR

    @property
    def end(self) -> float:
        """Bag time of the run's last sample [s]."""
        return self.start + max(self.imu[-1, 0], self.pro[-1, 0])


def load_runs(root: str | Path) -> list[Run]:
    """Every run under ``root`` (the fixture folder), terrains in :data:`TERRAINS` order."""
    root = Path(root)
    runs, start = [], FIRST_START
    for terrain in TERRAINS:
        for imu_path in sorted((root / terrain).glob('imu_*.csv')):
            number = imu_path.stem.split('_')[1]
            imu = np.loadtxt(imu_path, delimiter=',', skiprows=1, ndmin=2)
            pro = np.loadtxt(root / terrain / f'pro_{number}.csv', delimiter=',', skiprows=1)
            run = Run(terrain, number, start, imu, pro)
            runs.append(run)
            start = math.ceil((run.end + RUN_SPACING) / WINDOW) * WINDOW
    if not runs:
        raise FileNotFoundError(f'{root}: no BorealTC runs (TERRAIN/imu_NN.csv)')
    return runs


def stamp_ns(t: np.ndarray) -> np.ndarray:
    """Bag times [s] -> int64 nanoseconds (the header stamps and bag times written)."""
    return np.round(np.asarray(t, dtype=np.float64) * 1e9).astype(np.int64)


def odometry_pose(pro: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """x, y [m], yaw [rad] integrated from the wheel speeds, and vx [m/s], per row."""
    t, vl, vr = pro[:, 0], pro[:, 3], pro[:, 4]
    vx, wz = (vl + vr) / 2.0, (vr - vl) / HUSKY_TRACK
    dt = np.diff(t, prepend=t[0])
    yaw = np.cumsum(wz * dt)
    return np.cumsum(vx * np.cos(yaw) * dt), np.cumsum(vx * np.sin(yaw) * dt), yaw, vx


def accelerometer_roll_c3(run: Run, end: float) -> float:
    """c3 [rad^2] of the roll atan2(ay, az) of the accelerometer alone in [end - L, end)."""
    t = stamp_ns(run.start + run.imu[:, 0]) * 1e-9
    inside = (t >= end - WINDOW) & (t < end)
    return float(np.var(np.arctan2(run.imu[inside, 5], run.imu[inside, 6])))


def terrain_table(runs: list[Run], costs: np.ndarray) -> list[dict]:
    """Per terrain: windows, mean c1 [W], c2 [m/s], c3 [rad^2], accelerometer-only c3."""
    rows = []
    for terrain in TERRAINS:
        c, acc = [], []
        for run in (r for r in runs if r.terrain == terrain):
            for row in costs[(costs[:, 0] > run.start) & (costs[:, 0] <= run.end + WINDOW)]:
                c.append(row)
                acc.append(accelerometer_roll_c3(run, row[0]))
        c = np.array(c).reshape(-1, 4)
        rows.append(
            {
                'terrain': terrain,
                'windows': len(c),
                'c1': float(np.mean(c[:, 1])) if len(c) else math.nan,
                'c2': float(np.mean(c[:, 2])) if len(c) else math.nan,
                'c3': float(np.mean(c[:, 3])) if len(c) else math.nan,
                'c3_accelerometer': float(np.mean(acc)) if acc else math.nan,
            }
        )
    return rows


def format_table(rows: list[dict]) -> str:
    """Format the per-terrain rows of :func:`terrain_table` as a Markdown table."""
    header = (
        'terrain',
        'windows',
        'mean c1 [W]',
        'mean c2 [m/s]',
        'mean c3 [rad^2]',
        'c3 accelerometer only [rad^2]',
        'ratio',
    )
    cells = []
    for r in rows:
        ratio = r['c3_accelerometer'] / r['c3'] if r['c3'] > 0 else math.nan
        cells.append(
            (
                r['terrain'],
                str(r['windows']),
                f'{r["c1"]:.1f}',
                f'{r["c2"]:.3f}',
                f'{r["c3"]:.2e}',
                f'{r["c3_accelerometer"]:.2e}',
                f'{ratio:.0f}x',
            )
        )
    return '\n'.join(markdown_table(header, cells, ['---'] + ['---:'] * 6))
