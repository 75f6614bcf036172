"""nav_msgs/Odometry <-> (position, attitude, velocity), the REP 105 way: the pose of ``child_frame_id``
(base_link) in ``header.frame_id`` (map), the twist in ``child_frame_id`` (base_link FLU axes).

A VIO driver (the RealSense T265's ``odom/sample``) publishes this; so do sim_node's simulated T265
and the bridge's SITL ground truth. The helpers take the message object and import no ROS package.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from tunnel_common.geometry import quat_to_matrix


def odometry_state(msg: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(position in the parent frame, attitude [x, y, z, w], linear velocity in the parent frame) of a
    nav_msgs/Odometry; the velocity is NaN where the twist is not finite. Raises ValueError for a
    non-finite or degenerate pose."""
    p, o, v = msg.pose.pose.position, msg.pose.pose.orientation, msg.twist.twist.linear
    position = np.array([p.x, p.y, p.z], dtype=float)
    quat = np.array([o.x, o.y, o.z, o.w], dtype=float)
    if not (np.all(np.isfinite(position)) and np.all(np.isfinite(quat))) or np.linalg.norm(quat) < 0.5:
        raise ValueError("non-finite or degenerate odometry pose")
    body = np.array([v.x, v.y, v.z], dtype=float)
    velocity = quat_to_matrix(quat) @ body if np.all(np.isfinite(body)) else np.full(3, np.nan)
    return position, quat / np.linalg.norm(quat), velocity


def fill_odometry(msg: Any, position: Sequence[float], quat_xyzw: Sequence[float],
                  velocity: Sequence[float]) -> Any:
    """Fill a nav_msgs/Odometry's pose and twist from a position and attitude (parent frame) and a
    linear velocity in the parent frame (written in the child frame, as REP 105 says); returns it."""
    q = np.asarray(quat_xyzw, dtype=float)
    body = quat_to_matrix(q).T @ np.asarray(velocity, dtype=float)
    pose, lin = msg.pose.pose, msg.twist.twist.linear
    pose.position.x, pose.position.y, pose.position.z = (float(x) for x in position)
    pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = (float(x) for x in q)
    lin.x, lin.y, lin.z = (float(x) for x in body)
    return msg
