"""Tests of terrain_som.core.costmap: occupancy scaling, per-cell SOM prediction, novelty."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from terrain_som.core.costmap import CostScale, PredictionSettings, predict_cost_grid


def reference_knn(prototypes, F, k=3, inputs=slice(0, 5), return_distance=False):
    """The project's one reference k-NN (terrain_som.core.som.reference.knn_predict, brute
    force in float64) as a costmap predictor: rows with a NaN get NaN."""
    from terrain_som.core.som import reference

    protos = np.asarray(prototypes, dtype=float)
    F = np.asarray(F, dtype=float)
    n_out = protos.shape[1] - len(range(protos.shape[1])[inputs])
    pred, dist = np.full((len(F), n_out), np.nan), np.full(len(F), np.nan)
    ok = ~np.isnan(F).any(axis=1)
    if ok.any():
        pred[ok], dist[ok] = reference.knn_predict(protos, F[ok], k=k, inputs=inputs)
    return (pred, dist) if return_distance else pred


class SpyPredictor:
    """Wraps reference_knn and records the rows it was asked to predict."""

    def __init__(self):
        self.calls = []

    def __call__(self, prototypes, F, **kwargs):
        self.calls.append(np.array(F))
        return reference_knn(prototypes, F, **kwargs)


def predictors():
    """The local double always; the real som.knn_predict once it exists."""
    out = [pytest.param(reference_knn, id='reference')]
    try:
        from terrain_som.core.som import knn_predict
    except ImportError:
        out.append(pytest.param(None, id='som', marks=pytest.mark.skip('no terrain_som.core.som')))
    else:
        out.append(pytest.param(knn_predict, id='som'))
    return out


def random_problem(rng, ny=7, nx=9, m=20, p_nan=0.2):
    protos = rng.normal(size=(m, 8))
    protos[:, 5] = rng.uniform(10.0, 14.0, m)  # c1 [W]
    protos[:, 6] = rng.uniform(0.01, 0.03, m)  # c2 [m/s]
    protos[:, 7] = rng.uniform(0.005, 0.03, m)  # c3 [rad^2]
    image = rng.normal(size=(ny, nx, 5))
    holes = rng.random((ny, nx)) < p_nan
    dims = rng.integers(0, 5, (ny, nx))
    image[holes, dims[holes]] = np.nan  # a NaN in any one feature = no features
    return image, protos, holes


# ---------------------------------------------------------------------------------------
# CostScale
# ---------------------------------------------------------------------------------------
def test_to_occupancy_hand_values():
    scale = CostScale(10.0, 14.0)  # occupancy_max 99: 1 W is 24.75 values
    cost = np.array([10.0, 14.0, 12.0, 11.0, 9.0, 20.0, np.nan, np.inf, -np.inf, 10.02, 10.06])
    # 11 W -> 24.75 -> 25; 12 W -> 49.5 rounds to even 50; 10.02 -> 0.495 -> 0;
    # 10.06 -> 1.485 -> 1; 20 W is walkable, so 99 (never 100); +inf is impassable: 100.
    expected = [0, 99, 50, 25, 0, 99, -1, 100, 0, 0, 1]
    values = scale.to_occupancy(cost)
    assert values.dtype == np.int8
    assert values.tolist() == expected
    assert scale.to_occupancy(np.full((2, 3), 12.0)).shape == (2, 3)
    old = CostScale(10.0, 14.0, occupancy_max=50)
    assert old.to_occupancy(np.array([14.0, 30.0, np.inf])).tolist() == [50, 50, 100]


def test_walkable_costs_never_reach_lethal_16_5_w():
    """16.5 W is above the default cost_max (15 W): walkable, so 99, not Nav2's LETHAL 100."""
    values = CostScale().to_occupancy(np.array([16.5, 15.0, 1e6, 9.0]))
    assert values.tolist() == [99, 99, 99, 0]
    for top in (1, 50, 98, 99):
        v = CostScale(9.0, 15.0, top).to_occupancy(np.array([16.5, 1e9]))
        assert v.tolist() == [top, top]


@settings(max_examples=200, deadline=None)
@given(st.floats(-1e6, 1e6, allow_nan=False), st.integers(1, 99))
def test_any_finite_cost_is_walkable(cost, top):
    v = int(CostScale(9.0, 15.0, top).to_occupancy(np.array([cost]))[0])
    assert 0 <= v <= top < 100


