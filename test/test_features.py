"""Tests of terrain_som.core.features.cells: shape features, CIELAB, the statistics grid, poses."""

import tracemalloc

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from skimage.color import rgb2lab

from terrain_som.core import features as ft
from terrain_som.core import poses
from terrain_som.core.features import CellStats, FeatureGrid
from terrain_som.core.features.cells import DEFAULT_RESOLUTION

RNG = np.random.default_rng(12345)


def random_rotation(rng):
    q = rng.normal(size=4)
    return poses.quaternion_to_matrix(q / np.linalg.norm(q))


def plane_points(n, rng, size=0.1, noise=0.0):
    p = np.zeros((n, 3))
    p[:, :2] = rng.uniform(-size / 2, size / 2, (n, 2))
    p[:, 2] = rng.normal(0, noise, n) if noise else 0.0
    return p


def pack_rgb(rgb):
    rgb = np.asarray(rgb, dtype=np.uint32)
    return ((rgb[:, 0] << 16) | (rgb[:, 1] << 8) | rgb[:, 2]).astype(np.uint32)


# -- shape features --------------------------------------------------------------------


def test_plane_line_blob_features():
    plane = ft.points_descriptor(plane_points(5000, RNG))
    assert plane[1] > 0.9 and plane[2] < 1e-12 and plane[0] < 0.1
    t = RNG.uniform(-1, 1, 2000)
    line = np.outer(t, [0.3, -0.5, 0.2]) + 1e-4 * RNG.normal(size=(2000, 3))
    s = ft.points_descriptor(line)
    assert s[0] > 0.999 and s[2] < 1e-3
    blob = RNG.normal(size=(100_000, 3))
    s = ft.points_descriptor(blob)
    assert s[2] > 0.97
    assert np.isnan(s[3]) and np.isnan(s[4])  # no colour


@pytest.mark.parametrize('noise', [0.0, 0.001])
def test_tilted_plane_equals_flat(noise):
    flat = plane_points(3000, RNG, noise=noise)
    R = random_rotation(RNG)
    tilted = flat @ R.T + np.array([3.0, -7.0, 1.5])
    a = ft.points_descriptor(flat)
    b = ft.points_descriptor(tilted)
    np.testing.assert_allclose(b[:3], a[:3], atol=1e-9)


@settings(max_examples=80, deadline=None)
@given(
    st.lists(st.floats(-3, 3), min_size=9, max_size=9),
    st.floats(1e-3, 1e3),
    st.integers(0, 2**32 - 1),
)
def test_shape_features_properties(a, scale, seed):
    A = np.array(a).reshape(3, 3)
    cov = A @ A.T
    f = ft.shape_features(cov)
    lam = np.sort(np.linalg.eigvalsh(cov))[::-1]
    if lam[0] <= 1e-12:
        return
    assert np.all(f >= -1e-12) and np.all(f <= 1 + 1e-12)
    assert f.sum() == pytest.approx(1.0, abs=1e-9)
    R = random_rotation(np.random.default_rng(seed))
    np.testing.assert_allclose(ft.shape_features(scale * R @ cov @ R.T), f, atol=1e-7)
    expected = [(lam[0] - lam[1]) / lam[0], (lam[1] - lam[2]) / lam[0], lam[2] / lam[0]]
    np.testing.assert_allclose(f, np.maximum(expected, 0), atol=1e-9)


def test_shape_features_degenerate_and_batch():
    covs = np.zeros((4, 3, 3))
    covs[1] = np.diag([3.0, 2.0, 1.0])
    covs[2] = np.nan
    covs[3] = np.diag([1.0, 0, 0])
    f = ft.shape_features(covs)
    assert np.all(np.isnan(f[0])) and np.all(np.isnan(f[2]))
    np.testing.assert_allclose(f[1], [1 / 3, 1 / 3, 1 / 3])
    np.testing.assert_allclose(f[3], [1, 0, 0])
    assert ft.shape_features(covs.reshape(2, 2, 3, 3)).shape == (2, 2, 3)
    with pytest.raises(ValueError):
        ft.shape_features(np.zeros((3, 2)))
    same = np.ones((20, 3))
    assert np.all(np.isnan(ft.points_descriptor(same)[:3]))


# -- colour ------------------------------------------------------------------------------

