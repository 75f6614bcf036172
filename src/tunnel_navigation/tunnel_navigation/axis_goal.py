"""From a perception axis estimate to the navigation outputs (the navigation_node's core).

Perception reports G1 and the direction toward G2 in ``base_link`` at the cloud's time. The
estimate is placed in ``map`` with the vehicle pose *at that time* (interpolated from the pose
history, so a late cloud is not misplaced by the motion since), and law (6) is evaluated there:

* the goal for trajectory modes (Section 5.3): position G1, orientation with its x axis along
  G1 -> G2 (the final yaw of the minimum-jerk segment points toward G2);
* the velocity command for velocity mode (28): V of law (6) with c = the vehicle position at the
  cloud's time (M1 along A, M2 at beta0 from A toward the axis line).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tunnel_common.geometry import quat_multiply, quat_to_matrix, unit
from tunnel_common.poses import Pose
from tunnel_navigation.law import navigation_law


@dataclass(frozen=True)
class NavigationCommand:
    goal_position: np.ndarray  # G1 in map
    goal_orientation: np.ndarray  # xyzw: x axis along G1 -> G2, no roll
    g2: np.ndarray  # in map
    velocity: np.ndarray  # law (6) V in map
    mode: str  # M1 or M2
    h: float


def direction_quaternion(d: np.ndarray) -> np.ndarray:
    """Quaternion (xyzw) of the rotation whose x axis points along d, with zero roll."""
    d = unit(d)
    yaw = math.atan2(d[1], d[0])
    pitch = -math.asin(max(-1.0, min(1.0, float(d[2]))))
    qy = np.array([0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)])
    qp = np.array([0.0, math.sin(pitch / 2), 0.0, math.cos(pitch / 2)])
    return quat_multiply(qy, qp)


def axis_in_map(g1_body: np.ndarray, direction_body: np.ndarray, pose: Pose,
                baseline: float) -> tuple[np.ndarray, np.ndarray]:
    """G1 and G2 in map from G1 and the G1 -> G2 direction in base_link; G2 = G1 + baseline along
    the direction (the axis message carries the direction, not G2 itself)."""
    R = quat_to_matrix(pose.orientation)
    g1 = R @ np.asarray(g1_body, dtype=float) + pose.position
    g2 = g1 + baseline * (R @ unit(direction_body))
    return g1, g2


def navigation_command(g1_map: np.ndarray, g2_map: np.ndarray, c_map: np.ndarray, v: float, r: float,
                       beta0: float, delta: float) -> NavigationCommand:
    """Goal and law (6) velocity for an axis estimate in map seen from the vehicle at c."""
    d = navigation_law(c_map, g1_map, g2_map, v, r, beta0, delta)
    return NavigationCommand(np.asarray(g1_map, dtype=float), direction_quaternion(g2_map - g1_map),
                             np.asarray(g2_map, dtype=float), d.V, d.mode, d.h)
