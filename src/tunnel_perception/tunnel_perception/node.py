"""perception_node: the newest depth cloud of each camera in, G1/G2 out (paper Section 5.4).

A thin node around :class:`tunnel_perception.core.PerceptionCore` (camera slots, rate budget,
merge by ``max_age``, frame handling, heading F, step 9's gating: see there). It subscribes
``<camera>.topic`` (sensor_msgs/PointCloud2, SENSOR_QOS) for every camera in the ``cameras``
parameter, ``/vehicle/velocity``, ``/vehicle/pose`` and ``/control/mission_state``, feeds the core,
and polls it when a cloud arrives (or when the core says the next token comes: a one-shot timer).
At start-up it loads the compiled kernels (:func:`tunnel_perception.kernels.warm_up`) and says so
on its progress logger ``perception_node.progress``, which the orchestrator shows: how long it took,
or how many kernels numba had to compile (a cold cache: ``make setup`` compiles them ahead of time).

The clouds are taken raw (their CDR bytes) and read in place (:func:`tunnel_perception.pointcloud2.cloud_from_cdr`):
rclpy's deserialization would copy every cloud twice more (into a C message, then a Python one).
A malformed cloud is dropped on arrival (so it never displaces the camera's last good cloud) with a
throttled warning, and counted in the status.

Publishes ``/perception/heartbeat`` (std_msgs/Header: the header of every cloud that arrives,
on arrival, bad layouts included; control_node's "the clouds are alive"), ``/perception/axis`` (only when valid,
stamped with the newest merged cloud's stamp),
``/perception/terminated`` (std_msgs/Bool, latched; false at start, true once the step-9 counter
reaches k or an open space ends the mission, and it stays true), ``/perception/junction``
(std_msgs/String, latched: the route policy's state when it changes, e.g. "junction: straight
(openings left), junctions 1"), ``/perception/debug/points``, ``/perception/debug/sections`` and
``/perception_node/status``. ``/perception/route`` (std_msgs/String: "left", "straight right", ...)
replaces the routes of the next junctions (the ``route`` parameter).
"""

from __future__ import annotations

import sys
import time
from typing import Any

from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped, TwistStamped
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Bool, Header, String
from visualization_msgs.msg import MarkerArray

from tunnel_common.node_support import (
    COMMAND_QOS,
    LATCHED_QOS,
    SENSOR_QOS,
    LatencyStats,
    StatusPublisher,
    declare_parameters,
    progress_logger,
    run_node,
)
from tunnel_common.params import Param, ParamSet
from tunnel_common.throttle import WarningThrottle
from tunnel_perception import kernels
from tunnel_perception.core import CORE_PARAMS, PerceptionCore, PerceptionOutput
from tunnel_perception.messages import axis_pose, candidate_markers, sections_cloud
from tunnel_perception.pointcloud2 import CloudFormatError, cloud_from_cdr, decode_view
from tunnel_perception.rig import CAMERAS_PARAM, camera_param_set, mounts_from_parameters

NODE_PARAMS = ParamSet("perception_node", (
    CAMERAS_PARAM,
    Param("debug", True, "publish /perception/debug/points and /perception/debug/sections"),
    Param("warn_period", 5.0, "minimum seconds between two identical warnings", "s", greater_than=0.0),
)).merged(CORE_PARAMS, name="perception_node")


def _stamp(ns: int) -> Time:
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


