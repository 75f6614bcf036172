"""The bridge core without ROS: link + setpoint stream + commands + telemetry + vision + time sync.

:class:`MavlinkBridge` is what ``mavlink_bridge_node`` wraps and what the protocol tests drive
directly. Threads: the link's reader (decodes, calls ``on_pose``/``on_state``), the link's
supervisor (heartbeat, watchdog), the setpoint streamer, and a worker for link-up work (stream
requests with SET_MESSAGE_INTERVAL, TIMESYNC). Commands block the caller until the ACK.

Autopilot (``autopilot``): ``px4`` or ``ardupilot`` fixes the personality (:mod:`.px4`,
:mod:`.ardupilot`, both :class:`.personality.AutopilotPersonality`); ``auto`` picks it from the
first FCU HEARTBEAT's autopilot field (MAV_AUTOPILOT_PX4 = 12, MAV_AUTOPILOT_ARDUPILOTMEGA = 3) and
logs it. Until it is known nothing mode-specific is sent: no stream requests, and every command is
answered "denied: ... not identified". EKF origin (``ekf_origin``): at link-up, for ArduPilot
without an origin (vision-only: no GPS_GLOBAL_ORIGIN on request), or always, the bridge sends
SET_GPS_GLOBAL_ORIGIN until the FCU answers GPS_GLOBAL_ORIGIN, then MAV_CMD_DO_SET_HOME at the same
point; arming waits for that.

Failsafe (documented in README): the bridge never arms, disarms or changes mode by itself. When
the link is lost it reports ``link: lost`` (level ERROR) and stops the setpoint stream; when the
newest setpoint is older than ``setpoint_timeout`` it stops the stream. In both cases PX4's
offboard-loss failsafe (COM_OF_LOSS_T, then COM_OBL_RC_ACT, which should be Land in a tunnel)
flies the vehicle. After the link returns the bridge re-requests the streams and reports the
FCU's state; re-entering OFFBOARD is the mission's decision.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

from tunnel_mavlink_bridge.ardupilot import GUID_OPTIONS_THRUST_AS_THRUST, ArduPilotPersonality
from tunnel_mavlink_bridge.commands import CommandClient, CommandOutcome, ParamClient
from tunnel_mavlink_bridge.link import FcuLink
from tunnel_mavlink_bridge.params import BridgeConfig
from tunnel_mavlink_bridge.personality import AutopilotPersonality, CommandSpec
from tunnel_mavlink_bridge.px4 import OFFBOARD_MIN_STREAM_S, Px4Personality
from tunnel_mavlink_bridge.setpoints import ENTRY_MARGIN_S, SetpointStreamer, make_setpoint
from tunnel_mavlink_bridge.sim_truth import TRUTH_MESSAGES, SimTruthDecoder, TruePose
from tunnel_mavlink_bridge.telemetry import TelemetryDecoder, VehiclePose, VehicleState
from tunnel_mavlink_bridge.timesync import TimeSync, reply
from tunnel_mavlink_bridge.vision import VisionForwarder
from tunnel_mavlink_bridge.wire import mavlink, text_field

PoseHandler = Callable[[VehiclePose], None]
StateHandler = Callable[[VehicleState], None]

TIMESYNC_PERIOD_S = 1.0
TIMESYNC_FAST_PERIOD_S = 0.2
PERSONALITIES: dict[str, type[AutopilotPersonality]] = {"px4": Px4Personality, "ardupilot": ArduPilotPersonality}
#: HEARTBEAT.autopilot -> personality name (autopilot = auto)
AUTOPILOT_IDS = {personality.autopilot: name for name, personality in PERSONALITIES.items()}
ORIGIN_WAIT_S = 5.0  # arm() waits this long for the EKF-origin exchange in progress
NOT_IDENTIFIED = "denied: the flight stack is not identified yet (no FCU HEARTBEAT with a known autopilot)"


class MavlinkBridge:
    """ROS-free bridge to one flight controller (see the module docstring)."""

    def __init__(self, config: BridgeConfig, on_pose: PoseHandler | None = None,
                 on_state: StateHandler | None = None, logger: Any = None,
                 ros_now_ns: Callable[[], int] = time.time_ns, interval_log: int = 0,
                 on_truth: Callable[[TruePose, int], None] | None = None):
        self.config = config
        self._on_truth = on_truth
        self.truth = SimTruthDecoder()
        self._on_pose = on_pose
        self._on_state = on_state
        self._log = logger or logging.getLogger("tunnel_mavlink_bridge")
        self._ros_now_ns = ros_now_ns
        self.personality: AutopilotPersonality | None = (PERSONALITIES[config.autopilot]()
                                                          if config.autopilot in PERSONALITIES else None)
        self._unknown_autopilot: int | None = None
        self.timesync = TimeSync()
        self.telemetry = TelemetryDecoder(self.timesync, self.personality, config.pose_source)
        self._telemetry_lock = threading.Lock()
        self.link = FcuLink(config.link, self._handle_message, self._handle_link_change, self._log)
        own = (config.link.system_id, config.link.component_id)
        self.commands = CommandClient(self.link.send, self._target, own, lambda: self.link.up,
                                      config.command_timeout, config.command_retries)
        self.streamer = SetpointStreamer(self.link.send, self._target, lambda: self.link.up, config.setpoint_rate,
                                         config.setpoint_timeout, ros_now=lambda: self._ros_now_ns() * 1e-9,
                                         logger=self._log, interval_log=interval_log)
        self.params = ParamClient(self.link.send, self._target, lambda: self.link.up, config.command_timeout,
                                  config.command_retries)
        if self.personality is not None:
            self.streamer.rates_all_or_none = self.personality.rates_all_or_none
        self._origin_wanted = threading.Event()
        self._origin_done = threading.Event()
        self._origin_seen = threading.Event()
        self.origin_state = "not needed"
        self.vision = VisionForwarder(config.vision_rate, config.vision_position_std, config.vision_angle_std,
                                      config.vision_message, config.vision_velocity_std)
        self._streams_wanted = threading.Event()
        self._stop = threading.Event()
        self._worker: threading.Thread | None = None
        self.streams_requested = 0
        self.setpoints_dropped = 0
        self.vision_dropped = 0

    # --- lifecycle ----------------------------------------------------------------------------

    def start(self) -> None:
        """Open the port (InputError if it cannot be used) and start every thread."""
        self.link.open()
        self.link.start()
        self.streamer.start()
        self._worker = threading.Thread(target=self._work, name="mavlink-worker", daemon=True)
        self._worker.start()

    def close(self) -> None:
        self._stop.set()
        self.streamer.close()
        if self._worker is not None:
            self._worker.join(timeout=2.0)
        self.link.close()

    def __enter__(self) -> MavlinkBridge:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- ROS -> FCU ---------------------------------------------------------------------------

    def submit_setpoint(self, q_enu_flu_xyzw: Sequence[float], thrust: float, yaw_rate_ff: float = 0.0,
                        stamp_s: float = 0.0) -> str | None:
        """Queue a /control/setpoint for the stream; returns why it was dropped, or None."""
        try:
            sp = make_setpoint(q_enu_flu_xyzw, thrust, yaw_rate_ff, self.config.max_thrust, stamp_s)
        except ValueError as exc:
            self.setpoints_dropped += 1
            return str(exc)
        if not self.streamer.stamp_plausible(sp.stamp):
            self.setpoints_dropped += 1
            return "header stamp is in the future (clock mismatch?)"
        self.streamer.submit(sp)
        return None

    def submit_vision(self, position_enu: Sequence[float], q_enu_flu_xyzw: Sequence[float],
                      stamp_s: float = 0.0, velocity_enu: Sequence[float] | None = None) -> str | None:
        """Forward a vision pose (rate-limited), with the odometry's velocity in map when it has one;
        returns why it was dropped, or None."""
        if not self.link.up:
            return None
        stamp_us = int((stamp_s if stamp_s > 0 else self._ros_now_ns() * 1e-9) * 1e6)
        try:
            msg = self.vision.encode(position_enu, q_enu_flu_xyzw, stamp_us, velocity_enu)
        except ValueError as exc:
            self.vision_dropped += 1
            return str(exc)
        if msg is not None:
            self.link.send(msg)
        return None

    def arm(self) -> CommandOutcome:
        """Arm; while the EKF-origin exchange is in progress, after it (at most 5 s)."""
        if self.personality is None:
            return CommandOutcome(False, NOT_IDENTIFIED)
        if self._origin_wanted.is_set() or self.origin_state == "pending":
            self._origin_done.wait(ORIGIN_WAIT_S)
        return self._command(self.personality.arm())

    def disarm(self) -> CommandOutcome:
        if self.personality is None:
            return CommandOutcome(False, NOT_IDENTIFIED)
        return self._command(self.personality.disarm())

    def offboard(self) -> CommandOutcome:
        """Switch to the attitude-target mode: PX4's OFFBOARD only when the stream has met PX4's entry
        rule (checked here first; a stream that is running but younger than the rule needs is waited
        for, at most 1.2 s); ArduPilot's GUIDED_NOGPS while the stream runs, after GUID_OPTIONS bit 3."""
        if self.personality is None:
            return CommandOutcome(False, NOT_IDENTIFIED)
        if not self.personality.offboard_entry_rule:
            return self._guided_nogps()
        monitor = self.streamer.monitor
        needed = OFFBOARD_MIN_STREAM_S + ENTRY_MARGIN_S
        now = time.monotonic()
        if monitor.active(now) and monitor.running_for(now) < needed:
            time.sleep(needed - monitor.running_for(now))
        ok, why = monitor.offboard_ready(time.monotonic())
        if not ok:
            return CommandOutcome(False, f"denied: {why}")
        return self._command(self.personality.offboard())

    def _guided_nogps(self) -> CommandOutcome:
        if not self.streamer.monitor.active(time.monotonic()):
            return CommandOutcome(False, "denied: no setpoint stream; stream /control/setpoint before "
                                  f"{self.personality.offboard_mode_name}")
        why = self._ensure_thrust_option()
        if why:
            return CommandOutcome(False, why)
        return self._command(self.personality.offboard())

    def _ensure_thrust_option(self) -> str:
        """ArduPilot reads SET_ATTITUDE_TARGET.thrust as a climb rate unless GUID_OPTIONS bit 3 is set:
        set it (ardupilot_thrust_option) or refuse; '' when it is set."""
        value = self.params.get("GUID_OPTIONS")
        if value is None:
            return "denied: GUID_OPTIONS could not be read (no PARAM_VALUE): thrust would be a climb rate"
        options = int(value)
        if options & GUID_OPTIONS_THRUST_AS_THRUST:
            return ""
        if not self.config.ardupilot_thrust_option:
            return (f"denied: GUID_OPTIONS is {options}: bit 3 (8, thrust as thrust) is clear, so ArduPilot would "
                    "read the thrust as a climb rate")
        wanted = options | GUID_OPTIONS_THRUST_AS_THRUST
        echoed = self.params.set("GUID_OPTIONS", wanted)
        if echoed is None or int(echoed) != wanted:
            return f"failed: GUID_OPTIONS could not be set to {wanted} (answer: {echoed})"
        self._log.warning(f"GUID_OPTIONS {options} -> {wanted}: SET_ATTITUDE_TARGET thrust is thrust, not a climb rate")
        return ""

    def takeoff(self) -> CommandOutcome:
        """MAV_CMD_NAV_TAKEOFF to ``takeoff_altitude`` above home, as the personality sequences it. PX4:
        param7 AMSL (PX4's MIS_TAKEOFF_ALT while the FCU has not reported HOME_POSITION). ArduPilot:
        GUIDED first, then param7 = the altitude above home. Stops at the first command refused."""
        if self.personality is None:
            return CommandOutcome(False, NOT_IDENTIFIED)
        specs = self.personality.takeoff_sequence(self.config.takeoff_altitude, self.telemetry.home_altitude_amsl)
        for spec in specs:
            outcome = self._command(spec)
            if not outcome.ok:
                break
        return outcome

    def land(self) -> CommandOutcome:
        if self.personality is None:
            return CommandOutcome(False, NOT_IDENTIFIED)
        return self._command(self.personality.land())

    def _command(self, spec: CommandSpec) -> CommandOutcome:
        outcome = self.commands.send(spec.command, spec.params, spec.name)
        log = self._log.info if outcome.ok else self._log.warning
        log(f"{spec.name}: {outcome.words}")
        return outcome

    # --- state --------------------------------------------------------------------------------

    @property
    def state(self) -> VehicleState:
        return self.telemetry.state

    def diagnostics(self) -> dict[str, Any]:
        """Counters for the node's status topic."""
        now = time.monotonic()
        s = self.link.stats
        d: dict[str, Any] = {
            "fcu_url": str(self.config.link.url), "target": f"{self.link.target_system}/{self.link.target_component}",
            "rx": s.received, "tx": s.sent, "foreign": s.foreign, "bad_data": s.bad_data, "reopened": s.reopened,
            "link_lost": s.link_lost, "setpoint_stream_hz": self.streamer.monitor.rate_hz(now),
            "setpoints_sent": self.streamer.stats.sent, "setpoint_repeats": self.streamer.stats.repeats,
            "setpoint_stops": self.streamer.stats.stale_stops, "setpoints_dropped": self.setpoints_dropped,
            "vision_forwarded": self.vision.forwarded, "vision_decimated": self.vision.decimated,
            "vision_stale": self.vision.stale, "vision_dropped": self.vision_dropped,
            "truth_received": self.truth.received,
            "timesync": "synced" if self.timesync.synced else "unsynced",
            "timesync_rtt_ms": (self.timesync.rtt_ns or 0) / 1e6,
            "timesync_drift_ppm": round(self.timesync.drift * 1e6),
            "streams_requested": self.streams_requested,
            "telemetry_dropped": self.telemetry.dropped,
            "pose_gap_fcu_max_s": round(self.telemetry.pose_gap_fcu_max, 3),
            "pose_gap_arrival_max_s": round(self.telemetry.pose_gap_arrival_max, 3),
            "autopilot": self.personality.name if self.personality is not None else "unknown",
            "ekf_origin": self.origin_state,
        }
        if self.link.signing is not None:
            d["signing_unsigned_rejected"] = self.link.signing.unsigned_rejected
            d["signing_bad_signature"] = self.link.signing.bad_signature
        return d

    def _target(self) -> tuple[int, int]:
        return self.link.target_system, self.link.target_component

    # --- FCU -> ROS (reader thread) -----------------------------------------------------------

    def _handle_message(self, msg: Any) -> None:
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            self._detect(int(msg.autopilot))
        elif kind == "PARAM_VALUE":
            self.params.handle(msg)
            return
        elif kind == "GPS_GLOBAL_ORIGIN":
            self._origin_seen.set()
            return
        if kind in ("COMMAND_ACK", "STATUSTEXT"):
            self.commands.handle(msg)
            if kind == "STATUSTEXT":
                self._log.info(f"FCU: {text_field(msg.text)}")
            return
        if kind in ("HIL_STATE_QUATERNION", "SIM_STATE"):
            truth = self.truth.handle(msg)
            if truth is not None and self._on_truth is not None:
                self._on_truth(truth, self._ros_now_ns())
            return
        if kind == "TIMESYNC":
            now = self._ros_now_ns()
            answer = reply(msg.tc1, msg.ts1, now)
            if answer is not None:
                self.link.send(mavlink.MAVLink_timesync_message(*answer))
            else:
                self.timesync.handle_response(msg.tc1, msg.ts1, now)
            return
        with self._telemetry_lock:
            pose, changed = self.telemetry.handle(msg, self._ros_now_ns())
            rebooted, self.telemetry.rebooted = self.telemetry.rebooted, False
            state = self.telemetry.state
        if rebooted:
            self._log.warning("the flight controller rebooted: re-requesting streams and time sync")
            self.timesync.reset()
            self._streams_wanted.set()
        if pose is not None and self._on_pose is not None:
            self._on_pose(pose)
        if changed and self._on_state is not None:
            self._on_state(state)

    def _detect(self, autopilot: int) -> None:
        """Pick (or check) the personality from HEARTBEAT.autopilot."""
        name = AUTOPILOT_IDS.get(autopilot)
        current = self.personality
        if current is not None and (name is None or name == current.name):
            return
        if self.config.autopilot != "auto":
            if self._unknown_autopilot != autopilot:
                self._unknown_autopilot = autopilot
                self._log.warning(f"autopilot is set to {current.name} but the FCU's HEARTBEAT says autopilot "
                                  f"{autopilot} ({name or 'unknown'}); keeping {current.name}")
            return
        if name is None:
            if self._unknown_autopilot != autopilot:
                self._unknown_autopilot = autopilot
                self._log.error(f"the FCU's HEARTBEAT autopilot {autopilot} is neither PX4 (12) nor ArduPilot (3): "
                                "nothing mode-specific is sent")
            return
        personality = PERSONALITIES[name]()
        with self._telemetry_lock:
            self.personality = personality
            self.telemetry.personality = personality
        self.streamer.rates_all_or_none = personality.rates_all_or_none
        self._log.info(f"autopilot: {personality.title} (detected from HEARTBEAT autopilot {autopilot})")
        if self.link.up:
            self._link_up_work()

    def _link_up_work(self) -> None:
        self._streams_wanted.set()
        if self._origin_policy_applies():
            self.origin_state = "pending"
            self._origin_done.clear()
            self._origin_wanted.set()

    def _origin_policy_applies(self) -> bool:
        policy = self.config.ekf_origin
        if self.personality is None or policy == "never":
            return False
        return policy == "always" or self.personality.needs_origin

    def _handle_link_change(self, up: bool, reason: str) -> None:
        (self._log.info if up else self._log.error)(f"link {'up' if up else 'LOST'}: {reason}")
        with self._telemetry_lock:
            changed = self.telemetry.set_link(up)
            state = self.telemetry.state
        if up:
            self.timesync.reset()
            self._link_up_work()
        if changed and self._on_state is not None:
            self._on_state(state)

    # --- worker: link-up tasks and time sync --------------------------------------------------

    def _work(self) -> None:
        next_sync = 0.0
        while not self._stop.is_set():
            if self._streams_wanted.is_set() and self.link.up and self.personality is not None:
                self._streams_wanted.clear()
                self._request_streams()
            if self._origin_wanted.is_set() and self.link.up and self.personality is not None:
                self._origin_wanted.clear()
                self._set_origin()
            now = time.monotonic()
            if self.link.up and now >= next_sync:
                tc1, ts1 = self.timesync.request(self._ros_now_ns())
                self.link.send(mavlink.MAVLink_timesync_message(tc1, ts1))
                next_sync = now + (TIMESYNC_PERIOD_S if self.timesync.synced else TIMESYNC_FAST_PERIOD_S)
            self._stop.wait(0.05)

    def _request_streams(self) -> None:
        rates = self.telemetry.stream_rates(self.config.telemetry_rate, self.config.status_rate)
        if self.config.truth_rate > 0 and self.personality is not None:
            rates[TRUTH_MESSAGES[self.personality.name]] = self.config.truth_rate
        failed = []
        for msg_id, hz in rates.items():
            if self._stop.is_set() or not self.link.up:
                return
            spec = self.personality.message_interval(msg_id, hz)
            outcome = self.commands.send(spec.command, spec.params, spec.name)
            if not outcome.ok:
                failed.append(f"{_msg_name(msg_id)} ({outcome.words})")
        self.streams_requested += 1
        if failed:
            self._log.warning("SET_MESSAGE_INTERVAL refused for " + ", ".join(failed))
        else:
            self._log.info(f"telemetry streams requested ({len(rates)} messages)")


    def _set_origin(self) -> None:
        """SET_GPS_GLOBAL_ORIGIN until GPS_GLOBAL_ORIGIN comes back (ArduPilot keeps an origin it
        already has and answers with it), then MAV_CMD_DO_SET_HOME at the origin. ``auto``: only
        when the FCU reports no origin on request."""
        lat, lon, alt = self.config.origin
        if self.config.ekf_origin == "auto":
            self._origin_seen.clear()
            self.commands.send(mavlink.MAV_CMD_REQUEST_MESSAGE, (float(mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN),),
                               "request GPS_GLOBAL_ORIGIN")
            if self._origin_seen.wait(self.config.command_timeout):
                self.origin_state = "set by the FCU"
                self._log.info("EKF origin: the flight controller has one already (GPS or earlier)")
                self._origin_done.set()
                return
        self._origin_seen.clear()
        for _ in range(self.config.command_retries):
            if self._stop.is_set() or not self.link.up:
                break
            ts, _tc = self._target()
            self.link.send(mavlink.MAVLink_set_gps_global_origin_message(
                ts, int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)), self._ros_now_ns() // 1000))
            if self._origin_seen.wait(self.config.command_timeout):
                break
        if not self._origin_seen.is_set():
            self.origin_state = "failed: no GPS_GLOBAL_ORIGIN answer"
            self._log.warning("EKF origin: SET_GPS_GLOBAL_ORIGIN was not answered with GPS_GLOBAL_ORIGIN")
            self._origin_done.set()
            return
        outcome = self._command(self.personality.set_home(lat, lon, alt))
        self.origin_state = "set" if outcome.ok else f"origin set, home {outcome.words}"
        self._log.info(f"EKF origin set to {lat:.6f}, {lon:.6f}, {alt:.1f} m AMSL (vision-only flight)")
        self._origin_done.set()


def _msg_name(msg_id: int) -> str:
    cls = mavlink.mavlink_map.get(msg_id)
    return cls.msgname if cls is not None else str(msg_id)
