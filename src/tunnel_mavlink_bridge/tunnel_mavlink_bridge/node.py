"""``mavlink_bridge_node``: the ROS 2 face of :class:`tunnel_mavlink_bridge.bridge.MavlinkBridge`.

Publishes ``/vehicle/pose`` (PoseStamped, map), ``/vehicle/velocity`` (TwistStamped: linear in map
ENU, angular = body rates in base_link FLU), ``/vehicle/state`` (DiagnosticStatus, latched: armed,
mode, offboard, link, landed, battery_v, battery_pct, estimator_ok; ERROR while the link is lost)
and ``/mavlink_bridge/status``. Subscribes ``/control/setpoint`` (PoseStamped: orientation = desired
attitude, position.x = normalised thrust, position.y = yaw-rate feed-forward) and, when
``vision_topic`` is set, the visual odometry: a PoseStamped, or (``vision_type: odometry``) a VIO's
nav_msgs/Odometry, whose velocity (twist in base_link, REP 105) goes to the FCU too. With
``truth_topic`` set (SITL only) it publishes there the simulator's ground truth (:mod:`.sim_truth`)
as a nav_msgs/Odometry. Services (std_srvs/Trigger):
``/vehicle/arm``, ``/vehicle/disarm``, ``/vehicle/offboard``, ``/vehicle/takeoff``, ``/vehicle/land``;
the response message is the FCU's answer in words.

A service waits for the ACK (at most command_timeout x command_retries) in a coroutine, with the
command on a worker thread: the single-threaded executor keeps serving setpoints meanwhile (and
costs much less CPU per setpoint than a multi-threaded one).
"""

from __future__ import annotations

import math
import sys
import threading
from typing import Any

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, TwistStamped
from nav_msgs.msg import Odometry
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node
from rclpy.task import Future
from std_srvs.srv import Trigger

from tunnel_common.node_support import (
    COMMAND_QOS,
    LATCHED_QOS,
    SENSOR_QOS,
    STATUS_LEVELS,
    StatusPublisher,
    declare_parameters,
    run_node,
    stamp_to_seconds,
)
from tunnel_common.odometry import fill_odometry, odometry_state
from tunnel_common.throttle import WarningThrottle
from tunnel_mavlink_bridge.bridge import MavlinkBridge
from tunnel_mavlink_bridge.commands import CommandOutcome
from tunnel_mavlink_bridge.params import BRIDGE_PARAMS, BridgeConfig
from tunnel_mavlink_bridge.sim_truth import TruePose
from tunnel_mavlink_bridge.telemetry import VehiclePose, VehicleState

NODE_NAME = "mavlink_bridge_node"
WARN_THROTTLE_S = 2.0


class _ThrottledLog:
    """The node's logger for the bridge core: each distinct warning at most every 2 s."""

    def __init__(self, logger: Any):
        self._logger = logger
        self._warnings = WarningThrottle(logger.warning, WARN_THROTTLE_S)

    def info(self, text: str) -> None:
        self._logger.info(text)

    def error(self, text: str) -> None:
        self._logger.error(text)

    def warning(self, text: str) -> None:
        self._warnings.warn(text[:48], text)


def _stamp(ns: int) -> Time:
    return Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


