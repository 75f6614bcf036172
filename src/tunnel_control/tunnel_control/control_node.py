"""control_node: the mission and the sliding-mode controller at 100 Hz (paper Sections 5.2-5.3, 6).

Subscribes
  /navigation/goal        geometry_msgs/PoseStamped (map): G1, x axis toward G2 (minjerk | trapezoid)
  /navigation/velocity    geometry_msgs/TwistStamped (map): law (6) velocity (trajectory = velocity)
  /navigation/terminated  std_msgs/Bool (latched): perception's step-9 termination
  /vehicle/pose           geometry_msgs/PoseStamped (map; base_link FLU in map ENU)
  /vehicle/velocity       geometry_msgs/TwistStamped (linear: map ENU)
  /vehicle/state          diagnostic_msgs/DiagnosticStatus (latched): armed, offboard, link, landed,
                          estimator_ok (false: no arming, the preflight waits)
  /perception/heartbeat   std_msgs/Header (cloud_heartbeat = perception, the default): perception_node
                          sends one for every cloud that reaches it; the newest is "the clouds are
                          alive" (and perception with them)
  <cloud_topics>          sensor_msgs/PointCloud2 (cloud_heartbeat = clouds): the camera streams
                          themselves as the heartbeat, independent of perception; subscribed raw
                          (never deserialised), but DDS still delivers every cloud (megabytes at
                          30 Hz) to this process as well
Publishes
  /control/setpoint       geometry_msgs/PoseStamped at ``rate`` (100 Hz): orientation = desired
                          attitude of base_link in map; position.x = normalised thrust [0, 1]
                          (capped at max_thrust); position.y = body yaw-rate feed-forward (rad/s);
                          position.z = 0. Nothing is published while the mission says so
                          (preflight without pose, FCU in charge, stale pose).
  /control/mission_state  std_msgs/String (latched): PREFLIGHT ... FAILSAFE_LAND (tunnel_control.mission)
  /control_node/status    diagnostic_msgs/DiagnosticStatus: state, reason, preflight_waiting (the
                          failing preflight checks), loop period p50/p99 ...,
                          hover_thrust (the online estimate, %.3f), hover_thrust_std,
                          hover_thrust_converged ("true"/"false")
Calls the bridge's std_srvs/Trigger services /vehicle/offboard, /vehicle/arm, /vehicle/land,
/vehicle/disarm when the mission asks (asynchronously; retried by the mission).
Offers /control/start (autostart = false) and /control/land (operator: land now) as Trigger services.

All times are the node's ROS clock; message stamps are compared with it for freshness.
"""

from __future__ import annotations

import math
import sys
import time
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseStamped, TwistStamped
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Bool, Header, String
from std_srvs.srv import Trigger

from tunnel_common.geometry import quat_to_matrix
from tunnel_common.node_support import (
    COMMAND_QOS,
    LATCHED_QOS,
    SENSOR_QOS,
    LatencyStats,
    StatusPublisher,
    declare_parameters,
    run_node,
    seconds_to_stamp,
    stamp_to_seconds,
)
from tunnel_common.params import Param, ParamSet
from tunnel_common.throttle import WarningThrottle
from tunnel_control.control_core import CONTROL_PARAMS, ControlCore
from tunnel_control.mission import ACTIONS, MissionState

HEARTBEAT_TOPIC = "/perception/heartbeat"
HEARTBEAT_SOURCES = ("perception", "clouds")

NODE_PARAMS = ParamSet("control_node", (
    Param("cloud_heartbeat", "perception", f"what says the clouds are alive: 'perception' ({HEARTBEAT_TOPIC}, "
          "one per cloud perception_node receives) or 'clouds' (the cloud_topics themselves)",
          choices=HEARTBEAT_SOURCES),
    Param("cloud_topics", ["/camera/front/points"], "PointCloud2 topics whose arrivals are the cloud heartbeat "
          "(cloud_heartbeat = clouds)"),
    Param("frame_id", "map", "frame of goals, pose and setpoints"),
    Param("warn_period", 5.0, "minimum seconds between two identical warnings", "s", greater_than=0.0),
))
CONTROL_NODE_PARAMS = CONTROL_PARAMS.merged(NODE_PARAMS, name="control_node")
_FAILSAFES = (MissionState.FAILSAFE_HOLD, MissionState.FAILSAFE_LAND)


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


