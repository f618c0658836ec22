"""Frame rates of a stream: transport loss seen from the frames that arrive; the throttle."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from terrain_som.core.frame_rate import FrameLossCheck, StampThrottle


def stream(rate: float, n: int, jitter: float, seed: int, t0: float = 1000.0):
    """Stamps [s] of ``n`` frames at ``rate`` Hz, each shifted by up to jitter * period."""
    rng = np.random.default_rng(seed)
    period = 1.0 / rate
    return t0 + np.arange(n) * period + rng.uniform(-jitter, jitter, n) * period


rates_st = st.floats(1.0, 100.0)
seeds = st.integers(0, 2**32 - 1)


@settings(max_examples=80, deadline=None)
@given(rates_st, st.floats(0.0, 0.3), seeds, st.booleans())
def test_a_lossless_stream_is_never_reported(rate, jitter, seed, with_sequence):
    """Jittered stamps (a driver stamping at arrival), with sequence numbers or (stamps
    alone, jitter below 10 % of the period) without."""
    if not with_sequence:
        jitter /= 3
    check = FrameLossCheck()
    for i, t in enumerate(stream(rate, int(8 * rate) + 3, jitter, seed)):
        check.add(t, i + 1 if with_sequence else None)
        assert check.losing() is None
    r = check.rates()
    assert r.received == pytest.approx(rate, rel=0.2)
    if with_sequence:
        assert r.stamps == pytest.approx(rate, rel=0.2)


@settings(max_examples=200, deadline=None)
@given(rates_st, st.floats(0.005, 0.9), st.floats(0.0, 0.1), seeds)
def test_lost_frames_are_reported_with_both_rates_from_the_sequence_numbers(
    rate, kept, jitter, seed
):
    """Any share of a 1..100 Hz stream kept: the publisher's rate from the sequence
    numbers, the received rate, reported iff fewer than 3/4 arrived in the window; with
    <= 30 % kept of >= 5 Hz (the 98 % loss of a driver on Fast DDS defaults included)
    always reported."""
    rng = np.random.default_rng(seed + 1)
    n = int(30 * rate) + 10
    stamps = stream(rate, n, jitter, seed)
    arrived = np.flatnonzero(rng.random(n) < kept)
    if len(arrived) < 2:
        return
    check = FrameLossCheck(window=5.0)
    for i in arrived:
        check.add(stamps[i], int(i) + 1)
    r = check.rates()
    assert r.from_sequence
    if r.span * rate >= 5:
        assert r.stamps == pytest.approx(rate, rel=0.1)
    assert r.received * r.span == pytest.approx(r.frames - 1)
    expected = r.stamps * r.span
    lost = check.losing()
    assert (lost is not None) == (
        r.share < check.min_share and expected >= check.min_expected and r.span >= check.min_span
    )
    if kept <= 0.3 and rate >= 5 and len(arrived) >= 4:
        assert lost is not None and lost.received < 0.75 * lost.stamps


@settings(max_examples=100, deadline=None)
@given(rates_st, st.floats(0.3, 0.5), seeds)
def test_moderate_loss_is_seen_from_the_stamps_alone(rate, kept, seed):
    """Without sequence numbers (in-process replay) the short stamp gaps give the rate."""
    rng = np.random.default_rng(seed + 2)
    n = 400
    stamps = stream(rate, n, 0.05, seed)
    check = FrameLossCheck(window=n / rate, max_age=n / rate)
    for i in np.flatnonzero(rng.random(n) < kept):
        check.add(stamps[i])
    r = check.losing()
    assert r is not None and not r.from_sequence
    assert r.stamps == pytest.approx(rate, rel=0.15)
    assert r.received == pytest.approx(kept * rate, rel=0.35)


@settings(max_examples=100, deadline=None)
@given(rates_st, st.floats(1.0, 600.0), st.integers(1, 20), seeds)
def test_bursts_pauses_and_replay_speed_are_no_loss(rate, pause, bursts, seed):
    """The rates are counted in stamps: a camera that pauses (stamps jump, sequence
    numbers go on), frames delivered in bursts (arrival time is not an input) or a bag
    replayed at any rate (the same stamps) are no loss."""
    check = FrameLossCheck()
    stamps = stream(rate, int(6 * rate) + 3, 0.05, seed)
    stamps[len(stamps) // 2 :] += pause
    for i, t in enumerate(stamps):
        check.add(t, i + 1)
        assert check.losing() is None
    assert check.resets == 0


def test_a_restarted_replay_or_a_new_writer_starts_afresh():
    check = FrameLossCheck()
    for i in range(100):
        check.add(10.0 + i / 30, i + 1)
    check.add(5.0, 101)  # stamps went back: a bag looped
    assert check.resets == 1 and check.rates() is None
    for i in range(1, 100):
        check.add(5.0 + i / 30, 101 + i)
    check.add(9.0, 1)  # sequence restarts: a new writer
    assert check.resets == 2
    # then 1 in 60 frames arrives: reported as soon as the span covers min_expected frames
    for k in range(1, 4):
        check.add(9.0 + 2.0 * k, 1 + 60 * k)
    r = check.losing()
    assert r.stamps == pytest.approx(30.0) and r.received == pytest.approx(0.5)


def test_the_same_frame_twice_counts_once_and_nan_is_ignored():
    check = FrameLossCheck()
    for i in range(60):
        check.add(i / 30, i + 1)
        check.add(i / 30, i + 1)
    check.add(float('nan'), 99)
    r = check.rates()
    assert r.frames <= 60 and r.received == pytest.approx(30.0)


@settings(max_examples=200, deadline=None)
@given(st.floats(30.0, 120.0), st.floats(0.5, 25.0), st.floats(0.0, 0.2), seeds)
def test_the_throttle_passes_at_most_its_rate_and_close_to_it(camera, rate, jitter, seed):
    stamps = stream(camera, int(20 * camera), jitter, seed)
    throttle = StampThrottle(rate)
    passed = np.array([t for t in stamps if throttle.accept(t)])
    span = stamps[-1] - stamps[0]
    assert len(passed) <= rate / StampThrottle.SLACK * span + 2
    assert len(passed) >= 0.6 * min(rate, camera) * span  # frames come at 1/camera steps
    assert np.diff(passed).min() >= StampThrottle.SLACK / rate - 1e-12


def test_throttle_zero_passes_every_frame_and_a_backward_stamp_restarts():
    t = StampThrottle(0.0)
    assert all(t.accept(s) for s in (1.0, 1.0, 1.001, 0.5))
    t = StampThrottle(2.0)
    assert [t.accept(s) for s in (10.0, 10.1, 10.5, 3.0, 3.1, 3.46)] == [
        True,
        False,
        True,
        True,
        False,
        True,
    ]
