"""Tests of core.terrain_clustering: DB-selected k-means, prototype labels, equation (3)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from terrain_som.core.som import SelfOrganizingMap
from terrain_som.core.terrain_clustering import (
    label_prototypes,
    select_clusters,
    terrain_ratio_table,
)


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


# ---------------------------------------------------------------------------------------
# Terrain types on the robot: stable numbers, cells through the nearest prototype
# ---------------------------------------------------------------------------------------
def _protos(centers, n_per, seed, c1):
    """Prototypes (n, 8): blobs around ``centers`` (K, 5) in d_sa with c1 [W] per blob."""
    rng = np.random.default_rng(seed)
    rows = []
    for k, c in enumerate(centers):
        p = np.zeros((n_per, 8))
        p[:, :5] = c + 0.2 * rng.normal(size=(n_per, 5))
        p[:, 5] = c1[k] + 0.05 * rng.normal(size=n_per)
        p[:, 6:] = 0.02
        rows.append(p)
    return np.concatenate(rows)


CENTERS = np.array([[0, 1, 0, 0, 3], [0, 1, 0, -30, 28], [0, 1, 0, 8, 25], [0, 0, 1, 1, -2]])


def test_first_types_are_numbered_by_increasing_c1():
    from terrain_som.core.terrain_clustering import identify_types

    P = _protos(CENTERS, 25, 0, c1=[10.6, 10.7, 13.3, 13.2])
    t = identify_types(P, seed=0)
    assert t.numbers == [0, 1, 2, 3]
    # blob k (c1 order 0, 1, 3, 2) -> numbers by increasing mean c1
    assert [int(np.unique(t.labels[k * 25 : (k + 1) * 25])[0]) for k in range(4)] == [0, 1, 3, 2]
    assert t.mean_c1[3] == pytest.approx(13.3, abs=0.05)


def test_numbers_follow_the_clusters_from_one_model_to_the_next():
    from terrain_som.core.terrain_clustering import identify_types

    c1 = [10.6, 10.7, 13.3, 13.2]
    first = identify_types(_protos(CENTERS, 25, 0, c1), seed=0)
    # the next refit: other prototypes in another lattice order, same terrains
    P2 = _protos(CENTERS, 25, 1, c1)
    order = np.random.default_rng(3).permutation(len(P2))
    second = identify_types(P2[order], first, _protos(CENTERS, 25, 0, c1), seed=5)
    blob_of = order // 25  # blob of each prototype of the second model
    for k in range(4):
        assert set(second.labels[blob_of == k]) == set(first.labels[k * 25 : (k + 1) * 25])
    # a new terrain appears: it takes the lowest free number, the others keep theirs
    more = np.vstack([CENTERS, [[0, 0, 1, -15, -15]]])
    third = identify_types(_protos(more, 20, 2, c1 + [12.0]), second, P2[order], seed=0)
    blob3 = np.repeat(np.arange(5), 20)
    for k in range(4):
        assert set(third.labels[blob3 == k]) == set(first.labels[k * 25 : (k + 1) * 25])
    assert set(third.labels[blob3 == 4]) == {4}


def test_a_merged_cluster_keeps_the_number_of_most_of_its_prototypes():
    from terrain_som.core.terrain_clustering import match_type_numbers

    P = np.zeros((10, 8))
    P[:, 3] = [0, 0, 0, 0, 0, 0, 10, 10, 10, 10]
    prev_labels = np.array([2, 2, 2, 2, 2, 2, 5, 5, 5, 5])
    # the new clustering puts everything in one cluster: 6 of 10 came from type 2
    assert set(match_type_numbers(np.zeros(10, int), P, prev_labels, P)) == {2}
    # and a split: the half nearer the old type 5 keeps 5, the new one takes 0
    split = np.array([0, 0, 0, 0, 0, 0, 1, 1, 2, 2])
    out = match_type_numbers(split, P, prev_labels, P)
    assert set(out[:6]) == {2} and len(set(out[6:])) == 2 and 5 in set(out[6:])
    assert (set(out[6:]) - {5}) == {0}


def test_cell_types_take_the_nearest_prototype_on_d_sa():
    from terrain_som.core.terrain_clustering import cell_types

    P = np.zeros((3, 8))
    P[:, 0] = [0.0, 1.0, 2.0]
    P[:, 5] = [100.0, -100.0, 0.0]  # costs play no part
    labels = np.array([7, 3, 3])
    img = np.full((2, 3, 5), np.nan)
    img[0, :, :] = 0.0
    img[0, :, 0] = [0.2, 0.9, 5.0]
    img[1, 0, :] = 0.0
    img[1, 0, 1] = np.nan  # incomplete cell: unseen
    out = cell_types(img, P, labels)
    assert out.dtype == np.int16
    assert out.tolist() == [[7, 3, 3], [-1, -1, -1]]


def test_types_round_trip_through_the_model_info_entry():
    from terrain_som.core.terrain_clustering import TerrainTypes

    t = TerrainTypes(np.array([0, 2, 2]), {0: 10.5, 2: 12.25}, 0.4, version=9)
    back = TerrainTypes.from_dict(t.to_dict(), n_prototypes=3)
    assert back.labels.tolist() == [0, 2, 2] and back.mean_c1 == {0: 10.5, 2: 12.25}
    assert back.version == 9 and back.numbers == [0, 2]
    bad = t.to_dict() | {'prototype_types': [0, 1, 2]}  # 1 has no mean c1
    with pytest.raises(ValueError):
        TerrainTypes.from_dict(bad)
    with pytest.raises(ValueError, match='prototypes'):
        TerrainTypes.from_dict(t.to_dict(), n_prototypes=4)


def test_learner_clusters_refitted_models_and_describes_them(tmp_path):
    from terrain_som.core.learning import OnlineLearner
    from terrain_som.sim.scenarios import generate_trails

    ds = generate_trails(0, n_trail=700, n_test=0, n_test_labelled=0)
    with OnlineLearner(
        tmp_path, epochs=30, min_samples=300, retrain_every=300, background=False
    ) as learner:
        learner.add_descriptors(np.zeros(250), ds.T[:250])
        assert learner.terrain_types is None  # not refitted yet: no types
        learner.add_descriptors(np.zeros(400), ds.T[250:650])
        types = learner.terrain_types
        assert types is not None and types.labels.shape == (100,)
        assert types.version == learner.version
        info = learner.model_info()
        assert info['samples'] == 650 and info['refit_point'] == 600
        assert info['lattice'] == {'rows': 10, 'cols': 10}
        assert info['fields'] == ['s1', 's2', 's3', 'a1', 'a2', 'c1', 'c2', 'c3']
        assert info['units']['c1'] == 'W' and info['refit']['count'] == 1
        assert info['refit']['duration_s'] > 0 and info['refit']['finished_unix_s'] > 1.7e9
        assert info['terrain_types']['prototype_types'] == types.labels.tolist()
        # an incremental update keeps the types (they belong to the lattice nodes)
        learner.add_descriptors(np.zeros(10), ds.T[650:660])
        assert learner.terrain_types is types
    # a restarted learner clusters its loaded model
    with OnlineLearner(
        tmp_path, epochs=30, min_samples=300, retrain_every=300, background=False
    ) as again:
        assert again.terrain_types is not None
        np.testing.assert_array_equal(again.terrain_types.labels, types.labels)


def test_every_refit_point_gives_the_types_of_a_synchronous_learner(tmp_path):
    """every_refit_point (the in-process replay): descriptors arriving faster than the
    background refits wait for them, so every refit point is refitted and the type
    numbers are those of a learner that refits in the caller's thread."""
    from terrain_som.core.learning import OnlineLearner
    from terrain_som.core.terrain_clustering import clustering_space
    from terrain_som.sim.scenarios import generate_trails

    ds = generate_trails(1, n_trail=560, n_test=0, n_test_labelled=0)
    runs = {}
    for name, kw in (('sync', {'background': False}), ('waits', {'every_refit_point': True})):
        targets: list[int] = []

        def on_event(event, info, targets=targets):
            if event == 'refit_started':
                targets.append(info['target'])

        with OnlineLearner(
            tmp_path / name, min_samples=50, retrain_every=100, on_event=on_event, **kw
        ) as learner:
            for i in range(0, 560, 20):  # 20 at a time, as fast as the caller can
                learner.add_descriptors(np.zeros(20), ds.T[i : i + 20])
            assert learner.wait_for_refit(120)
            protos = np.array(clustering_space(learner.model))
            runs[name] = (targets, learner.terrain_types.labels.copy(), learner.base, protos)
    assert runs['sync'][0] == runs['waits'][0] == [50, 150, 250, 350, 450, 550]
    assert runs['sync'][2] == runs['waits'][2] == 550
    np.testing.assert_array_equal(runs['waits'][1], runs['sync'][1])
    np.testing.assert_array_equal(runs['waits'][3], runs['sync'][3])  # the same model
