"""Descriptor profiles: the grid's extra features, the scaled SOM, and what each profile learns.

- the feature grid's L*, roughness and inclination per cell equal those of the points
  (flat grey, dark, tilted, stepped cells), while d_sa stays what it was;
- the scaler is learned from the data a SOM is fitted on, saved with it, and the whole
  online schedule is still reconstruct(trail) for the extended profile;
- the lightness scenario (``mats``): through the ROS-free cores, the paper's descriptor
  cannot tell the dark mat from the floor and the path crosses it; the extended profile
  ranks the mat at least 1.5 W above the floor and the path goes round it.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from terrain_som.core.descriptor import (
    ALL_FEATURE_FIELDS,
    DIM,
    FEATURE_FIELDS,
    PAPER,
    PROFILES,
    get_profile,
)
from terrain_som.core.features import FeatureGrid, points_descriptor, points_features
from terrain_som.core.features.colour import rgb_to_lightness
from terrain_som.core.learning import OnlineLearner, reconstruct
from terrain_som.core.som import SelfOrganizingMap
from terrain_som.core.som.scaled import (
    FeatureScaler,
    ScaledSelfOrganizingMap,
    calibrate_costs,
    som_class_for,
)

EXT = PROFILES['extended']


def test_profiles_layout():
    assert PAPER.fields == FEATURE_FIELDS + ('c1', 'c2', 'c3') and PAPER.dim == DIM == 8
    assert not PAPER.scaled
    assert EXT.feature_fields == ALL_FEATURE_FIELDS == FEATURE_FIELDS + ('l1', 'r1', 'n1')
    assert EXT.dim == 11 and EXT.cost_slice == slice(8, 11) and EXT.scaled
    assert get_profile(None) is PAPER and get_profile('extended') is EXT
    with pytest.raises(ValueError, match='paper, extended'):
        get_profile('lab')
    assert som_class_for('paper') is SelfOrganizingMap
    assert som_class_for('extended') is ScaledSelfOrganizingMap


def test_lightness_of_known_colours():
    # sRGB white L* = 100, black 0, mid grey 128 -> 53.59 (CIE formula)
    rgb = np.array([[255, 255, 255], [0, 0, 0], [128, 128, 128]], dtype=np.uint8)
    assert np.allclose(rgb_to_lightness(rgb), [100.0, 0.0, 53.585], atol=1e-3)


def _cell_points(rng, n, z, rgb):
    xy = rng.uniform(0.0, 0.1, (n, 2))
    return np.column_stack([xy, z(xy)]).astype(np.float32), np.tile(rgb, (n, 1))


def test_grid_extra_features_of_flat_dark_tilted_and_stepped_cells():
    rng = np.random.default_rng(0)
    grid = FeatureGrid(0.1, (0.4, 0.1), origin=(0.0, 0.0), min_points=10)
    cells = {
        'grey': (lambda xy: 0.001 * rng.standard_normal(len(xy)), (140, 140, 140)),
        'dark': (lambda xy: 0.001 * rng.standard_normal(len(xy)), (30, 30, 30)),
        'tilted': (lambda xy: np.tan(np.radians(10.0)) * xy[:, 0], (140, 140, 140)),
        'steps': (lambda xy: np.where(xy[:, 1] > 0.05, 0.06, 0.0), (140, 140, 140)),
    }
    expected = {}
    for i, (name, (z, rgb)) in enumerate(cells.items()):
        xyz, col = _cell_points(rng, 400, z, np.array(rgb, dtype=np.uint8))
        xyz[:, 0] += 0.1 * i
        grid.integrate_cloud(xyz, col)
        expected[name] = points_features(xyz.astype(np.float64), col)
        assert np.array_equal(expected[name][:5], points_descriptor(xyz.astype(np.float64), col))
    fs = grid.descriptors()
    got = {name: fs.features(EXT)[list(fs.indices[:, 1]).index(i)] for i, name in enumerate(cells)}
    for name in cells:
        assert np.allclose(got[name], expected[name], rtol=1e-6, atol=1e-6), name
    assert fs.features(PAPER) is fs.d_sa
    l1, r1, n1 = (ALL_FEATURE_FIELDS.index(f) for f in ('l1', 'r1', 'n1'))
    assert got['grey'][l1] == pytest.approx(
        rgb_to_lightness(np.array([[140] * 3], dtype=np.uint8))[0], abs=1e-4
    )
    assert got['grey'][l1] - got['dark'][l1] > 40.0  # L* 57.9 vs 11.9
    assert np.allclose(got['grey'][3:5], got['dark'][3:5], atol=0.05)  # a*, b*: alike
    assert got['tilted'][n1] == pytest.approx(np.radians(10.0), abs=1e-3)
    assert got['grey'][n1] < 0.05 and got['grey'][r1] < 0.0015
    assert got['steps'][r1] > 10 * got['tilted'][r1]  # 3 cm steps vs a smooth slope
    img = grid.feature_image(EXT)
    assert img.shape == (1, 4, 8) and np.allclose(img[0, 1], got['dark'], atol=1e-5)
    assert grid.feature_image().shape == (1, 4, 5)


@settings(max_examples=40, deadline=None)
@given(
    centre=st.lists(st.floats(-100, 100), min_size=11, max_size=11),
    spread=st.lists(st.floats(0.01, 100), min_size=11, max_size=11),
    seed=st.integers(0, 1000),
)
def test_scaler_standardises_and_inverts(centre, spread, seed):
    # spreads from 1/100 to 100 times each field's nominal one (the floor is 1/1000)
    sd = np.multiply(spread, EXT.nominal()[1])
    X = np.random.default_rng(seed).normal(centre, sd, (200, 11))
    sc = FeatureScaler.from_data(X, EXT)
    Z = sc.transform(X)
    # float64 rounding of (x - mean) / sd grows with |centre| / sd (up to about 1e7 here)
    assert np.allclose(Z.mean(axis=0), 0.0, atol=1e-8 + 1e-14 * np.max(np.abs(centre) / sd))
    assert np.allclose(Z.std(axis=0), 1.0, atol=1e-6)
    assert np.allclose(sc.inverse(Z), X, rtol=1e-9, atol=1e-9 * np.max(np.abs(X)))
    assert np.allclose(sc.transform_features(X[:, :8]), Z[:, :8])


def test_scaler_of_a_constant_dimension_is_floored():
    X = np.random.default_rng(0).normal(0.0, 1.0, (50, 11))
    X[:, 10] = 3e-4  # c3 constant
    sc = FeatureScaler.from_data(X, EXT)
    assert sc.scale[10] > 0 and np.all(np.isfinite(sc.transform(X)))


def _trail(n: int, seed: int = 0) -> np.ndarray:
    """Two terrains: light smooth (10.6 W) and dark (13.2 W), alike in d_sa."""
    rng = np.random.default_rng(seed)
    dark = rng.random(n) < 0.4
    X = np.empty((n, 11))
    X[:, 0:3] = rng.dirichlet([2, 6, 2], n)
    X[:, 3:5] = rng.normal([0.5, 3.0], 1.0, (n, 2))
    X[:, 5] = np.where(dark, 13.0, 58.0) + rng.normal(0, 1.5, n)
    X[:, 6] = np.abs(rng.normal(0.002, 0.0005, n))
    X[:, 7] = np.abs(rng.normal(0.02, 0.01, n))
    X[:, 8] = np.where(dark, 13.2, 10.6) + rng.normal(0, 0.5, n)
    X[:, 9] = rng.normal(0.022, 0.002, n)
    X[:, 10] = np.abs(rng.normal(1e-4, 3e-5, n))
    return X


def test_scaled_som_learns_what_the_paper_som_cannot():
    X = _trail(600)
    dark = X[:, 5] < 35
    scaled = ScaledSelfOrganizingMap(seed=1).fit(X, epochs=40)
    assert np.allclose(scaled.scaler_.centre, X.mean(axis=0))
    pred = scaled.predict(X[:, :8])[:, 0]
    assert pred[dark].mean() - pred[~dark].mean() > 1.5  # measured 12.8 vs 10.8 W
    assert abs(pred[dark].mean() - 13.2) < 0.5 and abs(pred[~dark].mean() - 10.6) < 0.5
    paper = SelfOrganizingMap(seed=1).fit(np.delete(X, [5, 6, 7], axis=1), epochs=40)
    pp = paper.predict(X[:, :5])[:, 0]
    assert abs(pp[dark].mean() - pp[~dark].mean()) < 0.5  # a*, b* and shape alike
    # raw prototypes are the scaled ones in descriptor units; the table mixes the two
    assert np.allclose(scaled.scaler_.transform(scaled.raw_prototypes), scaled.prototypes)
    assert np.allclose(scaled.prediction_table[:, 8:], scaled.raw_prototypes[:, 8:])
    with pytest.raises(ValueError, match='predicts from its 8 features'):
        scaled.predict(X[:, :5], inputs=slice(0, 5))


def test_calibrated_costs_are_the_means_of_the_samples_won():
    P = np.array([[0.0, 0.0, 5.0], [10.0, 0.0, 7.0], [20.0, 0.0, 9.0]])
    Z = np.array([[0.1, 0.0, 1.0], [-0.2, 0.0, 3.0], [9.0, 0.0, 4.0]])
    out = calibrate_costs(P, Z, n_features=2)
    assert np.array_equal(out[:, 2], [2.0, 4.0, 9.0])  # the third won nothing: kept
    assert np.array_equal(out[:, :2], P[:, :2])


def test_scaled_model_file_keeps_the_scaler(tmp_path):
    som = ScaledSelfOrganizingMap(seed=2).fit(_trail(120), epochs=5)
    som.save(tmp_path / 'm.npz')
    back = ScaledSelfOrganizingMap.load(tmp_path / 'm.npz')
    assert np.array_equal(back.scaler_.centre, som.scaler_.centre)
    assert np.array_equal(back.scaler_.scale, som.scaler_.scale)
    F = _trail(10, seed=5)[:, :8]
    assert np.array_equal(back.predict(F), som.predict(F))


def test_extended_online_learner_is_reconstruct_of_its_trail(tmp_path):
    X = _trail(230, seed=3)
    kw = dict(epochs=15, min_samples=50, retrain_every=80, seed=4)
    with OnlineLearner(tmp_path / 's', background=False, profile='extended', **kw) as learner:
        for i in range(0, 230, 23):
            learner.add_descriptors(np.arange(i, i + 23, dtype=float), X[i : i + 23])
        assert learner.base == 210 and learner.n_samples == 230
        model = learner.model
        info = learner.model_info()
    assert info['fields'] == list(EXT.fields)
    ref = reconstruct(X, profile='extended', **kw)
    assert isinstance(ref, ScaledSelfOrganizingMap)
    assert np.array_equal(model.prototypes, ref.prototypes)
    assert np.array_equal(model.scaler_.scale, ref.scaler_.scale)
    # scaler of the refit point: the statistics of the first 210 descriptors
    assert np.allclose(model.scaler_.centre, X[:210].mean(axis=0))
    # a restart reloads model and scaler; a paper learner refuses the 11-D trail
    with OnlineLearner(tmp_path / 's', background=False, profile='extended', **kw) as again:
        assert np.array_equal(again.model.prototypes, ref.prototypes)
    from terrain_som.core.learning.trail import TrailError

    refused = r"holds descriptors of 11 values \(descriptor 'extended'\).*set the descriptor"
    with pytest.raises(TrailError, match=refused):
        OnlineLearner(tmp_path / 's', background=False, **kw)


@pytest.fixture(scope='module')
def mats_scores():
    from terrain_som.eval.core_walk import score_walk
    from terrain_som.sim.scenarios import generate_mats

    sim = generate_mats(0)
    kw = dict(epochs=100, retrain_every=1000)
    return {p: score_walk(sim, p, **kw) for p in ('paper', 'extended')}


def test_mats_paper_profile_cannot_tell_the_dark_mat_from_the_floor(mats_scores):
    s = mats_scores['paper']
    dark, floor = s.per_terrain['black_fabric_floor'][0], s.per_terrain['flat_floor'][0]
    assert abs(dark - floor) < 0.5  # measured 11.2 vs 11.2 W (true 13.2 vs 10.6)
    assert s.path_share['black_fabric_floor'] > 0.5  # crosses the mat
    assert s.delta_percent > 5.0  # measured 14 %


def test_mats_extended_profile_ranks_the_mat_and_detours_it(mats_scores):
    s = mats_scores['extended']
    dark, floor = s.per_terrain['black_fabric_floor'][0], s.per_terrain['flat_floor'][0]
    assert dark - floor >= 1.5  # measured 13.2 vs 10.7 W
    assert abs(dark - 13.2) < 0.4 and abs(floor - 10.6) < 0.4
    assert s.path_share.get('black_fabric_floor', 0.0) == 0.0
    assert s.delta_percent < 1.0
    assert abs(s.online_vs_batch_percent) < 1.0


def test_simulate_mats_writes_the_lightness_bag(tmp_path):
    pytest.importorskip('rclpy')
    import json

    from terrain_som.cli.simulate import main
    from terrain_som.core.table1 import terrain_index
    from terrain_som.ros import topics
    from terrain_som.ros.bag import bag_info
    from terrain_som.sim.scenarios import MATS

    out = tmp_path / 'mats'
    assert main(['mats', '--out', str(out), '--duration', '20', '--no-progress']) == 0
    info = bag_info(out)
    assert info['topics'][topics.absolute(topics.CAMERA_POINTS)]['count'] == 20 * 0.2
    truth = json.loads((out / 'ground_truth.json').read_text())
    assert truth['scenario'] == 'mats'
    assert truth['demo']['start'] == list(MATS.demo_start)
    assert truth['demo']['goal'] == list(MATS.demo_goal)
    world = MATS.world(0)
    # the mat: flat, the floor's a*, b*, far darker; on the start-goal line
    mat = world.terrain == terrain_index('black_fabric_floor')
    assert world.terrain_at(3.0, 2.0) == terrain_index('black_fabric_floor')
    lab = world.lab.reshape(-1, 3)
    on, off = lab[mat.ravel()].mean(axis=0), lab[~mat.ravel()].mean(axis=0)
    assert off[0] - on[0] > 40.0 and np.allclose(on[1:], off[1:], atol=0.5)
    assert np.ptp(world.height[mat]) < 0.01


def test_evaluation_reports_both_profiles_on_the_same_cells():
    from terrain_som.eval.datasets import simulated_dataset, zigzag_grids
    from terrain_som.eval.profiles import compare_profiles, profiles_markdown, scores_to_json
    from terrain_som.eval.protocol import quick_config

    cfg = quick_config(
        trials=2, n_grids=2, n_trail=700, n_test=700, n_test_labelled=140, epochs=30
    )
    ds = simulated_dataset(cfg.seed, cfg.n_trail, cfg.n_test, cfg.n_test_labelled, None)
    scores = compare_profiles(ds, zigzag_grids(ds, cfg.n_grids, cfg.seed), cfg)
    paper, ext = scores['paper'], scores['extended']
    assert (paper.dim, ext.dim) == (8, 11) and len(ext.per_terrain) == 7
    assert len(ext.rank_correlation_trials) == len(ext.delta_trials) == 2
    # measured: largest error 1.65 W (paper) vs 0.67 W (extended); the dark fabric floor
    # 11.55 vs 12.53 W (true 13.2)
    assert ext.max_abs_error < paper.max_abs_error
    assert ext.per_terrain['black_fabric_floor'][0] > paper.per_terrain['black_fabric_floor'][0]
    assert ext.rank_correlation >= paper.rank_correlation
    md = profiles_markdown(scores)
    assert f'| {ext.max_abs_error:.2f} |' in md and '## Descriptor profiles' in md
    assert scores_to_json(scores)['extended']['per_terrain']['flat_floor'] == [
        pytest.approx(v) for v in ext.per_terrain['flat_floor']
    ]


def test_features_cloud_carries_the_extra_fields_by_name():
    from terrain_som.core.descriptor import FEATURE_CLOUD_DTYPE, feature_cloud_dtype
    from terrain_som.core.features import cloud

    rng = np.random.default_rng(3)
    grid = FeatureGrid(0.1, (1.0, 1.0), origin=(0.0, 0.0))
    xyz = np.column_stack([rng.uniform(0, 1, (20000, 2)), 0.002 * rng.random(20000)])
    rgb = rng.integers(0, 256, (20000, 3)).astype(np.uint8)
    grid.integrate_cloud(xyz.astype(np.float32), rgb)
    fs = grid.descriptors()
    assert feature_cloud_dtype('paper') is FEATURE_CLOUD_DTYPE
    paper_arr, ext_arr = cloud.to_array(fs), cloud.to_array(fs, 'extended')
    assert paper_arr.dtype == FEATURE_CLOUD_DTYPE
    names = ext_arr.dtype.names
    assert names[:8] == FEATURE_CLOUD_DTYPE.names[:8] and names[8:] == ('l1', 'r1', 'n1', 'count')
    for name in FEATURE_CLOUD_DTYPE.names:  # a reader of the paper's fields sees no change
        assert np.array_equal(ext_arr[name], paper_arr[name])
    back = cloud.from_array(ext_arr, grid.geometry)
    assert np.allclose(back.features('extended'), fs.features('extended'), rtol=1e-6, atol=1e-6)
    old = cloud.from_array(paper_arr, grid.geometry)
    assert np.array_equal(old.d_sa, back.d_sa)
    assert np.all(np.isnan(old.features('extended')[:, 5:]))


def test_terrain_map_predicts_a_scaled_model_from_its_message_and_scaler():
    """The costmap node's core with descriptor extended: raw prototypes (the model message)
    plus the scaler of model_info give the in-process prediction (model_inputs)."""
    from terrain_som.core.costmap import model_inputs, predict_cost_grid
    from terrain_som.core.costmap_window import ModelOutcome, TerrainMap
    from terrain_som.core.features import cloud

    rng = np.random.default_rng(4)
    grid = FeatureGrid(0.1, (1.0, 1.0), origin=(0.0, 0.0))
    xyz = np.column_stack([rng.uniform(0, 1, (20000, 2)), 0.01 * rng.random(20000)])
    rgb = rng.integers(0, 256, (20000, 3)).astype(np.uint8)
    grid.integrate_cloud(xyz.astype(np.float32), rgb)
    fs = grid.descriptors()
    som = ScaledSelfOrganizingMap(rows=4, cols=4, seed=2).fit(_trail(200), epochs=5)
    raw = som.raw_prototypes.reshape(4, 4, 11).astype(np.float32)  # the message's floats
    info = {'checksum': 7, 'terrain_types': None, 'scaler': som.scaler_.to_dict()}

    tmap = TerrainMap(grid.geometry, profile='extended')
    with pytest.raises(ValueError, match='l1, r1, n1'):  # a paper-layout features cloud
        tmap.observe_features(cloud.to_array(fs))
    tmap.observe_features(cloud.to_array(fs, 'extended'))
    assert tmap.observe_model(raw[..., :8], 7) is ModelOutcome.MALFORMED  # a paper model
    assert tmap.observe_model(raw, 7) is ModelOutcome.ACCEPTED
    assert not tmap.ready and tmap.update() is None  # no scaler yet
    bad = {**info, 'scaler': {**info['scaler'], 'scale': [0.0] * 11}}
    assert tmap.observe_model_info(bad) is ModelOutcome.MALFORMED
    assert tmap.observe_model_info(info) is ModelOutcome.ACCEPTED and tmap.ready
    got = tmap.update().grid
    image, table = model_inputs(grid.feature_image('extended'), som)
    want = predict_cost_grid(image, table)
    known = np.isfinite(want.costs[..., 0])
    assert known.sum() == 100 and np.array_equal(np.isfinite(got.costs[..., 0]), known)
    np.testing.assert_allclose(got.costs[known], want.costs[known], rtol=1e-5, atol=1e-5)
    assert np.unique(got.costs[known][:, 0]).size > 10  # per-cell predictions, not one value
    # spatial consistency in the map: the median of the in-process prediction
    from terrain_som.core.costmap import PredictionSettings, smooth_cost_grid

    assert tmap.configure(PredictionSettings(smoothing_radius=1)) and tmap.dirty
    smooth = tmap.update().grid
    np.testing.assert_allclose(
        smooth.costs[known],
        smooth_cost_grid(want, PredictionSettings(smoothing_radius=1)).costs[known],
        rtol=1e-5,
        atol=1e-5,
    )
    assert not np.allclose(smooth.costs[known], got.costs[known])
    with pytest.raises(ValueError, match='smoothing_radius'):
        tmap.configure(PredictionSettings(smoothing_radius=-1))


@pytest.mark.parametrize('name', ['paper', 'extended'])
def test_both_som_classes_answer_one_model_interface(name):
    """raw_prototypes, prediction_table, feature_space and scaler_ on either SOM class.

    Callers (costmap, terrain types, learner, the model message) use these without
    asking which class they hold: the k-NN over ``prediction_table`` of the features in
    ``feature_space`` is the model's own ``predict``, and ``raw_prototypes`` are in
    descriptor units (the scaler's inverse of the engine's prototypes, or those).
    """
    from terrain_som.core.som import knn_predict
    from terrain_som.core.som.scaled import som_class_for

    prof = get_profile(name)
    rng = np.random.default_rng(3)
    X = rng.normal(size=(120, prof.dim)) * np.linspace(0.1, 10.0, prof.dim) + 5.0
    som = som_class_for(prof)(rows=4, cols=4, dim=prof.dim, seed=1).fit(X, epochs=20)
    nf = prof.n_features
    F = X[:15, :nf] + 0.01
    ours = knn_predict(som.prediction_table, som.feature_space(F), k=3, inputs=slice(0, nf))
    np.testing.assert_array_equal(ours, som.predict(F, k=3, inputs=slice(0, nf)))
    if som.scaler_ is None:
        assert type(som) is SelfOrganizingMap
        np.testing.assert_array_equal(som.raw_prototypes, som.prototypes)
        np.testing.assert_array_equal(som.prediction_table, som.prototypes)
    else:
        np.testing.assert_allclose(som.raw_prototypes, som.scaler_.inverse(som.prototypes))
        np.testing.assert_allclose(som.feature_space(F), som.scaler_.transform_features(F))
    # costs in their units in both tables: the prediction's costs come from there
    np.testing.assert_allclose(som.prediction_table[:, nf:], som.raw_prototypes[:, nf:])
