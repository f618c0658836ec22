"""The mission end to end on simulator data.

- feature_node + proprioception_node in one process with an executor, fed a simulated
  yard bag over DDS: gait costs equal the simulator's per-cycle truth, cell features
  match each terrain's appearance and shape;
- all five nodes learning the whole yard (the demo pipeline, in-process): the costmap
  ranks the hard terrains first, the path detours around them and costs within 2 % of the
  true optimum; stopping and restarting the learner loses nothing.
"""

import json
from pathlib import Path

import numpy as np
import pytest
from geometry_msgs.msg import Vector3Stamped
from rosgraph import RosGraph, feed_bag
from sensor_msgs.msg import PointCloud2

from terrain_som.core.features import cloud as feature_cloud
from terrain_som.core.table1 import HARD_TERRAINS, TERRAINS
from terrain_som.ros import topics
from terrain_som.ros.nodes.feature_node import FeatureNode
from terrain_som.ros.nodes.proprioception_node import ProprioceptionNode
from terrain_som.ros.params import grid_geometry
from terrain_som.ros.pointcloud import pointcloud2_to_array
from terrain_som.sim.world import MATERIALS, TERRAIN_MODELS

ROOT = Path(__file__).resolve().parent.parent
# the module fixtures replay the yard bag through the five nodes (~4 min each here)
pytestmark = [pytest.mark.ros, pytest.mark.timeout(900)]


@pytest.fixture(scope='session')
def short_yard(tmp_path_factory):
    from terrain_som.ros.simulate import write_yard_bag

    bag = tmp_path_factory.mktemp('bags') / 'yard_short'
    write_yard_bag(bag, seed=0, duration_s=150.0)
    return bag


def interior_cells(truth, geometry, margin=0.15):
    """Map (row, col) of cells at least ``margin`` inside a patch -> terrain name."""
    out = {}
    for p in truth['patches']:
        x0, y0, x1, y1 = (p[k] for k in ('x0', 'y0', 'x1', 'y1'))
        xs = np.arange(x0 + margin, x1 - margin, geometry.resolution / 2)
        ys = np.arange(y0 + margin, y1 - margin, geometry.resolution / 2)
        X, Y = np.meshgrid(xs, ys)
        r, c, ok = geometry.cell_of(X.ravel(), Y.ravel())
        for rr, cc in zip(r[ok], c[ok]):
            out[(int(rr), int(cc))] = p['terrain']
    return out


def test_perception_nodes_turn_simulator_streams_into_true_costs_and_features(short_yard):
    truth = json.loads((short_yard / 'ground_truth.json').read_text())
    with RosGraph({FeatureNode: {'publish_rate': 5.0}, ProprioceptionNode: {}}) as g:
        fnode, pnode = g.node(FeatureNode), g.node(ProprioceptionNode)
        costs = g.collect(Vector3Stamped, topics.GAIT_COSTS, topics.reliable_qos(100))
        feats = g.collect(PointCloud2, topics.FEATURES, topics.reliable_qos(5))
        g.wait_matched_publishers(topics.GAIT_COSTS)
        g.wait_matched_publishers(topics.FEATURES)
        sent = feed_bag(
            g,
            short_yard,
            {
                topics.absolute(topics.CAMERA_POINTS): (fnode, 'cloud.received'),
                topics.absolute(topics.ODOM): (pnode, 'odom.received'),
                topics.absolute(topics.IMU): (pnode, 'imu.received'),
                topics.absolute(topics.BATTERY): (pnode, 'battery.received'),
            },
        )
        assert sent[topics.absolute(topics.CAMERA_POINTS)] >= 25
        end_ns = truth['stamp_origin_ns'] + int(truth['duration_s'] * 1e9)
        complete = [c for c in truth['cycles'] if c['end_ns'] < end_ns]
        g.wait_for(lambda: len(costs) >= len(complete), 60, f'{len(complete)} gait cycles')
        g.wait_for(
            lambda: (
                fnode.counters['cloud.integrated']
                >= sent[topics.absolute(topics.CAMERA_POINTS)] - fnode.counters['cloud.unplaced']
            ),
            30,
            'clouds integrated',
        )
        g.wait_for(lambda: not fnode.map.dirty, 30, 'the last cloud published')
        n_cells = int(np.sum(fnode.map.grid.descriptors().complete))
        g.wait_for(
            lambda: feats and feats[-1].width * feats[-1].height == n_cells,
            30,
            f'a features cloud with all {n_cells} cells',
        )
        got = {
            m.header.stamp.sec * 10**9 + m.header.stamp.nanosec: (
                m.vector.x,
                m.vector.y,
                m.vector.z,
            )
            for m in costs
        }
        assert len(got) == len(complete) >= 12
        for c in complete:
            np.testing.assert_allclose(got[c['end_ns']], c['targets'], rtol=1e-6)
        geometry = grid_geometry(fnode.params)
        cells = feature_cloud.from_array(pointcloud2_to_array(feats[-1]), geometry)
    where = interior_cells(truth, geometry)
    by_terrain: dict[str, list] = {}
    for (r, c), d in zip(map(tuple, cells.indices), cells.d_sa):
        by_terrain.setdefault(where.get((int(r), int(c)), None), []).append(d)
    seen = {t: np.array(v) for t, v in by_terrain.items() if t is not None and len(v) >= 20}
    assert len(seen) >= 2, f'terrains seen: {sorted(seen)}'
    for t, d in seen.items():
        lab = MATERIALS[TERRAIN_MODELS[t][2]].lab
        med = np.median(d[:, 3:], axis=0)
        assert abs(med[0] - lab[1]) < 3.0 and abs(med[1] - lab[2]) < 3.0, (t, med, lab)


