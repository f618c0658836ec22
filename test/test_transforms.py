"""Frames and TF, ROS-free: the transform tree, quaternion helpers and cloud placement.

Every expectation is computed independently of the code under test: 4x4 matrices built
by hand from scipy's rotations (scalar-last quaternions, like geometry_msgs) and
multiplied in the order the frames say, or numbers worked out by hand.
"""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation, Slerp

from terrain_som.core.features.placement import CloudPlacer, PlaceOutcome
from terrain_som.core.poses import (
    body_orientation,
    nlerp,
    pose_matrix,
    pose_matrix_xyz_rpy,
    roll_from_quaternion,
)
from terrain_som.core.transforms import TransformTree

# -- the oracle ------------------------------------------------------------------------


def matrix(translation, quaternion) -> np.ndarray:
    """parent_T_child from a translation and an (x, y, z, w) quaternion, through scipy."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(np.asarray(quaternion, float)).as_matrix()
    T[:3, 3] = translation
    return T


def rot(seq: str, angles, degrees=True) -> np.ndarray:
    """(x, y, z, w) of a rotation given as Euler angles (scipy's convention)."""
    return Rotation.from_euler(seq, angles, degrees=degrees).as_quat()


def angle_between(q0, q1) -> float:
    """Angle [rad] of the rotation taking q0 to q1 (scipy, accurate near zero)."""
    return float((Rotation.from_quat(q0).inv() * Rotation.from_quat(q1)).magnitude())


def same_rotation(q0, q1, atol=1e-9) -> bool:
    q0, q1 = np.asarray(q0, float), np.asarray(q1, float)
    return np.allclose(q0, q1, atol=atol) or np.allclose(q0, -q1, atol=atol)


def apply(T, point) -> np.ndarray:
    return (np.asarray(T) @ np.append(np.asarray(point, float), 1.0))[:3]


# A robot: map <- odom <- base_link <- {camera_link <- camera_optical, imu_link}.
EDGES = {
    ('map', 'odom'): ((1.0, -2.0, 0.0), rot('z', 30)),
    ('odom', 'base_link'): ((4.0, 1.0, 0.1), rot('zyx', [-50, 5, 3])),
    ('base_link', 'camera_link'): ((0.12, 0.0, 0.25), rot('y', 40)),
    ('camera_link', 'camera_optical'): ((0.0, 0.02, 0.0), rot('zx', [-90, -90])),
    ('base_link', 'imu_link'): ((-0.05, 0.01, 0.08), rot('x', 180)),
}


def robot_tree(**kwargs) -> TransformTree:
    tree = TransformTree(**kwargs)
    for (parent, child), (t, q) in EDGES.items():
        tree.set(parent, child, 0.0, t, q, static=True)
    return tree


def edge_matrix(parent, child) -> np.ndarray:
    return matrix(*EDGES[(parent, child)])


# -- TransformTree: chains ---------------------------------------------------------------


def test_lookup_composes_the_chain_up_to_the_root_and_its_inverse():
    tree = robot_tree()
    map_T_optical = (
        edge_matrix('map', 'odom')
        @ edge_matrix('odom', 'base_link')
        @ edge_matrix('base_link', 'camera_link')
    ) @ edge_matrix('camera_link', 'camera_optical')
    T, why = tree.lookup('map', 'camera_optical', 5.0)
    assert why == ''
    np.testing.assert_allclose(T, map_T_optical, atol=1e-12)
    T_inv, _ = tree.lookup('camera_optical', 'map', 5.0)
    np.testing.assert_allclose(T_inv, np.linalg.inv(map_T_optical), atol=1e-12)


def test_lookup_between_siblings_goes_through_their_common_ancestor():
    tree = robot_tree()
    base_T_optical = edge_matrix('base_link', 'camera_link') @ edge_matrix(
        'camera_link', 'camera_optical'
    )
    expected = np.linalg.inv(edge_matrix('base_link', 'imu_link')) @ base_T_optical
    T, why = tree.lookup('imu_link', 'camera_optical', 0.0)
    assert why == ''
    np.testing.assert_allclose(T, expected, atol=1e-12)
    # the IMU is upside down at z = 0.08 m: base_link's origin is 0.08 m *above* it in
    # its own frame (its z points down), 0.05 m ahead and 0.01 m to the right.
    T, _ = tree.lookup('imu_link', 'base_link', 0.0)
    np.testing.assert_allclose(apply(T, (0, 0, 0)), [0.05, 0.01, 0.08], atol=1e-12)


def test_same_frame_is_identity_even_for_an_unknown_frame():
    T, why = TransformTree().lookup('anything', 'anything', 0.0)
    assert why == '' and np.array_equal(T, np.eye(4))


def test_unknown_or_disconnected_frames_are_named_in_the_message():
    tree = robot_tree()
    T, why = tree.lookup('map', 'ghost_frame', 0.0)
    assert T is None and "'ghost_frame' is not connected" in why
    T, why = tree.lookup('ghost_frame', 'camera_link', 0.0)
    assert T is None and "'ghost_frame' is not connected" in why
    tree.set('world', 'gps', 0.0, (0, 0, 0), (0, 0, 0, 1), static=True)  # a second tree
    T, why = tree.lookup('map', 'gps', 0.0)
    assert T is None and "'map'" in why and "'gps'" in why
    assert 'frames: base_link, camera_link' in why  # what is known, sorted
    _, why = TransformTree().lookup('a', 'b', 0.0)
    assert why.endswith('frames: none)')


# -- interpolation, tolerance, static vs timed -----------------------------------------


def test_timed_edge_interpolates_translation_exactly_and_rotation_by_nlerp():
    tree = TransformTree()
    q0, q1 = rot('z', 10), rot('zy', [70, 20])
    tree.set('odom', 'base_link', 10.0, (1.0, 2.0, 0.0), q0)
    tree.set('odom', 'base_link', 12.0, (3.0, -2.0, 0.5), q1)
    T, why = tree.lookup('odom', 'base_link', 10.5)  # a quarter of the way
    assert why == ''
    np.testing.assert_allclose(T[:3, 3], [1.5, 1.0, 0.125], atol=1e-15)
    q = 0.75 * q0 + 0.25 * q1  # nlerp by hand (dot > 0: no sign flip)
    np.testing.assert_allclose(T[:3, :3], Rotation.from_quat(q).as_matrix(), atol=1e-12)
    # at the midpoint nlerp is exactly on the slerp path (scipy's Slerp as the oracle)
    T, _ = tree.lookup('odom', 'base_link', 11.0)
    mid = Slerp([0, 1], Rotation.from_quat([q0, q1]))([0.5])[0]
    np.testing.assert_allclose(T[:3, :3], mid.as_matrix(), atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], [2.0, 0.0, 0.25], atol=1e-15)
    # at a sample the sample itself
    T, _ = tree.lookup('odom', 'base_link', 12.0)
    np.testing.assert_allclose(T, matrix((3.0, -2.0, 0.5), q1), atol=1e-12)


