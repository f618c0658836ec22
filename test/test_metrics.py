"""Tests of terrain_som.eval.metrics: correctness ratio (eq. 2), M_ref, table consistency."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from terrain_som.eval.metrics import (
    correctness_ratio,
    mean_std,
    reference_model,
    table_is_consistent,
)


def test_ratio_hand_made_example():
    # |pred - mu| = 0, 1, 2, 9 with sigma 1: the first three are within 2 sigma -> 75 %.
    assert correctness_ratio([1.0, 2.0, 3.0, 10.0], [1.0] * 4, [1.0] * 4) == 75.0
    # exactly on the 2-sigma boundary counts as correct, just outside does not
    assert correctness_ratio([3.0, 3.0000001], [1.0, 1.0], [1.0, 1.0]) == 50.0


def test_ratio_per_column_and_per_row_sigma():
    pred = np.array([[10.0, 0.02], [12.0, 0.05], [11.0, 0.01]])
    mu = np.array([[10.5, 0.02], [10.5, 0.02], [10.5, 0.02]])
    sigma = np.array([[0.5, 0.01], [0.5, 0.01], [0.2, 0.01]])
    # c1: |dev| = 0.5 <= 1.0 yes, 1.5 <= 1.0 no, 0.5 <= 0.4 no -> 1/3
    # c2: 0 yes, 0.03 <= 0.02 no, 0.01 <= 0.02 yes -> 2/3
    np.testing.assert_allclose(correctness_ratio(pred, mu, sigma), [100 / 3, 200 / 3])


def test_ratio_nan_prediction_is_incorrect_and_bad_input_raises():
    assert correctness_ratio([np.nan, 1.0], [1.0, 1.0], [0.1, 0.1]) == 50.0
    with pytest.raises(ValueError, match='non-empty'):
        correctness_ratio([], [], [])
    with pytest.raises(ValueError, match='sigma'):
        correctness_ratio([1.0], [1.0], [-0.1])
    with pytest.raises(ValueError, match='n_sigma'):
        correctness_ratio([1.0], [1.0], [1.0], n_sigma=0)


finite = st.floats(-1e3, 1e3, allow_nan=False)


@settings(max_examples=80, deadline=None)
@given(
    arrays(np.float64, st.integers(1, 40), elements=finite),
    arrays(np.float64, 40, elements=finite),
    arrays(np.float64, 40, elements=st.floats(0, 1e3)),
    st.integers(-6, 6),
)
def test_ratio_matches_count_and_is_scale_invariant(pred, mu, sigma, exp):
    n = pred.size
    mu, sigma = mu[:n], sigma[:n]
    r = correctness_ratio(pred, mu, sigma)
    expected = 100.0 * sum(abs(p - m) <= 2 * s for p, m, s in zip(pred, mu, sigma)) / n
    assert r == expected
    assert 0.0 <= r <= 100.0
    c = 2.0**exp  # exact scaling (e.g. the paper's c2 * 100 would round)
    assert correctness_ratio(pred * c, mu * c, sigma * c) == r


def test_reference_model_means_stds_counts():
    costs = np.array([[10.0, 0.01], [12.0, 0.03], [5.0, 0.5], [7.0, 0.7], [100.0, 1.0]])
    labels = np.array([0, 0, 2, 2, -1])
    mu, sd, n = reference_model(costs, labels, 3)
    np.testing.assert_allclose(mu[0], [11.0, 0.02])
    np.testing.assert_allclose(sd[2], [1.0, 0.1])
    assert np.all(np.isnan(mu[1])) and n.tolist() == [2, 0, 2]
    with pytest.raises(ValueError, match='n_labels'):
        reference_model(costs, np.array([0, 0, 3, 2, 1]), 3)


def test_mean_std_and_table_consistency():
    assert mean_std([1.0, 3.0]) == (2.0, 1.0)
    assert table_is_consistent([[50.0, 25.0], [0.0, 25.0]])
    assert not table_is_consistent([[50.0, 25.0], [0.0, 24.0]])
    assert not table_is_consistent([[110.0, -10.0]])
    assert math.isclose(sum(mean_std(np.arange(5.0))), 2.0 + math.sqrt(2.0))