# Published sRGB (D65) -> CIELAB values (Lindbloom / EasyRGB).
KNOWN_LAB = [
    ((255, 0, 0), 80.0925, 67.2032),
    ((0, 255, 0), -86.1827, 83.1793),
    ((0, 0, 255), 79.1875, -107.8602),
    ((255, 255, 0), -21.5537, 94.4780),
    ((0, 255, 255), -48.0875, -14.1312),
    ((255, 0, 255), 98.2343, -60.8249),
    ((255, 255, 255), 0.0, 0.0),
    ((0, 0, 0), 0.0, 0.0),
    ((128, 128, 128), 0.0, 0.0),
]


def test_rgb_to_ab_known_colours_uint8_and_float():
    rgb = np.array([c for c, _, _ in KNOWN_LAB], dtype=np.uint8)
    expected = np.array([[a, b] for _, a, b in KNOWN_LAB])
    np.testing.assert_allclose(ft.rgb_to_ab(rgb), expected, atol=0.01)
    np.testing.assert_allclose(ft.rgb_to_ab(rgb / 255.0), expected, atol=0.01)
    assert ft.rgb_to_ab(rgb).dtype == np.float32


def test_rgb_to_ab_matches_skimage_and_opencv():
    rgb = RNG.integers(0, 256, (2000, 3)).astype(np.uint8)
    ours = ft.rgb_to_ab(rgb)
    sk = rgb2lab(rgb[None].astype(np.float64) / 255.0)[0, :, 1:]
    np.testing.assert_allclose(ours, sk, atol=0.01)
    cv_float = cv2.cvtColor(rgb[None].astype(np.float32) / 255.0, cv2.COLOR_RGB2Lab)[0, :, 1:]
    # OpenCV's float path interpolates tables (outputs on a 1/64 grid): close, not exact.
    np.testing.assert_allclose(ours, cv_float, atol=0.4)
    # OpenCV's 8-bit Lab stores a* + 128, b* + 128 (integer, approximate): ours is unscaled.
    cv_u8 = cv2.cvtColor(rgb[None], cv2.COLOR_RGB2Lab)[0, :, 1:].astype(np.float64) - 128
    assert np.max(np.abs(ours - cv_u8)) <= 2.0


def test_unpack_rgb_float_and_rgba():
    rgb = RNG.integers(0, 256, (500, 3)).astype(np.uint8)
    u = pack_rgb(rgb)
    np.testing.assert_array_equal(ft.unpack_rgb(u.view(np.float32)), rgb)
    rgba = u | (np.uint32(0xAB) << np.uint32(24))
    np.testing.assert_array_equal(ft.unpack_rgb(rgba), rgb)
    with pytest.raises(ValueError):
        ft.unpack_rgb(np.zeros(3, dtype=np.float64))


# -- poses --------------------------------------------------------------------------------


def test_rpy_quaternion_matrix_and_compose():
    r, p, y = 0.3, -0.2, 1.1
    Rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    Ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    Rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
    q = poses.rpy_to_quaternion(r, p, y)
    np.testing.assert_allclose(poses.quaternion_to_matrix(q), Rz @ Ry @ Rx, atol=1e-12)
    np.testing.assert_allclose(poses.quaternion_to_matrix(3 * q), Rz @ Ry @ Rx, atol=1e-12)
    A = poses.pose_matrix_xyz_rpy([1, 2, 3], [r, p, y])
    B = poses.pose_matrix([0.5, 0, -1], poses.rpy_to_quaternion(0, 0.4, 0))
    C = poses.compose(A, B)
    t, qc = poses.matrix_to_translation_quaternion(C)
    np.testing.assert_allclose(poses.pose_matrix(t, qc), C, atol=1e-12)
    pts = RNG.normal(size=(50, 3))
    via_c = poses.transform_points(pts, t, qc)
    inner = poses.transform_points(pts, [0.5, 0, -1], poses.rpy_to_quaternion(0, 0.4, 0))
    via_ab = poses.transform_points(inner, [1, 2, 3], q)
    np.testing.assert_allclose(via_c, via_ab, atol=1e-12)
    with pytest.raises(ValueError):
        poses.quaternion_to_matrix([0, 0, 0, 0])


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-1, 1), min_size=4, max_size=4))
def test_matrix_quaternion_roundtrip(q):
    q = np.array(q)
    if np.linalg.norm(q) < 1e-3:
        return
    T = poses.pose_matrix([0, 0, 0], q)
    _, q2 = poses.matrix_to_translation_quaternion(T)
    np.testing.assert_allclose(poses.quaternion_to_matrix(q2), T[:3, :3], atol=1e-9)


