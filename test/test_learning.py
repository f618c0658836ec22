"""Tests of the learner core: footprint sweep, pairing, durability, refits, kill-restart."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from streams import random_interleave

from terrain_som.core.grid import FootprintSweep, GridGeometry
from terrain_som.core.learning import (
    OnlineLearner,
    PoseOutcome,
    TrailStore,
    last_refit_point,
    reconstruct,
)
from terrain_som.core.som import SelfOrganizingMap

REPO = Path(__file__).resolve().parents[1]
FAST = dict(epochs=20, min_samples=30, retrain_every=40, seed=3)


@dataclass
class FS:
    """Minimal FeatureSet: indices (K, 2) (row, col), d_sa (K, 5), complete (K,)."""

    indices: np.ndarray
    d_sa: np.ndarray
    complete: np.ndarray


def _grid_features(shape, value_of, cells=None, complete=True):
    ny, nx = shape
    if cells is None:
        cells = [(r, c) for r in range(ny) for c in range(nx)]
    idx = np.array(cells, dtype=np.int64).reshape(-1, 2)
    dsa = np.array([value_of(r, c) for r, c in cells], dtype=np.float64).reshape(-1, 5)
    return FS(idx, dsa, np.full(len(idx), complete))


def _pre(r, c):
    return [r, c, 0.5, 1.0, 2.0]


def _stream(n0, n1):
    return np.array(
        [
            np.random.default_rng([7, i]).normal(size=8) * [1, 1, 1, 5, 5, 3, 0.1, 0.1]
            for i in range(n0, n1)
        ]
    )


def _assert_same_model(a, b):
    np.testing.assert_array_equal(a.prototypes, b.prototypes)
    assert a.n_samples_seen_ == b.n_samples_seen_
    assert a.gain_ == b.gain_


# ------------------------------------------------------------------ footprint sweep


def test_straight_walk_sweeps_the_exact_cells_in_contact_order():
    sweep = FootprintSweep(0.15, GridGeometry(0.1, (0.0, 0.0), (10, 10)))
    cells, seg = sweep.path(np.array([[0.25, 0.55], [0.5, 0.55], [0.75, 0.55]]))
    # centres within 0.15 m of the segment y = 0.55, x in [0.25, 0.75]: rows 4-6, cols 1-8
    expected = {(r, c) for r in (4, 5, 6) for c in range(1, 9)}
    assert set(map(tuple, cells.tolist())) == expected
    assert len(cells) == len(expected)
    # first-contact order: the 9 cells of the start disc, then column by column, the centre
    # row first (it is touched 0.15 m ahead of its centre, rows 4/6 only 0.112 m ahead)
    assert {tuple(c) for c in cells[:9].tolist()} == {(r, c) for r in (4, 5, 6) for c in (1, 2, 3)}
    later = [tuple(c) for c in cells[9:].tolist()]
    assert [c for _, c in later] == sorted(c for _, c in later)
    assert [r for r, _ in later[:3]] == [5, 4, 6]
    assert set(seg[cells[:, 1] <= 4].tolist()) == {0}
    assert set(seg[cells[:, 1] >= 7].tolist()) == {1}  # (5, 6) is 0.15 m from (0.5, 0.55)


def test_disc_and_grid_bounds():
    sweep = FootprintSweep(0.15, GridGeometry(0.1, (0.0, 0.0), (10, 10)))
    assert set(map(tuple, sweep.disc(0.55, 0.55).tolist())) == {
        (r, c) for r in (4, 5, 6) for c in (4, 5, 6)
    }
    # at the grid corner only the cells inside the shape are returned
    assert set(map(tuple, sweep.disc(0.0, 0.0).tolist())) == {(0, 0)}
    assert len(sweep.disc(-5.0, -5.0)) == 0
    with pytest.raises(ValueError, match='radius'):
        FootprintSweep(0.0, GridGeometry(0.1, (0.0, 0.0), (10, 10)))


@settings(max_examples=60, deadline=None)
@given(
    pts=st.lists(st.tuples(st.floats(-0.3, 1.3), st.floats(-0.3, 1.3)), min_size=1, max_size=5),
    radius=st.floats(0.03, 0.3),
)
def test_sweep_equals_dense_sampling_of_the_path(pts, radius):
    """No cell is skipped however sparse the poses: compare with 1 mm dense sampling."""
    sweep = FootprintSweep(radius, GridGeometry(0.1, (0.0, 0.0), (10, 10)))
    xy = np.array(pts)
    cells, _ = sweep.path(xy)
    got = set(map(tuple, cells.tolist()))
    assert len(got) == len(cells)
    dense = [xy[:1]]
    for a, b in zip(xy[:-1], xy[1:]):
        n = max(2, int(np.ceil(np.hypot(*(b - a)) / 1e-3)) + 1)
        dense.append(a + np.linspace(0, 1, n)[:, None] * (b - a))
    dense = np.concatenate(dense)
    iy, ix = np.mgrid[0:10, 0:10]
    centres = np.stack([(ix.ravel() + 0.5) * 0.1, (iy.ravel() + 0.5) * 0.1], axis=1)
    d = np.min(np.linalg.norm(centres[:, None, :] - dense[None, :, :], axis=2), axis=1)
    inner = {
        (int(r), int(c)) for r, c, dd in zip(iy.ravel(), ix.ravel(), d) if dd <= radius - 1e-3
    }
    outer = {
        (int(r), int(c)) for r, c, dd in zip(iy.ravel(), ix.ravel(), d) if dd <= radius + 1e-3
    }
    assert inner <= got <= outer


# ------------------------------------------------------------------ pairing


def _walk(learner, shape, t0, t1, x0, x1, y, rate=50.0, occlude=True):
    """Walk in a straight line; cells under the footprint get 'occluded' features (999)."""
    for t in np.arange(t0, t1, 1.0 / rate):
        x = x0 + (x1 - x0) * (t - t0) / (t1 - t0)
        learner.observe_pose(t, x, y)
        if occlude:
            under = [tuple(c) for c in learner.pairing.sweep.disc(x, y).tolist()]
            learner.observe_features(_grid_features(shape, lambda r, c: [999.0] * 5, under))


def _learner(tmp_path, shape, **kw):
    args = dict(
        FAST,
        background=False,
        geometry=GridGeometry(0.1, (0.0, 0.0), shape),
        max_cells_per_cycle=1000,
    )
    args.update(kw)
    return OnlineLearner(tmp_path / 'state', **args)


def test_pairing_uses_features_from_before_contact(tmp_path):
    shape = (10, 20)
    with _learner(tmp_path, shape) as learner:
        learner.observe_features(_grid_features(shape, _pre))
        _walk(learner, shape, 0.0, 10.0, 0.25, 1.25, 0.55)
        X = learner.add_gait_cycle(0.0, 10.0, 12.5, 0.02, 0.01)
        sweep = FootprintSweep(0.15, GridGeometry(0.1, (0.0, 0.0), shape))
        xs = 0.25 + (1.25 - 0.25) * np.arange(0.0, 10.0, 0.02) / 10.0
        expected = set()
        for x in xs:
            expected |= set(map(tuple, sweep.disc(x, 0.55).tolist()))
        got = {(int(r), int(c)) for r, c in X[:, :2]}
        assert got == expected and len(X) == len(expected)
        # every descriptor holds the pre-contact d_sa, not the occluded 999s
        for row in X:
            np.testing.assert_array_equal(row[:5], _pre(int(row[0]), int(row[1])))
        np.testing.assert_array_equal(X[:, 5:], np.tile([12.5, 0.02, 0.01], (len(X), 1)))
        stamps, T = learner.trail()
        np.testing.assert_array_equal(T, X)
        np.testing.assert_array_equal(stamps, np.full(len(X), 10.0))
        assert learner.n_samples == len(X)
        # the next cycle starts with the robot standing on occluded cells: those keep the
        # snapshot taken when they entered the footprint in the previous cycle
        _walk(learner, shape, 10.0, 20.0, 1.25, 1.75, 0.55)
        Y = learner.add_gait_cycle(10.0, 20.0, 11.0, 0.01, 0.02)
        assert {(r, c) for r in (4, 5, 6) for c in (11, 12, 13)} <= {
            (int(r), int(c)) for r, c in Y[:, :2]
        }
        assert len(Y) == 3 * 8  # cols 11..18: the last pose of the window is x = 1.749
        for row in Y:
            np.testing.assert_array_equal(row[:5], _pre(int(row[0]), int(row[1])))


def test_cycle_window_and_reuse_of_cells(tmp_path):
    shape = (10, 30)
    with _learner(tmp_path, shape) as learner:
        learner.observe_features(_grid_features(shape, _pre))
        _walk(learner, shape, 0.0, 10.0, 0.25, 1.25, 0.55, occlude=False)
        _walk(learner, shape, 10.0, 20.0, 1.25, 2.25, 0.55, occlude=False)
        first = learner.add_gait_cycle(0.0, 10.0, 1.0, 2.0, 3.0)
        second = learner.add_gait_cycle(10.0, 20.0, 4.0, 5.0, 6.0)
        c1 = {int(c) for c in first[:, 1]}
        c2 = {int(c) for c in second[:, 1]}
        assert min(c1) == 1 and max(c1) == 13  # centres within 0.15 m of x in [0.25, 1.25]
        assert min(c2) == 11 and max(c2) == 23  # window [10, 20): x in [1.25, 2.25)
        assert c1 & c2 == {11, 12, 13}  # cells swept in both cycles are reused
        # walking back over the same cells gives them to the new cycle too
        _walk(learner, shape, 20.0, 30.0, 2.25, 1.25, 0.55, occlude=False)
        back = learner.add_gait_cycle(20.0, 30.0, 7.0, 8.0, 9.0)
        assert {int(c) for c in back[:, 1]} == {11, *range(12, 24)}
        assert learner.n_samples == len(first) + len(second) + len(back)


def test_sparse_poses_give_the_same_cells_as_dense(tmp_path):
    shape = (10, 20)
    with _learner(tmp_path / 'a', shape) as dense, _learner(tmp_path / 'b', shape) as sparse:
        for lrn in (dense, sparse):
            lrn.observe_features(_grid_features(shape, _pre))
        _walk(dense, shape, 0.0, 10.0, 0.25, 1.25, 0.55, occlude=False)
        # three poses only, the window borders fall between them (interpolated)
        for t, x in ((-2.0, 0.05), (5.0, 0.75), (12.0, 1.45)):
            sparse.observe_pose(t, x, 0.55)
        a = dense.add_gait_cycle(0.0, 10.0, 1.0, 1.0, 1.0)
        b = sparse.add_gait_cycle(0.0, 10.0, 1.0, 1.0, 1.0)
        key = lambda X: {(int(r), int(c)) for r, c in X[:, :2]}  # noqa: E731
        assert key(b) == key(a) | {(r, 13) for r in (4, 5, 6)}  # b reaches x = 1.25 exactly
        assert {(r, c) for r, c in key(b) if c < 13} == key(a) - {(r, 13) for r in (4, 5, 6)}


def test_incomplete_features_fall_back_or_are_skipped(tmp_path):
    shape = (10, 20)
    with _learner(tmp_path, shape) as learner:
        # only rows 4 and 5 have features before the walk; row 6 gets them afterwards;
        # row 4 gets them only as incomplete
        learner.observe_features(_grid_features(shape, _pre, [(5, c) for c in range(20)]))
        learner.observe_features(
            _grid_features(shape, _pre, [(4, c) for c in range(20)], complete=False)
        )
        _walk(learner, shape, 0.0, 10.0, 0.25, 1.25, 0.55, occlude=False)
        learner.observe_features(
            _grid_features(shape, lambda r, c: [7.0] * 5, [(6, c) for c in range(20)])
        )
        X = learner.add_gait_cycle(0.0, 10.0, 1.0, 1.0, 1.0)
        rows = X[:, 0]
        assert set(rows[X[:, 2] == 0.5].tolist()) == {5.0}  # pre-contact snapshots
        assert np.all(X[X[:, 2] != 0.5, :5] == 7.0)  # post-contact fallback (row 6)
        assert learner.counters['post_contact_cells'] == int(np.sum(X[:, 0] == 7.0))
        assert np.sum(X[:, 0] == 7.0) == 13 and np.sum(rows == 5.0) == 13
    with _learner(tmp_path / 'strict', shape, allow_post_contact=False) as strict:
        strict.observe_features(_grid_features(shape, _pre, [(5, c) for c in range(20)]))
        _walk(strict, shape, 0.0, 10.0, 0.25, 1.25, 0.55, occlude=False)
        strict.observe_features(_grid_features(shape, _pre))
        X = strict.add_gait_cycle(0.0, 10.0, 1.0, 1.0, 1.0)
        assert set(X[:, 0].tolist()) == {5.0}


def test_descriptor_cap_is_an_even_seeded_subsample(tmp_path):
    shape = (10, 20)
    runs = []
    for name in ('a', 'b'):
        with _learner(tmp_path / name, shape, max_cells_per_cycle=5) as learner:
            learner.observe_features(_grid_features(shape, _pre))
            _walk(learner, shape, 0.0, 10.0, 0.25, 1.25, 0.55, occlude=False)
            runs.append(learner.add_gait_cycle(0.0, 10.0, 1.0, 1.0, 1.0))
            assert learner.n_samples == 5
    a, b = runs
    np.testing.assert_array_equal(a, b)  # deterministic given seed and stamp
    cells = [(int(r), int(c)) for r, c in a[:, :2]]
    assert len(set(cells)) == 5  # distinct swept cells
    cols = sorted(c for _, c in cells)  # spread along the walk (39 cells, stride 7.8)
    assert cols[0] <= 3 and cols[-1] >= 10 and len(a) == 5


def test_empty_cycle_and_bad_input(tmp_path):
    with _learner(tmp_path, (10, 10)) as learner:
        assert learner.add_gait_cycle(0.0, 10.0, 1.0, 1.0, 1.0).shape == (0, 8)
        assert learner.counters['cycles_without_cells'] == 1
        with pytest.raises(ValueError, match='start < end'):
            learner.add_gait_cycle(5.0, 5.0, 1.0, 1.0, 1.0)
        with pytest.raises(ValueError, match='finite'):
            learner.add_gait_cycle(0.0, 1.0, np.nan, 1.0, 1.0)
        assert learner.observe_pose(0.0, np.inf, 0.0) is PoseOutcome.INVALID
        assert learner.observe_pose(0.0, 2e7, 0.0) is PoseOutcome.INVALID  # beyond 1e7 m
        assert learner.observe_pose(1.0, 0.0, 0.0) is PoseOutcome.ACCEPTED
        assert learner.observe_pose(1.0, 0.5, 0.0) is PoseOutcome.NOT_NEWER
        assert learner.counters['poses_ignored'] == 1
        assert learner.counters['poses_invalid'] == 2
        # a jump back in time (bag restarted) resets the pairing and accepts the pose
        assert learner.observe_pose(2.0, 0.1, 0.0) is PoseOutcome.ACCEPTED
        assert learner.observe_pose(0.5, 0.1, 0.0) is PoseOutcome.TIME_RESET
        assert learner.observe_pose(0.6, 0.15, 0.0) is PoseOutcome.ACCEPTED
        assert learner.counters['time_resets'] == 1
        assert learner.n_samples == 0


# ------------------------------------------------------------------ schedule and durability


def test_engine_partial_fit_is_batching_invariant():
    X = _stream(0, 250)
    a = SelfOrganizingMap(seed=5)
    a.partial_fit(X)
    b = SelfOrganizingMap(seed=5)
    for x in X:
        b.partial_fit(x)
    _assert_same_model(a, b)


def test_refit_points():
    assert [last_refit_point(n, 50, 100) for n in (0, 49, 50, 149, 150, 351)] == [
        0,
        0,
        50,
        50,
        150,
        350,
    ]


def test_learner_equals_reconstruction_and_reload_continues(tmp_path):
    X = _stream(0, 170)
    stamps = np.arange(170.0)
    ref = OnlineLearner(tmp_path / 'ref', **FAST, background=False)
    for i in range(0, 170, 7):
        ref.add_descriptors(stamps[i : i + 7], X[i : i + 7])
    assert ref.n_samples == 170 and ref.base == 150
    _assert_same_model(ref.model, reconstruct(X, **FAST))
    ref.close()

    state = tmp_path / 'state'
    with OnlineLearner(state, **FAST) as learner:
        for i in range(0, 100, 10):
            learner.add_descriptors(stamps[i : i + 10], X[i : i + 10])
        learner.wait_for_refit()
        before = learner.model
    with OnlineLearner(state, **FAST) as learner:
        assert learner.n_samples == 100
        assert learner.counters['rebuilds'] == 0
        _assert_same_model(learner.model, before)
        learner.add_descriptors(stamps[100:], X[100:])
        learner.wait_for_refit()
        assert learner.n_samples == 170 and learner.base == 150
        _assert_same_model(learner.model, reconstruct(X, **FAST))
        qe = learner.quantization_error()
        assert np.isfinite(qe) and qe == pytest.approx(learner.model.quantization_error(X))


def test_model_behind_trail_is_caught_up(tmp_path):
    """Crash between the trail append and the model save: the model is behind the trail."""
    state = tmp_path / 'state'
    X = _stream(0, 45)
    with OnlineLearner(state, **FAST) as learner:
        learner.add_descriptors(np.arange(25.0), X[:25])
    with TrailStore(state / 'trail.bin') as trail:
        trail.append(np.arange(25.0, 45.0), X[25:])
    with OnlineLearner(state, **FAST) as learner:
        assert learner.n_samples == 45
        assert learner.counters['rebuilds'] == 0
        learner.wait_for_refit()  # 30 is a refit point that was never run
        assert learner.base == 30
        _assert_same_model(learner.model, reconstruct(X, **FAST))


@pytest.mark.parametrize('damage', ['garbage', 'truncated', 'meta_missing', 'hyper_changed'])
def test_unusable_model_is_rebuilt_from_the_trail(tmp_path, damage):
    state = tmp_path / 'state'
    X = _stream(0, 80)
    with OnlineLearner(state, **FAST) as learner:
        learner.add_descriptors(np.arange(80.0), X)
    model = state / 'model.npz'
    kw = dict(FAST)
    if damage == 'garbage':
        model.write_bytes(b'not a model' * 50)
    elif damage == 'truncated':
        model.write_bytes(model.read_bytes()[:200])
    elif damage == 'meta_missing':
        (state / 'learner.json').unlink()
    else:
        kw['retrain_every'] = 20
    events = []
    with OnlineLearner(state, **kw, on_event=lambda n, i: events.append(n)) as learner:
        assert learner.n_samples == 80
        assert learner.counters['rebuilds'] == 1
        assert 'rebuilt' in events
        learner.wait_for_refit()
        _assert_same_model(learner.model, reconstruct(X, **kw))
    aside = list(state.glob('model.npz.corrupt-*'))
    if damage in ('garbage', 'truncated'):
        assert len(aside) == 1 and 'model_corrupt' in events
    else:
        assert not aside
    SelfOrganizingMap.load(model)  # the rebuilt model was saved and loads
    meta = json.loads((state / 'learner.json').read_text())
    assert meta['n_applied'] == 80


def test_torn_trail_tail_keeps_acknowledged_records(tmp_path):
    state = tmp_path / 'state'
    X = _stream(0, 60)
    with OnlineLearner(state, **FAST) as learner:
        for i in range(0, 60, 6):
            learner.add_descriptors(np.arange(i, i + 6.0), X[i : i + 6])
    trail = state / 'trail.bin'
    raw = trail.read_bytes()
    trail.write_bytes(raw[:-30])  # a crash tore the last record
    with OnlineLearner(state, **FAST) as learner:
        assert learner.n_samples == 59
        assert learner.counters['rebuilds'] == 1  # the model held a lost record
        learner.wait_for_refit()
        _assert_same_model(learner.model, reconstruct(X[:59], **FAST))
        np.testing.assert_array_equal(learner.trail()[1], X[:59])


class _GatedSOM(SelfOrganizingMap):
    """A SOM whose fit waits for a gate, to hold a background refit open."""

    gate = threading.Event()
    fits_entered = 0

    def fit(self, X, epochs=300):
        type(self).fits_entered += 1
        assert type(self).gate.wait(30.0)
        return super().fit(X, epochs=epochs)


def test_background_refit_does_not_block_and_swaps_atomically(tmp_path):
    _GatedSOM.gate.clear()
    _GatedSOM.fits_entered = 0
    X = _stream(0, 75)
    kw = dict(epochs=20, min_samples=20, retrain_every=10, seed=1)
    events = []
    learner = OnlineLearner(
        tmp_path / 's',
        **kw,
        som_class=_GatedSOM,
        on_event=lambda n, i: events.append((n, i.get('target'))),
    )
    learner.add_descriptors(np.arange(20.0), X[:20])
    assert learner.refit_running and learner.base == 0
    v0 = learner.version
    old = learner.model
    old_protos = old.prototypes
    for i in range(20, 45, 5):  # callbacks keep working while the refit is held open
        learner.add_descriptors(np.arange(i, i + 5.0), X[i : i + 5])
    assert learner.version == v0 + 5
    assert learner.base == 0 and learner.refit_running
    assert learner.model.n_samples_seen_ == 45
    np.testing.assert_array_equal(old.prototypes, old_protos)  # handed-out model unchanged
    assert events.count(('refit_started', 20)) == 1
    assert not any(n == 'refit_done' for n, _ in events)
    _GatedSOM.gate.set()
    assert learner.wait_for_refit(60.0)
    # refit 20 swapped in (+25 pending applied), then the latest due point (40) ran
    done = [t for n, t in events if n == 'refit_done']
    assert done == [20, 40]
    assert learner.base == 40 and learner.counters['refits_done'] == 2
    assert learner.version == v0 + 5 + 2
    ref = reconstruct(X[:45], **kw)
    _assert_same_model(learner.model, ref)
    learner.add_descriptors(np.arange(45.0, 75.0), X[45:])
    learner.close()
    with OnlineLearner(tmp_path / 's', **kw) as again:
        again.wait_for_refit()
        _assert_same_model(again.model, reconstruct(X, **kw))


# ------------------------------------------------------------------ kill and restart

CHILD = textwrap.dedent("""
    import sys
    import time
    import numpy as np
    from terrain_som.core.learning import OnlineLearner
    from terrain_som.core.som import SelfOrganizingMap

    class SlowSOM(SelfOrganizingMap):
        def fit(self, X, epochs=300):
            time.sleep(0.3)  # hold the background refit open so that the kill lands in it
            return super().fit(X, epochs=epochs)

    def stream(i):
        return np.random.default_rng([7, i]).normal(size=8) * [1, 1, 1, 5, 5, 3, .1, .1]

    def event(name, info):
        if name in ("refit_started", "refit_done"):
            print(name, info["target"], flush=True)

    learner = OnlineLearner(sys.argv[1], epochs=300, min_samples=30, retrain_every=40, seed=3,
                            som_class=SlowSOM, on_event=event)
    n = learner.n_samples
    print("START", n, flush=True)
    while True:
        X = np.array([stream(i) for i in range(n, n + 3)])
        n = learner.add_descriptors(np.arange(n, n + 3.0), X)
        print("ACK", n, flush=True)
