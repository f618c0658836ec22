"""Tests of terrain_som.core.proprioception: roll and stamp-based gait-cycle aggregation."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from streams import random_interleave

from terrain_som.core.poses import roll_from_quaternion, rpy_to_quaternion
from terrain_som.core.proprioception import GaitCycle, GaitCycleAggregator

L = 10.0


# -- roll -----------------------------------------------------------------------------------


def test_roll_known_values_and_conventions():
    for r in (-2.5, -0.3, 0.0, 0.07, 1.2, 3.0):
        q = (math.sin(r / 2), 0.0, 0.0, math.cos(r / 2))
        assert roll_from_quaternion(*q) == pytest.approx(r, abs=1e-12)
    rolls = np.linspace(-1.5, 1.5, 31)
    qs = np.array([rpy_to_quaternion(r, 0.4, -2.0) for r in rolls])
    np.testing.assert_allclose(roll_from_quaternion(*qs.T), rolls, atol=1e-12)
    np.testing.assert_allclose(roll_from_quaternion(*(7.5 * qs.T)), rolls, atol=1e-12)
    out = roll_from_quaternion([0, np.nan, 0.1], [0, 0, 0], [0, 0, 0], [0, 1, 1])
    assert np.isnan(out[0]) and np.isnan(out[1]) and np.isfinite(out[2])
    assert math.isnan(roll_from_quaternion(0, 0, 0, 0))


# -- synthetic streams ------------------------------------------------------------------------


def make_streams(
    duration=45.0,
    t0=0.0,
    power_hz=10,
    odom_hz=20,
    imu_hz=50,
    speed=0.02,
    roll_amp=0.1,
    roll_mean=0.02,
    phase=(0.013, 0.007, 0.003),
):
    """Per-stream lists of (stamp, kind, values); closed-form means per full window.

    power |V I| alternates 12 / 18 W (mean 15), vx alternates speed -/+ 0.005 (mean
    speed), roll alternates roll_mean -/+ roll_amp (variance roll_amp^2).
    """
    p = [
        (t0 + phase[0] + k / power_hz, 'power', (12.0, 1.0 if k % 2 == 0 else 1.5))
        for k in range(int(duration * power_hz))
    ]
    o = []
    for k in range(int(duration * odom_hz)):
        t = t0 + phase[1] + k / odom_hz
        vx = speed - 0.005 if k % 2 == 0 else speed + 0.005
        o.append((t, 'odom', (speed * (t - t0), 0.001 * math.sin(t), vx)))
    i = []
    for k in range(int(duration * imu_hz)):
        r = roll_mean + (roll_amp if k % 2 == 0 else -roll_amp)
        i.append((phase[2] + t0 + k / imu_hz, 'imu', tuple(rpy_to_quaternion(r, 0.01, 0.3))))
    return {'power': p, 'odom': o, 'imu': i}


def feed(agg, events):
    out = []
    for t, kind, v in events:
        if kind == 'power':
            out += agg.add_power(t, *v)
        elif kind == 'odom':
            out += agg.add_odometry(t, *v)
        else:
            out += agg.add_imu(t, *v)
    return out


def by_stamp(streams):
    return sorted((e for s in streams.values() for e in s), key=lambda e: e[0])


def replay(streams, speed, seed, max_latency=0.05, burst=None):
    """Arrival order of a replay at `speed` with per-message transport latency [s]."""
    rng = np.random.default_rng(seed)
    arrivals = []
    for s in streams.values():
        stamps = np.array([e[0] for e in s])
        arr = stamps / speed + rng.uniform(0, max_latency) + rng.uniform(0, 0.01, len(s))
        arr = np.maximum.accumulate(arr)  # a topic keeps its order
        if burst:
            arr = np.ceil(arr / burst) * burst
        arrivals += list(zip(arr, range(len(s)), [e for e in s]))
    arrivals.sort(key=lambda a: a[0])
    return [a[2] for a in arrivals]


def test_known_means_and_variance_exactly():
    agg = GaitCycleAggregator()
    cycles = feed(agg, by_stamp(make_streams()))
    assert [(c.start, c.end) for c in cycles] == [(0, 10), (10, 20), (20, 30), (30, 40)]
    for c in cycles:
        assert c.c1 == pytest.approx(15.0, rel=1e-13)
        assert c.c2 == pytest.approx(0.02, rel=1e-12)
        assert c.c3 == pytest.approx(0.1**2, rel=1e-9)
        assert (c.n_power, c.n_velocity, c.n_roll) == (100, 200, 500)
        assert c.distance == pytest.approx(0.02 * (199 / 20), abs=2e-3)
        np.testing.assert_allclose(c.costs, [c.c1, c.c2, c.c3])
    assert agg.counters['windows_published'] == 4
    assert agg.counters['windows_dropped'] == 0


def test_matches_direct_computation_on_irregular_values():
    rng = np.random.default_rng(5)
    s = make_streams(duration=32.0)
    s['power'] = [(t, k, (rng.uniform(10, 14), rng.uniform(-1.2, -0.8))) for t, k, _ in s['power']]
    s['odom'] = [(t, k, (v[0], v[1], rng.normal(0.02, 0.004))) for t, k, v in s['odom']]
    rolls = rng.normal(0.0, 0.05, len(s['imu']))
    s['imu'] = [
        (t, k, tuple(rpy_to_quaternion(r, 0.1, 1.0))) for (t, k, _), r in zip(s['imu'], rolls)
    ]
    cycles = feed(GaitCycleAggregator(), by_stamp(s))
    assert len(cycles) == 3
    for c in cycles:
        p = [abs(v[0] * v[1]) for t, _, v in s['power'] if c.start <= t < c.end]
        vx = [v[2] for t, _, v in s['odom'] if c.start <= t < c.end]
        r = [rr for (t, _, _), rr in zip(s['imu'], rolls) if c.start <= t < c.end]
        assert c.c1 == pytest.approx(np.mean(p), rel=1e-12)
        assert c.c2 == pytest.approx(np.mean(vx), rel=1e-12)
        assert c.c3 == pytest.approx(np.var(r), rel=1e-9)


def test_replay_speed_bursts_and_shuffle_identical():
    s = make_streams(duration=62.0)
    ref = feed(GaitCycleAggregator(), by_stamp(s))
    assert len(ref) == 6
    orders = [
        replay(s, 1.0, 1),
        replay(s, 50.0, 2),
        replay(s, 50.0, 3, burst=0.2),
        random_interleave(s, 4),
        random_interleave(s, 5),
    ]
    for order in orders:
        assert order != by_stamp(s)
        agg = GaitCycleAggregator()
        assert feed(agg, order) == ref
        assert agg.counters['late_samples'] == 0


def test_first_stream_order_does_not_matter():
    s = make_streams(duration=40.0)
    s['imu'] = [e for e in s['imu'] if e[0] >= 9.5]
    s['power'] = [e for e in s['power'] if e[0] >= 10.2]
    results = []
    for first in ('imu', 'power', 'odom'):
        order = [s[first][0]] + by_stamp({k: (v[1:] if k == first else v) for k, v in s.items()})
        agg = GaitCycleAggregator()
        results.append((feed(agg, order), dict(agg.counters)))
    assert results[0] == results[1] == results[2]
    # [0, 10) dropped (no power); [10, 20): power starts 0.21 s in, below max_gap
    assert [c.start for c in results[0][0]] == [10.0, 20.0]
    assert results[0][1]['dropped_gap'] == 1


@settings(max_examples=25, deadline=None)
@given(
    st.integers(2, 20),
    st.integers(5, 50),
    st.integers(10, 120),
    st.floats(0, 0.99),
    st.floats(-100.0, 100.0),
    st.integers(0, 2**31),
)
def test_property_interleaving_invariance(p_hz, o_hz, i_hz, ph, t0, seed):
    # power >= 2 Hz: at 1 Hz the sample spacing equals max_gap (1 s) and rounding decides
    s = make_streams(
        duration=33.0,
        t0=t0,
        power_hz=p_hz,
        odom_hz=o_hz,
        imu_hz=i_hz,
        phase=(ph / p_hz, ph / o_hz, ph / i_hz),
    )
    a1, a2 = GaitCycleAggregator(), GaitCycleAggregator()
    ref = feed(a1, by_stamp(s))
    assert feed(a2, random_interleave(s, seed)) == ref
    assert a1.counters == a2.counters
    assert len(ref) >= 2
    for c in ref:
        assert c.start % L == 0 and c.end - c.start == L
        assert c.c2 == pytest.approx(0.02, abs=0.005)


# -- drops ------------------------------------------------------------------------------------


def run(streams, **kw):
    agg = GaitCycleAggregator(**kw)
    reasons = []
    agg.on_drop = lambda r, m: reasons.append(r)
    return feed(agg, by_stamp(streams)), agg, reasons


def test_drop_gap():
    s = make_streams()
    s['imu'] = [e for e in s['imu'] if not 23.0 <= e[0] < 24.5]
    cycles, agg, reasons = run(s)
    assert [c.start for c in cycles] == [0, 10, 30]
    assert agg.counters['dropped_gap'] == 1 and reasons == ['gap']
    assert 'imu' in agg.last_drop_reason and 'gap' in agg.last_drop_reason
    # 0.9 s gap is tolerated with max_gap = 1 s
    s2 = make_streams()
    s2['imu'] = [e for e in s2['imu'] if not 23.0 <= e[0] < 23.88]
    assert len(run(s2)[0]) == 4
    assert len(run(s2, max_gap=0.5)[0]) == 3


def test_drop_still():
    s = make_streams()
    s['odom'] = [(t, k, (0.3, 0.0, v[2]) if 10 <= t < 20 else v) for t, k, v in s['odom']]
    s['odom'] = [(t, k, (v[0] + 0.0005 * math.sin(40 * t), v[1], v[2])) for t, k, v in s['odom']]
    cycles, agg, reasons = run(s)
    assert [c.start for c in cycles] == [0, 20, 30]
    assert agg.counters['dropped_still'] == 1 and reasons == ['still']
    assert 'travelled' in agg.last_drop_reason
    # the real hexapod moves ~0.2 m per cycle: well above the default 0.02 m
    assert all(c.distance > 0.15 for c in cycles)


@pytest.mark.parametrize(
    'stream,bad',
    [
        ('power', (12.0, float('nan'))),
        ('power', (float('inf'), 1.0)),
        ('odom', (float('nan'), 0.0, 0.02)),
        ('odom', (0.0, 0.0, float('inf'))),
        ('imu', (0.0, 0.0, 0.0, 0.0)),
        ('imu', (float('nan'), 0.0, 0.0, 1.0)),
    ],
)
def test_drop_invalid_beyond_tolerance(stream, bad):
    s = make_streams()
    lst = s[stream]
    in_w1 = [j for j, e in enumerate(lst) if 10 <= e[0] < 20]
    n_bad = int(math.ceil(0.06 * len(in_w1)))
    for j in in_w1[1 : 1 + 2 * n_bad : 2]:  # spread out: no gap > 1 s
        lst[j] = (lst[j][0], lst[j][1], bad)
    cycles, agg, reasons = run(s)
    assert [c.start for c in cycles] == [0, 20, 30]
    assert agg.counters['dropped_invalid'] == 1 and reasons == ['invalid']
    assert stream.replace('odom', 'odometry') in agg.last_drop_reason
    if stream == 'power':
        assert 'power samples unknown' in agg.last_drop_reason


def test_invalid_within_tolerance_left_out():
    s = make_streams()
    p = s['power']
    idx = [j for j, e in enumerate(p) if 10 <= e[0] < 20][3:9:2]  # 3 of 100 (3 %)
    for j in idx:
        p[j] = (p[j][0], 'power', (12.0, float('nan')))
    cycles, agg, _ = run(s)
    assert len(cycles) == 4 and agg.counters['windows_dropped'] == 0
    w1 = cycles[1]
    valid = [abs(v[0] * v[1]) for t, _, v in p if 10 <= t < 20 and not math.isnan(v[1])]
    assert w1.n_power == 97 and w1.c1 == pytest.approx(np.mean(valid), rel=1e-12)
    assert w1.c1 != pytest.approx(15.0)


def test_all_nan_stream_drops_every_window():
    s = make_streams(duration=31.0)
    s['imu'] = [(t, k, (np.nan, np.nan, np.nan, np.nan)) for t, k, _ in s['imu']]
    cycles, agg, _ = run(s)
    assert cycles == [] and agg.counters['dropped_invalid'] == 3


# -- time ---------------------------------------------------------------------------------


def test_time_jump_backwards_resets_cleanly():
    s = make_streams(duration=35.0)
    once = feed(GaitCycleAggregator(), by_stamp(s))
    agg = GaitCycleAggregator()
    twice = feed(agg, by_stamp(s) + by_stamp(s))
    assert len(once) == 3 and twice == once + once
    assert agg.counters['time_resets'] == 1 and agg.counters['late_samples'] == 0


def test_stale_old_timeline_sample_after_reset_is_ignored():
    s = make_streams(duration=35.0)
    events = by_stamp(s)
    stale_odom = [e for e in events if e[1] == 'odom'][-1]
    restart = by_stamp(s)
    assert restart[0][1] == 'imu'  # the imu triggers the reset, odometry is still old
    agg = GaitCycleAggregator()
    out = feed(agg, events + restart[:1] + [stale_odom] + restart[1:])
    assert out == feed(GaitCycleAggregator(), events + restart)
    assert agg.counters['time_resets'] == 1 and agg.counters['late_samples'] == 1


def test_late_sample_dropped_and_small_reorder_kept():
    s = make_streams(duration=35.0)
    events = by_stamp(s)
    ref = feed(GaitCycleAggregator(), events)
    agg = GaitCycleAggregator()
    out, cut = [], 0
    while not out:  # feed until window [0, 10) closes
        out += feed(agg, [events[cut]])
        cut += 1
    assert agg.open_window == (10.0, 20.0)
    # stamped in the closed window, but within time_jump of the stream's newest stamp
    out += agg.add_power(9.95, 500.0, 500.0)
    assert agg.counters['late_samples'] == 1 and agg.counters['time_resets'] == 0
    out += feed(agg, events[cut:])
    assert out == ref
    # a within-stream swap inside an open window gives the same result
    swapped = list(events)
    j = next(j for j, e in enumerate(swapped) if e[0] > 15.0 and e[1] == 'power')
    k = next(k for k in range(j + 1, len(swapped)) if swapped[k][1] == 'power')
    swapped[j], swapped[k] = swapped[k], swapped[j]
    agg2 = GaitCycleAggregator()
    assert feed(agg2, swapped) == ref and agg2.counters['late_samples'] == 0


def test_flush_and_truncated_last_window():
    s = make_streams(duration=30.0)
    agg = GaitCycleAggregator()
    out = feed(agg, by_stamp(s))
    assert len(out) == 2  # [20, 30) not complete: no sample stamped >= 30 yet
    out += agg.flush()
    assert [c.start for c in out] == [0, 10, 20]
    assert agg.buffered() == {'power': 0, 'odometry': 0, 'imu': 0}
    s2 = make_streams(duration=25.0)
    agg2 = GaitCycleAggregator()
    out2 = feed(agg2, by_stamp(s2)) + agg2.flush()
    assert [c.start for c in out2] == [0, 10] and agg2.counters['dropped_gap'] == 1


def feed_at_1x(agg, events, tick=0.5):
    """Feed events in stamp order with the arrival clock ticking as at a 1x replay."""
    out, peak, clock = [], 0, None
    for e in events:
        if clock is None:
            clock = e[0]
        while e[0] - clock >= tick:
            out += agg.tick(tick)
            clock += tick
        out += feed(agg, [e])
        peak = max(peak, sum(agg.buffered().values()))
    return out, peak


def test_silent_stream_closes_windows_as_silent_and_memory_bounded():
    s = make_streams(duration=200.0)
    s['power'] = [e for e in s['power'] if e[0] < 20.0]
    agg = GaitCycleAggregator(stream_timeout=5.0)
    reasons = []
    agg.on_drop = lambda r, m: reasons.append(r)
    out, peak = feed_at_1x(agg, by_stamp(s))
    assert [c.start for c in out] == [0, 10]
    # every later window is closed without the power stream, each one named 'silent'
    assert agg.counters['dropped_silent'] >= 17 and set(reasons) == {'silent'}
    assert 'power silent for' in agg.last_drop_reason
    assert 'last sample at 19.9' in agg.last_drop_reason
    assert agg.counters['silent_closures'] == 18  # [10, 20) .. [180, 190)
    assert peak <= (10 + 5 + 1) * (20 + 50) + 100  # L + stream_timeout of odom + imu
    # without the arrival clock nothing is given up: from [10, 20) on (power ends at
    # 19.91 s, inside it) the windows wait for the power, whatever the others' lead
    agg2 = GaitCycleAggregator()
    assert feed(agg2, by_stamp(s)) == out[:1] and agg2.counters['windows_dropped'] == 0


def test_missing_stream_never_started_bounded():
    s = make_streams(duration=200.0)
    s['power'] = []
    agg = GaitCycleAggregator()
    out, peak = feed_at_1x(agg, by_stamp(s))
    assert out == [] and peak <= (10 + 5 + 1) * (20 + 50) + 100
    assert agg.counters['windows_published'] == 0
    assert agg.counters['dropped_silent'] >= 18
    assert 'power silent' in agg.last_drop_reason and 'never started' in agg.last_drop_reason


def test_buffer_cap_bounds_memory_without_a_clock():
    s = make_streams(duration=100.0)
    s['power'] = []
    agg = GaitCycleAggregator(max_buffered=2000)
    _, peak = feed_at_1x(agg, by_stamp(s), tick=math.inf)  # the clock never ticks
    assert peak <= 2000 + 10 * 70 and agg.counters['overflow_closures'] > 0
    assert agg.counters['windows_published'] == 0


def executor_order(streams, turns_per_tick=None):
    """Arrival order of rclpy's executor on a full-speed replay: one message per stream
    and turn, so the 10 Hz stream runs 5x ahead of the 50 Hz one in stamp time.
    With ``turns_per_tick`` an ('tick',) event is inserted every so many turns."""
    lists = [list(v) for v in streams.values()]
    out, turn = [], 0
    while any(lists):
        for lst in lists:
            if lst:
                out.append(lst.pop(0))
        turn += 1
        if turns_per_tick and turn % turns_per_tick == 0:
            out.append((None, 'tick', 0.5))
    return out


def feed_with_ticks(agg, events):
    out = []
    for e in events:
        out += agg.tick(e[2]) if e[1] == 'tick' else feed(agg, [e])
    return out


def test_streams_out_of_step_give_the_same_cycles():
    """The battery 150 s of stamps ahead of the IMU (a --max-speed replay over DDS): the
    windows wait for the IMU, none closes on the lead of another stream."""
    s = make_streams(duration=200.0, power_hz=10, odom_hz=25, imu_hz=50)
    ref = feed(GaitCycleAggregator(), by_stamp(s))
    assert len(ref) == 19
    order = executor_order(s, turns_per_tick=200)
    power_at = {id(e): k for k, e in enumerate(order)}
    lead = max(
        e[0] - max((f[0] for f in order[: power_at[id(e)]] if f[1] == 'imu'), default=0)
        for e in order
        if e[1] == 'power'
    )
    assert lead > 150.0
    agg = GaitCycleAggregator()
    assert feed_with_ticks(agg, order) == ref
    assert agg.counters['windows_dropped'] == 0 and agg.counters['late_samples'] == 0


def test_forward_jump_skips_empty_windows_fast():
    a = make_streams(duration=25.0)
    b = make_streams(duration=25.0, t0=1e6)
    s = {k: a[k] + b[k] for k in a}
    cycles, agg, _ = run(s)
    assert [c.start for c in cycles] == [0, 10, 1e6, 1e6 + 10]
    assert agg.counters['dropped_gap'] == (1e6 - 20) / 10  # [20, 1e6) in 10 s windows


def test_invalid_stamp_and_bad_parameters():
    agg = GaitCycleAggregator()
    assert agg.add_power(float('nan'), 12, 1) == []
    assert agg.counters['invalid_stamps'] == 1 and agg.counters['samples_power'] == 0
    for kw in (
        {'window_length': 0},
        {'max_gap': -1},
        {'min_distance': -0.1},
        {'max_invalid_fraction': 1.5},
        {'time_jump': float('nan')},
        {'stream_timeout': 0.0},
        {'max_buffered': 0},
    ):
        with pytest.raises(ValueError):
            GaitCycleAggregator(**kw)


def test_gaitcycle_is_plain_data():
    c = GaitCycle(0.0, 10.0, 11.0, 0.02, 0.01, 1, 2, 3, 0.2)
    assert c == GaitCycle(0.0, 10.0, 11.0, 0.02, 0.01, 1, 2, 3, 0.2)
    assert c.costs.tolist() == [11.0, 0.02, 0.01]


@settings(max_examples=300, deadline=None)
@given(st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=4, max_size=4))
def test_roll_of_one_sample_equals_the_vectorised_roll(q) -> None:
    """The scalar path (one IMU message, Python floats) gives the array path's roll [rad]."""
    one = roll_from_quaternion(*(float(v) for v in q))
    many = roll_from_quaternion(*(np.array([v]) for v in q))[0]
    assert isinstance(one, float)
    if math.isnan(many):
        assert math.isnan(one)
    else:
        np.testing.assert_array_max_ulp(np.float64(one), many, maxulp=2)
