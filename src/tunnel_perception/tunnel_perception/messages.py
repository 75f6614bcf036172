"""ROS messages of perception_node built from an :class:`AxisResult` (message classes only, no rclpy).

- ``/perception/axis`` (geometry_msgs/PoseStamped): position G1, orientation whose x axis points
  from G1 to G2 (yaw and pitch of that direction, zero roll).
- ``/perception/debug/points`` (visualization_msgs/MarkerArray): a sphere per point of the list L,
  coloured as in the paper's Fig. 14 (valid yellow, invalid red, adjusted-valid orange,
  adjusted-still-invalid blue; simple algorithm: G_a..G_d white), and an arrow from G1 to G2.
- ``/perception/debug/sections`` (sensor_msgs/PointCloud2): the points of the sections O_i with
  a ``section`` field (UINT8 i = 0 .. N-1; the paper colours them green, yellow, orange).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from tunnel_common.geometry import quat_from_rpy
from tunnel_perception.pipeline import AxisResult
from tunnel_perception.pointcloud2 import encode
from tunnel_perception.robust import ADJUSTED, ADJUSTED_INVALID, INVALID, VALID

#: RGBA of each candidate status (Fig. 14).
STATUS_COLOURS: dict[str, tuple[float, float, float, float]] = {
    VALID: (1.0, 0.9, 0.0, 1.0),
    INVALID: (0.9, 0.0, 0.0, 1.0),
    ADJUSTED: (1.0, 0.5, 0.0, 1.0),
    ADJUSTED_INVALID: (0.0, 0.3, 1.0, 1.0),
}
GRAVITY_CENTRE_COLOUR = (1.0, 1.0, 1.0, 1.0)
MARKER_NS = "perception_candidates"


def axis_quaternion(g1: np.ndarray, g2: np.ndarray) -> np.ndarray:
    """[x, y, z, w] of the rotation whose x axis points from G1 to G2, with zero roll."""
    d = np.asarray(g2, dtype=float) - np.asarray(g1, dtype=float)
    n = float(np.linalg.norm(d))
    if n < 1e-12:
        return np.array([0.0, 0.0, 0.0, 1.0])
    d /= n
    yaw = math.atan2(d[1], d[0])
    pitch = -math.asin(max(-1.0, min(1.0, float(d[2]))))  # FLU: positive pitch points down
    return quat_from_rpy(0.0, pitch, yaw)


def axis_pose(result: AxisResult, stamp: Any, frame_id: str) -> Any:
    """/perception/axis for a valid result."""
    from geometry_msgs.msg import PoseStamped

    msg = PoseStamped()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(x) for x in result.g1)
    q = axis_quaternion(result.g1, result.g2)
    msg.pose.orientation.x, msg.pose.orientation.y, msg.pose.orientation.z, msg.pose.orientation.w = (
        float(x) for x in q)
    return msg


def candidate_markers(result: AxisResult, stamp: Any, frame_id: str, radius: float = 0.08) -> Any:
    """/perception/debug/points: DELETEALL, then one sphere per candidate and the G1 -> G2 arrow."""
    from geometry_msgs.msg import Point
    from visualization_msgs.msg import Marker, MarkerArray

    out = MarkerArray()
    clear = Marker()
    clear.header.stamp, clear.header.frame_id = stamp, frame_id
    clear.ns, clear.action = MARKER_NS, Marker.DELETEALL
    out.markers.append(clear)

    def sphere(i: int, p: np.ndarray, rgba: tuple[float, float, float, float]) -> Marker:
        m = Marker()
        m.header.stamp, m.header.frame_id = stamp, frame_id
        m.ns, m.id, m.type, m.action = MARKER_NS, i, Marker.SPHERE, Marker.ADD
        m.pose.position.x, m.pose.position.y, m.pose.position.z = (float(x) for x in p)
        m.pose.orientation.w = 1.0
        m.scale.x = m.scale.y = m.scale.z = 2.0 * radius
        m.color.r, m.color.g, m.color.b, m.color.a = rgba
        return m

    n = 1
    for c in result.candidates:
        out.markers.append(sphere(n, c.position, STATUS_COLOURS[c.status]))
        n += 1
    for p in result.gravity_centres.values():
        if p is not None:
            out.markers.append(sphere(n, p, GRAVITY_CENTRE_COLOUR))
            n += 1
    if result.valid:
        arrow = Marker()
        arrow.header.stamp, arrow.header.frame_id = stamp, frame_id
        arrow.ns, arrow.id, arrow.type, arrow.action = MARKER_NS, n, Marker.ARROW, Marker.ADD
        arrow.points = [Point(x=float(a), y=float(b), z=float(c)) for a, b, c in (result.g1, result.g2)]
        arrow.pose.orientation.w = 1.0
        arrow.scale.x, arrow.scale.y, arrow.scale.z = 0.04, 0.08, 0.1
        arrow.color.r, arrow.color.a = 1.0, 1.0
        out.markers.append(arrow)
    return out


def sections_cloud(result: AxisResult, stamp: Any, frame_id: str) -> Any:
    """/perception/debug/sections: the section points with their label i."""
    labels = np.asarray(result.section_labels, dtype=np.uint8)
    return encode(np.asarray(result.section_points, dtype=np.float32).reshape(-1, 3), frame_id, stamp,
                  extra={"section": labels})
