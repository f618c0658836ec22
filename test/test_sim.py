"""Tests of the terrain world simulator (terrain_som.sim)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from terrain_som.core.poses import roll_from_quaternion, rpy_to_matrix
from terrain_som.core.table1 import HARD_TERRAINS, TABLE1, TERRAINS, terrain_index
from terrain_som.ros import topics
from terrain_som.sim import SIM_VERSION
from terrain_som.sim.camera import CAMERA_EXTRINSIC, CameraModel, camera_pose, march_rays, render
from terrain_som.sim.records import ImuRecord, OdomRecord
from terrain_som.sim.robot import GAIT_CYCLE_S, CostModel
from terrain_som.sim.scenarios import (
    DATASET_COLUMNS,
    STAMP_ORIGIN_NS,
    YARD_DEMO_GOAL,
    YARD_DEMO_START,
    ZIGZAG_SHAPE,
    generate_terrain_walk,
    generate_trails,
    generate_yard,
    generate_zigzag,
    load_trails,
    save_trails,
    yard_route,
    yard_world,
    zigzag_terrain,
)
from terrain_som.sim.world import (
    MATERIALS,
    TERRAIN_MODELS,
    PatchSpec,
    build_world,
    lab_to_rgb,
    make_terrain_patch,
)

# --------------------------------------------------------------------------- cost model


@pytest.mark.parametrize('terrain', TERRAINS)
def test_cost_model_draws_match_table1(terrain):
    n = 20000
    d = CostModel().draw(terrain, np.random.default_rng(5), n)
    row = TABLE1[terrain]
    assert (d[:, 1:] > 0).all()
    for col, (m, sd) in enumerate(zip(row.mean, row.std)):
        assert abs(d[:, col].mean() - m) < 5 * sd / math.sqrt(n)
        assert abs(d[:, col].std() / sd - 1) < 0.1


def test_cost_model_rejects_unknown_terrain():
    with pytest.raises(ValueError, match='unknown terrain'):
        CostModel().draw('lava', np.random.default_rng(0))


# --------------------------------------------------------------------------- gait cycles


def _aggregate(sim):
    """Aggregate a simulation's streams with the project's GaitCycleAggregator."""
    from terrain_som.core.proprioception import GaitCycleAggregator

    agg = GaitCycleAggregator()
    cycles = []
    for _topic, ns, rec in sim:
        t = ns * 1e-9
        if isinstance(rec, OdomRecord):
            cycles += agg.add_odometry(t, rec.position[0], rec.position[1], rec.linear_x)
        elif isinstance(rec, ImuRecord):
            cycles += agg.add_imu(t, *rec.orientation)
        else:
            # float32 like the BatteryState fields
            cycles += agg.add_power(
                t, float(np.float32(rec.voltage)), float(np.float32(rec.current))
            )
    return cycles


@pytest.mark.parametrize('terrain', TERRAINS)
def test_gait_cycle_statistics_match_table1(terrain):
    n = 40
    sim = generate_terrain_walk(terrain, n, seed=terrain_index(terrain))
    assert len(sim.cycles) == n
    cycles = _aggregate(sim)
    # The last window closes only when a later sample arrives: n - 1 published.
    assert len(cycles) >= n - 1
    costs = np.array([c.costs for c in cycles])
    origin = STAMP_ORIGIN_NS * 1e-9
    targets = np.array(
        [sim.cycles[int(round((c.start - origin) / GAIT_CYCLE_S))].targets for c in cycles]
    )
    # The aggregation reproduces the per-cycle targets (float32 battery fields).
    np.testing.assert_allclose(costs, targets, rtol=2e-3)
    row = TABLE1[terrain]
    m = len(costs)
    for col, (mean, sd) in enumerate(zip(row.mean, row.std)):
        assert abs(costs[:, col].mean() - mean) < 4.5 * sd / math.sqrt(m), (terrain, col)
        assert 0.5 < costs[:, col].std() / sd < 1.6, (terrain, col)


def test_signals_are_not_constant_inside_a_cycle():
    sim = generate_terrain_walk('flat_floor', 2, seed=3)
    recs = [r for _t, _ns, r in sim]
    vx = np.array([r.linear_x for r in recs if isinstance(r, OdomRecord)])
    roll = np.array(
        [roll_from_quaternion(*r.orientation) for r in recs if isinstance(r, ImuRecord)]
    )
    power = np.array([abs(r.voltage * r.current) for r in recs if hasattr(r, 'voltage')])
    n_o = int(GAIT_CYCLE_S * sim.robot.odom_rate)
    assert vx[:n_o].std() > 0.2 * vx[:n_o].mean()
    assert power.std() > 0.3
    # The variance of roll is the cycle's c3 target, not zero-width noise.
    n_i = int(GAIT_CYCLE_S * sim.robot.imu_rate)
    assert roll[:n_i].var() == pytest.approx(sim.cycles[0].targets[2], rel=1e-9)
    # Oscillation: the spectrum has a peak near the gait frequency, not flat noise.
    spec = np.abs(np.fft.rfft(power[:100] - power[:100].mean()))
    freqs = np.fft.rfftfreq(100, 1 / sim.robot.battery_rate)
    assert abs(freqs[np.argmax(spec)] - sim.robot.gait_frequency) < 0.25


def test_stamps_are_sorted_and_windows_aligned():
    sim = generate_terrain_walk('turf_floor', 3, seed=1)
    stamps = [ns for _t, ns, _r in sim]
    assert stamps == sorted(stamps)
    assert STAMP_ORIGIN_NS % int(GAIT_CYCLE_S * 1e9) == 0
    ns = np.array(stamps) - STAMP_ORIGIN_NS
    assert ns.min() > 0 and ns.max() < 3 * GAIT_CYCLE_S * 1e9
    assert not np.any(ns % int(GAIT_CYCLE_S * 1e9) == 0)  # no sample on a boundary


# --------------------------------------------------------------------------- world


@pytest.mark.parametrize('terrain', TERRAINS)
def test_terrain_geometry_models(terrain):
    p = make_terrain_patch(terrain, 0.0, 0.0, 1.2, 1.2, np.random.default_rng(2))
    h = p.height
    base, cover, _ = TERRAIN_MODELS[terrain]
    if base == 'floor' and cover is None:
        assert abs(h.std() - 0.001) < 0.0003  # millimetre noise
    if base == 'blocks':
        assert 0.02 < np.ptp(h) < 0.2  # steps of several cm
    if base == 'slope':
        gx = np.gradient(h, p.res, axis=1)
        assert np.median(np.abs(gx)) == pytest.approx(math.tan(math.radians(8)), rel=0.05)
    if cover == 'turf':
        rough = np.abs(np.diff(h, axis=1)).mean()
        assert rough > 0.003  # grass-like scatter
    # Covering blocks smooths the steps.
    if base == 'blocks' and cover is not None:
        bare = make_terrain_patch(
            'wooden_blocks', 0.0, 0.0, 1.2, 1.2, np.random.default_rng(2)
        ).height
        assert np.abs(np.diff(h, axis=1)).max() < np.abs(np.diff(bare, axis=1)).max()


@settings(max_examples=60, deadline=None)
@given(st.floats(20, 80), st.floats(-20, 20), st.floats(-20, 30))
def test_lab_to_rgb_inverts_features_rgb_to_ab(L, a, b):
    from terrain_som.core.features import rgb_to_ab

    rgb = lab_to_rgb(np.array([L, a, b]))
    if rgb.min() == 0 or rgb.max() == 255:  # clipped: out of gamut
        return
    ab = rgb_to_ab(rgb.reshape(1, 3))[0]
    assert np.allclose(ab, [a, b], atol=1.5)


def test_world_layout_and_lookup():
    w = yard_world(0)
    lay = w.layout(0.1)
    assert lay.shape == (60, 80)
    assert set(np.unique(lay)) == set(range(len(TERRAINS)))
    for p in w.patches:
        r = int((0.5 * (p.y0 + p.y1)) / 0.1)
        c = int((0.5 * (p.x0 + p.x1)) / 0.1)
        assert lay[r, c] == terrain_index(p.terrain)
    assert w.terrain_at(-5.0, -5.0) == terrain_index('flat_floor')
    assert w.height_at(-5.0, -5.0) == 0.0


def test_build_world_rejects_patch_outside():
    with pytest.raises(ValueError, match='leaves the world'):
        build_world(
            [PatchSpec('turf_floor', 0.5, 0.5, 3.0, 1.0)], (0, 0, 2, 2), np.random.default_rng(0)
        )


# --------------------------------------------------------------------------- camera


def test_extrinsic_matches_feature_node_defaults():
    from pathlib import Path

    cfg = (Path(__file__).resolve().parents[1] / 'config' / 'terrain_som.yaml').read_text()
    vals = {}
    for line in cfg.splitlines():
        s = line.split('#')[0].strip()
        if s.startswith('camera_') and ':' in s:
            k, v = s.split(':')
            vals[k.strip()] = float(v)
    assert (vals['camera_x'], vals['camera_y'], vals['camera_z']) == pytest.approx(
        CAMERA_EXTRINSIC['xyz']
    )
    assert (vals['camera_roll'], vals['camera_pitch'], vals['camera_yaw']) == pytest.approx(
        CAMERA_EXTRINSIC['rpy']
    )
    # REP-103 optical: z forward and 40 deg down, x right (-y of base_link), y down-ish.
    r = rpy_to_matrix(*CAMERA_EXTRINSIC['rpy'])
    assert r[:, 2] == pytest.approx([math.cos(math.radians(40)), 0, -math.sin(math.radians(40))])
    assert r[:, 0] == pytest.approx([0, -1, 0], abs=1e-12)
    assert r[2, 1] < 0


def _flat_world():
    return build_world([], (-1.0, -2.0, 4.0, 2.0), np.random.default_rng(0))


def test_render_points_lie_on_the_height_field():
    w = yard_world(1)
    cam = CameraModel()
    base = np.array([3.0, 1.0, float(w.height_at(3.0, 1.0))])
    rpy = np.array([0.02, -0.01, 0.3])
    xyz, rgb = render(w, base, rpy, cam, np.random.default_rng(0))
    assert xyz.shape == (cam.height, cam.width, 3) and xyz.dtype == np.float32
    assert rgb.shape == (cam.height, cam.width, 3) and rgb.dtype == np.uint8
    valid = np.isfinite(xyz).all(-1)
    assert (np.isnan(xyz).all(-1) | valid).all()  # NaN in all of x, y, z or none
    assert valid.mean() > 0.9
    d = xyz[valid][:, 2]
    assert d.min() >= cam.min_range and d.max() <= cam.max_range
    o, r = camera_pose(base, rpy)
    pw = xyz[valid].astype(np.float64) @ r.T + o
    resid = pw[:, 2] - w.height_at(pw[:, 0], pw[:, 1])
    sd = cam.depth_noise_a + cam.depth_noise_b * d.astype(float) ** 2
    assert np.mean(np.abs(resid) < 4 * sd + 0.01) > 0.97
    assert (rgb[~valid] == 0).all()


def test_render_nan_exactly_where_no_return():
    w = _flat_world()
    cam = CameraModel(dropout=False, max_range=1.0)
    base = np.array([0.0, 0.0, 0.0])
    xyz, _ = render(w, base, np.zeros(3), cam, np.random.default_rng(0))
    o, r = camera_pose(base, np.zeros(3))
    rays = cam.rays().reshape(-1, 3) @ r.T
    # Flat floor at 0 (+- mm noise): analytic hit distance along each ray.
    t = np.where(rays[:, 2] < 0, -o[2] / np.minimum(rays[:, 2], -1e-12), np.inf)
    depth = t * cam.rays().reshape(-1, 3)[:, 2]
    nan = np.isnan(xyz[..., 0]).reshape(-1)
    clear = np.abs(depth - cam.max_range) > 0.02  # away from the range limit
    assert (nan[clear] == (depth[clear] > cam.max_range)).all()
    assert nan.any() and (~nan).any()
    # Looking up at the sky: no return anywhere.
    xyz, _ = render(w, base, np.array([0.0, -1.2, 0.0]), cam, np.random.default_rng(0))
    assert np.isnan(xyz).all()


def test_march_rays_hits_a_known_step():
    grid = np.zeros((100, 100))
    grid[:, 50:] = 0.1  # 10 cm step at x = 0.5 m
    o = np.array([0.0, 0.5, 0.3])
    d = np.array([[1.0, 0.0, -0.5], [1.0, 0.0, -0.1], [0.0, 0.0, 1.0]])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    t = march_rays(o, d, grid, 0.0, 0.0, 0.01, 0.0, 5.0, 0.005)
    p = o + t[:, None] * d
    # Steep ray: hits the vertical face of the step at x = 0.5, z = 0.3 - 0.5 * 0.5.
    assert p[0] == pytest.approx([0.5, 0.5, 0.05], abs=0.006)
    # Shallow ray: passes over the step, which ends at x = 1 m; hits the floor at x = 3 m.
    assert p[1] == pytest.approx([3.0, 0.5, 0.0], abs=0.006)
    assert np.isnan(t[2])  # looking up: no hit


def test_cloud_colours_follow_materials():
    from terrain_som.core.features import rgb_to_ab

    w = build_world(
        [PatchSpec('turf_floor', 0.0, -2.0, 4.0, 2.0)],
        (-1.0, -2.0, 4.0, 2.0),
        np.random.default_rng(0),
    )
    xyz, rgb = render(
        w, np.array([0.0, 0.0, 0.03]), np.zeros(3), CameraModel(), np.random.default_rng(1)
    )
    ok = np.isfinite(xyz[..., 0])
    ab = rgb_to_ab(rgb[ok]).mean(0)
    lab = MATERIALS['turf'].lab
    assert ab == pytest.approx(lab[1:], abs=4.0)


def test_cloud_message_is_valid():
    pytest.importorskip('rclpy')
    from terrain_som.ros.sim_messages import cloud_message
    from terrain_som.sim.records import CloudRecord

    w = yard_world(0)
    cam = CameraModel()
    xyz, rgb = render(w, np.array([1.0, 1.0, 0.0]), np.zeros(3), cam, np.random.default_rng(0))
    msg = cloud_message(CloudRecord(5, 'camera_color_optical_frame', xyz, rgb))
    assert msg.height == cam.height and msg.width == cam.width
    assert msg.point_step == 16 and msg.row_step == 16 * cam.width
    assert msg.row_step * msg.height == len(msg.data)
    assert [(f.name, f.offset, f.datatype) for f in msg.fields] == [
        ('x', 0, 7),
        ('y', 4, 7),
        ('z', 8, 7),
        ('rgb', 12, 7),
    ]
    arr = np.frombuffer(bytes(msg.data), dtype=np.float32).reshape(cam.height, cam.width, 4)
    np.testing.assert_array_equal(np.isnan(arr[..., :3]), np.isnan(xyz))
    packed = arr[..., 3].view(np.uint32)
    assert ((packed >> 16) & 0xFF == rgb[..., 0]).all()
    assert msg.is_dense == bool(np.isfinite(xyz).all())


# --------------------------------------------------------------------------- yard


def test_yard_route_covers_all_terrains():
    sim = generate_yard(0)  # planning only; nothing is rendered until iteration
    pure = {t: 0 for t in TERRAINS}
    for c in sim.cycles:
        if max(c.fractions.values()) == 1.0:
            pure[c.terrain] += 1
    assert len(sim.cycles) >= 150
    assert min(pure.values()) >= 8, pure
    assert sim.route.length > 25


def test_yard_demo_detour_is_clearly_cheaper():
    from terrain_som.core.planner import path_cost, plan

    lay = yard_world(0).layout(0.1)
    c1 = np.array([TABLE1[t].c1 for t in TERRAINS])[lay]
    s = (int(YARD_DEMO_START[1] / 0.1), int(YARD_DEMO_START[0] / 0.1))
    g = (int(YARD_DEMO_GOAL[1] / 0.1), int(YARD_DEMO_GOAL[0] / 0.1))
    assert s[0] == g[0]
    straight = np.array([(s[0], c) for c in range(s[1], g[1] + 1)])
    crossed = {TERRAINS[lay[r, c]] for r, c in straight}
    assert set(HARD_TERRAINS) <= crossed
    best = plan(c1, s, g)
    straight_cost = path_cost(c1, straight)
    assert best.cost < 0.93 * straight_cost
    on_hard = [TERRAINS[lay[r, c]] in HARD_TERRAINS for r, c in best.cells]
    assert not any(on_hard)


def _serialized(sim):
    from rclpy.serialization import serialize_message

    from terrain_som.ros.bag import canonical_cdr
    from terrain_som.ros.sim_messages import to_message

    return [
        (t, ns, canonical_cdr(topics.TYPES[t], serialize_message(to_message(r))))
        for t, ns, r in sim
    ]


def test_yard_seeds_reproduce():
    pytest.importorskip('rclpy')
    a = _serialized(generate_yard(4, duration_s=20))
    b = _serialized(generate_yard(4, duration_s=20))
    c = _serialized(generate_yard(5, duration_s=20))
    assert a == b
    assert len(a) == len(c) and a != c
    topics_seen = {t for t, _, _ in a}
    assert topics_seen == {
        topics.absolute(topics.CAMERA_POINTS),
        topics.absolute(topics.IMU),
        topics.absolute(topics.ODOM),
        topics.absolute(topics.BATTERY),
    }


def test_yard_short_bag_roundtrip(tmp_path):
    pytest.importorskip('rclpy')
    from pathlib import Path

    from rosbags.highlevel import AnyReader

    from terrain_som.cli.simulate import main
    from terrain_som.ros.bag import bag_info, deserialize

    out = tmp_path / 'yard'
    assert (
        main(['yard', '--out', str(out), '--seed', '2', '--duration', '60', '--no-progress']) == 0
    )
    info = bag_info(out)
    dur = 60.0
    assert info['topics'][topics.absolute(topics.IMU)]['count'] == dur * 100
    assert info['topics'][topics.absolute(topics.ODOM)]['count'] == dur * 50
    assert info['topics'][topics.absolute(topics.BATTERY)]['count'] == dur * 10
    assert info['topics'][topics.absolute(topics.CAMERA_POINTS)]['count'] == dur * 0.2
    for t in info['topics'].values():
        assert 'best_effort' in t['qos'] and 'volatile' in t['qos']
    n = 0
    with AnyReader([Path(out)]) as reader:
        for conn, _ts, raw in reader.messages():
            msg = deserialize(conn.msgtype, raw)
            assert type(msg).__name__ == conn.msgtype.split('/')[-1]
            n += 1
    assert n == info['message_count']
    meta = (out / 'metadata.yaml').read_text()
    assert 'version: 9' in meta
    truth = json.loads((out / 'ground_truth.json').read_text())
    assert truth['sim_version'] == SIM_VERSION and truth['seed'] == 2
    assert np.array(truth['layout']['labels']).shape == (60, 80)
    assert len(truth['cycles']) == 6
    assert truth['demo']['start'] == list(YARD_DEMO_START)
    assert truth['cost_model']['terrains']['flat_floor']['mean'] == pytest.approx(
        TABLE1['flat_floor'].mean.tolist()
    )


def test_yard_route_is_smooth():
    r = yard_route()
    step = np.linalg.norm(np.diff(r.xy, axis=0), axis=1)
    assert step.max() < 0.02
    assert np.abs(np.diff(r.heading)).max() < 0.2


# --------------------------------------------------------------------------- trails, zigzag


def test_trails_small_dataset_and_files(tmp_path):
    ds = generate_trails(3, n_trail=70, n_test=84, n_test_labelled=21)
    assert ds.T.shape == (70, 8) and ds.G.shape == (84, 8)
    assert np.bincount(ds.T_labels, minlength=7).tolist() == [10] * 7
    assert (ds.G_labels >= 0).sum() == 21
    lab = ds.G_labels >= 0
    assert (ds.G_labels[lab] == ds.G_true[lab]).all()
    assert np.isfinite(ds.T).all()
    # Appearance separates turf (green: a* < 0) from black fabric and wood.
    a1 = {t: ds.T[ds.T_labels == terrain_index(t), 3].mean() for t in TERRAINS}
    assert a1['turf_floor'] < -20 and a1['wooden_blocks'] > 3
    np.testing.assert_allclose(ds.T[:, :3].sum(1), 1.0, atol=1e-9)
    save_trails(tmp_path, ds)
    for src in (tmp_path, tmp_path / 'trails.npz'):
        back = load_trails(src)
        np.testing.assert_allclose(back.T, ds.T, rtol=1e-15)
        np.testing.assert_array_equal(back.G_labels, ds.G_labels)
        np.testing.assert_array_equal(back.G_true, ds.G_true)
    (tmp_path / 'trails.npz').unlink()
    back = load_trails(tmp_path)  # CSV only
    np.testing.assert_array_equal(back.G, ds.G)
    header = (tmp_path / 'G.csv').read_text().splitlines()[0]
    assert header == ','.join(DATASET_COLUMNS)


def test_trails_paper_counts_are_default():
    import inspect

    sig = inspect.signature(generate_trails)
    assert sig.parameters['n_trail'].default == 2177
    assert sig.parameters['n_test'].default == 4355
    assert sig.parameters['n_test_labelled'].default == 1153


def test_zigzag_grid():
    ds = generate_trails(1, n_trail=35, n_test=7, n_test_labelled=0)
    zz = generate_zigzag(1, ds, n_grids=3)
    terr = zz['terrain']
    assert terr.shape == ZIGZAG_SHAPE == (30, 380)
    assert zz['descriptors'].shape == (3, 30, 380, 8)
    assert set(np.unique(terr)) == {
        terrain_index(t)
        for t in (
            'flat_floor',
            'black_fabric_floor',
            'wooden_slope',
            'wooden_blocks',
            'black_fabric_blocks',
        )
    }
    assert (terr[0:20, 20:160] == terrain_index('black_fabric_floor')).all()
    # Every cell's descriptor comes from T_all of the cell's terrain.
    pool = {k: {tuple(np.float32(r)) for r in ds.T[ds.T_labels == k]} for k in range(7)}
    d = zz['descriptors'][2]
    for r, c in [(0, 0), (5, 100), (25, 200), (3, 300), (29, 379), (15, 170)]:
        assert tuple(d[r, c]) in pool[int(terr[r, c])]
    assert not np.array_equal(zz['descriptors'][0], zz['descriptors'][1])
    assert np.array_equal(zigzag_terrain(), terr)


def test_odometry_drift_is_optional():
    from terrain_som.sim.robot import RobotModel

    clean = [
        r
        for _t, _n, r in generate_terrain_walk('flat_floor', 6, seed=2)
        if isinstance(r, OdomRecord)
    ]
    drift = [
        r
        for _t, _n, r in generate_terrain_walk(
            'flat_floor', 6, seed=2, robot=RobotModel(odom_drift=True, drift_heading_rate=0.01)
        )
        if isinstance(r, OdomRecord)
    ]
    assert len(clean) == len(drift)
    assert all(abs(r.position[1] - 0.5) < 1e-9 for r in clean)  # straight route at y=0.5
    assert max(abs(r.position[1] - 0.5) for r in drift) > 1e-3
    assert [r.linear_x for r in clean] == [r.linear_x for r in drift]  # twist is not drifted