@pytest.mark.parametrize('top', [0, 100, 101, -1, 2.5, True])
def test_occupancy_max_must_leave_100_for_impassable(top):
    with pytest.raises(ValueError, match='occupancy_max'):
        CostScale(9.0, 15.0, top)


def test_default_scale_brackets_table1_c1():
    from terrain_som.core.table1 import reference_means

    c1 = reference_means()[:, 0]
    values = CostScale().to_occupancy(c1)
    assert np.all((values > 0) & (values < 99))


def test_from_occupancy_hand_values():
    scale = CostScale(9.0, 15.0)
    cost = scale.from_occupancy(np.array([0, 99, 33, -1, 100], dtype=np.int8))
    np.testing.assert_allclose(cost[:3], [9.0, 15.0, 11.0])
    assert np.isnan(cost[3]) and cost[4] == np.inf  # 100 is impassable
    assert scale.from_occupancy(np.array([-1, 11]), unknown=15.0).tolist() == pytest.approx(
        [15.0, 9.0 + 11 * 6 / 99]
    )


@pytest.mark.parametrize(
    'values', [np.array([101]), np.array([-2]), np.array([0.5]), np.array([np.nan])]
)
def test_from_occupancy_rejects_bad_values(values):
    with pytest.raises(ValueError, match='-1..100'):
        CostScale().from_occupancy(values)


@pytest.mark.parametrize(('lo', 'hi'), [(15.0, 9.0), (3.0, 3.0), (np.nan, 1.0), (0.0, np.inf)])
def test_cost_scale_validates(lo, hi):
    with pytest.raises(ValueError):
        CostScale(lo, hi)


@settings(max_examples=100, deadline=None)
@given(
    st.floats(-1e3, 1e3),
    st.floats(1e-3, 1e3),
    st.lists(st.floats(0.0, 1.0), min_size=1, max_size=30),
)
def test_occupancy_round_trip_error_is_half_a_step(lo, span, fractions):
    scale = CostScale(lo, lo + span)
    cost = lo + np.array(fractions) * span
    back = scale.from_occupancy(scale.to_occupancy(cost))
    assert np.all(np.abs(back - cost) <= span / 198 * (1 + 1e-9) + 1e-9 * abs(lo))
    # Monotone: a higher cost never gets a lower value.
    order = np.argsort(cost)
    assert np.all(np.diff(scale.to_occupancy(cost)[order].astype(int)) >= 0)


# ---------------------------------------------------------------------------------------
# predict_cost_grid
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize('predictor', predictors())
@pytest.mark.parametrize('k', [1, 3, 5])
def test_prediction_matches_reference_per_cell(predictor, k):
    rng = np.random.default_rng(k)
    image, protos, holes = random_problem(rng)
    grid = predict_cost_grid(image, protos, k=k, predictor=predictor)
    assert grid.costs.shape == (7, 9, 3) and grid.cost.shape == (7, 9)
    for r in range(7):
        for c in range(9):
            if holes[r, c]:
                assert np.all(np.isnan(grid.costs[r, c]))
                assert np.isnan(grid.cost[r, c]) and np.isnan(grid.novelty[r, c])
                continue
            exp, dist = reference_knn(protos, image[r, c][None], k=k, return_distance=True)
            np.testing.assert_allclose(grid.costs[r, c], exp[0], rtol=1e-9)
            assert grid.novelty[r, c] == pytest.approx(dist[0], rel=1e-9)
            # Default planning cost is c1.
            assert grid.cost[r, c] == pytest.approx(exp[0, 0], rel=1e-9)
    assert not grid.novel.any()


@pytest.mark.parametrize('predictor', predictors())
def test_exact_prototype_descriptor_returns_its_costs(predictor):
    rng = np.random.default_rng(5)
    _, protos, _ = random_problem(rng, m=9)
    image = protos[:, :5].reshape(3, 3, 5)
    grid = predict_cost_grid(image, protos, k=3, predictor=predictor)
    np.testing.assert_allclose(grid.costs.reshape(9, 3), protos[:, 5:], rtol=1e-12)
    np.testing.assert_allclose(grid.novelty, 0.0, atol=1e-12)


def test_weighted_planning_cost():
    rng = np.random.default_rng(11)
    image, protos, holes = random_problem(rng)
    weights = (0.5, -100.0, 40.0)
    grid = predict_cost_grid(image, protos, weights=weights, predictor=reference_knn)
    c = grid.costs
    expected = 0.5 * c[..., 0] - 100.0 * c[..., 1] + 40.0 * c[..., 2]
    np.testing.assert_allclose(grid.cost[~holes], expected[~holes], rtol=1e-12)
    assert np.all(np.isnan(grid.cost[holes]))


