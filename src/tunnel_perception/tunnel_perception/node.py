"""perception_node: the newest depth cloud of each camera in, G1/G2 out (paper Section 5.4).

Subscribes ``<camera>.topic`` (sensor_msgs/PointCloud2, SENSOR_QOS) for every camera in the
``cameras`` parameter and keeps only the newest message of each (no queue, no backlog). A new
cloud is processed on arrival (no wait for a timer tick: that would add up to a period of
latency) when the rate budget allows: a token bucket refilled at ``rate_hz`` (paper: 2-10 Hz)
holding at most ``BURST`` estimates, so ``rate_hz`` is the most estimates per second on average
and a camera at ``rate_hz`` whose clouds arrive unevenly (DDS, load) still has every cloud
processed. A cloud that finds the bucket empty waits for the next token (a one-shot timer) and is
processed then unless a newer one arrived meanwhile (which takes its place): never a stale cloud
while fresh ones arrive.
The clouds of all cameras whose stamps are within ``max_age`` of the newest are merged in
base_link with their static transforms (parameters, see :mod:`tunnel_perception.rig`), and the
estimator (:class:`tunnel_perception.pipeline.AxisEstimator`) runs on them.

Heading F: ``/vehicle/velocity`` (TwistStamped, linear in map) rotated into base_link with the
attitude of ``/vehicle/pose``; when either is older than ``velocity_timeout`` or the speed is
below ``min_speed``, F is the body x axis (forward).

Step 9's counter runs only while ``/control/mission_state`` is one of ``count_states`` (default
AUTONOMOUS and FAILSAFE_HOLD): standing on the floor, taking off or landing, the sections ahead
are not a tunnel seen in flight, and a termination then would end the mission before it starts.
FAILSAFE_HOLD counts because control_node holds there when the axis estimates stop — at the
tunnel's open end, when the counter has not yet reached k — and leaves it for TERMINATING when
perception terminates (a hold for want of clouds processes no cloud, so it cannot count). Without
any mission state (replay, benches, a bare graph) the counter always runs.

A malformed cloud is dropped on arrival, so it never displaces the camera's last good cloud.

The clouds are taken raw (their CDR bytes) and read in place (:func:`tunnel_perception.pointcloud2.cloud_from_cdr`):
rclpy's deserialization would copy every cloud twice more (into a C message, then a Python one).

Publishes ``/perception/heartbeat`` (std_msgs/Header: the header of every cloud that arrives,
on arrival, bad layouts included; control_node's "the clouds are alive"), ``/perception/axis`` (only when valid,
stamped with the newest merged cloud's stamp),
``/perception/terminated`` (std_msgs/Bool, latched; false at start, true once the step-9 counter
reaches k, and it stays true), ``/perception/debug/points``, ``/perception/debug/sections`` and
``/perception_node/status``. A malformed cloud (CloudFormatError) or one whose frame_id is not
the camera's frame is dropped with a throttled warning and counted in the status.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped, TwistStamped
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Bool, Header, String
from visualization_msgs.msg import MarkerArray

from tunnel_navigation.geometry import quat_to_matrix
from tunnel_navigation.node_support import (
    COMMAND_QOS,
    LATCHED_QOS,
    SENSOR_QOS,
    LatencyStats,
    StatusPublisher,
    declare_parameters,
    run_node,
    stamp_to_seconds,
)
from tunnel_navigation.params import Param, ParamSet
from tunnel_perception.cloud_ops import CloudView
from tunnel_perception.messages import axis_pose, candidate_markers, sections_cloud
from tunnel_perception.pipeline import PERCEPTION_PARAMS, AxisEstimator, AxisResult
from tunnel_perception.pointcloud2 import CloudFormatError, cloud_from_cdr, decode_view
from tunnel_perception.rig import CAMERAS_PARAM, CameraMount, camera_param_set, mounts_from_parameters

NODE_PARAMS = ParamSet("perception_node", (
    CAMERAS_PARAM,
    Param("rate_hz", 10.0, "most estimates per second (paper: 2-10 Hz); a cloud is processed on arrival when "
          "the last estimate is not too recent", "Hz", greater_than=0.0, at_most=100.0),
    Param("max_age", 0.3, "clouds older than this relative to the newest one are not merged", "s",
          greater_than=0.0),
    Param("stale_after", 1.0, "no new cloud for this long (node clock) makes the status WARN", "s",
          greater_than=0.0),
    Param("velocity_timeout", 0.5, "vehicle velocity/pose older than this is unknown: F = body x", "s",
          greater_than=0.0),
    Param("base_frame", "base_link", "frame of the estimates and debug topics"),
    Param("debug", True, "publish /perception/debug/points and /perception/debug/sections"),
    Param("count_states", ["AUTONOMOUS", "FAILSAFE_HOLD"],
          "mission states (/control/mission_state) in which step 9's counter runs; elsewhere (on the ground, "
          "taking off, landing) it is held at 0. Without a mission it always runs"),
    Param("warn_period", 5.0, "minimum seconds between two identical warnings", "s", greater_than=0.0),
))


#: Estimates that may run back to back (the token bucket's size): a camera at rate_hz jitters
#: around its period, and a cloud that comes early must not be skipped for it.
BURST = 2.0


@dataclass
class _Latest:
    points: np.ndarray | None = None  # the cloud's decoded view (a view of its CDR bytes)
    header: Header | None = None  # its stamp and frame, as a message
    received: float = -np.inf  # node clock seconds
    processed: bool = True


class PerceptionNode(Node):
    def __init__(self, **kwargs: Any):
        super().__init__("perception_node", **kwargs)
        values = declare_parameters(self, NODE_PARAMS.merged(PERCEPTION_PARAMS, name="perception_node"))
        names = values["cameras"]
        for n in names:
            values.update(declare_parameters(self, camera_param_set(n)))
        self.mounts: tuple[CameraMount, ...] = mounts_from_parameters(values, names)
        self.p = values
        self.estimator = AxisEstimator({k: values[k] for k in PERCEPTION_PARAMS.names})
        self.latest = {m.name: _Latest() for m in self.mounts}
        self.counts = {"processed": 0, "malformed": 0, "wrong_frame": 0, "not_merged": 0, "invalid": 0}
        self.latency = LatencyStats()
        self.last: AxisResult | None = None
        self.terminated = False
        self._warned: dict[str, float] = {}
        self._velocity: tuple[float, np.ndarray] | None = None  # (received, v_map)
        self._attitude: tuple[float, np.ndarray] | None = None  # (received, R_map_base)

        for m in self.mounts:
            # raw: the CDR bytes, read in place (cloud_from_cdr) instead of two more copies of the
            # cloud into a C message and a Python one
            self.create_subscription(PointCloud2, m.topic, lambda raw, name=m.name: self._on_cloud(name, raw),
                                     SENSOR_QOS, raw=True)
        self.create_subscription(TwistStamped, "/vehicle/velocity", self._on_velocity, SENSOR_QOS)
        self.create_subscription(PoseStamped, "/vehicle/pose", self._on_pose, SENSOR_QOS)
        self.mission: str | None = None
        self.create_subscription(String, "/control/mission_state", self._on_mission, LATCHED_QOS)
        self.heartbeat_pub = self.create_publisher(Header, "/perception/heartbeat", SENSOR_QOS)
        self.axis_pub = self.create_publisher(PoseStamped, "/perception/axis", COMMAND_QOS)
        self.term_pub = self.create_publisher(Bool, "/perception/terminated", LATCHED_QOS)
        self.points_pub = self.create_publisher(MarkerArray, "/perception/debug/points", COMMAND_QOS)
        self.sections_pub = self.create_publisher(PointCloud2, "/perception/debug/sections", SENSOR_QOS)
        self.term_pub.publish(Bool(data=False))
        self.status = StatusPublisher(self, self._status)
        self._tokens, self._refilled = BURST, time.monotonic()  # the rate budget (token bucket)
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
            self.counts["malformed"] += 1
            self._warn("malformed", f"camera {name}: dropping bytes that are not a PointCloud2: {exc}")
            return
        header = Header(stamp=Time(sec=msg.sec, nanosec=msg.nanosec), frame_id=msg.frame_id)
        self.heartbeat_pub.publish(header)  # first: the clouds are alive, whatever they hold
        try:
            points = decode_view(msg)  # zero-copy: microseconds
        except CloudFormatError as exc:
            self.counts["malformed"] += 1
            self._warn("malformed", f"camera {name}: dropping a malformed PointCloud2: {exc}")
            return
        slot = self.latest[name]
        slot.points, slot.header = points, header
        slot.received, slot.processed = self._now(), False
        self._process_if_due()

    def _process_if_due(self) -> None:
        """An estimate now if a cloud waits and the rate budget has a token; else a one-shot timer
        for the next token."""
        if all(s.processed for s in self.latest.values()):
            return
        rate, now = self.p["rate_hz"], time.monotonic()
        self._tokens = min(BURST, self._tokens + (now - self._refilled) * rate)
        self._refilled = now
        if self._tokens >= 1.0 - 1e-9:  # (a timer may fire a hair early)
            self._tokens = max(0.0, self._tokens - 1.0)
            self.process()
        elif self._retry is None:
            self._retry = self.create_timer((1.0 - self._tokens) / rate, self._on_retry)

    def _on_retry(self) -> None:
        self._retry.cancel()
        self.destroy_timer(self._retry)
        self._retry = None
        self._process_if_due()

    def _on_mission(self, msg: String) -> None:
        self.mission = msg.data

    def _on_velocity(self, msg: TwistStamped) -> None:
        v = np.array([msg.twist.linear.x, msg.twist.linear.y, msg.twist.linear.z], dtype=float)
        self._velocity = (self._now(), v)

    def _on_pose(self, msg: PoseStamped) -> None:
        o = msg.pose.orientation
        try:
            R = quat_to_matrix([o.x, o.y, o.z, o.w])
        except ValueError:
            self._warn("pose", "ignoring /vehicle/pose with a zero quaternion")
            return
        self._attitude = (self._now(), R)

    def velocity_base(self) -> np.ndarray | None:
        """The vehicle velocity in base_link, or None when unknown or stale."""
        now, timeout = self._now(), self.p["velocity_timeout"]
        if self._velocity is None or self._attitude is None:
            return None
        (tv, v_map), (ta, R_map_base) = self._velocity, self._attitude
        if now - tv > timeout or now - ta > timeout:
            return None
        return R_map_base.T @ v_map

    def _warn(self, key: str, text: str) -> None:
        """A warning at most once per ``warn_period`` for each kind (key) of problem."""
        now = self._now()
        if now - self._warned.get(key, -np.inf) >= self.p["warn_period"]:
            self._warned[key] = now
            self.get_logger().warning(text)

    # --- processing -------------------------------------------------------------------------

    def _views(self) -> tuple[list[CloudView], Any]:
        """Decoded views of the newest clouds to merge, and the newest stamp among them."""
        fresh = [(m, self.latest[m.name]) for m in self.mounts if self.latest[m.name].points is not None]
        if not fresh:
            return [], None
        stamps = {m.name: stamp_to_seconds(s.header.stamp) for m, s in fresh}
        newest = max(stamps.values())
        views, stamp, best = [], None, -np.inf
        for m, slot in fresh:
            if newest - stamps[m.name] > self.p["max_age"]:
                if not slot.processed:
                    self.counts["not_merged"] += 1
                continue
            if slot.header.frame_id != m.frame:
                if not slot.processed:
                    self.counts["wrong_frame"] += 1
                    self._warn("frame", f"camera {m.name}: dropping a cloud in frame '{slot.header.frame_id}' "
                               f"(expected '{m.frame}')")
                slot.processed = True
                continue
            views.append(CloudView(slot.points, m.R_base_optical, m.t_base_optical))
            if stamps[m.name] > best:
                best, stamp = stamps[m.name], slot.header.stamp
        return views, stamp

    def process(self) -> None:
        """One estimate on the newest clouds, if any camera has a new one."""
        if all(s.processed for s in self.latest.values()):
            return
        views, stamp = self._views()
        for s in self.latest.values():
            s.processed = True
        if not views:
            return
        counting = self.mission is None or self.mission in self.p["count_states"]
        result = self.estimator.estimate_views(views, self.velocity_base())
        if not counting:  # step 9 counts only in flight along the tunnel (count_states)
            self.estimator.reset()
        self.latency.add(result.latency_s)
        self.counts["processed"] += 1
        self.last = result
        frame = self.p["base_frame"]
        if result.valid:
            self.axis_pub.publish(axis_pose(result, stamp, frame))
        else:
            self.counts["invalid"] += 1
        if counting and result.terminated and not self.terminated:
            self.terminated = True
            self.term_pub.publish(Bool(data=True))
            self.get_logger().warning(f"terminating: fewer than 2 valid points for {self.p['k']} cycles (step 9)")
        if self.p["debug"]:
            self.points_pub.publish(candidate_markers(result, stamp, frame))
            if self.sections_pub.get_subscription_count() > 0:
                self.sections_pub.publish(sections_cloud(result, stamp, frame))

    # --- status -----------------------------------------------------------------------------

    def _status(self) -> tuple[str, str, dict[str, Any]]:
        r = self.last
        now = self._now()
        newest = max((s.received for s in self.latest.values()), default=-np.inf)
        values: dict[str, Any] = {
            "algorithm": self.p["algorithm"],
            "valid_count": r.n_valid if r else 0,
            "counter": r.counter if r else 0,
            "mode": r.mode if r else "waiting",
            "terminated": self.terminated,
            "latency_ms_p50": self.latency.percentile(50),
            "latency_ms_p99": self.latency.percentile(99),
            "points": r.n_points if r else 0,
            "dropped": self.counts["malformed"] + self.counts["wrong_frame"],
            **self.counts,
            "velocity_known": self.velocity_base() is not None,
        }
        if self.terminated:
            return "WARN", "terminated (step 9)", values
        if now - newest > self.p["stale_after"]:
            return "WARN", f"no cloud for more than {self.p['stale_after']:g} s", values
        if r is not None and not r.valid:
            return "WARN", f"no valid G1/G2 (counter {r.counter}/{self.p['k']})", values
        return "OK", "tracking" if r else "waiting for clouds", values


def main(args: list[str] | None = None) -> None:
    sys.exit(run_node(PerceptionNode, args))


if __name__ == "__main__":
    main()
