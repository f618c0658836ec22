"""Walks far from the odom origin: features, a costmap and a path wherever the robot is.

- the five nodes on one LocalBus over a 62 m walk of the simulator's ``long_walk``
  scenario (odometry 10 Hz, clouds in the camera frame 0.5 Hz, one gait cycle's costs
  every 10 s): features, the learner's pairing, the costmap, the terrain types and the
  planner all work 60 m away, and the costmap's origin moved by whole cells only;
- the cores over 500 m (``terrain_som bench walk``): the same at the end of the walk, with
  the memory of the grids fixed by the window.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from terrain_som.ros import topics

pytestmark = pytest.mark.slow


def test_500_m_walk_keeps_memory_fixed_and_ends_with_features_costmap_and_path():
    from terrain_som.apps.bench.walk import run_walk

    r = run_walk(500.0, step=0.5, costmap_every=10, points=6000, progress=False)
    assert r.final_xy == pytest.approx((300.0, 200.0))
    assert r.grid_moves >= 40
    # the grid is where the robot is, by whole cells of the initial lattice
    ox, oy = r.grid_origin
    assert abs(ox + 20.0 - 300.0) < 20.0 and abs(oy + 20.0 - 200.0) < 20.0
    assert abs((ox + 20.0) / 0.1 - round((ox + 20.0) / 0.1)) < 1e-6
    assert r.grid_mb == pytest.approx(400 * 400 * 128 / 1e6)  # 20.48 MB, whatever the walk
    assert r.pairing_mb == pytest.approx(400 * 400 * 5 * 8 / 1e6)
    assert r.cells_with_features_end > 2000 and r.costmap_cells_end == r.cells_with_features_end
    assert r.cycles == 250 and r.cycles_with_descriptors == r.cycles
    assert r.descriptors_last_cycle == 20
    assert r.path_ok and 15 <= r.path_cells <= 30  # 2 m ahead at 0.1 m cells
    # what a map keeping every seen tile would hold instead
    assert r.seen_cells_total > 5 * r.cells_with_features_end
    assert r.tile_map_mb > r.grid_mb


def _messages(walk, rng, t0, speed=0.2, odom_hz=10.0, cloud_every=20, points=5000):
    """(bag time [s], topic, message) of the walk in time order (gait costs included)."""
    from nav_msgs.msg import Odometry

    from terrain_som.core.poses import quaternion_from_yaw
    from terrain_som.ros.conversions import seconds_to_stamp
    from terrain_som.ros.pointcloud import xyz_rgb_to_pointcloud2

    step = speed / odom_hz
    next_cycle = t0 + 10.0
    for i, p in enumerate(walk.poses(step)):
        t = t0 + p.s / speed
        if t >= next_cycle:
            from geometry_msgs.msg import Vector3Stamped

            m = Vector3Stamped()
            m.header.stamp = seconds_to_stamp(next_cycle)
            m.vector.x, m.vector.y, m.vector.z = walk.costs_at(p.x, p.y, rng)
            yield next_cycle, topics.GAIT_COSTS, m
            next_cycle += 10.0
        odom = Odometry()
        odom.header.stamp = seconds_to_stamp(t)
        odom.header.frame_id, odom.child_frame_id = 'odom', 'base_link'
        odom.pose.pose.position.x, odom.pose.pose.position.y = p.x, p.y
        q = quaternion_from_yaw(p.yaw)
        o = odom.pose.pose.orientation
        o.x, o.y, o.z, o.w = q
        odom.twist.twist.linear.x = speed
        yield t, topics.ODOM, odom
        if i % cloud_every == 0:
            xyz, rgb, _ = walk.cloud(p, rng, points)
            yield (
                t,
                topics.CAMERA_POINTS,
                xyz_rgb_to_pointcloud2(xyz, rgb, 'camera_optical', seconds_to_stamp(t)),
            )


def test_five_nodes_work_60_m_from_the_odom_origin(tmp_path):
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from rclpy.parameter import Parameter

    from terrain_som.core.descriptor import get_profile
    from terrain_som.ros.bus import LocalBus
    from terrain_som.ros.compose import destroy_nodes, node_classes
    from terrain_som.ros.conversions import (
        data_checksum,
        grid_info,
        image_to_array,
        multiarray_to_array,
        occupancy_grid_to_array,
    )
    from terrain_som.ros.params import default_descriptor
    from terrain_som.sim.long_walk import LongWalk

    overrides = {
        'learner_node': {
            'state_dir': str(tmp_path / 'state'),
            'min_samples': 60,
            'retrain_every': 120,
            'epochs': 40,
        },
        'feature_node': {'publish_rate': 1.0},
        'costmap_node': {'publish_rate': 1.0},
    }
    context = rclpy.Context()
    rclpy.init(context=context)
    bus = LocalBus()
    got: dict[str, list] = {t: [] for t in topics.OUTPUT_TOPICS}
    for t in got:
        bus.subscribe(t, got[t].append)
    nodes = {}
    try:
        for name, cls in node_classes().items():
            params = [Parameter(k, value=v) for k, v in overrides.get(name, {}).items()]
            nodes[name] = cls(bus=bus, context=context, parameter_overrides=params)
        walk = LongWalk(62.0, leg=62.0, tile=4.0, seed=3)
        rng = np.random.default_rng(5)
        t0 = 1.7e9
        origins = set()
        for t, topic, msg in _messages(walk, rng, t0):
            bus.tick(t)
            bus.dispatch(topic, msg)
            if topic == topics.GAIT_COSTS and got[topics.COSTMAP]:
                info = grid_info(got[topics.COSTMAP][-1])
                origins.add((info.origin_x, info.origin_y))
        learner = nodes['learner_node'].learner
        learner.wait_for_refit()
        nodes['learner_node'].publish_model()
        bus.flush()
        end = walk.pose(walk.length)
        goal = PoseStamped()
        goal.header.frame_id = 'odom'
        goal.pose.position.x, goal.pose.position.y = end.x - 1.0, end.y + 0.3
        goal.pose.orientation.w = 1.0
        bus.dispatch(topics.GOAL, goal)

        # features 60 m out
        fnode = nodes['feature_node']
        fs = fnode.map.grid.descriptors()
        assert fs.centres[:, 0].min() > 30.0 and fs.centres[:, 0].max() > 62.0
        assert fnode.map.grid.counters['moves'] >= 3
        # the learner paired cycles out there
        stamps, X = learner.trail()
        assert len(X) > 300 and stamps.max() > t0 + 290.0
        assert nodes['learner_node'].counters['descriptors.stored'] == len(X)
        # the costmap is there, its origin moved by whole cells of the initial lattice
        cm = got[topics.COSTMAP][-1]
        info = grid_info(cm)
        assert info.origin_x > 30.0 and (info.width, info.height) == (400, 400)
        origins.add((info.origin_x, info.origin_y))
        o = (np.array(sorted(origins)) + 20.0) / 0.1
        np.testing.assert_allclose(o, np.rint(o), atol=1e-6)
        assert len(origins) >= 3
        values = occupancy_grid_to_array(cm)
        assert (values >= 0).sum() > 2000 and values.max() <= 99  # all walkable
        # terrain types on the same grid, and the U-matrix
        tt = got[topics.TERRAIN_TYPES][-1]
        assert grid_info(tt) == info
        types = occupancy_grid_to_array(tt)
        np.testing.assert_array_equal(types >= 0, values >= 0)
        assert len(set(types[types >= 0].tolist())) >= 2
        um = image_to_array(got[topics.UMATRIX][-1])
        assert um.shape == (10, 10) and np.all(um >= 0) and um.max() > 0
        ut = image_to_array(got[topics.UMATRIX_TYPES][-1])
        # every cell's type is a prototype's (a type whose prototypes are nobody's nearest
        # on the features of the cells in view need not be on the map)
        assert set(np.unique(types[types >= 0])) <= set(np.unique(ut))
        legend = got[topics.TERRAIN_TYPES_LEGEND][-1]
        texts = [m.text for m in legend.markers if m.ns == 'legend_text']
        assert len(texts) == len(set(ut.ravel().tolist())) and all(' W (' in s for s in texts)
        # the model message and its description belong together
        model, desc = got[topics.MODEL][-1], json.loads(got[topics.MODEL_INFO][-1].data)
        assert desc['checksum'] == data_checksum(model)
        assert [d.label for d in model.layout.dim] == list(topics.MODEL_DIM_LABELS)
        prof = get_profile(default_descriptor())  # the nodes' default profile
        assert multiarray_to_array(model).shape == (10, 10, prof.dim)
        assert desc['fields'] == list(prof.fields)
        assert desc['samples'] == len(X) and desc['format'] == topics.MODEL_INFO_FORMAT
        assert desc['terrain_types']['prototype_types'] == ut.ravel().tolist()
        # and a path there, from the robot to the goal
        path = got[topics.PATH][-1]
        assert len(path.poses) > 5
        last = path.poses[-1].pose.position
        assert math.hypot(last.x - goal.pose.position.x, last.y - goal.pose.position.y) < 0.1
        first = path.poses[0].pose.position
        assert math.hypot(first.x - end.x, first.y - end.y) < 0.1
    finally:
        destroy_nodes(list(nodes.values()))
        rclpy.shutdown(context=context)


def test_a_16_5_w_terrain_is_walkable_for_the_nodes_and_for_nav2():
    """A model whose terrain costs 16.5 W (above cost_max 15 W): published as 99, not 100,
    and the planner goes across it; novelty_policy lethal is what makes 100."""
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Odometry
    from rclpy.parameter import Parameter

    from terrain_som.core.descriptor import FEATURE_CLOUD_DTYPE
    from terrain_som.ros.bus import LocalBus
    from terrain_som.ros.conversions import array_to_multiarray, occupancy_grid_to_array
    from terrain_som.ros.nodes.costmap_node import CostmapNode
    from terrain_som.ros.nodes.planner_node import PlannerNode
    from terrain_som.ros.pointcloud import array_to_pointcloud2

    c = (np.arange(30) + 0.5) * 0.1
    x, y = np.meshgrid(c, c)
    arr = np.zeros(x.size, FEATURE_CLOUD_DTYPE)
    arr['x'], arr['y'], arr['s2'], arr['count'] = x.ravel(), y.ravel(), 0.9, 50
    arr['a1'] = np.where(arr['x'] > 1.0, 30.0, 0.0)  # x > 1 m: a terrain the SOM never saw
    protos = np.zeros((1, 2, 8), np.float32)
    protos[0, :, 1] = 0.9
    protos[0, 1, 3] = 1.0
    protos[..., 5] = 16.5
    for threshold, policy, expect in ((0.0, 'unknown', {99}), (5.0, 'lethal', {99, 100})):
        context = rclpy.Context()
        rclpy.init(context=context)
        bus = LocalBus()
        costmaps, paths = [], []
        bus.subscribe(topics.COSTMAP, costmaps.append)
        bus.subscribe(topics.PATH, paths.append)
        kw = dict(bus=bus, context=context)
        over = [
            Parameter('novelty_threshold', value=threshold),  # 0: novelty off
            Parameter('novelty_policy', value=policy),
            Parameter('descriptor', value='paper'),  # the hand-made d_sa cells and model
        ]
        nodes = [CostmapNode(parameter_overrides=over, **kw), PlannerNode(**kw)]
        try:
            bus.dispatch(topics.MODEL, array_to_multiarray(protos, ['rows', 'cols', 'dim']))
            bus.dispatch(topics.FEATURES, array_to_pointcloud2(arr, frame_id='odom'))
            odom = Odometry()
            odom.pose.pose.position.x, odom.pose.pose.position.y = 0.05, 1.5
            bus.dispatch(topics.ODOM, odom)
            nodes[0].update()
            values = occupancy_grid_to_array(costmaps[-1])
            assert set(np.unique(values[values >= 0]).tolist()) == expect
            novel = values[values >= 0].reshape(30, 30)[:, 10:]  # all 900 cells known
            assert set(np.unique(novel).tolist()) == ({100} if policy == 'lethal' else {99})
            goal = PoseStamped()
            goal.header.frame_id = 'odom'
            goal.pose.position.x, goal.pose.position.y = 2.95, 1.5
            bus.dispatch(topics.GOAL, goal)
            # walkable 16.5 W: a path across; lethal novel terrain: no path into it
            assert (len(paths[-1].poses) > 0) == (policy == 'unknown')
        finally:
            for n in nodes:
                n.destroy_node()
            rclpy.shutdown(context=context)
