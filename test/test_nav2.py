"""Nav2 reads the costmap as this suite means it; the Nav2 and RViz files name our topics.

Nav2 is not installed here: the parameter files are tested by parsing them and by Nav2's
value mapping, re-implemented below from its source (navigation2, jazzy 1.3.x):

- ``StaticLayer::interpretValue`` (nav2_costmap_2d/plugins/static_layer.cpp): the int8
  value read as uint8; unknown_cost_value -> NO_INFORMATION (track_unknown_space) or
  FREE; >= lethal_cost_threshold -> LETHAL; trinary -> FREE; else
  (unsigned char)(v / lethal * 254);
- ``CostmapFilter::getMaskCost`` (plugins/costmap_filters/costmap_filter.cpp): -1 ->
  NO_INFORMATION, else round(v * 254 / 100); KeepoutFilter skips NO_INFORMATION mask
  cells and otherwise raises the master cell to the mask cost (max).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from terrain_som.core.costmap import CostScale
from terrain_som.ros import params, topics

ROOT = Path(__file__).resolve().parent.parent
FREE, INSCRIBED, LETHAL, NO_INFORMATION = 0, 253, 254, 255


def static_layer_cost(v: int, lethal: int, trinary: bool, track_unknown: bool, unknown=255):
    """Nav2 Jazzy StaticLayer::interpretValue of one OccupancyGrid value."""
    value = int(np.int8(v).view(np.uint8))
    lethal = max(min(lethal, 100), 0)
    if track_unknown and value == unknown:
        return NO_INFORMATION
    if not track_unknown and value == unknown:
        return FREE
    if value >= lethal:
        return LETHAL
    if trinary:
        return FREE
    return int(value / lethal * LETHAL)  # double -> unsigned char truncates


def keepout_cost(v: int) -> int:
    """Nav2 Jazzy CostmapFilter::getMaskCost of one mask value."""
    if v == -1:
        return NO_INFORMATION
    return int(math.floor(v * 254 / 100 + 0.5))  # std::round of a positive double


def keepout_merge(master: int, v: int, override_lethal: bool = False) -> int:
    """KeepoutFilter::process for one cell (no lethal override)."""
    data = keepout_cost(v)
    if data == NO_INFORMATION:
        return master
    if data > master or master == NO_INFORMATION:
        return data
    return master


def load(name: str) -> dict:
    return yaml.safe_load((ROOT / 'config' / name).read_text())


def test_value_mappings_match_the_nav2_source_by_hand():
    # values quoted in /tmp/research/nav2.md from the Jazzy source
    assert [static_layer_cost(v, 100, False, True) for v in (0, 1, 10, 50, 98, 99, 100)] == [
        0,
        2,
        25,
        127,
        248,
        251,
        254,
    ]
    assert static_layer_cost(-1, 100, False, True) == NO_INFORMATION
    assert static_layer_cost(-1, 100, False, False) == FREE
    assert static_layer_cost(-2, 100, False, True) == LETHAL  # any other negative
    assert static_layer_cost(50, 100, True, True) == FREE  # trinary default loses grades
    assert [keepout_cost(v) for v in (1, 50, 98, 99, 100)] == [3, 127, 249, 251, 254]


@settings(max_examples=300, deadline=None)
@given(st.floats(-1e4, 1e4, allow_nan=False))
def test_no_walkable_cost_reaches_inscribed_or_lethal_in_nav2(cost):
    """Any walkable predicted cost, even far above cost_max (16.5 W), stays below 253."""
    local = load('nav2_local_costmap.yaml')['local_costmap']['local_costmap']['ros__parameters']
    v = int(CostScale().to_occupancy(np.array([cost]))[0])
    assert 0 <= v <= 99
    s = static_layer_cost(
        v,
        local['lethal_cost_threshold'],
        local['trinary_costmap'],
        local['track_unknown_space'],
        local['unknown_cost_value'],
    )
    assert s <= 251 < INSCRIBED
    assert keepout_cost(v) <= 251 < INSCRIBED


def test_impassable_and_unknown_cells_in_both_setups():
    local = load('nav2_local_costmap.yaml')['local_costmap']['local_costmap']['ros__parameters']
    args = (local['lethal_cost_threshold'], local['trinary_costmap'], local['track_unknown_space'])
    v_lethal, v_unknown = CostScale().to_occupancy(np.array([np.inf, np.nan])).tolist()
    assert (v_lethal, v_unknown) == (100, -1)
    assert static_layer_cost(v_lethal, *args) == LETHAL
    assert static_layer_cost(v_unknown, *args) == FREE  # local: unseen terrain is free
    assert keepout_cost(v_lethal) == LETHAL
    # global: unknown leaves the master as it is; terrain only raises costs
    assert keepout_merge(100, v_unknown) == 100
    assert keepout_merge(NO_INFORMATION, v_unknown) == NO_INFORMATION
    assert keepout_merge(30, 50) == 127 and keepout_merge(200, 50) == 200
    assert keepout_merge(NO_INFORMATION, 0) == FREE


def test_local_costmap_file_reads_the_published_costmap():
    doc = load('nav2_local_costmap.yaml')
    p = doc['local_costmap']['local_costmap']['ros__parameters']
    defaults = params.load_defaults('costmap_node')
    assert p['rolling_window'] is True and p['trinary_costmap'] is False
    assert p['global_frame'] == defaults['map_frame']
    assert p['resolution'] == defaults['resolution']
    assert p['plugins'][0] == 'terrain_layer'  # first: StaticLayer overwrites what is below
    for name in p['plugins']:
        assert 'plugin' in p[name], name
    layer = p['terrain_layer']
    assert layer['plugin'] == 'nav2_costmap_2d::StaticLayer'
    assert (
        layer['map_topic'] == topics.absolute(topics.COSTMAP)
        and topics.COSTMAP in topics.OUTPUT_TOPICS
    )
    assert layer['map_subscribe_transient_local'] is True
    assert topics.COSTMAP in topics.LATCHED_TOPICS  # QoS-compatible with that subscription
    assert layer['subscribe_to_updates'] is False  # our origin moves
    # the window fits in the rolling grid with the robot at least recentre_margin inside
    assert isinstance(p['width'], int) and isinstance(p['height'], int)
    assert max(p['width'], p['height']) / 2 < defaults['recentre_margin']


def test_global_keepout_file_announces_the_published_costmap():
    doc = load('nav2_global_keepout.yaml')
    p = doc['global_costmap']['global_costmap']['ros__parameters']
    assert p['filters'] == ['terrain_filter']
    f = p['terrain_filter']
    assert f['plugin'] == 'nav2_costmap_2d::KeepoutFilter'
    info = doc['terrain_costmap_filter_info_server']['ros__parameters']
    assert info['filter_info_topic'] == f['filter_info_topic'] == topics.NAV2_FILTER_INFO
    assert info['mask_topic'] == topics.absolute(topics.COSTMAP)
    assert (info['type'], info['base'], info['multiplier']) == (0, 0.0, 1.0)
    manager = doc['lifecycle_manager_terrain_filters']['ros__parameters']
    assert manager['node_names'] == ['terrain_costmap_filter_info_server']
    assert manager['autostart'] is True
    for name in p['plugins']:
        assert 'plugin' in p[name], name
    assert 'terrain' not in ''.join(p['plugins'])  # no second StaticLayer in the global map


@pytest.mark.parametrize('name', ['nav2_local_costmap.yaml', 'nav2_global_keepout.yaml'])
def test_nav2_files_are_installed_and_are_not_terrain_som_params(name):
    setup = (ROOT / 'setup.py').read_text()
    assert "glob('config/*.yaml')" in setup  # installed beside terrain_som.yaml
    doc = load(name)
    assert not set(doc) & set(params.SPECS) and '/**' not in doc


def test_rviz_config_shows_costmap_types_path_and_robot():
    doc = yaml.safe_load((ROOT / 'rviz' / 'terrain_som.rviz').read_text())
    displays = doc['Visualization Manager']['Displays']
    shown = {d['Topic']['Value']: d['Class'] for d in displays if 'Topic' in d}
    expect = {
        topics.COSTMAP: 'rviz_default_plugins/Map',
        topics.TERRAIN_TYPES: 'rviz_default_plugins/Map',
        topics.TERRAIN_TYPES_LEGEND: 'rviz_default_plugins/MarkerArray',
        topics.PATH: 'rviz_default_plugins/Path',
        topics.ODOM: 'rviz_default_plugins/Odometry',
        topics.UMATRIX: 'rviz_default_plugins/Image',
    }
    expect = {topics.absolute(t): cls for t, cls in expect.items()}  # RViz: the root namespace
    assert shown == expect
    kinds = {
        'rviz_default_plugins/Map': 'nav_msgs/msg/OccupancyGrid',
        'rviz_default_plugins/MarkerArray': 'visualization_msgs/msg/MarkerArray',
        'rviz_default_plugins/Path': 'nav_msgs/msg/Path',
        'rviz_default_plugins/Odometry': 'nav_msgs/msg/Odometry',
        'rviz_default_plugins/Image': 'sensor_msgs/msg/Image',
    }
    for topic, cls in shown.items():
        assert topics.TYPES[topic] == kinds[cls], topic
    for d in displays:
        latched = {topics.absolute(t) for t in topics.LATCHED_TOPICS}
        if d.get('Topic', {}).get('Value') in latched:
            assert d['Topic']['Durability Policy'] == 'Transient Local', d['Name']
    assert doc['Visualization Manager']['Global Options']['Fixed Frame'] == 'odom'
    goal = [t for t in doc['Visualization Manager']['Tools'] if 'SetGoal' in t['Class']]
    assert goal[0]['Topic']['Value'] == topics.absolute(topics.GOAL)
    assert "glob('rviz/*.rviz')" in (ROOT / 'setup.py').read_text()


def test_planner_path_is_unchanged_by_the_new_scale():
    """The yard's true c1 through the old 0..100 scale and the new 0..99 one.

    Both paths are optimal under the true costs (an equal-cost tie may swap a cell or two:
    the two scales round differently), and a walkable 16.5 W patch stays walkable: the old
    planner read its 100 as cost_max, the new one reads 99 as cost_max.
    """
    from terrain_som.core.grid import GridGeometry
    from terrain_som.core.planner import path_cost, plan
    from terrain_som.core.table1 import TABLE1, TERRAINS
    from terrain_som.sim.scenarios import YARD_DEMO_GOAL, YARD_DEMO_START, yard_world

    world = yard_world(0)
    labels = world.layout(0.1)
    geo = GridGeometry(0.1, (world.x0, world.y0), labels.shape)
    start, goal = geo.cell(*YARD_DEMO_START), geo.cell(*YARD_DEMO_GOAL)
    for patch_w in (None, 16.5):
        c1 = np.array([TABLE1[t].c1 for t in TERRAINS])[labels]
        if patch_w is not None:
            c1[25:30, 0:80] = patch_w  # a walkable band above cost_max across the yard
        old_values = np.clip(np.rint((c1 - 9.0) * 100 / 6.0), 0, 100)
        assert (old_values == 100).any() == (patch_w is not None)  # the old Nav2 obstacle
        values = CostScale().to_occupancy(c1)
        assert values.max() <= 99
        a = plan(9.0 + old_values * 0.06, start, goal, resolution=0.1)
        b = plan(CostScale().from_occupancy(values), start, goal, resolution=0.1)
        best = plan(c1, start, goal, resolution=0.1)
        assert a.ok and b.ok and best.ok
        assert path_cost(c1, a.cells, 0.1) == pytest.approx(best.cost, rel=1e-9)
        assert path_cost(c1, b.cells, 0.1) == pytest.approx(best.cost, rel=1e-9)
        shared = {tuple(c) for c in a.cells} & {tuple(c) for c in b.cells}
        assert len(a.cells) == len(b.cells) and len(shared) >= 0.95 * len(a.cells)