# -- grid ---------------------------------------------------------------------------------


def test_grid_geometry_and_indexing():
    g = FeatureGrid(resolution=0.1, size=(4.0, 2.0), origin=(10.0, -5.0), min_points=3)
    assert g.shape == (20, 40) and g.origin == (10.0, -5.0) and g.resolution == 0.1
    assert g.geometry.cell(10.05, -4.75) == (2, 0)
    assert g.geometry.cell(9.99, -4.75) is None and g.geometry.cell(14.0, -4.0) is None
    pts = np.array(
        [[10.05 + 0.01 * k, -4.75, 0.01 * k * k] for k in range(3)]
        + [[13.95 - 0.01 * k, -3.05 + 0.02 * k, 0.0] for k in range(3)]
    )
    assert g.integrate(pts) == 6
    counts = g.count_image()
    # OccupancyGrid order: flat index = ix + iy * width
    flat = counts.ravel()
    assert flat[0 + 2 * 40] == 3 and flat[39 + 19 * 40] == 3 and flat.sum() == 6
    fs = g.descriptors()
    assert {tuple(i) for i in fs.indices} == {(2, 0), (19, 39)}
    k = [tuple(i) for i in fs.indices].index((2, 0))
    np.testing.assert_allclose(fs.centres[k], [10.05, -4.75, np.mean([0, 0.01, 0.04])])
    img = g.feature_image()
    assert img.shape == (20, 40, 5) and img.dtype == np.float32
    np.testing.assert_allclose(img[2, 0], fs.d_sa[k], rtol=1e-6)
    assert np.isnan(img[0, 0]).all()
    vm = g.valid_mask()
    assert vm.sum() == 2 and vm[2, 0] and vm[19, 39]


def test_default_grid_and_centred():
    g = FeatureGrid()
    assert DEFAULT_RESOLUTION == 0.1
    assert g.shape == (400, 400) and g.origin == pytest.approx((-20.0, -20.0))
    g2 = FeatureGrid.centred_on(5.0, 3.0)
    assert g2.origin == pytest.approx((-15.0, -17.0))
    with pytest.raises(ValueError):
        FeatureGrid(resolution=0.0)
    with pytest.raises(ValueError):
        FeatureGrid(resolution=0.001, size=(1000.0, 1000.0))
    with pytest.raises(ValueError):
        FeatureGrid(min_points=0)


def test_two_frames_equal_one_and_union_of_cells():
    g1 = FeatureGrid(size=(2.0, 2.0), min_points=5)
    g2 = FeatureGrid(size=(2.0, 2.0), min_points=5)
    pts = np.column_stack(
        [RNG.uniform(0.0, 0.2, 4000), RNG.uniform(0.3, 0.4, 4000), 0.05 * RNG.normal(size=4000)]
    )
    rgb = RNG.integers(0, 256, (4000, 3)).astype(np.uint8)
    ab = ft.rgb_to_ab(rgb)
    g1.integrate(pts, ab)
    g2.integrate(pts[:1500], ab[:1500])
    g2.integrate(pts[1500:], ab[1500:])
    cells = g1.geometry.cells_in_rect(0.0, 0.3, 0.2, 0.4)
    assert len(cells) == 2
    a, b = g1.snapshot_stats(cells), g2.snapshot_stats(cells)
    np.testing.assert_allclose(a.count, b.count)
    np.testing.assert_allclose(a.mean, b.mean, atol=1e-12)
    np.testing.assert_allclose(a.scatter, b.scatter, atol=1e-9)
    np.testing.assert_allclose(a.sum_ab, b.sum_ab, rtol=1e-9)
    union = g1.combined_descriptor(cells)
    direct = ft.points_descriptor(pts, rgb)
    np.testing.assert_allclose(union, direct, rtol=1e-7, atol=1e-9)
    # each half-cell alone also matches its own points
    left = pts[:, 0] < 0.1
    one = (
        g1.combined_descriptor(cells[:1])
        if g1.geometry.centres(cells[:1])[0, 0] < 0.1
        else g1.combined_descriptor(cells[1:])
    )
    np.testing.assert_allclose(
        one, ft.points_descriptor(pts[left], rgb[left]), rtol=1e-7, atol=1e-9
    )