@pytest.fixture(scope='session')
def yard_demo(tmp_path_factory):
    """The demo pipeline on the full yard bag (cached under data/ like `make demo`)."""
    from terrain_som.apps.demo import run_demo, yard_bag

    bag = yard_bag(ROOT / 'data')
    out = tmp_path_factory.mktemp('demo')
    return run_demo(out, bag, progress=False), out


def test_costmap_ranks_the_hard_terrains_first(yard_demo):
    result, _ = yard_demo
    predicted = {t: v for t, (v, n) in result.per_terrain.items() if n > 50}
    assert set(predicted) == set(TERRAINS)  # every terrain was seen and predicted
    ranked = sorted(predicted, key=predicted.get, reverse=True)
    assert set(ranked[:2]) == set(HARD_TERRAINS), ranked
    # and well above the floor's (Table 1: +2.6 W and +2.7 W)
    for t in HARD_TERRAINS:
        assert predicted[t] - predicted['flat_floor'] > 0.5, (t, predicted)


def test_path_detours_and_costs_within_two_percent_of_the_optimum(yard_demo):
    result, out = yard_demo
    assert result.samples > 1000 and result.cycles >= 150
    assert result.hard_cells_on_straight > 100  # the straight line crosses hard ground
    # the planned path goes around the hard patches (it may clip a corner cell or two)
    assert result.hard_cells_on_path <= 0.05 * result.hard_cells_on_straight
    assert -1e-9 <= result.delta_percent < 2.0, result.delta_percent  # (0 up to rounding)
    for name in ('costmap.png', 'terrain_types.png', 'umatrix.png', 'learning.png'):
        assert (out / name).stat().st_size > 10_000
    assert result.lethal_cells == 0  # no walkable cell of the yard is Nav2's LETHAL 100


def test_default_profile_meets_the_yard_targets(yard_demo):
    """Issue 18's targets for the nodes' default profile on the yard: every terrain's mean
    predicted c1 within 0.4 W of Table 1 over its interior cells (a cell on a boundary
    holds two surfaces), the seven terrains ranked as Table 1 ranks them (Spearman >= 0.9)
    and the planned path within 1 % of the true optimum, and the online model's path
    within 1 % of a batch model's."""
    from scipy.stats import spearmanr

    from terrain_som.core.table1 import TABLE1

    result, _ = yard_demo
    true = np.array([TABLE1[t].c1 for t in TERRAINS])
    inner = np.array([result.per_terrain_interior[t][0] for t in TERRAINS])
    assert all(result.per_terrain_interior[t][1] > 100 for t in TERRAINS)
    assert np.max(np.abs(inner - true)) <= 0.4, dict(zip(TERRAINS, inner.round(2)))
    seen = np.array([result.per_terrain[t][0] for t in TERRAINS])
    assert spearmanr(seen, true).statistic >= 0.9 - 1e-9, dict(zip(TERRAINS, seen.round(2)))
    assert result.delta_percent <= 1.0, result.delta_percent
    assert abs(result.online_vs_batch_percent) <= 1.0, result.online_vs_batch_percent


def test_terrain_types_one_per_material_with_stable_numbers(yard_demo):
    """/terrain_som/terrain_types on the yard (default profile): each terrain has one
    dominant type, one type per material with the black fabric apart from the grey floor
    (its lightness), and a terrain's number settles once its cluster has formed."""
    from terrain_som.sim.world import TERRAIN_MODELS

    result, _ = yard_demo
    history = result.types_by_refit
    assert len(history) >= 10  # one type map per refit point, at least
    final = history[-1][1]
    assert set(final) == set(TERRAINS)
    for t, (_, share, cells) in final.items():
        assert share >= 0.9 and cells > 100, (t, share, cells)
    by_material: dict[str, set] = {}
    for t, (n, _, _) in final.items():
        by_material.setdefault(TERRAIN_MODELS[t][2], set()).add(n)
    assert all(len(v) == 1 for v in by_material.values()), by_material
    assert len({v.pop() for v in by_material.values()}) == len(by_material) >= 4
    for t in TERRAINS:
        seq = [s[t][0] for _, s in history if t in s]
        assert len(seq) >= 5, (t, seq)
        # a terrain first shares a cluster (a mixed one: fabric on blocks) until enough
        # of it was walked for one of its own; then its number stays
        changes = sum(a != b for a, b in zip(seq[:-1], seq[1:]))
        assert changes <= 3 and len(set(seq[-5:])) == 1, (t, seq)