def test_interpolation_takes_the_short_arc_whatever_the_quaternion_sign():
    q0, q1 = rot('z', 170), rot('z', -170)  # 20 deg apart across +-180 deg
    assert q0 @ q1 < 0  # as quaternions they are on opposite sides
    for sign in (1, -1):
        tree = TransformTree()
        tree.set('odom', 'base_link', 0.0, (0, 0, 0), q0)
        tree.set('odom', 'base_link', 1.0, (0, 0, 0), sign * q1)
        for a, expected in ((0.5, 180.0), (0.25, 175.0)):
            T, _ = tree.lookup('odom', 'base_link', a)
            yaw = math.degrees(math.atan2(T[1, 0], T[0, 0])) % 360.0
            assert yaw == pytest.approx(expected, abs=0.05)  # nlerp: within 0.05 deg of slerp


def test_tolerance_holds_the_end_samples_and_no_further():
    tree = TransformTree(tolerance=0.1)
    tree.set('odom', 'base_link', 10.0, (1.0, 0, 0), (0, 0, 0, 1))
    tree.set('odom', 'base_link', 11.0, (2.0, 0, 0), (0, 0, 0, 1))
    assert tree.lookup('odom', 'base_link', 9.95)[0][0, 3] == 1.0  # before: first sample
    assert tree.lookup('odom', 'base_link', 11.08)[0][0, 3] == 2.0  # after: last sample
    T, why = tree.lookup('odom', 'base_link', 9.85)
    assert T is None and why == 'odom -> base_link starts at 10.000 s, after 9.850 s'
    T, why = tree.lookup('odom', 'base_link', 11.2)
    assert T is None and why == 'odom -> base_link is known until 11.000 s, not at 11.200 s'
    # through a chain the failing edge is the one named
    tree.set('base_link', 'camera_link', 0.0, (0, 0, 0.3), (0, 0, 0, 1), static=True)
    T, why = tree.lookup('camera_link', 'odom', 50.0)
    assert T is None and why.startswith('odom -> base_link is known until 11.000 s')


