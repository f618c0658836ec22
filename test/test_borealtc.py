"""A real robot's raw IMU, motor currents and wheel speeds through the proprioception node.

BorealTC (fixture ``proprioception/borealtc``): a Husky on asphalt, flooring and snow,
three runs each, written into one bag by terrain_som.ros.borealtc (Imu without
orientation, Odometry from the wheel speeds, BatteryState 24 V x (curL + curR)) and
replayed in process.  The expected windows, c1 and c2 are computed here from the CSV
with numpy, c3 is compared with a plain complementary filter.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from fixtures import MISSING, fixture
from scipy.stats import spearmanr

from terrain_som.cli import borealtc as boreal_cli
from terrain_som.eval import borealtc
from terrain_som.ros import borealtc as boreal_bag

L, MAX_GAP, MIN_DISTANCE, TRACK = 10.0, 1.0, 0.02, 0.555


@pytest.fixture(scope='module')
def replayed(tmp_path_factory):
    root = fixture('proprioception', 'borealtc')
    if root is None:
        pytest.skip(MISSING)
    bag = tmp_path_factory.mktemp('borealtc') / 'bag'
    runs = boreal_bag.write_borealtc_bag(root, bag)
    costs, counters = boreal_bag.gait_costs(bag)
    return runs, costs, counters


def seconds(t: np.ndarray) -> np.ndarray:
    """Bag time [s] as the node reads a header stamp: sec + nanosec * 1e-9."""
    ns = np.round(t * 1e9).astype(np.int64)
    return ns // 10**9 + (ns % 10**9) * 1e-9


def complementary_roll(imu: np.ndarray, tau: float = 2.0) -> np.ndarray:
    """Roll [rad] of a first-order complementary filter (gyro wx, accelerometer roll).

    tau = 2 s is 1 / attitude_gain (0.5), the time constant of the node's filter's
    proportional feedback; with tau = 1 s the Spearman below is 0.92, with 2 s 0.935.
    """
    dt = np.diff(imu[:, 0], prepend=imu[0, 0])
    acc = np.arctan2(imu[:, 5], imu[:, 6])
    out, r = np.empty(len(imu)), acc[0]
    for i in range(len(imu)):
        k = tau / (tau + dt[i])
        r = k * (r + imu[i, 1] * dt[i]) + (1 - k) * acc[i]
        out[i] = r
    return out


def expected(runs) -> dict:
    """Windows by the node's rules, from the CSV: published (end -> c1, c2, c3 reference),
    dropped for gaps (with data), dropped as still, and windows without any sample."""
    published, gap, still, moving_gap = {}, 0, 0, 0
    ks = set()
    # the bag's last window never completes (no sample at or after its end): left open
    last = runs[-1]
    k_open = math.floor(
        seconds(np.r_[last.start + last.imu[-1, 0], last.start + last.pro[-1, 0]]).max() / L
    )
    for run in runs:
        ti = seconds(run.start + run.imu[:, 0])
        tp = seconds(run.start + run.pro[:, 0])
        vl, vr = run.pro[:, 3], run.pro[:, 4]
        dt = np.diff(run.pro[:, 0], prepend=run.pro[0, 0])
        yaw = np.cumsum((vr - vl) / TRACK * dt)
        vx = (vl + vr) / 2
        x, y = np.cumsum(vx * np.cos(yaw) * dt), np.cumsum(vx * np.sin(yaw) * dt)
        roll = complementary_roll(run.imu)
        for k in range(math.floor(min(ti[0], tp[0]) / L), math.floor(max(ti[-1], tp[-1]) / L) + 1):
            ks.add(k)
            if k == k_open:
                continue
            a, b = k * L, (k + 1) * L
            ii, ip = (ti >= a) & (ti < b), (tp >= a) & (tp < b)

            def gappy(t, a=a, b=b):
                return t.size == 0 or np.max(np.diff(np.r_[a, t, b])) > MAX_GAP

            moved = ip.any() and math.hypot(x[ip][-1] - x[ip][0], y[ip][-1] - y[ip][0])
            if gappy(ti[ii]) or gappy(tp[ip]):
                gap += 1
                moving_gap += bool(moved and moved >= MIN_DISTANCE)
            elif moved < MIN_DISTANCE:
                still += 1
            else:
                cur = run.pro[ip, 1] + run.pro[ip, 2]
                published[b] = (
                    float(np.mean(np.abs(24.0 * cur))),
                    float(np.mean(vx[ip])),
                    float(np.var(roll[ii])),
                )
    empty = (max(ks) - min(ks) + 1) - len(ks)
    return {
        'published': published,
        'gap': gap,
        'still': still,
        'empty': empty,
        'moving_gap': moving_gap,
    }


@pytest.mark.slow
def test_every_moving_window_gives_the_csv_costs(replayed):
    runs, costs, counters = replayed
    exp = expected(runs)
    ends = [round(e, 6) for e in costs[:, 0]]
    assert len(exp['published']) >= 60  # the fixture's moving, gap-free windows
    assert ends == sorted(round(e, 6) for e in exp['published'])
    got = {round(r[0], 6): r for r in costs}
    for end, (c1, c2, _) in exp['published'].items():
        # c1 [W]: BatteryState's voltage and current are float32
        assert got[round(end, 6)][1] == pytest.approx(c1, rel=1e-6)
        assert got[round(end, 6)][2] == pytest.approx(c2, rel=1e-9, abs=1e-12)  # c2 [m/s]
    agg = {k.split('.', 1)[1]: v for k, v in counters.items() if k.startswith('aggregator.')}
    # the rules, counted here: partial windows at the runs' ends drop for the gap, like
    # the empty windows between runs; no window of the fixture has a gap inside a run
    assert agg['dropped_gap'] == exp['gap'] + exp['empty']
    assert agg['dropped_still'] == exp['still']
    assert agg['dropped_invalid'] == agg['dropped_silent'] == 0
    assert counters['imu.estimated'] == sum(len(r.imu) for r in runs)
    assert counters['attitude.restarts'] == len(runs) - 1  # one per run after the first


@pytest.mark.slow
def test_c3_is_the_roll_variance_of_a_fused_attitude(replayed):
    runs, costs, _ = replayed
    exp = expected(runs)
    c3 = costs[:, 3]
    reference = np.array([exp['published'][e][2] for e in costs[:, 0]])
    assert np.all(c3 > 0)
    rho = spearmanr(c3, reference).statistic
    print(f'\nSpearman(c3, complementary filter) = {rho:.3f}')
    assert rho >= 0.9, rho
    table = borealtc.terrain_table(runs, costs)
    print('\n' + borealtc.format_table(table))
    assert [r['windows'] for r in table] == [
        sum(
            1
            for e in exp['published']
            if any(r.terrain == t and r.start < e <= r.end + L for r in runs)
        )
        for t in borealtc.TERRAINS
    ]
    for row in table:
        # the accelerometer's roll alone is vibration: far above the fused roll's variance
        assert row['c3_accelerometer'] > 20 * row['c3'], row


def test_wheel_odometry_straight_and_turning_in_place():
    t = np.arange(0.0, 10.0, 0.1)
    straight = np.c_[t, t * 0, t * 0, np.full_like(t, 0.5), np.full_like(t, 0.5)]
    x, y, yaw, vx = borealtc.odometry_pose(straight)
    assert x[-1] == pytest.approx(0.5 * t[-1]) and np.allclose(y, 0) and np.allclose(yaw, 0)
    spin = np.c_[t, t * 0, t * 0, np.full_like(t, -0.2), np.full_like(t, 0.2)]
    x, y, yaw, vx = borealtc.odometry_pose(spin)
    assert np.allclose(vx, 0) and np.allclose(x, 0) and np.allclose(y, 0)
    assert yaw[-1] == pytest.approx(0.4 / TRACK * t[-1])  # (vR - vL) / track


def test_cli_refuses_a_missing_fixture_folder(tmp_path, capsys):
    assert boreal_cli.main([str(tmp_path / 'nothing')]) == 2
    assert 'no such folder' in capsys.readouterr().err