class PerceptionNode(Node):
    def __init__(self, **kwargs: Any):
        super().__init__("perception_node", **kwargs)
        values = declare_parameters(self, NODE_PARAMS)
        names = values["cameras"]
        for n in names:
            values.update(declare_parameters(self, camera_param_set(n)))
        self.p = values
        self.mounts = mounts_from_parameters(values, names)
        self.warnings = WarningThrottle(self.get_logger().warning, values["warn_period"])
        kernels.warm_up(say=progress_logger(self).info)  # the core's estimator would, silently
        self.core = PerceptionCore(values, self.mounts, warn=self.warnings.warn)
        self.latency = LatencyStats()  # steps 2-9 of each estimate
        self.cycle = LatencyStats()  # each whole cycle: map insert and query, sizing, junctions, steps 2-9

        for m in self.mounts:
            # raw: the CDR bytes, read in place (cloud_from_cdr) instead of two more copies of the
            # cloud into a C message and a Python one
            self.create_subscription(PointCloud2, m.topic, lambda raw, name=m.name: self._on_cloud(name, raw),
                                     SENSOR_QOS, raw=True)
        self.create_subscription(TwistStamped, "/vehicle/velocity", self._on_velocity, SENSOR_QOS)
        self.create_subscription(PoseStamped, "/vehicle/pose", self._on_pose, SENSOR_QOS)
        self.create_subscription(String, "/control/mission_state", lambda m: self.core.on_mission(m.data),
                                 LATCHED_QOS)
        self.create_subscription(String, "/perception/route", self._on_route, COMMAND_QOS)
        self.heartbeat_pub = self.create_publisher(Header, "/perception/heartbeat", SENSOR_QOS)
        self.axis_pub = self.create_publisher(PoseStamped, "/perception/axis", COMMAND_QOS)
        self.term_pub = self.create_publisher(Bool, "/perception/terminated", LATCHED_QOS)
        self.junction_pub = self.create_publisher(String, "/perception/junction", LATCHED_QOS)
        self._junction = ""
        self.points_pub = self.create_publisher(MarkerArray, "/perception/debug/points", COMMAND_QOS)
        self.sections_pub = self.create_publisher(PointCloud2, "/perception/debug/sections", SENSOR_QOS)
        self.term_pub.publish(Bool(data=False))
        self.status = StatusPublisher(self, self._status)
        self._retry: Any = None  # one-shot timer: a waiting cloud's next token
        self.get_logger().info(
            f"{values['algorithm']} pipeline at {values['rate_hz']:g} Hz on "
            + ", ".join(f"{m.name} ({m.topic})" for m in self.mounts))

    # --- inputs -----------------------------------------------------------------------------

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_cloud(self, name: str, raw: bytes) -> None:
        try:
            msg = cloud_from_cdr(raw)
        except CloudFormatError as exc:
            self.core.on_malformed(name, f"the bytes are not a PointCloud2 ({exc})")
            return
        self.heartbeat_pub.publish(Header(stamp=Time(sec=msg.sec, nanosec=msg.nanosec), frame_id=msg.frame_id))
        try:
            points = decode_view(msg)  # zero-copy: microseconds
        except CloudFormatError as exc:
            self.core.on_malformed(name, str(exc))
            return
        self.core.on_cloud(name, points, msg.sec * 1_000_000_000 + msg.nanosec, msg.frame_id, self._now())
        self._poll()

    def _poll(self) -> None:
        """Process now if the core's rate budget allows; else a one-shot timer for its next token."""
        poll = self.core.poll(time.monotonic())
        if poll.output is not None:
            self._publish(poll.output)
        if poll.retry_in is not None and self._retry is None:
            self._retry = self.create_timer(poll.retry_in, self._on_retry)

    def _on_retry(self) -> None:
        self._retry.cancel()
        self.destroy_timer(self._retry)
        self._retry = None
        self._poll()

    def _on_velocity(self, msg: TwistStamped) -> None:
        v = msg.twist.linear
        self.core.on_velocity((v.x, v.y, v.z), self._now())

    def _on_pose(self, msg: PoseStamped) -> None:
        p, o = msg.pose.position, msg.pose.orientation
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        self.core.on_pose(stamp, (p.x, p.y, p.z), (o.x, o.y, o.z, o.w), self._now())

    def _on_route(self, msg: String) -> None:
        routes = [r for r in msg.data.replace(",", " ").split() if r]
        try:
            self.core.set_route(routes)
        except ValueError as exc:
            self.get_logger().error(f"/perception/route '{msg.data}' ignored: {exc}")
            return
        self.get_logger().info(f"route for the next junctions: {', '.join(routes) or 'straight on'}")

    # --- outputs ----------------------------------------------------------------------------

    def _publish(self, out: PerceptionOutput) -> None:
        result, stamp, frame = out.result, _stamp(out.stamp_ns), self.p["base_frame"]
        self.latency.add(result.latency_s)
        self.cycle.add(out.cycle_s)
        if result.valid:
            self.axis_pub.publish(axis_pose(result, stamp, frame))
        if out.route is not None and out.route.describe() != self._junction:
            self._junction = out.route.describe()
            self.junction_pub.publish(String(data=self._junction))
            if out.route.mode != "tunnel":
                self.get_logger().info(f"junction: {self._junction}")
        if out.terminated_now:
            self.term_pub.publish(Bool(data=True))
            self.get_logger().warning(f"terminating: {out.reason}")
        if self.p["debug"]:
            self.points_pub.publish(candidate_markers(result, stamp, frame))
            if self.sections_pub.get_subscription_count() > 0:
                self.sections_pub.publish(sections_cloud(result, stamp, frame))

    def _status(self) -> tuple[str, str, dict[str, Any]]:
        level, message, values = self.core.status(self._now())
        values["latency_ms_p50"] = self.latency.percentile(50)
        values["latency_ms_p99"] = self.latency.percentile(99)
        values["cycle_ms_p50"] = self.cycle.percentile(50)
        values["cycle_ms_p99"] = self.cycle.percentile(99)
        return level, message, values


def main(args: list[str] | None = None) -> None:
    sys.exit(run_node(PerceptionNode, args))


if __name__ == "__main__":
    main()