def test_zero_tolerance_refuses_anything_off_the_samples():
    tree = TransformTree(tolerance=0.0)
    tree.set('a', 'b', 1.0, (1, 0, 0), (0, 0, 0, 1))
    assert tree.lookup('a', 'b', 1.0)[0] is not None
    assert tree.lookup('a', 'b', 1.001)[0] is None and tree.lookup('a', 'b', 0.999)[0] is None


def test_static_edges_hold_at_every_time_and_the_latest_static_wins():
    tree = TransformTree()
    tree.set('base_link', 'camera_link', 5.0, (0.1, 0, 0), (0, 0, 0, 1), static=True)
    for stamp in (-1e9, 0.0, 5.0, 1e9):
        assert tree.lookup('base_link', 'camera_link', stamp)[0][0, 3] == 0.1
    tree.set('base_link', 'camera_link', 1.0, (0.3, 0, 0), (0, 0, 0, 1), static=True)
    for stamp in (0.0, 5.0):  # the new static value everywhere, whatever its stamp
        assert tree.lookup('base_link', 'camera_link', stamp)[0][0, 3] == 0.3
    # a timed sample on that edge replaces the static one: now it holds only near t = 7
    tree.set('base_link', 'camera_link', 7.0, (0.5, 0, 0), (0, 0, 0, 1))
    assert tree.lookup('base_link', 'camera_link', 7.05)[0][0, 3] == 0.5
    assert tree.lookup('base_link', 'camera_link', 0.0)[0] is None
    # and a static again replaces the timed samples
    tree.set('base_link', 'camera_link', 0.0, (0.2, 0, 0), (0, 0, 0, 1), static=True)
    assert tree.lookup('base_link', 'camera_link', 1e6)[0][0, 3] == 0.2


def test_a_chain_of_static_and_timed_edges_interpolates_only_the_timed_one():
    tree = TransformTree()
    tree.set('base_link', 'camera_link', 0.0, (0.2, 0.0, 0.5), rot('y', 30), static=True)
    tree.set('odom', 'base_link', 100.0, (0.0, 0.0, 0.0), rot('z', 0))
    tree.set('odom', 'base_link', 101.0, (1.0, 0.0, 0.0), rot('z', 90))
    T, _ = tree.lookup('odom', 'camera_link', 100.5)
    q_mid = Slerp([0, 1], Rotation.from_quat([rot('z', 0), rot('z', 90)]))([0.5])[0].as_quat()
    expected = matrix((0.5, 0, 0), q_mid) @ matrix((0.2, 0.0, 0.5), rot('y', 30))
    np.testing.assert_allclose(T, expected, atol=1e-12)
    # by hand: the camera is 0.2 m ahead of base_link, which faces 45 deg at x = 0.5 m
    s = math.sqrt(0.5)
    np.testing.assert_allclose(T[:3, 3], [0.5 + 0.2 * s, 0.2 * s, 0.5], atol=1e-12)


def test_samples_out_of_order_are_inserted_and_a_repeated_stamp_replaces():
    tree = TransformTree()
    for t, x in ((1.0, 1.0), (3.0, 3.0), (2.0, 20.0), (3.0, 30.0)):
        tree.set('odom', 'base_link', t, (x, 0, 0), (0, 0, 0, 1))
    xs = [tree.lookup('odom', 'base_link', t)[0][0, 3] for t in (1.0, 1.5, 2.0, 2.5, 3.0)]
    assert xs == pytest.approx([1.0, 10.5, 20.0, 25.0, 30.0], abs=1e-12)