class ControlNode(Node):
    def __init__(self, **kwargs: Any):
        super().__init__("control_node", **kwargs)
        self.p = declare_parameters(self, CONTROL_NODE_PARAMS)
        self.core = ControlCore(self.p)
        self._warnings = WarningThrottle(self.get_logger().warning, self.p["warn_period"])
        self.counts = {"setpoints": 0, "goals": 0, "goals_dropped": 0, "velocity_dropped": 0, "pose_dropped": 0,
                       "requests": 0, "request_failures": 0}
        self.answers: dict[str, str] = {}
        self.period = LatencyStats(window=1000)
        self.step_cost = LatencyStats(window=1000)
        self._last_tick: float | None = None
        self._last_state: MissionState | None = None
        self._logged = 0  # mission history entries logged
        self.last_setpoint: Any = None

        self.setpoint_pub = self.create_publisher(PoseStamped, "/control/setpoint", COMMAND_QOS)
        self.state_pub = self.create_publisher(String, "/control/mission_state", LATCHED_QOS)
        self.create_subscription(PoseStamped, "/navigation/goal", self._on_goal, COMMAND_QOS)
        self.create_subscription(TwistStamped, "/navigation/velocity", self._on_velocity_cmd, COMMAND_QOS)
        self.create_subscription(Bool, "/navigation/terminated", self._on_terminated, LATCHED_QOS)
        self.create_subscription(PoseStamped, "/vehicle/pose", self._on_pose, SENSOR_QOS)
        self.create_subscription(TwistStamped, "/vehicle/velocity", self._on_twist, SENSOR_QOS)
        self.create_subscription(DiagnosticStatus, "/vehicle/state", self._on_vehicle_state, LATCHED_QOS)
        if self.p["cloud_heartbeat"] == "perception":
            self.create_subscription(Header, HEARTBEAT_TOPIC, self._on_cloud, SENSOR_QOS, raw=True)
        else:
            for topic in self.p["cloud_topics"]:
                self.create_subscription(PointCloud2, topic, self._on_cloud, SENSOR_QOS, raw=True)
        self.clients_ = {a: self.create_client(Trigger, f"/vehicle/{a}") for a in ACTIONS}
        self.create_service(Trigger, "/control/start", self._srv_start)
        self.create_service(Trigger, "/control/land", self._srv_land)
        self.status = StatusPublisher(self, self._status)
        self.timer = self.create_timer(1.0 / self.p["rate"], self._tick)
        self.get_logger().info(f"control_node: trajectory={self.p['trajectory']}, stop_policy={self.p['stop_policy']}, "
                               f"{self.p['rate']:g} Hz, max_thrust={self.p['max_thrust']:g}, "
                               f"hover_thrust={self.p['hover_thrust']:g} "
                               f"({'estimated online' if self.p['estimate_hover_thrust'] else 'fixed'})")

    # --- helpers -------------------------------------------------------------------------------

    def now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _warn(self, key: str, text: str) -> None:
        self._warnings.warn(key, text)

    def _frame_ok(self, msg: Any, what: str) -> bool:
        if msg.header.frame_id != self.p["frame_id"]:
            self._warn(f"frame-{what}", f"{what} dropped: frame '{msg.header.frame_id}' is not '{self.p['frame_id']}'")
            return False
        return True

    # --- inputs --------------------------------------------------------------------------------

    def _on_cloud(self, _raw: bytes) -> None:
        self.core.on_cloud(self.now())

    def _on_goal(self, msg: PoseStamped) -> None:
        if not self._frame_ok(msg, "/navigation/goal"):
            self.counts["goals_dropped"] += 1
            return
        p, o = msg.pose.position, msg.pose.orientation
        q = (o.x, o.y, o.z, o.w)
        if not _finite(p.x, p.y, p.z, *q) or sum(x * x for x in q) < 1e-6:
            self.counts["goals_dropped"] += 1
            self._warn("goal-bad", "/navigation/goal dropped: non-finite position or orientation")
            return
        direction = quat_to_matrix(q)[:, 0]
        if self.core.on_goal(self.now(), [p.x, p.y, p.z], direction, stamp=stamp_to_seconds(msg.header.stamp)):
            self.counts["goals"] += 1
        else:
            self.counts["goals_dropped"] += 1
            self._warn("goal-stale", "/navigation/goal dropped: older than goal_max_age = "
                       f"{self.p['goal_max_age']:g} s or degenerate")

    def _on_velocity_cmd(self, msg: TwistStamped) -> None:
        v = msg.twist.linear
        if not self._frame_ok(msg, "/navigation/velocity") or not self.core.on_velocity_command(
                self.now(), [v.x, v.y, v.z], stamp=stamp_to_seconds(msg.header.stamp)):
            self.counts["velocity_dropped"] += 1
            self._warn("vel-bad", "/navigation/velocity dropped: stale, non-finite or in the wrong frame")

    def _on_terminated(self, msg: Bool) -> None:
        self.core.on_terminated(self.now(), bool(msg.data))

    def _on_pose(self, msg: PoseStamped) -> None:
        p, o = msg.pose.position, msg.pose.orientation
        q = (o.x, o.y, o.z, o.w)
        if not self._frame_ok(msg, "/vehicle/pose") or not _finite(p.x, p.y, p.z, *q) or sum(x * x for x in q) < 1e-6:
            self.counts["pose_dropped"] += 1
            self._warn("pose-bad", "/vehicle/pose dropped: non-finite, zero quaternion or wrong frame")
            return
        self.core.on_pose(self.now(), [p.x, p.y, p.z], np.asarray(q) / math.sqrt(sum(x * x for x in q)))

    def _on_twist(self, msg: TwistStamped) -> None:
        v = msg.twist.linear
        if not _finite(v.x, v.y, v.z):
            self.counts["pose_dropped"] += 1
            self._warn("twist-bad", "/vehicle/velocity dropped: non-finite")
            return
        self.core.on_twist(self.now(), [v.x, v.y, v.z], stamp=stamp_to_seconds(msg.header.stamp))

    def _on_vehicle_state(self, msg: DiagnosticStatus) -> None:
        kv = {k.key: k.value.strip().lower() for k in msg.values}
        tri = {"true": True, "false": False}
        self.core.on_vehicle_state(kv.get("armed") == "true", kv.get("offboard") == "true",
                                   kv.get("link") == "up", tri.get(kv.get("landed", "unknown")),
                                   tri.get(kv.get("estimator_ok", "unknown")))

    def _srv_start(self, _req: Trigger.Request, resp: Trigger.Response) -> Trigger.Response:
        self.core.request_start()
        resp.success, resp.message = True, f"start requested (mission state {self.core.state.value})"
        return resp

    def _srv_land(self, _req: Trigger.Request, resp: Trigger.Response) -> Trigger.Response:
        self.core.request_abort()
        resp.success, resp.message = True, f"landing requested (mission state {self.core.state.value})"
        return resp

    # --- the loop ------------------------------------------------------------------------------

    def _tick(self) -> None:
        wall = time.perf_counter()
        if self._last_tick is not None:
            self.period.add(wall - self._last_tick)
        self._last_tick = wall
        t = self.now()
        out = self.core.step(t)
        if self.core.stall > 0.2:
            self._warn("stall", f"the control loop was not scheduled for {self.core.stall:.2f} s (a loaded "
                       "computer): the inputs are judged from the next cycle")
        for action in out.mission.actions:
            self._request(action)
        sp = out.setpoint
        if sp is not None:
            msg = PoseStamped()
            msg.header.stamp = seconds_to_stamp(t)
            msg.header.frame_id = self.p["frame_id"]
            q = sp.attitude_xyzw
            msg.pose.orientation.x, msg.pose.orientation.y, msg.pose.orientation.z, msg.pose.orientation.w = (
                float(q[0]), float(q[1]), float(q[2]), float(q[3]))
            msg.pose.position.x = float(sp.thrust_normalised)
            msg.pose.position.y = float(sp.yaw_rate_ff)
            msg.pose.position.z = 0.0
            self.setpoint_pub.publish(msg)
            self.counts["setpoints"] += 1
        self.last_setpoint = sp
        for line in self.core.hover.pop_events():  # hover-thrust estimate converged / reached a bound
            self.get_logger().info(line)
        if out.mission.state != self._last_state:
            self.state_pub.publish(String(data=out.mission.state.value))
            self._last_state = out.mission.state
        entered = self.core.mission.history[self._logged:]  # every entry, also a state re-entered for a new cause
        self._logged += len(entered)
        for _, state, reason in entered:
            text = f"mission {state.value}: {reason}"
            if state in _FAILSAFES:  # (rclpy: one severity per call site)
                self.get_logger().warning(text)
            else:
                self.get_logger().info(text)
        if entered:
            self.status.publish()  # the reason reaches the orchestrator with the change, not a second later
        self.step_cost.add(time.perf_counter() - wall)

    def _request(self, action: str) -> None:
        client = self.clients_[action]
        self.counts["requests"] += 1
        if not client.service_is_ready():
            self.counts["request_failures"] += 1
            self._warn(f"srv-{action}", f"/vehicle/{action} is not available: the mission will ask again")
            return
        future = client.call_async(Trigger.Request())
        future.add_done_callback(lambda f, a=action: self._answered(a, f))

    def _answered(self, action: str, future: Any) -> None:
        try:
            resp = future.result()
        except Exception as exc:  # a service that died mid-call: the mission asks again
            self.counts["request_failures"] += 1
            self.answers[action] = f"failed: {exc}"
            return
        self.answers[action] = resp.message
        if not resp.success:
            self.counts["request_failures"] += 1
            self._warn(f"ans-{action}", f"/vehicle/{action}: {resp.message}")

    def _status(self) -> tuple[str, str, dict[str, Any]]:
        state = self.core.state
        level = "ERROR" if state == MissionState.FAILSAFE_LAND else "WARN" if state == MissionState.FAILSAFE_HOLD \
            else "OK"
        sp = self.last_setpoint
        values: dict[str, Any] = {
            "state": state.value, "reason": self.core.mission.reason, "trajectory": self.p["trajectory"],
            "preflight_waiting": "; ".join(self.core.mission.waiting) or "none",
            "loop_period_p50_ms": self.period.percentile(50), "loop_period_p99_ms": self.period.percentile(99),
            "step_cost_p99_ms": self.step_cost.percentile(99), "stalled_cycles": self.core.stalls,
            "longest_stall_s": round(self.core.longest_stall, 3), "pose_gap_max_s": round(self.core.pose_gap_max, 3),
            "thrust": sp.thrust_normalised if sp is not None else float("nan"), **self.counts,
            **self._hover_values(),
        }
        values.update({f"answer_{k}": v for k, v in self.answers.items()})
        return level, f"{state.value}: {self.core.mission.reason}", values

    def _hover_values(self) -> dict[str, str]:
        """The hover-thrust estimate's status keys (read back from recorded bags by the system tests)."""
        h = self.core.hover.status()
        return {
            "hover_thrust": f"{h.estimate:.3f}", "hover_thrust_std": f"{h.std:.4f}",
            "hover_thrust_converged": "true" if h.converged else "false",
            "hover_thrust_estimation": ("active" if h.active else "idle") if h.enabled else "off",
            "hover_thrust_updates": str(h.updates), "hover_thrust_rejected": str(h.rejected),
            "hover_thrust_at_bound": h.at_bound or "none",
        }


def main(args: list[str] | None = None) -> None:
    sys.exit(run_node(lambda: ControlNode(), args))


if __name__ == "__main__":
    main()
