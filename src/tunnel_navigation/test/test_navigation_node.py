"""navigation_node as its own process on a real rclpy graph (loopback)."""

import math
import subprocess

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseStamped, TwistStamped
from std_msgs.msg import Bool

from tunnel_common.geometry import quat_from_yaw, quat_to_matrix
from tunnel_common.node_support import COMMAND_QOS, LATCHED_QOS, seconds_to_stamp
from tunnelnav_testing import RosProbe, node_executable, start_node, stop_process

pytestmark = pytest.mark.ros


def pose_msg(t, xyz, q, frame):
    m = PoseStamped()
    m.header.stamp = seconds_to_stamp(t)
    m.header.frame_id = frame
    m.pose.position.x, m.pose.position.y, m.pose.position.z = map(float, xyz)
    m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z, m.pose.orientation.w = map(float, q)
    return m


def test_goal_and_velocity_from_axis_and_pose(tmp_path):
    proc = start_node("tunnel_navigation", "navigation_node", {"v": 0.4, "r": 0.5, "delta": 0.1},
                      log=tmp_path / "nav.log")
    try:
        with RosProbe("nav_probe") as probe:
            goals, vels, terms = [], [], []
            pose_pub = probe.node.create_publisher(PoseStamped, "/vehicle/pose", COMMAND_QOS)
            axis_pub = probe.node.create_publisher(PoseStamped, "/perception/axis", COMMAND_QOS)
            term_pub = probe.node.create_publisher(Bool, "/perception/terminated", LATCHED_QOS)
            probe.node.create_subscription(PoseStamped, "/navigation/goal", goals.append, COMMAND_QOS)
            probe.node.create_subscription(TwistStamped, "/navigation/velocity", vels.append, COMMAND_QOS)
            probe.node.create_subscription(Bool, "/navigation/terminated", terms.append, LATCHED_QOS)
            statuses: list[dict[str, str]] = []
            probe.node.create_subscription(DiagnosticStatus, "/navigation_node/status",
                                           lambda m: statuses.append({kv.key: kv.value for kv in m.values}),
                                           COMMAND_QOS)
            assert probe.spin_until(lambda: pose_pub.get_subscription_count() and axis_pub.get_subscription_count(),
                                    20), "navigation_node did not come up"
            # the vehicle yawed 90 deg (facing +y) at t=100 s, then turned away: the estimate of t=100
            # must be placed with the pose of t=100
            yaw90 = quat_from_yaw(math.pi / 2)
            def publish_estimate():
                pose_pub.publish(pose_msg(100.0, [2, 3, 1], yaw90, "map"))
                pose_pub.publish(pose_msg(100.1, [2, 3.04, 1], quat_from_yaw(0.0), "map"))
                probe.spin_for(0.1)
                axis_pub.publish(pose_msg(100.0, [1.25, 0.1, 0.0], [0, 0, 0, 1], "base_link"))
                return probe.spin_until(lambda: goals and vels, 0.5)

            # a pose stream is best effort: repeat until discovery has matched both ends
            assert any(publish_estimate() for _ in range(20))
            g = goals[-1]
            assert g.header.frame_id == "map"
            assert np.allclose([g.pose.position.x, g.pose.position.y, g.pose.position.z], [1.9, 4.25, 1.0])
            q = g.pose.orientation
            assert np.allclose(quat_to_matrix([q.x, q.y, q.z, q.w])[:, 0], [0, 1, 0], atol=1e-6)
            v = vels[-1].twist.linear
            assert math.hypot(v.x, v.y, v.z) == pytest.approx(0.4) and v.y > 0.3
            # an estimate from a time with no pose is dropped (the node counts it), not misplaced
            axis_pub.publish(pose_msg(50.0, [1.25, 0.0, 0.0], [0, 0, 0, 1], "base_link"))
            assert probe.spin_until(lambda: statuses and int(statuses[-1].get("dropped_no_pose", 0)) >= 1, 20)
            assert [g.header.stamp.sec for g in goals if g.header.stamp.sec != 100] == []
            term_pub.publish(Bool(data=True))
            assert probe.spin_until(lambda: terms and terms[-1].data, 10)
    finally:
        assert stop_process(proc) in (0, -2)


def test_bad_parameter_refuses_to_start():
    proc = subprocess.run([node_executable("tunnel_navigation", "navigation_node"), "--ros-args",
                           "-p", "d1:=3.0", "-p", "d2:=1.0"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines()[-1] == \
        "navigation_node: parameter 'd2' = 1 must be greater than d1 = 3"