def test_cellstats_combined_equals_from_points():
    parts = [
        RNG.normal(loc=RNG.uniform(-5, 5, 3), size=(RNG.integers(1, 200), 3)) for _ in range(6)
    ]
    stats = [CellStats.from_points(p) for p in parts]
    joint = CellStats(
        *(
            np.concatenate([getattr(s, f) for s in stats])
            for f in ('count', 'mean', 'scatter', 'count_ab', 'sum_ab')
        )
    )
    comb = joint.combined()
    ref = CellStats.from_points(np.concatenate(parts))
    np.testing.assert_allclose(comb.mean, ref.mean, atol=1e-12)
    np.testing.assert_allclose(comb.scatter, ref.scatter, rtol=1e-10, atol=1e-9)


@pytest.mark.parametrize('x_cell', [0.05, 19.95])
def test_far_cell_keeps_mm_eigenvalues(x_cell):
    # a 0.1 m cell 20 m from the origin, 3 m up, with 1 mm noise: tiny l3 must survive
    g = FeatureGrid(min_points=5)
    rng = np.random.default_rng(7)
    local = plane_points(20000, rng, size=0.098, noise=0.001)
    pts = local + np.array([x_cell, -19.95, 3.0])
    g.integrate(pts.astype(np.float64))
    fs = g.descriptors()
    assert len(fs) == 1
    expected = ft.points_descriptor(local)
    np.testing.assert_allclose(fs.d_sa[0, :3], expected[:3], rtol=1e-6)
    assert 1.1e-3 < fs.d_sa[0, 2] < 1.4e-3  # sigma^2 / (0.098^2 / 12) = 1.25e-3


def test_fused_cloud_matches_generic_path():
    n = 20000
    xyz = np.column_stack(
        [RNG.uniform(0.5, 3, n), RNG.uniform(-1, 1, n), RNG.normal(0, 0.02, n)]
    ).astype(np.float32)
    xyz[::97] = np.nan
    rgb = RNG.integers(0, 256, (n, 3)).astype(np.uint8)
    packed = pack_rgb(rgb).view(np.float32)
    t, q = np.array([1.0, -2.0, 0.4]), poses.rpy_to_quaternion(0.05, 0.6, -0.3)
    g1, g2 = FeatureGrid(min_points=3), FeatureGrid(min_points=3)
    n1 = g1.integrate_cloud(xyz, packed, t, q)
    n2 = g2.integrate(poses.transform_points(xyz, t, q), ft.rgb_to_ab(ft.unpack_rgb(packed)))
    assert n1 == n2 == n - len(xyz[::97])
    assert g1.counters['invalid'] == g2.counters['invalid'] == len(xyz[::97])
    a, b = g1.descriptors(), g2.descriptors()
    np.testing.assert_array_equal(a.indices, b.indices)
    np.testing.assert_allclose(a.d_sa, b.d_sa, rtol=1e-5, atol=1e-5)
    g3 = FeatureGrid(min_points=3)
    g3.integrate_cloud(xyz, packed, transform=poses.pose_matrix(t, q))
    np.testing.assert_allclose(g3.descriptors().d_sa, a.d_sa, rtol=1e-12, atol=1e-12)
    g4 = FeatureGrid(min_points=3)  # (N, 3) uint8 colour, as conversions.cloud_xyz_rgb gives
    g4.integrate_cloud(xyz, rgb, t, q)
    np.testing.assert_allclose(g4.descriptors().d_sa, a.d_sa, rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError):
        g4.integrate_cloud(xyz, rgb[:10])
    with pytest.raises(ValueError):
        g4.integrate_cloud(xyz, rgb.astype(np.float64))


