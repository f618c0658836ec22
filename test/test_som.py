"""Tests of terrain_som.core.som: Kohonen rule, schedule, prediction, persistence, bad input."""

import math
import zipfile

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from terrain_som.core.som import (
    FORMAT_VERSION,
    ModelFileError,
    SelfOrganizingMap,
    knn_predict,
    neighbourhood_table,
    persistence,
    reference,
)
from terrain_som.core.som.settings import SomSettings


def blobs(n=400, seed=1, dim=8):
    rng = np.random.default_rng(seed)
    centers = rng.uniform(-5, 5, size=(5, dim))
    return centers[rng.integers(0, 5, n)] + 0.3 * rng.normal(size=(n, dim))


# ------------------------------------------------------------------ the update rule


def test_one_update_step_by_hand():
    som = SelfOrganizingMap.from_prototypes(
        np.array([[[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]]),
        current_gain=1.0,
        learning_rate=0.5,
        gain_floor=0.0,
    )
    som.partial_fit(np.array([0.9, 1.0]))
    # winner is node 1 (d^2 = 1.01 < 1.81 < 2.21); neighbours at l = 1 get 0.5 * e^-1.
    expected = np.array([[0.16554575, 0.18393972], [0.95, 0.5], [1.79766631, 0.18393972]])
    np.testing.assert_allclose(som.prototypes, expected, atol=1e-8)
    assert som.n_samples_seen_ == 1


def test_lattice_distance_is_euclidean_on_grid():
    protos = np.zeros((2, 2, 1))
    som = SelfOrganizingMap.from_prototypes(
        protos, current_gain=1.0, learning_rate=1.0, gain_floor=0.0
    )
    som.partial_fit(np.array([1.0]))  # tie -> lowest index (node 0) wins
    np.testing.assert_allclose(
        som.prototypes[:, 0], [1.0, math.exp(-1), math.exp(-1), math.exp(-2)]
    )


def test_factors_below_1e5_are_skipped():
    som = SelfOrganizingMap.from_prototypes(
        np.zeros((1, 6, 1)), current_gain=1.0, learning_rate=1.0, gain_floor=0.0
    )
    som.partial_fit(np.array([1.0]))
    p = som.prototypes[:, 0]
    assert p[3] == pytest.approx(math.exp(-9))  # 1.2e-4 >= 1e-5: applied
    assert p[4] == 0.0 and p[5] == 0.0  # e^-16 < 1e-5: skipped exactly
    table = neighbourhood_table(10.0, 0.99, 30, 30)
    assert table.shape == (30, 30) and table[0, 0] == pytest.approx(0.99)


def test_fit_matches_reference_implementation():
    X = blobs(60, dim=3)
    som = SelfOrganizingMap(3, 4, 3, gain=4.0, learning_rate=0.7, gain_decay=0.1, seed=5)
    som.fit(X, epochs=15)
    ref = reference.fit(X, SomSettings(3, 4, 4.0, 0.7, 0.1, epochs=15, seed=5))
    np.testing.assert_allclose(som.prototypes, ref, rtol=0, atol=1e-10)
    assert som.gain_ == pytest.approx(4.0 * 0.9**15)
    assert (som.n_epochs_, som.n_samples_seen_, som.epoch_size_) == (15, 900, 60)


def test_init_prototypes_are_samples():
    X = blobs(200)
    som = SelfOrganizingMap(5, 5, 8, seed=3).fit(X, epochs=0)
    d = ((som.prototypes[:, None, :] - X[None]) ** 2).sum(axis=2).min(axis=1)
    assert np.all(d == 0.0)
    assert np.unique(som.prototypes, axis=0).shape[0] == 25  # without replacement


# ------------------------------------------------------------------ convergence / seed


def test_convergence_on_smooth_2d_data():
    rng = np.random.default_rng(0)
    X = rng.uniform(0, 1, size=(1000, 2))
    qe, te = [], []
    for epochs in (5, 20, 40, 60):
        som = SelfOrganizingMap(8, 8, 2, seed=0).fit(X, epochs=epochs)
        qe.append(som.quantization_error(X))
        te.append(som.topographic_error(X))
    assert all(a > b for a, b in zip(qe, qe[1:], strict=False))  # QE falls with the schedule
    assert qe[-1] < 0.25 * qe[0]
    assert qe[-1] < 0.07  # ~ the cell size of an 8x8 quantiser of the unit square
    # while G >= ~1 the lattice stays ordered; with mu = 0.99 and G -> 0 (later epochs)
    # the winner-only updates are allowed to break the order, so test it at 40 epochs.
    assert max(te[:3]) < 0.1


def test_reproducible_from_seed():
    X = blobs(150)
    a = SelfOrganizingMap(4, 4, 8, seed=7).fit(X, 20).prototypes
    b = SelfOrganizingMap(4, 4, 8, seed=7).fit(X, 20).prototypes
    c = SelfOrganizingMap(4, 4, 8, seed=8).fit(X, 20).prototypes
    assert np.array_equal(a, b)
    assert not np.allclose(a, c)


def test_partial_fit_equals_fit_for_same_sequence():
    X = blobs(80)
    epochs = 6
    full = SelfOrganizingMap(4, 5, 8, seed=11).fit(X, epochs)
    rng = np.random.default_rng(11)
    init = rng.choice(80, size=20, replace=False)
    orders = [rng.permutation(80) for _ in range(epochs)]
    inc = SelfOrganizingMap.from_prototypes(X[init].reshape(4, 5, 8), current_gain=10.0, seed=11)
    inc.epoch_size_ = 80
    seq = np.concatenate([X[o] for o in orders])
    for chunk in np.array_split(seq, 37):  # arbitrary chunking must not matter
        inc.partial_fit(chunk)
    np.testing.assert_array_equal(inc.prototypes, full.prototypes)
    assert inc.gain_ == pytest.approx(full.gain_)
    assert inc.n_epochs_ == epochs


def test_partial_fit_on_unfitted_model_initialises_from_first_sample():
    x0 = np.array([0.8, 0.6, 0.7, 5.0, -3.0, 12.0, 0.02, 0.01])
    som = SelfOrganizingMap(3, 3, 8, seed=2, gain=1e-9, gain_floor=0.0)
    assert not som.is_fitted
    som.partial_fit(x0)
    assert som.is_fitted and som.n_samples_seen_ == 1
    P = som.prototypes
    # with G ~ 0 only the winner moved (onto the sample); the rest is x0 + small jitter
    assert np.all(np.abs(P - x0) <= 6 * (1e-3 * np.abs(x0) + 1e-6))
    assert np.unique(P, axis=0).shape[0] == 9
    again = SelfOrganizingMap(3, 3, 8, seed=2, gain=1e-9, gain_floor=0.0).partial_fit(x0)
    assert np.array_equal(again.prototypes, P)


def test_converged_regime_uses_floor_rates():
    X = blobs(100)
    som = SelfOrganizingMap(4, 4, 8, seed=0).fit(X, 300)
    assert som.gain_ < 1e-5
    before = som.prototypes
    x = X[0] + 0.5
    s = int(np.argmin(((before - x) ** 2).sum(axis=1)))
    som.partial_fit(x)
    after = som.prototypes
    np.testing.assert_allclose(after[s], before[s] + 0.1 * (x - before[s]))
    r, c = divmod(s, 4)
    nb = (r * 4 + c + 1) if c < 3 else (r * 4 + c - 1)
    np.testing.assert_allclose(after[nb], before[nb] + 0.1 * math.exp(-4) * (x - before[nb]))


def test_epoch_counting_in_partial_fit():
    som = SelfOrganizingMap(2, 2, 2, seed=0, gain_decay=0.5, gain_floor=0.0)
    rng = np.random.default_rng(0)
    som.partial_fit(rng.normal(size=(9, 2)))  # epoch_size = rows * cols = 4
    assert (som.n_epochs_, som.epoch_pos_) == (2, 1)
    assert som.gain_ == pytest.approx(2.5)


# ------------------------------------------------------------------ prediction


brute_idw = reference.knn_predict


def test_predict_k1_is_closest_prototype_and_k3_is_idw():
    P = np.array(
        [
            [0.0, 0, 0, 0, 0, 10, 1, 1],
            [1.0, 0, 0, 0, 0, 20, 2, 2],
            [0.0, 2, 0, 0, 0, 30, 3, 3],
            [5.0, 5, 5, 5, 5, 99, 9, 9],
        ]
    )
    som = SelfOrganizingMap.from_prototypes(P.reshape(2, 2, 8))
    f = np.array([[0.25, 0, 0, 0, 0]])
    np.testing.assert_allclose(som.predict(f, k=1), [[10, 1, 1]])
    # distances 0.25, 0.75, sqrt(4.0625); weights 1/d
    w = np.array([1 / 0.25, 1 / 0.75, 1 / math.sqrt(4.0625)])
    expected = (w[:, None] * P[:3, 5:]).sum(axis=0) / w.sum()
    np.testing.assert_allclose(som.predict(f, k=3)[0], expected, rtol=1e-9)
    # exact match returns that prototype for any k
    np.testing.assert_array_equal(som.predict(P[1:2, :5], k=3), P[1:2, 5:])
    pred, dist = som.predict(f, k=3, return_distance=True)
    assert dist[0] == pytest.approx(0.25)


def test_predict_nan_rows_and_errors():
    som = SelfOrganizingMap(3, 3, 8)
    with pytest.raises(ValueError, match='not fitted'):
        som.predict(np.zeros((2, 5)))
    som.fit(blobs(50), epochs=2)
    F = np.zeros((3, 5))
    F[1, 2] = np.nan
    F[2, 0] = np.inf
    pred, dist = som.predict(F, return_distance=True)
    assert np.all(np.isfinite(pred[0])) and np.isnan(pred[1:]).all() and np.isnan(dist[1:]).all()
    with pytest.raises(ValueError, match=r'\(m, 5\)'):
        som.predict(np.zeros((2, 4)))
    with pytest.raises(ValueError, match='k must'):
        som.predict(np.zeros((2, 5)), k=0)
    # k larger than the map is capped at M
    np.testing.assert_allclose(som.predict(F[:1], k=50), som.predict(F[:1], k=9))


@settings(max_examples=60, deadline=None)
@given(
    m_protos=st.integers(1, 70),
    k=st.integers(1, 5),
    seed=st.integers(0, 10_000),
    n_in=st.integers(1, 6),
    scale=st.sampled_from([1e-3, 1.0, 1e3]),
)
def test_knn_predict_matches_brute_force(m_protos, k, seed, n_in, scale):
    rng = np.random.default_rng(seed)
    P = rng.normal(size=(m_protos, 7)) * scale
    P[rng.integers(0, m_protos)] = P[0]  # duplicates exercise the tie rule
    F = rng.normal(size=(40, n_in)) * scale
    n_exact = min(3, m_protos)
    F[:n_exact] = P[:n_exact, :n_in]  # exact matches
    pred, near = knn_predict(P, F, k=k, inputs=slice(0, n_in), return_distance=True)
    ref, ref_near = brute_idw(P, F, min(k, m_protos), slice(0, n_in))
    np.testing.assert_allclose(pred, ref, rtol=1e-9, atol=1e-9 * scale)
    np.testing.assert_allclose(near, ref_near, rtol=1e-9, atol=1e-12 * scale)


def test_knn_predict_other_input_slices():
    rng = np.random.default_rng(4)
    P = rng.normal(size=(30, 6))
    F = rng.normal(size=(10, 3))
    pred = knn_predict(P, F, k=2, inputs=slice(3, 6))
    ref, _ = brute_idw(P, F, 2, slice(3, 6))
    np.testing.assert_allclose(pred, ref, rtol=1e-10)
    with pytest.raises(ValueError, match='at least one'):
        knn_predict(P, rng.normal(size=(2, 6)), inputs=slice(0, 6))


# ------------------------------------------------------------------ metrics / u-matrix


def test_umatrix_by_hand():
    g = np.array([[[0.0], [1.0], [3.0]], [[0.0], [0.0], [0.0]]])
    u = SelfOrganizingMap.from_prototypes(g).umatrix()
    expected = np.array(
        [[(1 + 0) / 2, (1 + 2 + 1) / 3, (2 + 3) / 2], [(0 + 0) / 2, (0 + 0 + 1) / 3, (0 + 3) / 2]]
    )
    np.testing.assert_allclose(u, expected)


def test_topographic_error_detects_twisted_map():
    grid = np.stack(np.meshgrid(np.arange(4.0), np.arange(4.0), indexing='ij'), axis=2)
    X = grid.reshape(-1, 2) + 0.1
    ordered = SelfOrganizingMap.from_prototypes(grid)
    assert ordered.topographic_error(X) == 0.0
    flat = grid.reshape(-1, 2)
    shuffled = SelfOrganizingMap.from_prototypes(
        flat[np.random.default_rng(0).permutation(16)].reshape(4, 4, 2)
    )
    assert shuffled.topographic_error(X) > 0.3
    assert ordered.quantization_error(X) == pytest.approx(math.sqrt(0.02))


# ------------------------------------------------------------------ bad input


def test_bad_training_input():
    som = SelfOrganizingMap(2, 2, 3)
    X = np.ones((5, 3))
    X[3, 1] = np.nan
    with pytest.raises(ValueError, match='NaN or inf.*row 3'):
        som.fit(X)
    with pytest.raises(ValueError, match='NaN or inf'):
        som.partial_fit(np.array([np.inf, 0, 0]))
    assert not som.is_fitted
    with pytest.raises(ValueError, match=r'\(n, 3\)'):
        som.fit(np.ones((5, 4)))
    with pytest.raises(ValueError, match=r'\(n, 3\)'):
        som.partial_fit(np.ones(2))
    with pytest.raises(ValueError, match='rows'):
        SelfOrganizingMap(0, 2, 3)
    with pytest.raises(ValueError, match='rows, cols, dim'):
        SelfOrganizingMap.from_prototypes(np.ones((4, 3)))


# ------------------------------------------------------------------ persistence


def fitted_model():
    return SelfOrganizingMap(3, 4, 8, seed=9, gain_floor=0.3).fit(blobs(60), epochs=10)


def test_save_load_round_trip_continues_identically(tmp_path):
    som = fitted_model()
    path = som.save(tmp_path / 'model.npz')
    loaded = SelfOrganizingMap.load(path)
    assert np.array_equal(loaded.prototypes, som.prototypes)
    for attr in (
        'rows',
        'cols',
        'dim',
        'gain',
        'learning_rate',
        'gain_decay',
        'seed',
        'gain_floor',
        'converged_learning_rate',
        'gain_',
        'n_epochs_',
        'n_samples_seen_',
        'epoch_size_',
        'epoch_pos_',
    ):
        assert getattr(loaded, attr) == getattr(som, attr), attr
    X = blobs(30, seed=4)
    som.partial_fit(X)
    loaded.partial_fit(X)
    assert np.array_equal(loaded.prototypes, som.prototypes)
    # the generator state was saved too: a fresh partial init draws the same jitter
    assert loaded._rng.normal() == som._rng.normal()
    assert not list(tmp_path.glob('.*tmp'))


def test_load_refuses_damaged_files(tmp_path):
    path = fitted_model().save(tmp_path / 'm.npz')
    raw = path.read_bytes()
    (tmp_path / 'trunc.npz').write_bytes(raw[: len(raw) // 2])
    with pytest.raises(ModelFileError, match='trunc.npz'):
        SelfOrganizingMap.load(tmp_path / 'trunc.npz')
    data = dict(np.load(path))
    data['prototypes'] = data['prototypes'] + 1e-9  # content changed, checksum stale
    np.savez(tmp_path / 'tampered.npz', **data)
    with pytest.raises(ModelFileError, match='tampered.npz.*checksum'):
        SelfOrganizingMap.load(tmp_path / 'tampered.npz')
    flipped = bytearray(raw)
    at = raw.find(np.load(path)['prototypes'].tobytes())
    assert at > 0
    flipped[at + 17] ^= 0xFF  # inside the stored prototype values
    (tmp_path / 'flip.npz').write_bytes(bytes(flipped))
    with pytest.raises(ModelFileError, match='flip.npz'):
        SelfOrganizingMap.load(tmp_path / 'flip.npz')
    (tmp_path / 'garbage.npz').write_bytes(b'not a zip at all')
    with pytest.raises(ModelFileError, match='garbage.npz'):
        SelfOrganizingMap.load(tmp_path / 'garbage.npz')
    with pytest.raises(ModelFileError, match='missing.npz'):
        SelfOrganizingMap.load(tmp_path / 'missing.npz')


def _resign(data):
    data['checksum'] = persistence.checksum(data)
    return data


def test_load_refuses_wrong_version_and_shape(tmp_path):
    path = fitted_model().save(tmp_path / 'm.npz')
    data = dict(np.load(path))
    v = dict(data, format_version=np.array(FORMAT_VERSION + 1))
    np.savez(tmp_path / 'v.npz', **_resign(v))
    with pytest.raises(ModelFileError, match='v.npz.*version'):
        SelfOrganizingMap.load(tmp_path / 'v.npz')
    s = dict(data, lattice=np.array([4, 3, 8]))
    np.savez(tmp_path / 's.npz', **_resign(s))
    with pytest.raises(ModelFileError, match='s.npz.*shape'):
        SelfOrganizingMap.load(tmp_path / 's.npz')
    del data['rng_state']
    np.savez(tmp_path / 'k.npz', **data)
    with pytest.raises(ModelFileError, match='k.npz.*missing'):
        SelfOrganizingMap.load(tmp_path / 'k.npz')


def test_crash_during_save_keeps_previous_model(tmp_path, monkeypatch):
    old = fitted_model()
    path = old.save(tmp_path / 'm.npz')
    new = SelfOrganizingMap(3, 4, 8, seed=1).fit(blobs(60, seed=3), 3)

    def exploding_savez(fh, **arrays):
        fh.write(b'PK\x03\x04 half a zip')
        raise OSError('disk full')

    monkeypatch.setattr(np, 'savez', exploding_savez)
    with pytest.raises(OSError, match='disk full'):
        new.save(path)
    monkeypatch.undo()
    assert np.array_equal(SelfOrganizingMap.load(path).prototypes, old.prototypes)
    assert sorted(p.name for p in tmp_path.iterdir()) == ['m.npz']
    assert zipfile.is_zipfile(path)


# ------------------------------------------------------------------ speed-ups keep results

# (rows, cols, dim, seed), (n, data seed, data dim), epochs: the float32 candidate search,
# the band and row-wise window updates, the small-map band update fused with the next
# scan, winner-only epochs on both searches, thin and tall lattices, dim 3/5/8.
EXACT_FITS = [
    ((10, 10, 8, 0), (2177, 2, 8), 300),
    ((16, 16, 8, 5), (600, 11, 8), 80),
    ((7, 5, 8, 3), (500, 4, 8), 60),
    ((30, 30, 8, 1), (800, 5, 8), 20),
    ((4, 6, 3, 2), (300, 6, 3), 40),
    ((6, 6, 5, 2), (300, 7, 5), 40),
    ((1, 9, 8, 2), (100, 8, 8), 30),
    ((20, 3, 8, 2), (40, 9, 8), 30),
]


@pytest.mark.parametrize('lattice, data, epochs', EXACT_FITS)
def test_fit_is_bit_identical_to_plain_loops(lattice, data, epochs):
    rows, cols, dim, seed = lattice
    n, data_seed, data_dim = data
    X = blobs(n, seed=data_seed, dim=data_dim)
    som = SelfOrganizingMap(rows, cols, dim, seed=seed).fit(X, epochs)
    ref = reference.plain_fit(X, SomSettings(rows, cols, epochs=epochs, seed=seed))
    assert som.prototypes.tobytes() == ref.tobytes()


def test_partial_fit_does_not_depend_on_chunking():
    X = blobs(1600, seed=10)
    chunked = SelfOrganizingMap(5, 5, 8, seed=4)
    for chunk in np.array_split(X, 13):
        chunked.partial_fit(chunk)
    whole = SelfOrganizingMap(5, 5, 8, seed=4).partial_fit(X)
    single = SelfOrganizingMap(5, 5, 8, seed=4)
    for x in X:
        single.partial_fit(x)
    assert chunked.prototypes.tobytes() == whole.prototypes.tobytes()
    assert single.prototypes.tobytes() == whole.prototypes.tobytes()
    assert chunked.n_epochs_ == whole.n_epochs_ == 1600 // 25
    assert chunked.gain_ == whole.gain_ < 0.5  # reached the converged regime on the way


@pytest.mark.parametrize('offset, spread', [(0.0, 1e-7), (1e3, 1e-6), (1e16, 1e14)])
def test_fit_matches_reference_when_float32_cannot_separate(offset, spread):
    # near ties far below float32 resolution (and norms beyond float32 for 1e16): the
    # float32 candidate search must still pick the exact float64 winner.
    rng = np.random.default_rng(3)
    X = offset + spread * rng.normal(size=(50, 3))
    som = SelfOrganizingMap(3, 3, 3, gain=2.0, learning_rate=0.6, gain_decay=0.2, seed=2)
    som.fit(X, epochs=12)
    ref = reference.fit(X, SomSettings(3, 3, 2.0, 0.6, 0.2, epochs=12, seed=2))
    np.testing.assert_allclose(som.prototypes, ref, rtol=1e-13, atol=0)


@pytest.mark.parametrize('rows, cols', [(4, 4), (12, 16), (15, 15)])
@pytest.mark.parametrize('offset, spread', [(0.0, 1e-7), (1e3, 1e-6), (1e16, 1e14)])
def test_dim8_fit_matches_reference_near_ties(rows, cols, offset, spread):
    # the dim-8 training paths: float64 scan (<= 192 padded nodes: 4x4, 12x16), float32
    # candidate search (15x15), plain float64 fallback (1e16); 12 epochs of G = 2 decaying
    # by 20 % end with 3 winner-only epochs (G < 1 / sqrt(ln 1e5)).
    rng = np.random.default_rng(rows * cols)
    X = offset + spread * rng.normal(size=(240, 8))
    som = SelfOrganizingMap(rows, cols, 8, gain=2.0, learning_rate=0.6, gain_decay=0.2, seed=4)
    som.fit(X, epochs=12)
    assert som.gain_ * math.sqrt(math.log(1e5)) < 1.0
    ref = reference.fit(X, SomSettings(rows, cols, 2.0, 0.6, 0.2, epochs=12, seed=4))
    np.testing.assert_allclose(som.prototypes, ref, rtol=1e-13, atol=0)


@pytest.mark.parametrize(
    'side, n_in, scale', [(30, 5, 1.0), (10, 5, 1e3), (7, 3, 1e-3), (30, 5, 1e17)]
)
def test_knn_predict_exact_against_float64_brute_force(side, n_in, scale):
    rng = np.random.default_rng(side + n_in)
    m = side * side
    P = rng.normal(size=(m, n_in + 1)) * scale
    P[:, n_in] = np.arange(m)  # output = index: identifies the chosen prototype
    F = rng.normal(size=(3000, n_in)) * scale
    d2 = np.zeros((F.shape[0], m))
    for d in range(n_in):  # the kernel's summation order (left to right)
        d2 += (F[:, None, d] - P[None, :, d]) ** 2
    nearest = np.argmin(d2, axis=1)
    pred, near = knn_predict(P, F, k=1, inputs=slice(0, n_in), return_distance=True)
    np.testing.assert_array_equal(near, np.sqrt(d2[np.arange(F.shape[0]), nearest]))
    np.testing.assert_allclose(pred[:, 0], nearest, rtol=1e-15, atol=0)
    ref, ref_near = brute_idw(P, F, 3, slice(0, n_in))
    pred3 = knn_predict(P, F, k=3, inputs=slice(0, n_in))
    np.testing.assert_allclose(pred3, ref, rtol=1e-12)


def test_knn_predict_near_ties_below_float32_resolution():
    rng = np.random.default_rng(8)
    base = rng.normal(size=5) * 10.0
    P = np.column_stack([base + 1e-9 * rng.normal(size=(400, 5)), np.arange(400.0)])
    F = base + 1e-9 * rng.normal(size=(500, 5))
    pred, near = knn_predict(P, F, k=2, return_distance=True)
    ref, ref_near = brute_idw(P, F, 2)
    np.testing.assert_allclose(pred, ref, rtol=1e-12)
    np.testing.assert_allclose(near, ref_near, rtol=1e-12)


def test_long_running_kernels_release_the_gil():
    from terrain_som.core.som import knn, training

    for module, name in ((training, 'train_epochs'), (knn, 'knn_kernel')):
        kernel = getattr(module, name)
        assert kernel.targetoptions.get('nogil') is True, name
        assert type(kernel._cache).__name__ != 'NullCache', name  # cache=True kept