class MavlinkBridgeNode(Node):
    """See the module docstring."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        values = declare_parameters(self, BRIDGE_PARAMS)
        config = BridgeConfig.from_params(values)
        self._frame_id = values["frame_id"]
        self._log = _ThrottledLog(self.get_logger())
        self._pose_pub = self.create_publisher(PoseStamped, "/vehicle/pose", COMMAND_QOS)
        self._velocity_pub = self.create_publisher(TwistStamped, "/vehicle/velocity", COMMAND_QOS)
        self._state_pub = self.create_publisher(DiagnosticStatus, "/vehicle/state", LATCHED_QOS)
        self._truth_pub = (self.create_publisher(Odometry, values["truth_topic"], COMMAND_QOS)
                           if values["truth_topic"] else None)
        self.bridge = MavlinkBridge(config, on_pose=self._publish_pose, on_state=self._publish_state,
                                    on_truth=self._publish_truth if self._truth_pub is not None else None,
                                    logger=self._log, ros_now_ns=lambda: self.get_clock().now().nanoseconds)
        self.bridge.start()  # InputError (port in use, no device) -> one line, exit 2
        self.create_subscription(PoseStamped, "/control/setpoint", self._on_setpoint, COMMAND_QOS)
        if values["vision_topic"] and values["vision_type"] == "odometry":
            self.create_subscription(Odometry, values["vision_topic"], self._on_vision_odometry, SENSOR_QOS)
        elif values["vision_topic"]:
            self.create_subscription(PoseStamped, values["vision_topic"], self._on_vision, SENSOR_QOS)
        services = MutuallyExclusiveCallbackGroup()  # one command at a time, never blocking the setpoints
        for name, call in (("arm", self.bridge.arm), ("disarm", self.bridge.disarm),
                           ("offboard", self.bridge.offboard), ("takeoff", self.bridge.takeoff),
                           ("land", self.bridge.land)):
            self.create_service(Trigger, f"/vehicle/{name}", self._service(call), callback_group=services)
        self.create_timer(1.0, lambda: self._publish_state(self.bridge.state))
        self._status = StatusPublisher(self, self._status_values)
        self._publish_state(self.bridge.state)
        self.get_logger().info(f"MAVLink bridge on {config.link.url} (system {config.link.system_id}, "
                               f"component {config.link.component_id}), setpoints at {config.setpoint_rate:g} Hz")

    def close(self) -> None:
        self.bridge.close()

    # --- ROS -> FCU ---------------------------------------------------------------------------

    def _on_setpoint(self, msg: PoseStamped) -> None:
        if msg.header.frame_id not in ("", self._frame_id):
            self._log.warning(f"/control/setpoint dropped: frame '{msg.header.frame_id}' is not "
                              f"'{self._frame_id}'")
            return
        o = msg.pose.orientation
        why = self.bridge.submit_setpoint((o.x, o.y, o.z, o.w), msg.pose.position.x, msg.pose.position.y,
                                          stamp_to_seconds(msg.header.stamp))
        if why:
            self._log.warning(f"/control/setpoint dropped: {why}")

    def _on_vision(self, msg: PoseStamped) -> None:
        p, o = msg.pose.position, msg.pose.orientation
        self._forward_vision("vision pose", msg.header.stamp, (p.x, p.y, p.z), (o.x, o.y, o.z, o.w))

    def _on_vision_odometry(self, msg: Odometry) -> None:
        try:
            position, quat, velocity = odometry_state(msg)
        except ValueError as exc:
            self._log.warning(f"vision odometry dropped: {exc}")
            return
        self._forward_vision("vision odometry", msg.header.stamp, position, quat,
                             None if any(math.isnan(v) for v in velocity) else velocity)

    def _forward_vision(self, what: str, stamp: Time, position: Any, quat: Any, velocity: Any = None) -> None:
        why = self.bridge.submit_vision(position, quat, stamp_to_seconds(stamp), velocity)
        if why:
            self._log.warning(f"{what} dropped: {why}")

    def _service(self, call: Any) -> Any:
        """A coroutine service callback (in its own callback group): the command runs, and waits for
        its ACK, on a worker thread while the single-threaded executor keeps serving setpoints; the
        worker completes an rclpy Future and wakes the executor to resume the coroutine."""

        async def handle(_request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
            executor = self.executor
            future: Future = Future(executor=executor)

            def work() -> None:
                try:
                    outcome = call()
                except Exception as exc:  # answered, never a crash
                    outcome = CommandOutcome(False, f"failed: {exc}")
                future.set_result(outcome)
                if executor is not None:
                    executor.wake()  # resume the coroutine now, not at the next message

            threading.Thread(target=work, name="mavlink-command", daemon=True).start()
            outcome = await future
            response.success = outcome.ok
            response.message = outcome.words
            return response

        return handle

    # --- FCU -> ROS (called from the bridge's reader thread) ----------------------------------

    def _publish_pose(self, pose: VehiclePose) -> None:
        stamp = _stamp(pose.stamp_ns)
        msg = PoseStamped()
        msg.header.stamp = stamp
        msg.header.frame_id = self._frame_id
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(x) for x in pose.position)
        o = msg.pose.orientation
        o.x, o.y, o.z, o.w = (float(x) for x in pose.attitude)
        self._pose_pub.publish(msg)
        tw = TwistStamped()
        tw.header = msg.header
        tw.twist.linear.x, tw.twist.linear.y, tw.twist.linear.z = (float(x) for x in pose.velocity)
        tw.twist.angular.x, tw.twist.angular.y, tw.twist.angular.z = (float(x) for x in pose.body_rates)
        self._velocity_pub.publish(tw)

    def _publish_truth(self, truth: TruePose, now_ns: int) -> None:
        """The SITL simulator's ground truth (truth_topic), stamped on arrival."""
        msg = Odometry()
        msg.header.stamp = _stamp(now_ns)
        msg.header.frame_id = self._frame_id
        msg.child_frame_id = "base_link"
        self._truth_pub.publish(fill_odometry(msg, truth.position, truth.attitude, truth.velocity))

    def _publish_state(self, state: VehicleState) -> None:
        msg = DiagnosticStatus()
        msg.level = STATUS_LEVELS[state.level]
        msg.name = "vehicle"
        msg.message = state.summary
        msg.hardware_id = f"fcu {self.bridge.link.target_system}/{self.bridge.link.target_component}"
        msg.values = [KeyValue(key=k, value=v) for k, v in state.key_values().items()]
        self._state_pub.publish(msg)

    def _status_values(self) -> tuple[str, str, dict[str, Any]]:
        state = self.bridge.state
        return state.level, state.summary, self.bridge.diagnostics()


#: How long a Python thread may hold the GIL while another waits for it (CPython's default: 5 ms).
#: The setpoint stream thread must send every 10 ms; with the default, the executor thread decoding
#: telemetry could make it wait up to half a period.
GIL_SWITCH_INTERVAL_S = 0.0005


def main(args: list[str] | None = None) -> None:
    sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)
    sys.exit(run_node(MavlinkBridgeNode, args))


if __name__ == "__main__":
    main()
