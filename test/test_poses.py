"""Rigid transforms and the odometry pose buffer."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from terrain_som.core.poses import (
    PoseBuffer,
    apply_transform,
    pose_matrix,
    pose_matrix_xyz_rpy,
    quaternion_to_matrix,
    rpy_to_matrix,
    rpy_to_quaternion,
    transform_points,
)


@settings(max_examples=60, deadline=None)
@given(st.floats(-3.1, 3.1), st.floats(-1.5, 1.5), st.floats(-3.1, 3.1))
def test_rpy_quaternion_and_matrix_agree(r, p, y):
    np.testing.assert_allclose(
        quaternion_to_matrix(rpy_to_quaternion(r, p, y)), rpy_to_matrix(r, p, y), atol=1e-12
    )


def test_transforms_compose_and_apply():
    T = pose_matrix_xyz_rpy((1.0, 2.0, 3.0), (0.0, 0.0, np.pi / 2))
    pts = np.array([[1.0, 0.0, 0.0]], np.float32)
    np.testing.assert_allclose(apply_transform(T, pts), [[1.0, 3.0, 3.0]], atol=1e-6)
    q = rpy_to_quaternion(0, 0, np.pi / 2)
    np.testing.assert_allclose(transform_points(pts, (1, 2, 3), q), [[1.0, 3.0, 3.0]], atol=1e-12)
    np.testing.assert_allclose(pose_matrix((0, 0, 0), (0, 0, 0, 2.0)), np.eye(4))


def test_pose_buffer_interpolates_and_refuses_what_it_cannot_place():
    buf = PoseBuffer(span=2.0)
    for k in range(11):  # x = t, yaw 0 -> 0.5 rad over 1 s
        buf.add(10.0 + 0.1 * k, (0.1 * k, 0.0, 0.0), rpy_to_quaternion(0, 0, 0.05 * k))
    p = buf.at(10.55)
    np.testing.assert_allclose(p.position, [0.55, 0, 0], atol=1e-12)
    assert np.arctan2(
        2 * p.orientation[3] * p.orientation[2], 1 - 2 * p.orientation[2] ** 2
    ) == pytest.approx(0.275, abs=1e-3)
    assert buf.at(9.0) is None and buf.at(12.0) is None  # outside the buffer
    assert buf.at(11.05).stamp == pytest.approx(11.0)  # within the 0.1 s tolerance
    assert not buf.add(11.1, (np.nan, 0, 0), (0, 0, 0, 1))  # NaN refused
    assert not buf.add(11.1, (0, 0, 0), (0, 0, 0, 0))  # zero quaternion refused
    assert buf.add(11.2, (0, 0, 0), (1e300, 0, 0, 1e300))  # huge but valid: no overflow
    np.testing.assert_allclose(buf.latest().orientation, [2**-0.5, 0, 0, 2**-0.5])
    buf.add(10.95, (5.0, 0, 0), (0, 0, 0, 1))  # slightly out of order: inserted
    assert buf.at(10.95).position[0] == pytest.approx(5.0)
    buf.add(1.0, (0, 0, 0), (0, 0, 0, 1))  # time jumped back: cleared
    assert len(buf) == 1 and buf.latest().stamp == 1.0
    with pytest.raises(ValueError, match='span'):
        PoseBuffer(0.0)