def test_only_valid_cells_are_predicted():
    rng = np.random.default_rng(2)
    image, protos, holes = random_problem(rng, p_nan=0.5)
    spy = SpyPredictor()
    predict_cost_grid(image, protos, predictor=spy)
    assert len(spy.calls) == 1
    rows = spy.calls[0]
    assert rows.shape == (int((~holes).sum()), 5)
    assert np.all(np.isfinite(rows))
    np.testing.assert_array_equal(rows, image[~holes])
    # A grid without any features does not call the predictor at all.
    spy = SpyPredictor()
    empty = predict_cost_grid(np.full((4, 4, 5), np.nan), protos, predictor=spy)
    assert spy.calls == [] and np.all(np.isnan(empty.cost))
    assert np.all(empty.occupancy() == -1)


@pytest.mark.parametrize('policy', ['unknown', 'max', 'lethal'])
def test_novelty_threshold(policy):
    # Prototypes at the origin and at (10, 0, 0, 0, 0); cells at distances 0, 1, 3, 6 and
    # sqrt(3^2 + 4^2) = 5 from the nearest one.  Threshold 2.5: the last three are novel.
    protos = np.zeros((2, 8))
    protos[1, 0] = 10.0
    protos[:, 5] = [11.0, 13.0]
    feats = np.zeros((1, 5, 5))
    feats[0, 1, 1] = 1.0
    feats[0, 2, 0] = 13.0
    feats[0, 3, 0] = -6.0
    feats[0, 4, :2] = [3.0, 4.0]
    scale = CostScale(10.0, 14.0)
    grid = predict_cost_grid(
        feats,
        protos,
        k=1,
        novelty_threshold=2.5,
        novelty_policy=policy,
        scale=scale,
        predictor=reference_knn,
    )
    np.testing.assert_allclose(grid.novelty[0], [0.0, 1.0, 3.0, 6.0, 5.0])
    assert grid.novel[0].tolist() == [False, False, True, True, True]
    # The predicted costs stay available; only the planning cost changes.
    np.testing.assert_allclose(grid.costs[0, :, 0], [11.0, 11.0, 13.0, 11.0, 11.0])
    assert grid.cost[0, :2].tolist() == [11.0, 11.0]
    if policy == 'unknown':
        assert np.all(np.isnan(grid.cost[0, 2:]))
        assert grid.occupancy().tolist() == [[25, 25, -1, -1, -1]]
    elif policy == 'max':  # pessimistic but walkable
        assert grid.cost[0, 2:].tolist() == [14.0, 14.0, 14.0]
        assert grid.occupancy().tolist() == [[25, 25, 99, 99, 99]]
    else:  # impassable: Nav2's LETHAL
        assert grid.cost[0, 2:].tolist() == [np.inf] * 3
        assert grid.occupancy().tolist() == [[25, 25, 100, 100, 100]]
    # Without a threshold nothing is novel.
    plain = predict_cost_grid(feats, protos, k=1, scale=scale, predictor=reference_knn)
    assert not plain.novel.any()
    assert plain.occupancy().tolist() == [[25, 25, 74, 25, 25]]  # 13 W: 74.25


def test_lethal_cost_marks_impassable_cells():
    protos = np.zeros((2, 8))
    protos[1, 0] = 10.0
    protos[:, 5] = [11.0, 16.5]
    feats = np.zeros((1, 2, 5))
    feats[0, 1, 0] = 10.0
    scale = CostScale(9.0, 15.0)
    kw = dict(k=1, scale=scale, predictor=reference_knn)
    assert predict_cost_grid(feats, protos, **kw).occupancy().tolist() == [[33, 99]]
    grid = predict_cost_grid(feats, protos, lethal_cost=16.0, **kw)
    assert grid.cost.tolist() == [[11.0, np.inf]]
    assert grid.occupancy().tolist() == [[33, 100]]
    assert grid.costs[0, 1, 0] == 16.5  # the prediction itself is kept
    with pytest.raises(ValueError, match='lethal_cost'):
        predict_cost_grid(feats, protos, lethal_cost=np.nan, **kw)