def test_fused_cloud_range_filter_is_in_the_sensor_frame():
    n = 20000
    xyz = np.column_stack(
        [RNG.uniform(0.2, 4, n), RNG.uniform(-1, 1, n), RNG.normal(0, 0.02, n)]
    ).astype(np.float32)
    xyz[::50] = np.nan
    rgb = RNG.integers(0, 256, (n, 3)).astype(np.uint8)
    T = poses.pose_matrix_xyz_rpy([2.0, 1.0, 0.3], [0.0, 0.2, 1.1])
    r = np.linalg.norm(xyz.astype(np.float64), axis=1)
    near = r <= 2.5  # NaN compares False: NaN rows are not 'near'
    g1, g2 = FeatureGrid(min_points=3), FeatureGrid(min_points=3)
    n1 = g1.integrate_cloud(xyz, rgb, transform=T, max_range=2.5)
    n2 = g2.integrate_cloud(xyz[near], rgb[near], transform=T)
    assert n1 == n2 == int(near.sum())
    c = g1.counters
    assert c['invalid'] == n // 50 and c['beyond_range'] == n - n // 50 - int(near.sum()) > 0
    assert c['accepted'] + c['invalid'] + c['outside'] + c['beyond_range'] == n
    np.testing.assert_array_equal(g1.descriptors().d_sa, g2.descriptors().d_sa)
    with pytest.raises(ValueError, match='max_range'):
        g1.integrate_cloud(xyz, rgb, max_range=0.0)


def test_grid_colour_means_and_missing_colour():
    g = FeatureGrid(size=(1.0, 1.0), min_points=10)
    pts = plane_points(400, RNG, size=0.09) + [0.05, 0.05, 0]
    red = np.tile([255, 0, 0], (200, 1)).astype(np.uint8)
    blue = np.tile([0, 0, 255], (200, 1)).astype(np.uint8)
    g.integrate(pts, ft.rgb_to_ab(np.vstack([red, blue])))
    fs = g.descriptors()
    np.testing.assert_allclose(
        fs.d_sa[0, 3:], [(80.0925 + 79.1875) / 2, (67.2032 - 107.8602) / 2], atol=0.01
    )
    assert fs.complete[0]
    # a cloud without colour: shape only, a1/a2 NaN, not complete
    g2 = FeatureGrid(size=(1.0, 1.0), min_points=10)
    g2.integrate(pts)
    g2.integrate_cloud(pts.astype(np.float32))
    fs2 = g2.descriptors()
    assert len(fs2) == 1 and not fs2.complete[0] and fs2.count[0] == 800
    assert np.all(np.isnan(fs2.d_sa[0, 3:])) and np.all(np.isfinite(fs2.d_sa[0, :3]))
    # NaN colour of some points: shape uses them, colour does not
    ab = ft.rgb_to_ab(red).astype(np.float64)
    ab = np.vstack([ab, np.full((200, 2), np.nan)])
    g3 = FeatureGrid(size=(1.0, 1.0), min_points=10)
    g3.integrate(pts, ab)
    st3 = g3.snapshot_stats(g3.descriptors().indices)
    assert st3.count[0] == 400 and st3.count_ab[0] == 200
    np.testing.assert_allclose(g3.descriptors().d_sa[0, 3:], [80.0925, 67.2032], atol=0.01)


def test_invalid_outside_empty_and_min_points():
    g = FeatureGrid(size=(1.0, 1.0), min_points=4)
    assert g.integrate(np.zeros((0, 3))) == 0
    assert g.integrate(np.full((100, 3), np.nan)) == 0
    assert g.integrate_cloud(np.full((10, 10, 3), np.nan, dtype=np.float32)) == 0
    pts = np.array(
        [
            [0.01, 0.01, 0],
            [0.02, 0.03, 0.01],
            [0.03, 0.01, 0.0],
            [np.inf, 0, 0],
            [0.6, 0, 0],
            [-0.51, 0, 0],
            [0, 7, 0],
        ]
    )
    assert g.integrate(pts) == 3
    c = g.counters
    assert c['invalid'] == 201 and c['outside'] == 3 and c['accepted'] == 3
    assert c['points'] == 207 and c['frames'] == 4
    assert len(g.descriptors()) == 0 and np.isnan(g.feature_image()).all()
    assert np.all(np.isnan(g.combined_descriptor(g.geometry.cells_in_disc(0.0, 0.0, 0.1))))
    g.integrate(np.array([[0.04, 0.04, 0.02]]))
    assert len(g.descriptors()) == 1
    g.reset()
    assert g.counters['accepted'] == 0 and g.count_image().sum() == 0
    with pytest.raises(ValueError):
        g.integrate(np.zeros((5, 2)))
    with pytest.raises(ValueError):
        g.integrate(np.zeros((5, 3)), np.zeros((4, 2)))
    with pytest.raises(ValueError):
        g.descriptors(np.array([[10, 0]]))


