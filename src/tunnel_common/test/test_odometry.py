"""nav_msgs/Odometry helpers: the twist is in the child frame (REP 105), the velocity returned in the parent's."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from tunnel_common.geometry import quat_from_rpy
from tunnel_common.odometry import fill_odometry, odometry_state


def _odometry() -> SimpleNamespace:
    xyz = lambda: SimpleNamespace(x=0.0, y=0.0, z=0.0)  # noqa: E731
    pose = SimpleNamespace(position=xyz(), orientation=SimpleNamespace(x=0.0, y=0.0, z=0.0, w=1.0))
    return SimpleNamespace(pose=SimpleNamespace(pose=pose), twist=SimpleNamespace(twist=SimpleNamespace(linear=xyz())))


def test_velocity_is_written_in_the_child_frame_and_read_back_in_the_parent_frame():
    q = quat_from_rpy(0.0, 0.0, math.pi / 2)  # base_link x along map y
    msg = fill_odometry(_odometry(), [1.0, 2.0, 3.0], q, [0.0, 1.5, -0.2])
    lin = msg.twist.twist.linear
    assert (lin.x, lin.y, lin.z) == pytest.approx((1.5, 0.0, -0.2), abs=1e-12)  # forward, in base_link
    position, quat, velocity = odometry_state(msg)
    assert position == pytest.approx([1.0, 2.0, 3.0]) and quat == pytest.approx(q)
    assert velocity == pytest.approx([0.0, 1.5, -0.2], abs=1e-12)


def test_a_bad_pose_raises_and_an_unknown_twist_reads_as_nan():
    msg = fill_odometry(_odometry(), [0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0])
    msg.twist.twist.linear.x = math.nan
    assert np.all(np.isnan(odometry_state(msg)[2]))
    msg.pose.pose.orientation.w = 0.0
    with pytest.raises(ValueError):
        odometry_state(msg)
