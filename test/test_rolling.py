"""The grid that follows the robot: RollingWindow, and the feature grid, pairing and costmap
core moved with it, each equal to a grid that had been there from the start."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from terrain_som.core.descriptor import FEATURE_CLOUD_DTYPE
from terrain_som.core.features import FeatureGrid
from terrain_som.core.grid import GridGeometry, RollingWindow, cell_offset, shift_grid
from terrain_som.core.learning.pairing import Pairing

GRID = GridGeometry.from_extent(0.1, (8.0, 6.0), (-4.0, -3.0))  # 60 x 80 cells


# ------------------------------------------------------------------ RollingWindow
def test_window_recentres_by_whole_cells_near_an_edge():
    w = RollingWindow(GRID, margin=1.0)
    assert w.update(0.0, 0.0) is None and w.update(2.95, -1.95) is None  # inside margins
    assert w.update(3.05, 0.0) == (0, 30)  # 0.95 m from the right edge: cell 70 -> 40
    assert w.geometry.origin == pytest.approx((-1.0, -3.0))
    col = w.geometry.cell(3.05, 0.0)
    assert col == (30, 40)  # the robot's cell is the centre cell (ny // 2, nx // 2)
    assert w.update(3.05, -2.05) == (-21, 0)  # 0.95 m above the bottom edge
    assert w.offset == (-21, 30) and w.moves == 2
    for bad in ((math.nan, 0.0), (0.0, math.inf), (2e7, 0.0)):
        assert w.update(*bad) is None
    assert w.offset == (-21, 30)


def test_window_can_be_fixed_and_validates_margin():
    w = RollingWindow(GRID, margin=1.0, enabled=False)
    assert w.update(100.0, 100.0) is None and w.geometry == GRID
    for margin in (-0.1, 2.9, math.nan):  # half the smaller extent (3 m) minus a cell
        with pytest.raises(ValueError, match='margin'):
            RollingWindow(GRID, margin)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(-500, 500), st.floats(-500, 500)), min_size=1, max_size=40))
def test_window_keeps_the_robot_inside_the_margins_on_the_lattice(path):
    w = RollingWindow(GRID, margin=1.5)
    for x, y in path:
        w.update(x, y)
        x0, y0, x1, y1 = w.geometry.extent
        assert x0 + 1.5 - 1e-9 <= x <= x1 - 1.5 + 1e-9 and y0 + 1.5 - 1e-9 <= y <= y1 - 1.5 + 1e-9
        # the origin stays on the lattice of the initial one, in whole cells
        drow, dcol = cell_offset(GRID, w.geometry)
        assert (drow, dcol) == w.offset
        assert w.geometry.origin == (-4.0 + dcol * 0.1, -3.0 + drow * 0.1)


def test_shift_grid_moves_contents_and_fills():
    a = np.arange(12.0).reshape(3, 4)
    b = shift_grid(a, 1, -1, np.nan)
    assert np.isnan(b[:, 0]).all() and np.isnan(b[2]).all()
    np.testing.assert_array_equal(b[:2, 1:], a[1:, :3])
    assert np.isnan(shift_grid(a, 5, 0, np.nan)).all()
    with pytest.raises(ValueError, match='whole cells'):
        cell_offset(GRID, GridGeometry(0.1, (-3.95, -3.0), GRID.shape))


# ------------------------------------------------------------------ FeatureGrid.move_to
def ground_points(rng, x0, x1, y0, y1, n=20000):
    """Points on a wavy coloured ground patch [m] with packed rgb."""
    x, y = rng.uniform(x0, x1, n), rng.uniform(y0, y1, n)
    z = 0.02 * np.sin(3 * x) * np.cos(2 * y) + rng.normal(0, 0.002, n)
    rgb = (np.clip(128 + 40 * np.sin(x), 0, 255).astype(np.uint32) << 16) | 0x4080
    return np.stack([x, y, z], 1), rgb


def test_moved_feature_grid_equals_a_grid_that_was_there():
    rng = np.random.default_rng(0)
    moving = FeatureGrid.from_geometry(GRID, min_points=5)
    robot = -3.0 + 0.8 * np.arange(13)  # x [m]: the camera sees 0..2 m ahead
    clouds = [ground_points(rng, x, x + 2.0, -2.0, 2.0) for x in robot]
    w = RollingWindow(GRID, margin=1.0)
    windows = []  # the grid each cloud was integrated into
    for k, (xyz, rgb) in enumerate(clouds):
        if w.update(robot[k], 0.0) is not None:
            moving.move_to(w.geometry)
        windows.append(w.geometry)
        moving.integrate_cloud(xyz, rgb)
    assert moving.counters['moves'] >= 2 and moving.counters['cells_dropped'] > 0
    final = w.geometry
    fresh = FeatureGrid.from_geometry(final, min_points=5)
    for xyz, rgb in clouds:
        fresh.integrate_cloud(xyz, rgb)
    # A cell has all its points (so the features of a grid that was always there) when it
    # was inside every window from the first cloud that hit it on.
    first = np.full(final.shape, len(clouds))
    for k, (xyz, _) in reversed(list(enumerate(clouds))):
        r, c, ok = final.cell_of(xyz[:, 0], xyz[:, 1])
        first[r[ok], c[ok]] = k
    rows, cols = np.nonzero(first < len(clouds))
    centres = final.centres(np.stack([rows, cols], 1))
    complete = np.ones(len(rows), bool)
    for k, geo in enumerate(windows):
        _, _, inside = geo.cell_of(centres[:, 0], centres[:, 1])
        complete &= inside | (first[rows, cols] > k)
    assert 0 < complete.sum() < len(complete)  # some cells lost points when they left
    a = {tuple(c): d for c, d in zip(*(lambda f: (f.indices, f.d_sa))(moving.descriptors()))}
    b = {tuple(c): d for c, d in zip(*(lambda f: (f.indices, f.d_sa))(fresh.descriptors()))}
    n = 0
    for r, c in zip(rows[complete], cols[complete]):
        if (r, c) in b:
            np.testing.assert_allclose(a[(r, c)], b[(r, c)], rtol=1e-9, atol=1e-9)
            n += 1
    assert n > 1000
    counts_moving, counts_fresh = moving.count_image(), fresh.count_image()
    np.testing.assert_array_equal(
        counts_moving[rows[complete], cols[complete]], counts_fresh[rows[complete], cols[complete]]
    )
    lost = ~complete
    assert np.all(counts_moving[rows[lost], cols[lost]] < counts_fresh[rows[lost], cols[lost]])


def test_move_to_keeps_statistics_exactly():
    rng = np.random.default_rng(1)
    xyz, rgb = ground_points(rng, -4.0, 4.0, -3.0, 3.0, n=60000)
    g = FeatureGrid.from_geometry(GRID, min_points=5)
    g.integrate_cloud(xyz, rgb)
    moved = GridGeometry(0.1, (-3.0, -2.5), GRID.shape)  # 10 cells right, 5 up
    before = g.descriptors()
    assert g.move_to(moved) > 0
    after = g.descriptors()
    # every kept cell has the same features, at index (row - 5, col - 10)
    old = {(r - 5, c - 10): d for (r, c), d in zip(before.indices.tolist(), before.d_sa)}
    for (r, c), d in zip(after.indices.tolist(), after.d_sa):
        np.testing.assert_array_equal(d, old[(r, c)])
    assert len(after) == sum(1 for r, c in old if 0 <= r < GRID.ny and 0 <= c < GRID.nx)
    np.testing.assert_allclose(
        after.centres[:, :2], moved.centres(after.indices), rtol=0, atol=1e-12
    )
    with pytest.raises(ValueError, match='shape'):
        g.move_to(GridGeometry(0.1, (0.0, 0.0), (10, 10)))


# ------------------------------------------------------------------ Pairing.move_to
class Features:
    def __init__(self, geometry, rng):
        cells = np.array([(r, c) for r in range(geometry.ny) for c in range(geometry.nx)])
        self.indices = cells
        self.d_sa = rng.normal(size=(len(cells), 5))
        self.complete = np.ones(len(cells), bool)


def test_moved_pairing_forms_the_descriptors_of_a_fixed_one():
    """A pairing that moved with the robot pairs a cycle like one on a grid fixed around it."""
    rng = np.random.default_rng(2)
    big = GridGeometry.from_extent(0.1, (20.0, 6.0), (-4.0, -3.0))
    fixed = Pairing(big, footprint_radius=0.15, max_cells_per_cycle=50)
    rolling = Pairing(GRID, footprint_radius=0.15, max_cells_per_cycle=50)
    w = RollingWindow(GRID, margin=1.0)
    fs = Features(big, rng)
    fixed.observe_features(fs)

    def window_view(geometry):  # the same map-frame features on the rolling grid
        xy = big.centres(fs.indices)
        r, c, ok = geometry.cell_of(xy[:, 0], xy[:, 1])
        v = Features.__new__(Features)
        v.indices, v.d_sa, v.complete = np.stack([r, c], 1)[ok], fs.d_sa[ok], fs.complete[ok]
        return v

    rolling.observe_features(window_view(GRID))
    t = 0.0
    for x in np.arange(-3.0, 12.0, 0.02):  # 15 m at 0.2 m/s, 50 Hz
        t += 0.1
        if w.update(x, 0.0) is not None:
            rolling.move_to(w.geometry)
            rolling.observe_features(window_view(w.geometry))
        fixed.observe_pose(t, x, 0.0)
        rolling.observe_pose(t, x, 0.0)
    assert w.moves >= 3
    X_fixed = fixed.form_descriptors(t - 10.0, t, 11.0, 0.02, 0.01)
    X_rolling = rolling.form_descriptors(t - 10.0, t, 11.0, 0.02, 0.01)
    assert len(X_fixed) == 50
    np.testing.assert_array_equal(X_rolling, X_fixed)


def test_rolling_pairing_in_stamp_order_pairs_like_a_fixed_one():
    """Through the learner's stamp order (InputOrder), a pairing that follows the released
    poses pairs every cycle like a fixed grid, however early the features arrive (a held
    features message is re-indexed onto the grid that moved meanwhile)."""
    from terrain_som.core.learning.ordering import InputOrder

    rng = np.random.default_rng(3)
    big = GridGeometry.from_extent(0.1, (20.0, 6.0), (-4.0, -3.0))
    base = Features(big, rng)
    messages = []  # (stamp [s], d_sa of every cell of the big grid)
    for k in range(40):
        messages.append((2.0 * k + 0.05, rng.normal(size=base.d_sa.shape)))
    poses = [(0.1 * (i + 1), -3.0 + 0.02 * i, 0.0) for i in range(750)]

    def view(geometry, d_sa):  # the map-frame features on ``geometry``
        xy = big.centres(base.indices)
        r, c, ok = geometry.cell_of(xy[:, 0], xy[:, 1])
        v = Features.__new__(Features)
        v.indices, v.d_sa, v.complete = np.stack([r, c], 1)[ok], d_sa[ok], base.complete[ok]
        return v

    def run(geometry, rolling, features_early):
        pairing = Pairing(geometry, footprint_radius=0.15, max_cells_per_cycle=50)
        w = RollingWindow(geometry, margin=1.0)

        def follow(x, y):
            if w.update(x, y) is not None:
                pairing.move_to(w.geometry)

        order = InputOrder(pairing, on_pose=follow if rolling else None, features_by_stamp=True)
        lead = 2.0 if features_early else -1.0  # features this long before / after their poses
        events = [(t - lead, 0, ('features', t, d)) for t, d in messages]
        events += [(t, 1, ('pose', t, (x, y))) for t, x, y in poses]
        events += [(10.0 * j + 10.5, 2, ('cycle', 10.0 * j, None)) for j in range(7)]
        out = []
        for _, _, (kind, t, payload) in sorted(events, key=lambda e: (e[0], e[1])):
            if kind == 'features':
                out += order.submit_features(view(pairing.geometry, payload), t)
            elif kind == 'pose':
                out += order.submit_pose(t, *payload)
            else:
                out += order.submit_cycle(t, t + 10.0, 11.0, 0.02, 0.01)
        out += order.flush()
        return [c.X for c in out], w.moves

    fixed, _ = run(big, False, False)
    assert len(fixed) == 7 and all(len(X) == 50 for X in fixed)
    for early in (False, True):
        got, moves = run(GRID, True, early)
        assert moves >= 3
        assert len(got) == len(fixed)
        for X_rolling, X_fixed in zip(got, fixed):
            np.testing.assert_array_equal(X_rolling, X_fixed)


# ------------------------------------------------------------------ TerrainMap
def features_cloud(x0, y0, n=20):
    c = (np.arange(n) + 0.5) * 0.1
    x, y = np.meshgrid(c + x0, c + y0)
    arr = np.zeros(n * n, FEATURE_CLOUD_DTYPE)
    arr['x'], arr['y'] = x.ravel(), y.ravel()
    arr['s1'], arr['s2'], arr['a1'], arr['a2'], arr['count'] = 0.1, 0.9, 5.0, -5.0, 100
    return arr


def test_terrain_map_follows_the_robot_by_whole_cells():
    from terrain_som.core.costmap import PredictionSettings
    from terrain_som.core.costmap_window import ModelOutcome, TerrainMap

    tm = TerrainMap(GRID, recentre_margin=1.0, settings=PredictionSettings(k=1))
    protos = np.zeros((1, 2, 8))
    protos[..., 5] = [12.0, 13.0]
    protos[0, 1, :5] = 100.0
    assert tm.observe_model(protos, checksum=7) is ModelOutcome.ACCEPTED
    assert tm.observe_model(np.zeros((2, 7)), 1) is ModelOutcome.MALFORMED
    origins = []
    for x in np.arange(0.0, 60.0, 0.5):  # 60 m away from the odom origin
        tm.observe_pose(x, 0.0)
        tm.observe_features(features_cloud(x - 1.0, -1.0))
        p = tm.update()
        origins.append(p.geometry.origin)
        seen = p.occupancy >= 0
        assert seen.sum() == 400  # every cell of the last cloud is in the window
        assert set(np.unique(p.occupancy[seen])) == {50}  # 12 W on 9..15 W
        assert p.types is None  # no model description yet
    o = np.array(origins)
    steps = (o - np.array(GRID.origin)) / 0.1
    np.testing.assert_allclose(steps, np.rint(steps), atol=1e-6)  # whole cells only
    assert o[-1, 0] > 50.0 and len(np.unique(o[:, 0])) > 10


def test_terrain_types_need_the_description_of_the_model_in_use():
    from terrain_som.core.costmap import PredictionSettings
    from terrain_som.core.costmap_window import ModelOutcome, TerrainMap
    from terrain_som.core.terrain_clustering import TerrainTypes

    tm = TerrainMap(GRID, settings=PredictionSettings(k=1))
    protos = np.zeros((1, 2, 8))
    protos[0, 1, 0] = 1.0  # two prototypes: s1 = 0 and s1 = 1
    protos[..., 5] = 12.0
    info = {
        'checksum': 42,
        'terrain_types': TerrainTypes(np.array([3, 5]), {3: 12.0, 5: 12.0}, 0.1).to_dict(),
    }
    arr = features_cloud(0.0, 0.0, n=2)
    arr['s1'] = [0.0, 0.9, 0.1, 1.0]
    tm.observe_features(arr)
    # the description may come before its model ...
    assert tm.observe_model_info(info) is ModelOutcome.ACCEPTED
    assert tm.observe_model(protos, checksum=41) is ModelOutcome.ACCEPTED
    assert tm.terrain_types is None and tm.update().types is None  # ... not this one's
    assert tm.observe_model(protos, checksum=42) is ModelOutcome.ACCEPTED
    p = tm.update()
    r, c = GRID.cell(0.05, 0.05)
    assert p.types[r, c : c + 2].tolist() == [3, 5] and p.types[r + 1, c : c + 2].tolist() == [
        3,
        5,
    ]
    assert [(e.number, e.cells) for e in p.legend] == [(3, 2), (5, 2)]
    assert (p.types >= 0).sum() == 4
    # a description of another model is kept for later; a broken one is refused
    assert tm.observe_model_info({**info, 'checksum': 7}) is ModelOutcome.OTHER_MODEL
    assert tm.terrain_types is not None  # the types in use stay until a model changes
    assert tm.observe_model_info({'terrain_types': None}) is ModelOutcome.MALFORMED
    bad = {**info, 'terrain_types': {**info['terrain_types'], 'prototype_types': [3, 5, 5]}}
    assert tm.observe_model_info(bad) is ModelOutcome.MALFORMED