def test_snapshot_is_frozen():
    g = FeatureGrid(size=(1.0, 1.0), min_points=5)
    g.integrate(plane_points(300, RNG, size=0.09) + [0.05, 0.05, 0])
    cells = g.descriptors().indices
    snap = g.snapshot_stats(cells)
    before = snap.descriptors(5).copy()
    g.integrate(RNG.normal(scale=0.03, size=(300, 3)) + [0.05, 0.05, 0])
    np.testing.assert_array_equal(snap.descriptors(5), before)
    assert not np.allclose(g.combined_descriptor(cells)[:3], before[0, :3])


def test_two_million_points_bounded_memory():
    g = FeatureGrid(min_points=10)
    n = 2_000_000
    rng = np.random.default_rng(3)
    xyz = np.empty((n, 3), dtype=np.float32)
    xyz[:, 0] = rng.uniform(-25, 25, n)  # part of it outside the 40 m grid
    xyz[:, 1] = rng.uniform(-19, 19, n)
    xyz[:, 2] = rng.normal(0, 0.01, n)
    packed = rng.integers(0, 2**24, n, dtype=np.uint32)
    stats_bytes = g._stats.nbytes
    g.integrate_cloud(xyz[:1000], packed[:1000])  # warm-up / compile
    tracemalloc.start()
    acc = g.integrate_cloud(xyz, packed)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    inside = np.sum(np.abs(xyz[:, 0]) < 20)
    warm_out = np.sum(np.abs(xyz[:1000, 0]) >= 20)
    assert acc == inside and g.counters['outside'] == n - inside + warm_out
    assert peak < 5_000_000  # no per-point temporaries
    assert g._stats.nbytes == stats_bytes
    assert g.count_image().sum() == inside + 1000 - np.sum(np.abs(xyz[:1000, 0]) >= 20)
    # the generic path also handles it
    g2 = FeatureGrid(min_points=10)
    assert g2.integrate(xyz) == inside


def test_organized_cloud_shape_and_strided_view():
    dt = np.dtype(
        {
            'names': ['x', 'y', 'z', 'rgb'],
            'formats': ['<f4'] * 4,
            'offsets': [0, 4, 8, 16],
            'itemsize': 32,
        }
    )
    h, w = 24, 32
    arr = np.zeros((h, w), dtype=dt)
    arr['x'] = RNG.uniform(0, 1, (h, w))
    arr['y'] = RNG.uniform(0, 1, (h, w))
    arr['z'] = np.nan
    arr['z'][: h // 2] = 0.0
    arr['rgb'] = pack_rgb(np.tile([0, 255, 0], (h * w, 1))).view(np.float32).reshape(h, w)
    buf = np.frombuffer(arr.tobytes(), dtype=dt)
    from numpy.lib.recfunctions import structured_to_unstructured

    xyz = structured_to_unstructured(buf[['x', 'y', 'z']], copy=False)
    g = FeatureGrid(size=(2.0, 2.0), min_points=1)
    assert g.integrate_cloud(xyz, buf['rgb']) == h * w // 2
    st_all = g.snapshot_stats(g.descriptors().indices).combined()
    np.testing.assert_allclose(
        st_all.sum_ab[0] / st_all.count_ab[0], [-86.1827, 83.1793], atol=0.01
    )


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2), st.floats(-19.0, 18.5), st.floats(-19.0, 18.5), st.integers(0, 2**31))
def test_neighbourhood_descriptors_equal_the_union_of_the_cells(radius, x, y, seed):
    rng = np.random.default_rng(seed)
    g = FeatureGrid(min_points=3)
    n = 3000
    xyz = np.column_stack(
        [
            rng.uniform(x, x + 0.5, n),
            rng.uniform(y, y + 0.5, n),
            0.01 * rng.standard_normal(n) + 0.05 * (rng.uniform(size=n) > 0.7),
        ]
    )
    g.integrate(xyz, rng.normal(size=(n, 2)).astype(np.float32))
    fs = g.descriptors(radius=radius)
    assert len(fs) > 0
    for (r, c), d, count in zip(fs.indices[:5], fs.d_sa[:5], fs.count[:5]):
        cells = [
            (r + a, c + b) for a in range(-radius, radius + 1) for b in range(-radius, radius + 1)
        ]
        np.testing.assert_allclose(d, g.combined_descriptor(cells), rtol=1e-9, atol=1e-12)
        assert count == g.snapshot_stats(cells).count.sum()