def test_occupancy_of_grid_uses_scale():
    protos = np.zeros((1, 8))
    protos[0, 5] = 12.0
    grid = predict_cost_grid(np.zeros((2, 2, 5)), protos, k=1, predictor=reference_knn)
    assert grid.occupancy().tolist() == [[50, 50], [50, 50]]  # default 9..15 W: 49.5 -> 50
    assert grid.occupancy(CostScale(12.0, 13.0)).tolist() == [[0, 0], [0, 0]]


@pytest.mark.parametrize(
    ('kwargs', 'match'),
    [
        (dict(k=0), 'k must'),
        (dict(k=21), 'k must'),
        (dict(k=2.5), 'k must'),
        (dict(weights=(1.0, 0.0)), 'weights'),
        (dict(weights=(1.0, np.nan, 0.0)), 'weights'),
        (dict(novelty_threshold=-1.0), 'novelty_threshold'),
        (dict(novelty_policy='ignore'), 'novelty_policy'),
    ],
)
def test_bad_arguments_raise(kwargs, match):
    image, protos, _ = random_problem(np.random.default_rng(0))
    with pytest.raises(ValueError, match=match):
        predict_cost_grid(image, protos, predictor=reference_knn, **kwargs)


def test_bad_shapes_raise():
    image, protos, _ = random_problem(np.random.default_rng(0))
    with pytest.raises(ValueError, match='feature_image'):
        predict_cost_grid(image[..., :4], protos, predictor=reference_knn)
    with pytest.raises(ValueError, match='prototypes'):
        predict_cost_grid(image, protos[:, :7], predictor=reference_knn)
    bad = protos.copy()
    bad[0, 6] = np.nan
    with pytest.raises(ValueError, match='finite'):
        predict_cost_grid(image, bad, predictor=reference_knn)


def test_default_predictor_is_som_knn_predict():
    from terrain_som.core import som

    rng = np.random.default_rng(8)
    image, protos, _ = random_problem(rng)
    default = predict_cost_grid(image, protos, k=3)
    explicit = predict_cost_grid(image, protos, k=3, predictor=som.knn_predict)
    np.testing.assert_array_equal(default.costs, explicit.costs)
    np.testing.assert_array_equal(default.novelty, explicit.novelty)


def assert_same_grid(a, b):
    np.testing.assert_array_equal(a.costs, b.costs)
    np.testing.assert_array_equal(a.cost, b.cost)
    np.testing.assert_array_equal(a.novelty, b.novelty)
    np.testing.assert_array_equal(a.novel, b.novel)


@settings(max_examples=40, deadline=None)
@given(
    st.integers(0, 2**32 - 1), st.sampled_from([None, 0.8]), st.sampled_from(['unknown', 'max'])
)
def test_incremental_predictor_equals_full_prediction(seed, threshold, policy):
    from terrain_som.core.costmap import CostGridPredictor

    rng = np.random.default_rng(seed)
    image, protos, _ = random_problem(rng, ny=6, nx=8, m=12)
    kwargs = dict(
        k=3, weights=(1.0, -50.0, 10.0), novelty_threshold=threshold, novelty_policy=policy
    )
    spy = SpyPredictor()
    inc = CostGridPredictor(predictor=spy, **kwargs)
    for step in range(6):
        if step:
            image = image.copy()
            n_new = int(rng.integers(0, 10))
            cells = rng.choice(48, n_new, replace=False)
            r, c = np.divmod(cells, 8)
            image[r, c] = rng.normal(size=(n_new, 5))
            holes = rng.random(n_new) < 0.3  # some changed cells lose their features
            image[r[holes], c[holes], 0] = np.nan
            if step == 4:
                protos = protos + rng.normal(0, 0.1, protos.shape)
        n_calls = len(spy.calls)
        grid = inc.predict(image, protos)
        assert_same_grid(grid, predict_cost_grid(image, protos, predictor=reference_knn, **kwargs))
        n_valid = int(np.isfinite(image).all(axis=2).sum())
        if step in (0, 4):  # first call or new prototypes: every valid cell
            assert inc.last_predicted == n_valid
        else:  # only cells that now hold (new) features
            assert inc.last_predicted == int((~holes).sum())
        if inc.last_predicted:
            assert len(spy.calls) == n_calls + 1 and len(spy.calls[-1]) == inc.last_predicted
        else:
            assert len(spy.calls) == n_calls


