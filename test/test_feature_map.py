"""The feature node's core (FeatureMap) without rclpy: odometry moves the grid, a placed
cloud is integrated and its features are taken once."""

import math

import numpy as np

from terrain_som.core.features.feature_map import FeatureMap
from terrain_som.core.features.placement import CloudPlacer, PlaceOutcome
from terrain_som.core.grid import GridGeometry

GEO = GridGeometry.from_extent(0.1, (4.0, 4.0), (-2.0, -2.0))
IDENTITY = (0.0, 0.0, 0.0, 1.0)


def _map(margin=None):
    return FeatureMap(GEO, 5, CloudPlacer('map', np.eye(4), 5.0), margin)


def _patch(rng, n=4000, x=0.0, y=0.0):
    xyz = np.column_stack(
        [rng.uniform(x - 0.5, x + 0.5, n), rng.uniform(y - 0.5, y + 0.5, n), 0.01 * rng.random(n)]
    )
    return xyz.astype(np.float32), rng.integers(0, 2**24, n).astype(np.uint32)


def test_a_placed_cloud_is_integrated_and_its_features_taken_once():
    rng = np.random.default_rng(1)
    fmap = _map()
    assert fmap.take_features() is None  # nothing yet
    accepted, ready = fmap.observe_odometry(10.0, (0.0, 0.0, 0.0), IDENTITY)
    assert accepted and ready == []
    placement = fmap.place(10.0, 'camera', 'frame')
    assert placement.outcome is PlaceOutcome.PLACED
    xyz, rgb = _patch(rng)
    n = fmap.integrate(xyz, rgb, placement, False, 50.0, 0.0, 10.0, 'stamp10')
    assert n == len(xyz) and fmap.dirty and fmap.data_stamp == 'stamp10'
    assert fmap.integrate(xyz, rgb, placement, False, 50.0, 0.0, 9.0, 'stamp9') == n
    features, stamp = fmap.take_features()
    assert stamp == 'stamp10'  # the newest stamp integrated
    assert len(features) == 100 and features.complete.all()
    assert fmap.take_features() is None  # taken: not dirty
    fmap.min_points = 10**6
    assert fmap.grid.min_points == 10**6


def test_the_range_filter_applies_to_sensor_clouds_only():
    rng = np.random.default_rng(2)
    fmap = _map()
    fmap.observe_odometry(10.0, (0.0, 0.0, 0.0), IDENTITY)
    placement = fmap.place(10.0, 'camera', None)
    xyz, rgb = _patch(rng, x=1.0)
    assert fmap.integrate(xyz, rgb, placement, False, 0.4, 0.0, 10.0) == 0  # all beyond
    assert fmap.integrate(xyz, rgb, placement, True, 0.4, 0.0, 10.0) == len(xyz)
    assert fmap.grid.counters['beyond_range'] == len(xyz)


def test_odometry_moves_the_grid_and_marks_it_changed():
    fmap = _map(margin=0.5)
    fmap.observe_odometry(0.0, (0.0, 0.0, 0.0), IDENTITY)
    assert not fmap.dirty
    accepted, _ = fmap.observe_odometry(1.0, (1.8, 0.0, 0.0), IDENTITY)
    assert accepted and fmap.dirty
    assert fmap.grid.geometry == fmap.window.geometry != GEO
    assert fmap.grid.counters['moves'] == 1
    bad, _ = fmap.observe_odometry(2.0, (math.nan, 0.0, 0.0), IDENTITY)
    assert not bad
