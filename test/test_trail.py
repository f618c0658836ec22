"""Tests of the durable trail store: round trip, torn tails, bit flips, bad headers."""

from __future__ import annotations

import os

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from terrain_som.core.learning.trail import (
    HEADER_SIZE,
    RECORD_SIZE,
    TrailError,
    TrailStore,
)


def _data(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return np.cumsum(rng.uniform(0.1, 10.0, n)), rng.normal(size=(n, 8)) * 10.0


def _write(path, n: int, seed: int = 0, chunks: int = 3):
    stamps, X = _data(n, seed)
    with TrailStore(path) as trail:
        for idx in np.array_split(np.arange(n), chunks):
            trail.append(stamps[idx], X[idx])
    return stamps, X


def test_round_trip_and_count(tmp_path):
    path = tmp_path / 'trail.bin'
    stamps, X = _data(25)
    with TrailStore(path) as trail:
        assert len(trail) == 0
        assert trail.append(stamps[:10], X[:10]) == 10
        assert trail.append(stamps[10:], X[10:]) == 25
        assert trail.append(np.empty(0), np.empty((0, 8))) == 25
        s, x = trail.load()
        np.testing.assert_array_equal(s, stamps)
        np.testing.assert_array_equal(x, X)
        s, x = trail.load(5, 12)
        np.testing.assert_array_equal(x, X[5:12])
    assert os.path.getsize(path) == HEADER_SIZE + 25 * RECORD_SIZE
    with TrailStore(path) as trail:
        assert len(trail) == 25
        assert trail.recovered is None
        s, x = trail.load()
        np.testing.assert_array_equal(s, stamps)
        np.testing.assert_array_equal(x, X)
        assert trail.append(stamps[:1] + 1e3, X[:1]) == 26


def test_growth_beyond_initial_capacity(tmp_path):
    stamps, X = _data(3000, seed=3)
    with TrailStore(tmp_path / 't.bin') as trail:
        for i in range(0, 3000, 700):
            trail.append(stamps[i : i + 700], X[i : i + 700])
        np.testing.assert_array_equal(trail.load()[1], X)


def test_rejects_bad_input(tmp_path):
    with TrailStore(tmp_path / 't.bin') as trail:
        with pytest.raises(ValueError, match='shape'):
            trail.append(np.zeros(2), np.zeros((2, 7)))
        with pytest.raises(ValueError, match='stamps'):
            trail.append(np.zeros(3), np.zeros((2, 8)))
        with pytest.raises(ValueError, match='finite'):
            trail.append(np.zeros(1), np.full((1, 8), np.nan))
        assert len(trail) == 0


def test_torn_tail_at_every_byte_of_the_last_record(tmp_path):
    path = tmp_path / 'trail.bin'
    stamps, X = _write(path, 6)
    full = path.read_bytes()
    last_start = HEADER_SIZE + 5 * RECORD_SIZE
    for cut in range(last_start, len(full)):
        path.write_bytes(full[:cut])
        for old in tmp_path.glob('trail.bin.corrupt-*'):
            old.unlink()
        with TrailStore(path) as trail:
            assert len(trail) == 5
            np.testing.assert_array_equal(trail.load()[1], X[:5])
            np.testing.assert_array_equal(trail.load()[0], stamps[:5])
            rec = trail.recovered
            if cut == last_start:
                assert rec is None
            else:
                assert rec is not None
                assert rec.offset == last_start
                assert rec.records_kept == 5
                assert rec.records_dropped == 1
                assert rec.bytes_dropped == cut - last_start
                assert rec.backup.read_bytes() == full[last_start:cut]
                assert 'torn' in rec.reason
        assert os.path.getsize(path) == last_start
    # after recovery the store appends normally again
    with TrailStore(path) as trail:
        assert trail.append(stamps[5:], X[5:]) == 6
    with TrailStore(path) as trail:
        np.testing.assert_array_equal(trail.load()[1], X)


@settings(max_examples=60, deadline=None)
@given(record=st.integers(0, 7), byte=st.integers(0, RECORD_SIZE - 1), bit=st.integers(0, 7))
def test_bit_flip_keeps_every_record_before_the_damage(tmp_path_factory, record, byte, bit):
    tmp = tmp_path_factory.mktemp('flip')
    path = tmp / 'trail.bin'
    _, X = _write(path, 8)
    raw = bytearray(path.read_bytes())
    pos = HEADER_SIZE + record * RECORD_SIZE + byte
    raw[pos] ^= 1 << bit
    path.write_bytes(bytes(raw))
    with TrailStore(path) as trail:
        assert len(trail) == record
        np.testing.assert_array_equal(trail.load()[1], X[:record])
        rec = trail.recovered
        assert rec is not None
        assert rec.offset == HEADER_SIZE + record * RECORD_SIZE
        assert rec.records_dropped == 8 - record
        assert rec.backup.read_bytes() == bytes(raw[rec.offset :])
    assert os.path.getsize(path) == HEADER_SIZE + record * RECORD_SIZE


def test_zero_filled_tail_is_detected(tmp_path):
    # A file system may extend a file with zeros after a crash (delayed allocation).
    path = tmp_path / 'trail.bin'
    _, X = _write(path, 4)
    with open(path, 'ab') as fh:
        fh.write(bytes(3 * RECORD_SIZE))
    with TrailStore(path) as trail:
        assert len(trail) == 4
        assert trail.recovered.records_dropped == 3
        assert 'CRC' in trail.recovered.reason


def test_swapped_records_are_detected_by_sequence_number(tmp_path):
    path = tmp_path / 'trail.bin'
    _, X = _write(path, 5)
    raw = bytearray(path.read_bytes())
    a = slice(HEADER_SIZE + 2 * RECORD_SIZE, HEADER_SIZE + 3 * RECORD_SIZE)
    b = slice(HEADER_SIZE + 3 * RECORD_SIZE, HEADER_SIZE + 4 * RECORD_SIZE)
    raw[a], raw[b] = raw[b], raw[a]
    path.write_bytes(bytes(raw))
    with TrailStore(path) as trail:
        assert len(trail) == 2
        assert 'sequence' in trail.recovered.reason
        np.testing.assert_array_equal(trail.load()[1], X[:2])


@pytest.mark.parametrize(
    'mutate, message',
    [
        (lambda raw: b'NOTATRAL' + raw[8:], 'magic'),
        (lambda raw: raw[:8] + bytes([2, 0]) + raw[10:], 'version'),
        (lambda raw: raw[:20] + b'x' + raw[21:], 'corrupted'),
        (lambda raw: raw[:10], 'shorter'),
        (lambda raw: b'', 'shorter'),
    ],
)
def test_wrong_header_raises_naming_the_file(tmp_path, mutate, message):
    path = tmp_path / 'trail.bin'
    _write(path, 3)
    bad = mutate(path.read_bytes())
    path.write_bytes(bad)
    with pytest.raises(TrailError, match=message) as info:
        TrailStore(path)
    assert str(path) in str(info.value)
    assert path.read_bytes() == bad  # never modified
    assert not list(tmp_path.glob('trail.bin.corrupt-*'))


def test_second_writer_is_refused(tmp_path):
    path = tmp_path / 'trail.bin'
    with TrailStore(path):
        with pytest.raises(TrailError, match='locked'):
            TrailStore(path)
    with TrailStore(path) as again:
        assert len(again) == 0


def test_closed_store_refuses_appends(tmp_path):
    trail = TrailStore(tmp_path / 't.bin')
    trail.close()
    with pytest.raises(TrailError, match='closed'):
        trail.append(np.zeros(1), np.zeros((1, 8)))