""")


def _run_and_kill(state: Path, script: Path, min_acks: int) -> tuple[int, int, int]:
    """Run the child; SIGKILL it 5 acks into a background refit (after min_acks acks).

    Returns (trail length at start, last acknowledged count, refit target interrupted).
    """
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.Popen(
        [sys.executable, str(script), str(state)],
        stdout=subprocess.PIPE,
        text=True,
        env=env,
        cwd=REPO,
    )
    start, acked, seen, running, since, interrupted = None, 0, 0, None, 0, 0
    try:
        for line in proc.stdout:
            word, value = line.split()
            if word == 'START':
                start = int(value)
            elif word == 'refit_started':
                running, since = int(value), 0
            elif word == 'refit_done':
                running = None
            else:
                acked, seen, since = int(value), seen + 1, since + 1
                if (running is not None and since >= 5 and seen >= min_acks) or seen > 3000:
                    interrupted = running or 0
                    proc.send_signal(signal.SIGKILL)
                    break
    finally:
        proc.kill()
        proc.wait(30)
    assert proc.returncode == -signal.SIGKILL
    return start, acked, interrupted


def test_kill_and_restart_loses_nothing_acknowledged(tmp_path):
    state = tmp_path / 'state'
    script = tmp_path / 'child.py'
    script.write_text(CHILD)
    kw = dict(epochs=300, min_samples=30, retrain_every=40, seed=3)
    start1, acked1, refit1 = _run_and_kill(state, script, 10)
    assert start1 == 0 and acked1 >= 30
    assert refit1 >= 30  # the kill interrupted a background refit
    SelfOrganizingMap.load(state / 'model.npz')  # the model file always loads
    start2, acked2, refit2 = _run_and_kill(state, script, 10)
    assert start2 >= acked1  # nothing acknowledged was lost across the first kill
    assert acked2 >= start2 + 30
    assert refit2 >= refit1  # the restart re-ran the interrupted refit (or a later one)
    SelfOrganizingMap.load(state / 'model.npz')
    with OnlineLearner(state, **kw) as learner:
        n = learner.n_samples
        assert acked2 <= n <= acked2 + 3  # at most the batch being written when killed
        assert learner.model.n_samples_seen_ >= n  # the model holds the whole trail
        stamps, T = learner.trail()
        np.testing.assert_array_equal(T, _stream(0, n))
        np.testing.assert_array_equal(stamps, np.arange(n, dtype=float))
        learner.wait_for_refit()
        assert learner.base == last_refit_point(n, 30, 40)
        _assert_same_model(learner.model, reconstruct(T, **kw))


def test_pose_decimation_gives_the_same_descriptors(tmp_path, monkeypatch):
    """Skipping sub-step poses changes nothing when features arrive between poses."""
    import terrain_som.core.learning.pairing as learning_module

    shape = (10, 20)

    def run(step, sub):
        monkeypatch.setattr(learning_module, 'POSE_STEP', step)
        rng = np.random.default_rng(3)
        with _learner(tmp_path / sub, shape) as learner:
            learner.observe_features(_grid_features(shape, _pre))
            out = []
            for k in range(3):
                for i, t in enumerate(np.arange(10.0 * k, 10.0 * k + 10.0, 0.02)):
                    learner.observe_pose(t, 0.2 + 0.0015 * (t * 50), 0.45 + 0.05 * np.sin(t))
                    if i % 97 == 0:  # features change now and then, also under the robot
                        val = float(rng.uniform(0, 1))
                        learner.observe_features(
                            _grid_features(
                                shape, lambda r, c, v=val: [v] * 5, [(4, c) for c in range(20)]
                            )
                        )
                out.append(learner.add_gait_cycle(10.0 * k, 10.0 * k + 10.0, 1.0, 2.0, 3.0))
            return np.concatenate(out), learner.counters['poses_decimated']

    exact, skipped_exact = run(0.0, 'exact')
    fast, skipped_fast = run(0.25, 'fast')
    assert skipped_exact == 0 and skipped_fast > 1000
    np.testing.assert_array_equal(fast, exact)


# ------------------------------------------------------------------ stamp order of the inputs

T0 = 100.0  # stamps of the ordering tests start here (0 means "not stamped")


def _scenario(shape=(10, 40), seconds=30.0, rate=50.0, speed=0.1):
    """Streams of a walk along y = 0.55 m: poses, feature grids every 2.5 s, gait cycles.

    Features: d_sa (r, c, k, 1, 2) of message k for every cell, 999 under the footprint
    at the message's stamp (legs occlude them), and row 6 only from message 6 on (its
    cells entered the footprint without features: the post-contact fallback).
    Returns {'pose': [...], 'features': [...], 'cycle': [...]} of (kind, stamp, payload).
    """
    sweep = FootprintSweep(0.15, GridGeometry(0.1, (0.0, 0.0), shape))
    ts = T0 + np.arange(0.0, seconds + 1.0, 1.0 / rate)
    xs = 0.25 + speed * (ts - T0)
    poses = [('pose', float(t), (float(x), 0.55)) for t, x in zip(ts, xs)]
    features = []
    for k, s in enumerate(T0 + np.arange(0.0, seconds, 2.5) + 0.3):
        x = 0.25 + speed * (s - T0)
        under = set(map(tuple, sweep.disc(x, 0.55).tolist()))
        cells = [(r, c) for r in range(shape[0]) for c in range(shape[1]) if r != 6 or k >= 6]

        def value(r, c, k=k, under=under):
            return [999.0] * 5 if (r, c) in under else [r, c, k, 1.0, 2.0]

        features.append(('features', float(s), _grid_features(shape, value, cells)))
    cycles = [
        ('cycle', T0 + e, (T0 + e - 10.0, T0 + e, 10.0 + e, 0.1, 0.001)) for e in (10, 20, 30)
    ]
    return {'pose': poses, 'features': features, 'cycle': cycles}


def _by_stamp(streams):
    return sorted((e for s in streams.values() for e in s), key=lambda e: e[1])


def _deliver(order, events, ticks=0.0):
    """Feed ``events`` to an InputOrder; return the paired cycles (flushed at the end)."""
    out = []
    for kind, stamp, payload in events:
        if kind == 'pose':
            out += order.submit_pose(stamp, *payload)
        elif kind == 'features':
            out += order.submit_features(payload, stamp)
        elif kind == 'cycle':
            out += order.submit_cycle(*payload)
        if ticks:
            out += order.tick(ticks)
    return out + order.flush()


def _ordered(shape=(10, 40), wait_s=10.0, by_stamp=True):
    from terrain_som.core.learning import InputOrder, Pairing

    pairing = Pairing(GridGeometry(0.1, (0.0, 0.0), shape), 0.15, 1000)
    return InputOrder(pairing, wait_s, features_by_stamp=by_stamp)


def _cycles_key(cycles):
    return [(c.start, c.end, c.outcome.value, c.X.tobytes()) for c in cycles]


def test_ordered_pairing_by_stamp():
    """In stamp order: pre-contact snapshots, the fallback for row 6, the whole window."""
    from terrain_som.core.learning import CycleOutcome

    s = _scenario()
    cycles = _deliver(_ordered(), _by_stamp(s))
    assert [(c.start, c.end) for c in cycles] == [
        (T0, T0 + 10),
        (T0 + 10, T0 + 20),
        (T0 + 20, T0 + 30),
    ]
    assert all(c.outcome is CycleOutcome.PAIRED for c in cycles)
    first = cycles[0].X
    assert not np.any(cycles[0].X[:, :5] == 999.0)  # never the occluded values
    assert sorted({(int(r), int(c)) for r, c in first[:, :2]}) == [
        (r, c) for r in (4, 5) for c in range(1, 14)
    ]  # x from 0.25 to 1.25 m exactly (interpolated at the end); row 6: see below
    for r, c, k in first[:, :3]:
        if c <= 3:  # in the footprint at the first pose, before any features: the
            # fallback, the latest features before the first pose at or after 110 s
            assert k == 3, (r, c, k)
        elif r == 5:  # pre-contact: entered at t = c - 3.5 s, messages at 2.5 k + 0.3 s
            assert k == np.floor((c - 3.5 - 0.3) / 2.5), (r, c, k)
    # row 6 has features only from message 6 (115.3 s) on: none before 110 s for the
    # first cycle; in the second, the cells that entered the footprint before 115.3 s
    # (0.112 m ahead of their centre: t = c - 3.12 s) fall back on message 7 (the last
    # before the first pose at or after 120 s), the later ones have pre-contact features
    second = cycles[1].X
    row6 = {int(c): k for r, c, k in second[:, :3] if r == 6}
    assert sorted(row6) == list(range(11, 24))
    for c, k in row6.items():
        assert k == (7 if c - 3.12 < 15.3 else np.floor((c - 3.12 - 0.3) / 2.5)), (c, k)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_ordered_pairing_does_not_depend_on_the_delivery_order(seed):
    """Any interleaving of the three streams (each in its own order) pairs the same."""
    s = _scenario()
    ref = _cycles_key(_deliver(_ordered(), _by_stamp(s)))
    got = _cycles_key(_deliver(_ordered(), random_interleave(s, seed)))
    assert got == ref


def test_gait_costs_before_their_poses_and_features_last():
    s = _scenario()
    ref = _cycles_key(_deliver(_ordered(), _by_stamp(s)))
    early = s['cycle'] + s['pose'] + s['features']  # costs first, features after all poses
    assert _cycles_key(_deliver(_ordered(), early)) == ref
    late = s['pose'] + s['features'] + s['cycle']  # costs long after (within 60 s)
    assert _cycles_key(_deliver(_ordered(), late)) == ref


def test_bounded_waits_release_poses_and_short_cycles():
    """No features for wait_s: poses go on without them; no poses for wait_s: the cycle
    is paired with the poses there are (arrival clock from tick())."""
    from terrain_som.core.learning import CycleOutcome

    order = _ordered(wait_s=2.0)
    s = _scenario()
    for kind, stamp, payload in _by_stamp(s):
        if kind == 'features' and stamp > T0 + 5:
            break
        if kind == 'pose':
            order.submit_pose(stamp, *payload)
        elif kind == 'features':
            order.submit_features(payload, stamp)
    held = order.held['poses']
    assert held > 0  # poses after the last features message wait for the next one
    assert order.tick(1.0) == [] and order.held['poses'] == held
    order.tick(1.5)  # 2.5 s without features > wait_s
    assert order.held['poses'] == 0 and order.counters['poses_released_unordered'] == held
    got = order.submit_cycle(T0, T0 + 10.0, 1.0, 2.0, 3.0)  # its poses will never come
    assert got == [] and order.held['cycles'] == 1
    got = order.tick(2.5)
    assert len(got) == 1 and got[0].outcome is CycleOutcome.SHORT_OF_POSES
    assert len(got[0].X) > 0 and order.counters['cycles_short_of_poses'] == 1


def test_unstamped_and_foreign_clock_features_apply_on_arrival():
    order = _ordered()
    shape = (10, 40)
    order.submit_pose(T0, 0.25, 0.55)
    order.submit_features(_grid_features(shape, _pre), 0.0)  # not stamped
    order.submit_features(_grid_features(shape, _pre), 1.7e9)  # wall clock vs bag time
    assert order.counters['features_unordered'] == 2 and order.held['features'] == 0
    for k in range(1, 300):
        order.submit_pose(T0 + 0.02 * k, 0.25 + 0.002 * k, 0.55)
    assert order.held['poses'] == 300  # they wait for stamped features, up to wait_s ...
    order.tick(10.5)
    assert order.held['poses'] == 0
    for k in range(300, 600):  # ... and go on without them while none comes
        order.submit_pose(T0 + 0.02 * k, 0.25 + 0.002 * k, 0.55)
        assert order.held['poses'] == 0
    (c,) = order.submit_cycle(T0, T0 + 10.0, 1.0, 2.0, 3.0)
    np.testing.assert_array_equal(c.X[:, 2], 0.5)  # the _pre features


def test_learner_submit_stores_in_stamp_order(tmp_path):
    """OnlineLearner.submit_*: the cycles paired by the ordering land in the trail."""
    s = _scenario()
    ref = _deliver(_ordered(), _by_stamp(s))
    with _learner(tmp_path, (10, 40), features_by_stamp=True) as learner:
        stored = []
        for kind, stamp, payload in random_interleave(s, 11):
            if kind == 'pose':
                stored += learner.submit_pose(stamp, *payload)
            elif kind == 'features':
                stored += learner.submit_features(payload, stamp)
            else:
                stored += learner.submit_gait_cycle(*payload)
        stored += learner.flush_inputs()
        assert _cycles_key(stored) == _cycles_key(ref)
        stamps, T = learner.trail()
        np.testing.assert_array_equal(T, np.concatenate([c.X for c in ref]))
        np.testing.assert_array_equal(
            stamps, np.repeat([c.end for c in ref], [len(c.X) for c in ref])
        )
        assert learner.counters['cycles'] == 3


def test_features_held_while_odometry_lags_are_bounded():
    from terrain_som.core.learning.ordering import MAX_HELD_FEATURES

    order, shape = _ordered(), (10, 40)
    order.submit_pose(T0, 0.25, 0.55)
    for k in range(40):  # the features run ahead of a stalled odometry
        order.submit_features(_grid_features(shape, _pre), T0 + 1.0 + k)
        assert order.held['features'] <= MAX_HELD_FEATURES
    assert order.counters['features_unordered'] == 40 - MAX_HELD_FEATURES
    order.submit_pose(T0 + 30.5, 0.3, 0.55)  # odometry resumes: what precedes it applies
    assert order.held['features'] == 10 and order.held['poses'] == 0  # T0 + 31 .. 40 wait
    order.submit_pose(T0 + 45.0, 0.35, 0.55)  # waits for features stamped after it
    assert order.held == {'poses': 1, 'features': 10, 'cycles': 0}
    order.submit_features(_grid_features(shape, _pre), T0 + 46.0)
    assert order.held == {'poses': 0, 'features': 1, 'cycles': 0}


def _arrival_reference(events):
    """The direct Pairing (no ordering): observe in the given order, pair each cost on arrival."""
    from terrain_som.core.learning import Pairing

    pairing = Pairing(GridGeometry(0.1, (0.0, 0.0), (10, 40)), 0.15, 1000)
    out = []
    for kind, stamp, payload in events:
        if kind == 'pose':
            pairing.observe_pose(stamp, *payload)
        elif kind == 'features':
            pairing.observe_features(payload)
        else:
            out.append((payload[0], payload[1], pairing.form_descriptors(*payload).tobytes()))
    return out


def test_arrival_mode_gait_costs_wait_for_their_poses():
    """Default mode: features apply as they arrive, nothing is held but the gait costs; a
    cost delivered before the poses of its window pairs as if it had come after them."""
    s = _scenario()
    ref = _arrival_reference(_by_stamp(s))
    assert len(ref) == 3 and all(len(X) > 0 for _, _, X in ref)
    in_step = _deliver(_ordered(by_stamp=False), _by_stamp(s))
    assert [(c.start, c.end, c.X.tobytes()) for c in in_step] == ref
    early = sorted(_by_stamp(s), key=lambda e: e[1] - (15.0 if e[0] == 'cycle' else 0.0))
    for cycle in s['cycle']:  # each cost comes 15 s before the last poses of its window
        last = next(e for e in s['pose'] if e[1] >= cycle[2][1])
        assert early.index(cycle) < early.index(last)
    order = _ordered(by_stamp=False)
    got = []
    for event in early:
        got += _deliver_one(order, event)
        assert order.held['poses'] == 0 and order.held['features'] == 0
    got += order.flush()
    assert [(c.start, c.end, c.X.tobytes()) for c in got] == ref
    # the direct pairing of a cost that came early misses the rest of its window
    short = _arrival_reference(early)
    assert [len(X) for _, _, X in short] != [len(X) for _, _, X in ref]


def _deliver_one(order, event):
    kind, stamp, payload = event
    if kind == 'pose':
        return order.submit_pose(stamp, *payload)
    if kind == 'features':
        return order.submit_features(payload, stamp)
    return order.submit_cycle(*payload)


def test_som_settings_are_validated_once_and_named_as_the_node_parameters():
    from terrain_som.core.som.settings import SomSettings
    from terrain_som.ros.params import load_defaults

    with pytest.raises(ValueError, match='rows must be a positive integer'):
        SomSettings(rows=0)
    with pytest.raises(ValueError, match=r'learning_rate must be in \(0, 1\]'):
        SomSettings(learning_rate=1.5)
    with pytest.raises(ValueError, match='seed must be a non-negative integer'):
        SomSettings(seed=-1)
    s = SomSettings.build(epochs=20.0)
    assert s.epochs == 20 and type(s.epochs) is int and s.rows == 10
    assert SomSettings.from_mapping({**s.as_dict(), 'k': 3}) == s
    assert SomSettings.from_mapping(load_defaults('learner_node')) == SomSettings()


def test_learners_in_one_process_each_log_their_own(tmp_path):
    """Two learners' records reach only their own node's log (several suites, one process)."""
    import logging

    from terrain_som.core.learning.state import log_owner
    from terrain_som.ros.nodes.learner_node import RosLogHandler

    class Lines:
        def __init__(self):
            self.lines = []

        def info(self, m):
            self.lines.append(m)

        warning = error = info

    core = logging.getLogger('terrain_som.core.learning')
    level = core.level
    core.setLevel(logging.INFO)  # (setLevel: it clears the loggers' level caches)
    a, b = Lines(), Lines()
    ha = RosLogHandler(a, log_owner(tmp_path / 'a'))
    hb = RosLogHandler(b, log_owner(tmp_path / 'b'))
    for h in (ha, hb):
        core.addHandler(h)
    try:
        with OnlineLearner(tmp_path / 'a', **FAST), OnlineLearner(tmp_path / 'b', **FAST):
            logging.getLogger('terrain_som.core.learning.trail').info('no owner: both')
    finally:
        for h in (ha, hb):
            core.removeHandler(h)
        core.setLevel(level)
    assert any(str(tmp_path / 'a') in m for m in a.lines)
    assert not any(str(tmp_path / 'b') in m for m in a.lines)
    assert any(str(tmp_path / 'b') in m for m in b.lines)
    assert not any(str(tmp_path / 'a') in m for m in b.lines)
    assert 'no owner: both' in a.lines and 'no owner: both' in b.lines