def test_incremental_predictor_returns_independent_copies():
    from terrain_som.core.costmap import CostGridPredictor

    rng = np.random.default_rng(4)
    image, protos, _ = random_problem(rng)
    inc = CostGridPredictor(predictor=reference_knn)
    first = inc.predict(image, protos)
    saved = first.cost.copy()
    image2 = image.copy()
    image2[0, 0] = protos[0, :5]
    second = inc.predict(image2, protos)
    np.testing.assert_array_equal(first.cost, saved)  # earlier result untouched
    assert second.cost[0, 0] == pytest.approx(protos[0, 5])
    # Mutating the caller's array afterwards must not fool the change detection.
    image2[1, 1] = protos[1, :5]
    third = inc.predict(image2, protos)
    assert inc.last_predicted == 1
    assert third.cost[1, 1] == pytest.approx(protos[1, 5])
    # A different grid shape is a full prediction.
    inc.predict(image[:3], protos)
    assert inc.last_predicted == int(np.isfinite(image[:3]).all(axis=2).sum())


# ------------------------------------------------------------------ spatial consistency
def _grid_of(c1, novel=None):
    from terrain_som.core.costmap import CostGrid

    c1 = np.asarray(c1, dtype=np.float64)
    costs = np.stack(
        [c1, np.where(np.isnan(c1), np.nan, 0.02), np.where(np.isnan(c1), np.nan, 0.01)], -1
    )
    nov = np.zeros(c1.shape, bool) if novel is None else novel
    return CostGrid(costs, c1.copy(), np.zeros_like(c1), nov, CostScale())


def test_median_smoothing_removes_speckle_and_keeps_patch_edges():
    from terrain_som.core.costmap import smooth_cost_grid

    c1 = np.full((10, 12), 10.6)
    c1[:, 6:] = 13.2  # two patches, the edge between columns 5 and 6
    c1[2, 2], c1[7, 9] = 12.0, 10.0  # one speckle in each
    c1[5, 0] = np.nan  # unknown: stays unknown, does not vote
    novel = np.zeros(c1.shape, bool)
    novel[0, 11] = True  # novel: keeps its cost, does not vote
    g = _grid_of(c1, novel)
    g.cost[0, 11] = 15.0
    out = smooth_cost_grid(g, PredictionSettings(weights=(1.0, 0.0, 0.0), smoothing_radius=1))
    c = out.costs[..., 0]
    assert c[2, 2] == 10.6 and c[7, 9] == 13.2  # speckles gone
    assert np.all(c[:, :6][np.isfinite(c[:, :6])] == 10.6) and np.all(
        c[:, 6:][~novel[:, 6:]] == 13.2
    )
    assert np.isnan(c[5, 0]) and out.cost[0, 11] == 15.0
    np.testing.assert_array_equal(out.cost[~novel], out.costs[..., 0][~novel])  # cost = w . c
    assert smooth_cost_grid(g, PredictionSettings()) is g
    lethal = smooth_cost_grid(g, PredictionSettings(lethal_cost=13.0, smoothing_radius=1))
    assert np.all(np.isinf(lethal.cost[:, 6:][~novel[:, 6:]]))  # re-applied after smoothing
    with pytest.raises(ValueError, match='radius'):
        PredictionSettings(smoothing_radius=-1)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), radius=st.integers(1, 3), holes=st.floats(0.0, 0.6))
def test_median_smoothing_stays_within_each_neighbourhood(seed, radius, holes):
    """Each smoothed cost lies between the min and max of the known cells around it."""
    from terrain_som.core.costmap import smooth_cost_grid

    rng = np.random.default_rng(seed)
    c1 = rng.normal(11.0, 1.5, (15, 17))
    c1[rng.random(c1.shape) < holes] = np.nan
    out = smooth_cost_grid(_grid_of(c1), PredictionSettings(smoothing_radius=radius))
    out = out.costs[..., 0]
    assert np.array_equal(np.isnan(out), np.isnan(c1))
    pad = np.pad(c1, radius, constant_values=np.nan)
    win = np.lib.stride_tricks.sliding_window_view(pad, (2 * radius + 1,) * 2)
    known = np.isfinite(c1)
    with np.errstate(all='ignore'):
        lo, hi = np.nanmin(win, axis=(2, 3)), np.nanmax(win, axis=(2, 3))
        ref = np.nanmedian(win.reshape(*c1.shape, -1), axis=-1)
    assert np.all(out[known] >= lo[known]) and np.all(out[known] <= hi[known])
    np.testing.assert_allclose(out[known], ref[known])  # numpy's NaN-aware median
