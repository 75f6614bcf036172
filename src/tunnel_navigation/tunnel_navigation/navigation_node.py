"""navigation_node: /perception/axis + /vehicle/pose -> /navigation/goal, /navigation/velocity.

Subscribes
  /perception/axis        geometry_msgs/PoseStamped (base_link, stamped with the cloud's time)
  /perception/terminated  std_msgs/Bool (latched)
  /vehicle/pose           geometry_msgs/PoseStamped (map)
Publishes
  /navigation/goal        geometry_msgs/PoseStamped (map): G1, x axis toward G2
  /navigation/velocity    geometry_msgs/TwistStamped (map): law (6) velocity for velocity mode (28)
  /navigation/terminated  std_msgs/Bool (latched): forwards perception's termination
  /navigation_node/status diagnostic_msgs/DiagnosticStatus

A thin node around :class:`tunnel_navigation.core.NavigationCore`: each estimate is placed in map
with the pose at the cloud's stamp and law (6) evaluated there. An estimate whose pose is unknown
(older than the pose history, or no pose yet) or a malformed message is dropped with a throttled
warning and counted.
"""

from __future__ import annotations

import sys

from geometry_msgs.msg import PoseStamped, TwistStamped
from rclpy.node import Node
from std_msgs.msg import Bool

from tunnel_common.geometry import quat_to_matrix
from tunnel_common.node_support import (
    COMMAND_QOS,
    LATCHED_QOS,
    SENSOR_QOS,
    LatencyStats,
    StatusPublisher,
    declare_parameters,
    run_node,
    stamp_to_seconds,
)
from tunnel_navigation.axis_goal import NavigationCommand
from tunnel_navigation.core import CORE_PARAMS, NavigationCore

NODE_PARAMS = CORE_PARAMS.merged(name="navigation_node")


def goal_messages(cmd: NavigationCommand, stamp) -> tuple[PoseStamped, TwistStamped]:
    """/navigation/goal and /navigation/velocity of a command, stamped with the cloud's time."""
    goal = PoseStamped()
    goal.header.stamp = stamp
    goal.header.frame_id = "map"
    goal.pose.position.x, goal.pose.position.y, goal.pose.position.z = map(float, cmd.goal_position)
    (goal.pose.orientation.x, goal.pose.orientation.y, goal.pose.orientation.z,
     goal.pose.orientation.w) = map(float, cmd.goal_orientation)
    vel = TwistStamped()
    vel.header = goal.header
    vel.twist.linear.x, vel.twist.linear.y, vel.twist.linear.z = map(float, cmd.velocity)
    return goal, vel


class NavigationNode(Node):
    def __init__(self) -> None:
        super().__init__("navigation_node")
        self.p = declare_parameters(self, NODE_PARAMS)
        self.core = NavigationCore(self.p)
        self.goal_pub = self.create_publisher(PoseStamped, "/navigation/goal", COMMAND_QOS)
        self.vel_pub = self.create_publisher(TwistStamped, "/navigation/velocity", COMMAND_QOS)
        self.term_pub = self.create_publisher(Bool, "/navigation/terminated", LATCHED_QOS)
        self.create_subscription(PoseStamped, "/vehicle/pose", self._on_pose, SENSOR_QOS)
        self.create_subscription(PoseStamped, "/perception/axis", self._on_axis, COMMAND_QOS)
        self.create_subscription(Bool, "/perception/terminated", self._on_terminated, LATCHED_QOS)
        self.latency = LatencyStats()
        self.term_pub.publish(Bool(data=False))
        self.status = StatusPublisher(self, self._status)

    def _status(self):
        level, msg, values = self.core.status()
        return level, msg, {**values, "latency_p50_ms": self.latency.percentile(50),
                            "latency_p99_ms": self.latency.percentile(99)}

    def _on_pose(self, msg: PoseStamped) -> None:
        p, q = msg.pose.position, msg.pose.orientation
        if not self.core.on_pose(stamp_to_seconds(msg.header.stamp), (p.x, p.y, p.z), (q.x, q.y, q.z, q.w)):
            self.get_logger().warning("dropping a malformed /vehicle/pose", throttle_duration_sec=2.0)

    def _on_terminated(self, msg: Bool) -> None:
        if self.core.on_terminated(msg.data):
            self.get_logger().info("perception terminated: forwarding /navigation/terminated")
            self.term_pub.publish(Bool(data=True))

    def _on_axis(self, msg: PoseStamped) -> None:
        t0 = self.get_clock().now()
        q = msg.pose.orientation
        try:
            direction = quat_to_matrix([q.x, q.y, q.z, q.w])[:, 0]
        except ValueError:
            direction = (float("nan"),) * 3
        p = msg.pose.position
        before = self.core.counts.dropped_no_pose
        cmd = self.core.on_axis(stamp_to_seconds(msg.header.stamp), (p.x, p.y, p.z), direction)
        if cmd is None:
            if self.core.counts.dropped_no_pose > before:
                self.get_logger().warning(f"no vehicle pose at the axis time {stamp_to_seconds(msg.header.stamp):.3f}: "
                                          "estimate dropped", throttle_duration_sec=2.0)
            else:
                self.get_logger().warning("dropping a malformed /perception/axis", throttle_duration_sec=2.0)
            return
        goal, vel = goal_messages(cmd, msg.header.stamp)
        self.goal_pub.publish(goal)
        self.vel_pub.publish(vel)
        self.latency.add((self.get_clock().now() - t0).nanoseconds * 1e-9)


def main(args: list[str] | None = None) -> None:
    sys.exit(run_node(NavigationNode, args))


if __name__ == "__main__":
    main()
