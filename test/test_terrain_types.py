"""Tests of terrain_som.core.terrain_types: DB-selected k-means, prototype labels, equation (3)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from terrain_som.core.som import SelfOrganizingMap
from terrain_som.core.terrain_types import label_prototypes, select_clusters, terrain_ratio_table


def make_blobs(n_blobs, n_per=40, dim=5, spread=0.2, seed=0):
    rng = np.random.default_rng(seed)
    centers = rng.uniform(-10, 10, size=(n_blobs, dim))
    labels = np.repeat(np.arange(n_blobs), n_per)
    return centers[labels] + spread * rng.normal(size=(labels.size, dim)), labels, centers


@pytest.mark.parametrize('n_blobs', [3, 6])
def test_db_index_recovers_known_blob_count(n_blobs):
    X, truth, _ = make_blobs(n_blobs, seed=n_blobs)
    res = select_clusters(X, k_range=range(2, 13), n_init=3, seed=0)
    assert res.n_clusters == n_blobs
    assert min(res.db_scores, key=res.db_scores.get) == n_blobs
    assert set(res.db_scores) == set(range(2, 13))
    # each found cluster is exactly one blob
    pairs = set(zip(res.labels.tolist(), truth.tolist(), strict=True))
    assert len(pairs) == n_blobs
    assert res.centers.shape == (n_blobs, 5)


def test_select_clusters_default_range_and_determinism():
    X, _, _ = make_blobs(4, n_per=15, seed=2)
    a = select_clusters(X, n_init=2, seed=1)
    b = select_clusters(X, n_init=2, seed=1)
    assert a.n_clusters == 4
    assert set(a.db_scores) == set(range(2, 31))
    assert np.array_equal(a.labels, b.labels)


def test_select_clusters_skips_impossible_counts_and_rejects_bad_input():
    X = np.array([[0.0, 0], [0, 0.1], [5, 5], [5, 5.1], [10, 0]])
    res = select_clusters(X, n_init=1)
    assert max(res.db_scores) == 4  # k must stay below the number of distinct rows
    with pytest.raises(ValueError, match='NaN'):
        select_clusters(np.array([[0.0], [np.nan], [1.0]]))
    with pytest.raises(ValueError, match='no cluster count'):
        select_clusters(np.zeros((10, 2)))


def test_label_prototypes_by_closest_trail_descriptor():
    trail = np.array([[0.0, 0], [10, 0], [0, 10]])
    labels = np.array([2, 0, 1])
    protos = np.array([[1.0, 1], [9, -1], [-1, 8], [6, 4]])
    np.testing.assert_array_equal(label_prototypes(protos, trail, labels), [2, 0, 1, 0])
    with pytest.raises(ValueError, match='same number of columns'):
        label_prototypes(protos, trail[:, :1], labels)
    with pytest.raises(ValueError, match='trail_labels'):
        label_prototypes(protos, trail, labels[:2])


def test_ratio_table_by_hand():
    clusters = np.array([0, 0, 1, 1, 1, 2, 0, 1])
    protos = np.array([0, 1, 1, 1, 2, 2, 0, 1])
    T = terrain_ratio_table(clusters, protos, 3)
    expected = np.array([[2, 1, 0], [0, 3, 1], [0, 0, 1]]) * 100.0 / 8
    np.testing.assert_allclose(T, expected)
    assert T.sum() == pytest.approx(100.0)
    with pytest.raises(ValueError, match='0..2'):
        terrain_ratio_table(clusters, protos + 1, 3)
    with pytest.raises(ValueError, match='equal-length'):
        terrain_ratio_table(clusters[:3], protos, 3)


@settings(max_examples=80, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 9), st.integers(0, 6)), min_size=1, max_size=300))
def test_ratio_table_sums_to_100(pairs):
    c = np.array([p[0] for p in pairs])
    lab = np.array([p[1] for p in pairs])
    T = terrain_ratio_table(c, lab, 7)
    assert T.shape == (c.max() + 1, 7)
    assert T.sum() == pytest.approx(100.0)
    assert np.all(T >= 0)
    # each cluster row holds its share of the prototypes
    np.testing.assert_allclose(T.sum(axis=1), np.bincount(c) * 100.0 / c.size)


def test_som_pipeline_terrain_table():
    X, truth, _ = make_blobs(4, n_per=60, dim=8, spread=0.3, seed=7)
    som = SelfOrganizingMap(6, 6, 8, seed=0).fit(X, epochs=60)
    res = select_clusters(som.prototypes, k_range=range(2, 10), n_init=3)
    proto_labels = label_prototypes(som.prototypes, X, truth)
    T = terrain_ratio_table(res.labels, proto_labels, 4)
    assert T.sum() == pytest.approx(100.0)
    assert set(np.unique(proto_labels)) == {0, 1, 2, 3}  # every blob owns prototypes
    # well separated blobs: clusters are nearly pure (interpolating prototypes between
    # blobs may form small mixed clusters), i.e. purity = sum of row maxima >= 85 %
    assert T.max(axis=1).sum() >= 85.0