def test_quaternions_are_normalised_and_invalid_transforms_refused():
    tree = TransformTree()
    tree.set('a', 'b', 0.0, (0, 0, 0), 5.0 * rot('x', 90), static=True)
    np.testing.assert_allclose(
        tree.lookup('a', 'b', 0.0)[0][:3, :3], [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-12
    )
    bad = [
        (('a', 'a', 0.0, (0, 0, 0), (0, 0, 0, 1)), 'two different frames'),
        (('', 'c', 0.0, (0, 0, 0), (0, 0, 0, 1)), 'two different frames'),
        (('a', 'c', 0.0, (0, 0, 0), (0, 0, 0, 0)), 'not finite'),
        (('a', 'c', 0.0, (math.nan, 0, 0), (0, 0, 0, 1)), 'not finite'),
        (('a', 'c', math.inf, (0, 0, 0), (0, 0, 0, 1)), 'not finite'),
        (('a', 'c', 0.0, (0, 0, 0), (0, 0, math.nan, 1)), 'not finite'),
    ]
    for args, message in bad:
        with pytest.raises(ValueError, match=message):
            tree.set(*args)
    assert tree.frames() == {'a', 'b'}


# -- structure: loops, re-parenting, cache -----------------------------------------------


def test_a_loop_is_refused_and_the_tree_is_left_as_it_was():
    tree = robot_tree()
    before = tree.lookup('map', 'camera_optical', 0.0)[0]
    for parent, child in (
        ('camera_optical', 'map'),  # the root under its grandchild's child
        ('camera_optical', 'base_link'),  # re-parenting under a descendant
        ('imu_link', 'odom'),
    ):
        with pytest.raises(ValueError, match='loop'):
            tree.set(parent, child, 0.0, (0, 0, 0), (0, 0, 0, 1), static=True)
    np.testing.assert_array_equal(tree.lookup('map', 'camera_optical', 0.0)[0], before)
    assert len(tree) == len(EDGES)


def test_reparenting_moves_the_frame_and_drops_its_old_samples():
    tree = robot_tree()
    tree.set('base_link', 'head', 0.0, (0.0, 0.0, 0.6), rot('z', 90), static=True)
    # the camera moves from base_link to the head (as a new driver would publish it)
    tree.set('head', 'camera_link', 3.0, (0.1, 0.0, 0.0), (0, 0, 0, 1))
    T, _ = tree.lookup('base_link', 'camera_link', 3.0)
    np.testing.assert_allclose(T[:3, 3], [0.0, 0.1, 0.6], atol=1e-12)  # by hand: head yaw 90
    assert tree.lookup('base_link', 'camera_link', 0.0)[0] is None  # old static one gone
    # the optical frame follows its parent
    T, _ = tree.lookup('head', 'camera_optical', 3.0)
    np.testing.assert_allclose(
        T,
        matrix((0.1, 0, 0), (0, 0, 0, 1)) @ edge_matrix('camera_link', 'camera_optical'),
        atol=1e-12,
    )
    # a timed edge re-parented keeps only the new parent's samples
    tree.set('odom', 'wheel', 1.0, (1, 0, 0), (0, 0, 0, 1))
    tree.set('odom', 'wheel', 2.0, (2, 0, 0), (0, 0, 0, 1))
    tree.set('base_link', 'wheel', 5.0, (0, 0.3, 0), (0, 0, 0, 1))
    assert tree.lookup('base_link', 'wheel', 1.5)[0] is None
    np.testing.assert_allclose(tree.lookup('base_link', 'wheel', 5.0)[0][:3, 3], [0, 0.3, 0])


def test_cache_keeps_cache_s_behind_the_newest_sample():
    tree = TransformTree(cache_s=2.0, tolerance=0.1)
    for k in range(11):
        tree.set('odom', 'base_link', float(k), (float(k), 0, 0), (0, 0, 0, 1))
    assert tree.lookup('odom', 'base_link', 8.5)[0][0, 3] == pytest.approx(8.5)
    T, why = tree.lookup('odom', 'base_link', 7.5)
    assert T is None and 'starts at 8.000 s' in why
    tree.set('odom', 'base_link', 9.5, (0.0, 0, 0), (0, 0, 0, 1))  # late but in the cache
    assert tree.lookup('odom', 'base_link', 9.5)[0][0, 3] == 0.0
    # a static edge is one value, never trimmed
    tree.set('base_link', 'camera_link', -100.0, (0.1, 0, 0), (0, 0, 0, 1), static=True)
    assert tree.lookup('base_link', 'camera_link', 1e9)[0][0, 3] == 0.1


def test_a_jump_back_in_time_restarts_a_timed_edge():
    """A bag played again (``replay --loop``): the new time line is used, as PoseBuffer does.

    Without it every new sample would be older than the cache behind the last sample of
    the first pass, trimmed at once, and the edge would be unusable for the whole pass.
    """
    tree = TransformTree(cache_s=10.0)
    for k in range(101):  # first pass: t = 100 .. 200 s
        tree.set('odom', 'base_link', 100.0 + k, (float(k), 0, 0), (0, 0, 0, 1))
    tree.set('odom', 'base_link', 100.0, (0.0, 0, 0), (0, 0, 0, 1))  # second pass starts
    tree.set('odom', 'base_link', 101.0, (1.0, 0, 0), (0, 0, 0, 1))
    T, why = tree.lookup('odom', 'base_link', 100.5)
    assert why == '' and T[0, 3] == pytest.approx(0.5)
    assert tree.lookup('odom', 'base_link', 195.0)[0] is None  # the old time line is gone


# -- properties on random trees -----------------------------------------------------------

unit = st.floats(-1.0, 1.0, allow_nan=False)
quaternions = st.tuples(unit, unit, unit, unit).filter(lambda q: math.hypot(*q) > 0.1)
translations = st.tuples(*[st.floats(-10.0, 10.0, allow_nan=False)] * 3)


@st.composite
def random_trees(draw):
    """(edges, insertion order, query stamp): a random tree of 2..8 frames.

    edges[i] = (parent index, static, (t0, q0), (t1, q1)) for frame i > 0; a timed edge
    has samples at t = 0 and t = 1 s, a static one uses (t0, q0).
    """
    n = draw(st.integers(2, 8))
    edges = {}
    for i in range(1, n):
        edges[i] = (
            draw(st.integers(0, i - 1)),
            draw(st.booleans()),
            (draw(translations), draw(quaternions)),
            (draw(translations), draw(quaternions)),
        )
    order = draw(st.permutations(list(edges)))
    return n, edges, order, draw(st.floats(0.0, 1.0))


def oracle_edge(static, s0, s1, a) -> np.ndarray:
    if static:
        return matrix(*s0)
    (t0, q0), (t1, q1) = s0, s1
    q0, q1 = np.asarray(q0) / np.linalg.norm(q0), np.asarray(q1) / np.linalg.norm(q1)
    if q0 @ q1 < 0:
        q1 = -q1
    t = (1 - a) * np.asarray(t0) + a * np.asarray(t1)
    return matrix(t, (1 - a) * q0 + a * q1)  # scipy normalises


@settings(max_examples=150, deadline=None)
@given(random_trees(), st.data())
def test_lookup_agrees_with_hand_composed_matrices_on_random_trees(tree_spec, data):
    n, edges, order, a = tree_spec
    names = [f'f{i}' for i in range(n)]
    tree = TransformTree()
    for i in order:  # the tree does not depend on the order transforms arrive in
        parent, static, s0, s1 = edges[i]
        tree.set(names[parent], names[i], 0.0, *s0, static=static)
        if not static:
            tree.set(names[parent], names[i], 1.0, *s1)
    world = {0: np.eye(4)}  # f0 is the root
    for i in range(1, n):
        parent, static, s0, s1 = edges[i]
        world[i] = world[parent] @ oracle_edge(static, s0, s1, a)
    x, y, z = (data.draw(st.integers(0, n - 1)) for _ in range(3))
    T_xy, why = tree.lookup(names[x], names[y], a)
    assert why == ''
    np.testing.assert_allclose(T_xy, np.linalg.inv(world[x]) @ world[y], atol=1e-9)
    T_yx = tree.lookup(names[y], names[x], a)[0]
    np.testing.assert_allclose(T_xy @ T_yx, np.eye(4), atol=1e-9)
    T_yz, T_xz = tree.lookup(names[y], names[z], a)[0], tree.lookup(names[x], names[z], a)[0]
    np.testing.assert_allclose(T_xy @ T_yz, T_xz, atol=1e-9)
    R = T_xz[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_array_equal(T_xz[3], [0, 0, 0, 1])


# -- nlerp, body_orientation, pose_matrix --------------------------------------------------

unit_quaternions = quaternions.map(lambda q: np.asarray(q) / np.linalg.norm(q))


@settings(max_examples=200, deadline=None)
@given(unit_quaternions, unit_quaternions, st.floats(0.0, 1.0), st.floats(0.0, 1.0))
def test_nlerp_stays_on_the_short_arc_and_moves_monotonically(q0, q1, a, b):
    r = nlerp(q0, q1, a)
    assert np.linalg.norm(r) == pytest.approx(1.0, abs=1e-12)
    whole = angle_between(q0, q1)  # the short arc: <= pi
    assert whole <= math.pi + 1e-12
    # on the geodesic: the way to r plus the way from r is the whole way
    assert angle_between(q0, r) + angle_between(r, q1) == pytest.approx(whole, abs=1e-7)
    lo, hi = sorted((a, b))
    assert angle_between(q0, nlerp(q0, q1, lo)) <= angle_between(q0, nlerp(q0, q1, hi)) + 1e-9
    assert same_rotation(nlerp(q0, -q1, a), r)  # the sign of a quaternion does not matter
    assert same_rotation(nlerp(q1, q0, 1.0 - a), r, atol=1e-7)  # symmetric
    assert same_rotation(nlerp(q0, q1, 0.0), q0) and same_rotation(nlerp(q0, q1, 1.0), q1)


@settings(max_examples=100, deadline=None)
@given(unit_quaternions, unit_quaternions)
def test_nlerp_midpoint_is_the_slerp_midpoint(q0, q1):
    if abs(q0 @ q1) < 1e-6:  # opposite rotations 180 deg apart: two short arcs
        return
    mid = Slerp([0, 1], Rotation.from_quat([q0, q1]))([0.5])[0].as_quat()
    assert same_rotation(nlerp(q0, q1, 0.5), mid, atol=1e-9)


@settings(max_examples=200, deadline=None)
@given(unit_quaternions, unit_quaternions, st.floats(0.1, 1e3))
def test_body_orientation_undoes_the_mounting(q_world_body, q_body_sensor, scale):
    R_wb, R_bs = Rotation.from_quat(q_world_body), Rotation.from_quat(q_body_sensor)
    q_world_sensor = (R_wb * R_bs).as_quat() * scale  # what the IMU reports (any norm)
    q = body_orientation(q_world_sensor, R_bs.as_matrix())
    assert q[3] >= 0 and np.linalg.norm(q) == pytest.approx(1.0, abs=1e-12)
    assert same_rotation(q, q_world_body, atol=1e-9)


def test_body_orientation_of_an_upside_down_and_a_turned_imu():
    # level robot, IMU mounted upside down: the IMU reports roll pi, the body is level
    imu = rot('x', 180)
    assert abs(roll_from_quaternion(*imu)) == pytest.approx(math.pi)
    level = body_orientation(imu, Rotation.from_quat(imu).as_matrix())
    np.testing.assert_allclose(level, [0, 0, 0, 1], atol=1e-12)
    # the body rolled by 0.1 rad, IMU turned 90 deg about z: the raw roll is 0 (the body's
    # roll is the IMU's pitch), the body orientation gives the 0.1 rad back
    mount = Rotation.from_euler('z', 90, degrees=True)
    reported = (Rotation.from_euler('x', 0.1) * mount).as_quat()
    assert roll_from_quaternion(*reported) == pytest.approx(0.0, abs=1e-12)
    q = body_orientation(reported, mount.as_matrix())
    assert roll_from_quaternion(*q) == pytest.approx(0.1, abs=1e-12)
    with pytest.raises(ValueError, match='zero norm'):
        body_orientation((0, 0, 0, 0), np.eye(3))


@settings(max_examples=100, deadline=None)
@given(translations, quaternions)
def test_pose_matrix_matches_scipy_and_normalises(t, q):
    np.testing.assert_allclose(pose_matrix(t, q), matrix(t, q), atol=1e-12)


def test_pose_matrix_refuses_what_is_not_a_pose():
    for t, q in (((0, 0), (0, 0, 0, 1)), ((math.inf, 0, 0), (0, 0, 0, 1))):
        with pytest.raises(ValueError, match='translation'):
            pose_matrix(t, q)
    with pytest.raises(ValueError, match='zero norm'):
        pose_matrix((0, 0, 0), (0, 0, 0, 0))


# -- CloudPlacer with a transform source ---------------------------------------------------


class TreeTransforms:
    """The transform-source protocol the placer expects, over a TransformTree."""

    def __init__(self, tree: TransformTree) -> None:
        self.tree, self.calls = tree, []

    def knows(self, frame):
        return frame in self.tree.frames()

    def lookup(self, target, source, stamp):
        self.calls.append((target, source, stamp))
        return self.tree.lookup(target, source, stamp)


PARAMS_EXTRINSIC = pose_matrix_xyz_rpy((0.3, 0.0, 0.5), (0.0, 0.0, 0.0))  # camera_* parameters


def odometry(placer, t0=99.0, t1=101.0, x0=2.0, speed=0.5, y=1.0):
    """base_link in odom moving along x at ``speed`` [m/s] from x0 at t0, yaw 0."""
    for k in range(int(round((t1 - t0) / 0.1)) + 1):
        t = t0 + 0.1 * k
        placer.add_odometry(t, (x0 + speed * (t - t0), y, 0.0), (0, 0, 0, 1))


def placer_with(tree=None, base_T_sensor=PARAMS_EXTRINSIC) -> CloudPlacer:
    transforms = None if tree is None else TreeTransforms(tree)
    return CloudPlacer('odom', base_T_sensor, base_frame='base_link', transforms=transforms)


def test_without_tf_the_parameters_and_odometry_place_the_cloud():
    placer = placer_with()
    odometry(placer)
    p = placer.place(100.0, 'camera_link', 'cloud')
    assert p.outcome is PlaceOutcome.PLACED and p.extrinsic == 'parameters'
    # base_link at (2.5, 1, 0) at t = 100 s; camera 0.3 m ahead, 0.5 m up: (1, 0, 0) ->
    np.testing.assert_allclose(apply(p.transform, (1, 0, 0)), [3.8, 1.0, 0.5], atol=1e-12)


def test_tf_extrinsic_is_composed_with_odometry_when_tf_has_no_map_chain():
    tree = TransformTree()
    tf_extrinsic = ((0.1, 0.0, 0.9), rot('y', 90))  # TF disagrees with the parameters
    tree.set('base_link', 'camera_link', 0.0, *tf_extrinsic, static=True)
    placer = placer_with(tree)
    odometry(placer)
    p = placer.place(100.0, 'camera_link', 'cloud')
    assert p.outcome is PlaceOutcome.PLACED and p.extrinsic == 'tf'
    expected = matrix((2.5, 1.0, 0.0), (0, 0, 0, 1)) @ matrix(*tf_extrinsic)
    np.testing.assert_allclose(p.transform, expected, atol=1e-12)
    # by hand: the camera's x axis points down (pitched 90 deg): (1, 0, 0) is 1 m below it
    np.testing.assert_allclose(apply(p.transform, (1, 0, 0)), [2.6, 1.0, -0.1], atol=1e-12)
    assert placer.transforms.calls == [
        ('odom', 'camera_link', 100.0),  # the map chain was asked for first
        ('base_link', 'camera_link', 100.0),
    ]


def test_tf_map_chain_is_used_when_tf_has_it():
    tree = TransformTree()
    tree.set('base_link', 'camera_link', 0.0, (0.3, 0.0, 0.5), (0, 0, 0, 1), static=True)
    tree.set('odom', 'base_link', 99.0, (10.0, 0.0, 0.0), (0, 0, 0, 1))  # TF's own odometry,
    tree.set('odom', 'base_link', 101.0, (12.0, 0.0, 0.0), (0, 0, 0, 1))  # not the topic's
    placer = placer_with(tree)
    odometry(placer)
    p = placer.place(100.0, 'camera_link', 'cloud')
    assert p.outcome is PlaceOutcome.PLACED and p.extrinsic == 'tf'
    np.testing.assert_allclose(apply(p.transform, (1, 0, 0)), [12.3, 0.0, 0.5], atol=1e-12)
    # TF alone is enough: no odometry at all
    placer = placer_with(tree)
    p = placer.place(100.0, 'camera_link', 'cloud')
    assert p.outcome is PlaceOutcome.PLACED
    np.testing.assert_allclose(apply(p.transform, (1, 0, 0)), [12.3, 0.0, 0.5], atol=1e-12)
    # beyond TF's odometry the extrinsic is still TF's, the pose the odometry's
    placer = placer_with(tree)
    odometry(placer, t0=109.0, t1=111.0)
    p = placer.place(110.0, 'camera_link', 'cloud')
    assert p.outcome is PlaceOutcome.PLACED and p.extrinsic == 'tf'
    np.testing.assert_allclose(apply(p.transform, (1, 0, 0)), [3.8, 1.0, 0.5], atol=1e-12)


@settings(max_examples=100, deadline=None)
@given(
    st.tuples(*[st.floats(-1.0, 1.0)] * 3),
    st.tuples(st.floats(-3.1, 3.1), st.floats(-1.5, 1.5), st.floats(-3.1, 3.1)),
    st.floats(-5.0, 5.0),
    st.floats(-3.1, 3.1),
)
def test_tf_holding_the_parameters_extrinsic_places_exactly_as_the_parameters(xyz, rpy, x0, yaw):
    """The camera_* parameters (fixed-axis roll, pitch, yaw) and TF: one and the same pose."""
    q_tf = Rotation.from_euler('xyz', rpy).as_quat()  # scipy's extrinsic xyz: Rz Ry Rx
    tree = TransformTree()
    tree.set('base_link', 'camera_link', 0.0, xyz, q_tf, static=True)
    params = pose_matrix_xyz_rpy(xyz, rpy)
    with_tf, without = placer_with(tree, params), placer_with(None, params)
    for placer in (with_tf, without):
        for k in range(3):
            t = 99.0 + k
            placer.add_odometry(t, (x0 + 0.2 * k, -x0, 0.0), rot('z', yaw + 0.1 * k, False))
    a, b = with_tf.place(100.5, 'camera_link', 1), without.place(100.5, 'camera_link', 1)
    assert (a.extrinsic, b.extrinsic) == ('tf', 'parameters')
    np.testing.assert_allclose(a.transform, b.transform, atol=1e-12)


def test_no_transform_when_tf_knows_the_frame_but_not_at_the_stamp():
    tree = TransformTree()
    tree.set('base_link', 'camera_link', 10.0, (0.3, 0, 0.5), (0, 0, 0, 1))  # a pan unit on
    tree.set('base_link', 'camera_link', 11.0, (0.3, 0, 0.5), (0, 0, 0, 1))  # /tf
    placer = placer_with(tree)
    odometry(placer)
    p = placer.place(100.0, 'camera_link', 'cloud')
    assert p.outcome is PlaceOutcome.NO_TRANSFORM and p.transform is None
    assert p.extrinsic == 'base_link -> camera_link is known until 11.000 s, not at 100.000 s'
    # known to TF but connected to neither the map nor base_link: no transform either
    tree.set('camera_mount', 'depth_frame', 0.0, (0, 0, 0), (0, 0, 0, 1), static=True)
    p = placer.place(100.0, 'depth_frame', 'cloud')
    assert p.outcome is PlaceOutcome.NO_TRANSFORM
    assert "'base_link' is not connected" in p.extrinsic
    # a frame TF has never heard of: the parameters
    p = placer.place(100.0, 'other_camera', 'cloud')
    assert p.outcome is PlaceOutcome.PLACED and p.extrinsic == 'parameters'


def test_map_frame_clouds_and_odometry_outcomes_with_a_transform_source():
    tree = TransformTree()
    tree.set('base_link', 'camera_link', 0.0, (0.3, 0, 0.5), (0, 0, 0, 1), static=True)
    placer = placer_with(tree)
    p = placer.place(100.0, 'odom', 'cloud')
    assert p.outcome is PlaceOutcome.PLACED and p.extrinsic == 'map frame'
    np.testing.assert_array_equal(p.transform, np.eye(4))
    assert placer.place(100.0, 'camera_link', 'c').outcome is PlaceOutcome.NO_ODOMETRY
    odometry(placer)
    assert placer.place(50.0, 'camera_link', 'c').outcome is PlaceOutcome.OUTSIDE_BUFFER


def test_a_held_cloud_is_placed_through_tf_when_odometry_catches_up():
    tree = TransformTree()
    tree.set('base_link', 'camera_link', 0.0, (0.1, 0.0, 0.9), rot('y', 90), static=True)
    placer = placer_with(tree)
    odometry(placer, t0=99.0, t1=100.0)
    p = placer.place(100.1, 'camera_link', 'cloud')
    assert p.outcome is PlaceOutcome.WAITING
    accepted, ready = placer.add_odometry(100.2, (2.6, 1.0, 0.0), (0, 0, 0, 1))
    assert accepted and [item for item, _ in ready] == ['cloud']
    (placed,) = [p for _, p in ready]
    assert placed.outcome is PlaceOutcome.PLACED and placed.extrinsic == 'tf'
    # base_link at x = 2.55 m at t = 100.1 s (between 2.5 and 2.6)
    np.testing.assert_allclose(apply(placed.transform, (1, 0, 0)), [2.65, 1.0, -0.1], atol=1e-9)
