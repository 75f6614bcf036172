import math

import numpy as np
import pytest

from tunnel_common.geometry import angle_between, quat_from_yaw, quat_to_matrix
from tunnel_common.poses import Pose, PoseHistory, slerp
from tunnel_navigation.axis_goal import axis_in_map, direction_quaternion, navigation_command


def test_direction_quaternion_points_x_along_d():
    rng = np.random.default_rng(0)
    for _ in range(100):
        d = rng.normal(size=3)
        R = quat_to_matrix(direction_quaternion(d))
        assert np.allclose(R[:, 0], d / np.linalg.norm(d))
        assert abs(R[2, 1]) < 1e-9  # no roll: the y axis stays horizontal


def test_pose_history_interpolates_and_refuses_outside():
    h = PoseHistory(window=1.0, max_extrapolation=0.1)
    h.add(Pose(10.0, np.zeros(3), quat_from_yaw(0.0)))
    h.add(Pose(10.5, np.array([1.0, 0, 0]), quat_from_yaw(1.0)))
    p = h.at(10.25)
    assert np.allclose(p.position, [0.5, 0, 0])
    assert math.atan2(*quat_to_matrix(p.orientation)[[1, 0], 0]) == pytest.approx(0.5)
    assert h.at(9.0) is None and h.at(10.7) is None
    assert np.allclose(h.at(10.55).position, [1.0, 0, 0])  # small extrapolation: the latest pose
    h.add(Pose(12.0, np.zeros(3), quat_from_yaw(0.0)))  # the window drops the old ones
    assert h.at(10.25) is None


def test_slerp_halfway():
    q = slerp(quat_from_yaw(0.0), quat_from_yaw(math.pi / 2), 0.5)
    assert np.allclose(q, quat_from_yaw(math.pi / 4))


def test_axis_is_placed_with_the_pose_at_the_cloud_time():
    pose = Pose(0.0, np.array([5.0, 1.0, 2.0]), quat_from_yaw(math.pi / 2))  # facing +y
    g1, g2 = axis_in_map(np.array([1.5, 0.0, 0.0]), np.array([1.0, 0.0, 0.0]), pose, 2.0)
    assert np.allclose(g1, [5.0, 2.5, 2.0]) and np.allclose(g2, [5.0, 4.5, 2.0])


def test_navigation_command_law_6():
    cmd = navigation_command(np.array([1.0, 0.2, 0]), np.array([3.0, 0.2, 0]), np.zeros(3), 0.4, 0.5, 0.6, 0.1)
    assert cmd.mode == "M1" and np.allclose(cmd.velocity, [0.4, 0, 0])
    assert np.allclose(quat_to_matrix(cmd.goal_orientation)[:, 0], [1, 0, 0])
    far = navigation_command(np.array([1.0, 0.6, 0]), np.array([3.0, 0.6, 0]), np.zeros(3), 0.4, 0.5, 0.6, 0.1)
    assert far.mode == "M2" and angle_between(far.velocity, [1, 0, 0]) == pytest.approx(0.6)
    assert far.velocity[1] > 0  # toward the axis line