def test_learner_restart_loses_no_descriptor(short_yard, tmp_path):
    """Stop the learner (and the graph) mid-bag, start again on the same state dir."""
    import rclpy
    from rclpy.parameter import Parameter
    from rclpy.serialization import deserialize_message

    from terrain_som.ros.bag import iter_bag, message_class
    from terrain_som.ros.bus import LocalBus
    from terrain_som.ros.compose import destroy_nodes, node_classes

    state = tmp_path / 'state'
    messages = [
        m
        for m in iter_bag(str(short_yard))
        if m.topic in set(map(topics.absolute, topics.INPUT_TOPICS))
    ]
    half = len(messages) // 2

    def run(part):
        context = rclpy.Context()
        rclpy.init(context=context)
        bus = LocalBus()
        nodes = {
            name: cls(
                bus=bus,
                context=context,
                parameter_overrides=[Parameter('state_dir', value=str(state))]
                if name == 'learner_node'
                else [],
            )
            for name, cls in node_classes().items()
        }
        learner = nodes['learner_node'].learner
        before = (learner.n_samples, learner.model.n_samples_seen_ if learner.model else 0)
        for m in part:
            bus.tick(m.stamp_ns * 1e-9)
            bus.dispatch(m.topic, deserialize_message(m.rawdata, message_class(m.msgtype)))
        learner.wait_for_refit()
        after = (learner.n_samples, learner.model.n_samples_seen_)
        destroy_nodes(list(nodes.values()))
        rclpy.shutdown(context=context)
        return before, after

    (_, stopped) = run(messages[:half])
    (restarted, final) = run(messages[half:])
    assert stopped[0] > 0
    assert restarted == stopped  # every stored descriptor is back, model continues
    assert final[0] > stopped[0] and final[1] > stopped[1]  # and learning went on


def test_extended_profile_through_the_nodes(short_yard, tmp_path):
    """descriptor: extended in the feature, learner and costmap nodes: the features carry
    L*, roughness and inclination, the learner learns 11-D descriptors with a scaler that
    travels in model_info, and the costmap predicts every seen terrain from them."""
    from terrain_som.apps.demo import run_demo
    from terrain_som.core.descriptor import get_profile
    from terrain_som.core.learning.trail import TrailStore

    result = run_demo(tmp_path, short_yard, progress=False, descriptor='extended')
    prof = get_profile('extended')
    with TrailStore(tmp_path / 'state' / 'trail.bin', prof.dim) as trail:
        _, T = trail.load()
    assert T.shape[1] == 11 and len(T) == result.samples > 100
    lum = T[:, prof.feature_fields.index('l1')]
    assert np.all((lum > 0) & (lum < 100)), (lum.min(), lum.max())  # CIELAB L*
    info = json.loads((tmp_path / 'state' / 'learner.json').read_text())
    assert 'extended' in json.dumps(info)
    seen = {t: v for t, (v, n) in result.per_terrain.items() if n > 20}
    assert len(seen) >= 2 and all(8.0 < v < 16.0 for v in seen.values()), seen


@pytest.fixture(scope='session')
def mats_demo(tmp_path_factory):
    """The demo pipeline (default profile) on the lightness world's bag."""
    from terrain_som.apps.demo import run_demo
    from terrain_som.ros.simulate import write_scenario_bag
    from terrain_som.sim.scenarios import generate_mats

    bag = tmp_path_factory.mktemp('bags') / 'mats'
    write_scenario_bag(bag, generate_mats(0))
    out = tmp_path_factory.mktemp('mats_demo')
    return run_demo(out, bag, progress=False), out


def test_default_profile_tells_the_dark_mat_from_the_floor_through_the_nodes(mats_demo):
    """Issue 18's lightness target through the five nodes: with the default profile the
    dark mat (13.2 W) is predicted at least 1.5 W above the light floor (10.6 W), which
    the paper's a*, b* cannot see, and the path goes round it."""
    result, out = mats_demo
    assert result.scenario == 'mats'
    mat, n_mat = result.per_terrain['black_fabric_floor']
    floor, n_floor = result.per_terrain['flat_floor']
    assert n_mat > 100 and n_floor > 1000
    assert mat - floor >= 1.5, (mat, floor)
    assert result.hard_cells_on_straight > 100  # the straight line crosses the mat
    assert result.hard_cells_on_path <= 0.05 * result.hard_cells_on_straight
    assert -1e-9 <= result.delta_percent <= 1.0, result.delta_percent
    from terrain_som.apps.demo import summary_markdown

    text = summary_markdown(result)
    assert text.startswith('# terrain_som demo: the simulated mats')
    assert 'wooden blocks' not in text  # only the world's terrains are listed
    assert (out / 'costmap.png').stat().st_size > 10_000
