"""FCU -> ROS: vehicle pose and state from the autopilot's telemetry streams, converted NED/FRD -> ENU/FLU.

Pose sources (``pose_source``):

- ``local_position`` (default; PX4 and ArduPilot both stream it): LOCAL_POSITION_NED gives
  position and world velocity, the newest ATTITUDE_QUATERNION the attitude and body rates; a pose
  is produced per LOCAL_POSITION_NED.
- ``odometry``: PX4's ODOMETRY (frame_id LOCAL_NED, velocity in BODY_FRD or LOCAL_NED), one
  atomic message per pose.

State: HEARTBEAT (armed, mode), SYS_STATUS (battery), EXTENDED_SYS_STATE (landed),
ESTIMATOR_STATUS or ArduPilot's EKF_STATUS_REPORT (estimator_ok: attitude, horizontal and vertical velocity and relative
horizontal position all good). Values not reported yet are ``unknown``/NaN. Stamps are FCU time
mapped through :class:`TimeSync`, or the arrival time until it has synced.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from tunnel_common.geometry import quat_to_matrix
from tunnel_mavlink_bridge.frames import frd_to_flu, mavlink_attitude_to_ros, ned_to_enu, wxyz_to_xyzw
from tunnel_mavlink_bridge.personality import AutopilotPersonality
from tunnel_mavlink_bridge.timesync import TimeSync
from tunnel_mavlink_bridge.wire import mavlink

POSE_SOURCES = ("local_position", "odometry")
ESTIMATOR_REQUIRED = (mavlink.ESTIMATOR_ATTITUDE | mavlink.ESTIMATOR_VELOCITY_HORIZ | mavlink.ESTIMATOR_VELOCITY_VERT
                      | mavlink.ESTIMATOR_POS_HORIZ_REL)
EKF_REQUIRED = mavlink.EKF_ATTITUDE | mavlink.EKF_VELOCITY_HORIZ | mavlink.EKF_VELOCITY_VERT | mavlink.EKF_POS_HORIZ_REL
REBOOT_BACKSTEP_MS = 1000


@dataclass(frozen=True)
class VehiclePose:
    """Pose and twist of base_link in map: position/velocity ENU, attitude FLU-in-ENU [x, y, z, w],
    body rates FLU; ``stamp_ns`` on the ROS clock."""

    stamp_ns: int
    position: np.ndarray
    velocity: np.ndarray
    attitude: np.ndarray
    body_rates: np.ndarray


@dataclass(frozen=True)
class VehicleState:
    """What ``/vehicle/state`` reports (common.md keys)."""

    link_up: bool = False
    armed: bool = False
    mode: str = "UNKNOWN"
    offboard: bool = False
    landed: bool | None = None
    battery_v: float = math.nan
    battery_pct: float = math.nan
    estimator_ok: bool | None = None
    extra: dict[str, str] = field(default_factory=dict, compare=False)

    def key_values(self) -> dict[str, str]:
        def tri(v: bool | None) -> str:
            return "unknown" if v is None else str(v).lower()

        return {
            "armed": str(self.armed).lower(),
            "mode": self.mode,
            "offboard": str(self.offboard).lower(),
            "link": "up" if self.link_up else "lost",
            "landed": tri(self.landed),
            "battery_v": "nan" if math.isnan(self.battery_v) else f"{self.battery_v:.2f}",
            "battery_pct": "nan" if math.isnan(self.battery_pct) else f"{self.battery_pct:.0f}",
            "estimator_ok": tri(self.estimator_ok),
        }

    @property
    def level(self) -> str:
        if not self.link_up:
            return "ERROR"
        if self.estimator_ok is False:
            return "WARN"
        return "OK"

    @property
    def summary(self) -> str:
        if not self.link_up:
            return "link to the flight controller lost"
        return f"{self.mode}, {'armed' if self.armed else 'disarmed'}" + (
            "" if self.estimator_ok is not False else ", estimator not ok")


class TelemetryDecoder:
    """Turns FCU messages into :class:`VehiclePose` samples and an up-to-date :class:`VehicleState`."""

    def __init__(self, timesync: TimeSync, personality: AutopilotPersonality | None = None,
                 pose_source: str = "local_position"):
        if pose_source not in POSE_SOURCES:
            raise ValueError(f"pose_source must be one of {POSE_SOURCES}")
        self.timesync = timesync
        self.personality = personality  # None until the autopilot is known: mode UNKNOWN
        self.pose_source = pose_source
        self.state = VehicleState()
        self.home_altitude_amsl: float | None = None
        self.rebooted = False
        self.dropped = 0
        self._attitude: tuple[np.ndarray, np.ndarray] | None = None
        self._last_boot_ms = -1
        # the longest wait between two poses, by the FCU's clock and by their arrival here: which of
        # the two grew tells whether the autopilot stopped sending or this end stopped reading
        self.pose_gap_fcu_max = 0.0
        self.pose_gap_arrival_max = 0.0
        self._last_pose: tuple[int, int] | None = None  # (FCU ns, arrival ns)

    def set_link(self, up: bool) -> bool:
        """Record a link change; True if the state changed."""
        return self._update(link_up=up)

    def stream_rates(self, telemetry_hz: float, status_hz: float) -> dict[int, float]:
        """The streams to request with SET_MESSAGE_INTERVAL (message id -> Hz)."""
        pose = ({mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: telemetry_hz,
                 mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: telemetry_hz}
                if self.pose_source == "local_position" else {mavlink.MAVLINK_MSG_ID_ODOMETRY: telemetry_hz})
        estimator = getattr(self.personality, "estimator_message", mavlink.MAVLINK_MSG_ID_ESTIMATOR_STATUS)
        return {**pose, mavlink.MAVLINK_MSG_ID_SYS_STATUS: status_hz,
                mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: status_hz,
                estimator: status_hz,
                mavlink.MAVLINK_MSG_ID_HOME_POSITION: min(status_hz, 0.5)}

    def handle(self, msg: Any, arrival_ns: int) -> tuple[VehiclePose | None, bool]:
        """(pose if this message completes one, whether the state changed)."""
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            armed = AutopilotPersonality.armed_of(msg)
            if self.personality is None:
                return None, self._update(armed=armed, mode="UNKNOWN", offboard=False)
            mode = self.personality.mode_of(msg)
            return None, self._update(armed=armed, mode=mode, offboard=self.personality.is_offboard(mode))
        if kind == "ATTITUDE_QUATERNION":
            self._check_boot(msg.time_boot_ms)
            q = np.array([msg.q1, msg.q2, msg.q3, msg.q4], dtype=float)
            rates = np.array([msg.rollspeed, msg.pitchspeed, msg.yawspeed], dtype=float)
            if not (np.all(np.isfinite(q)) and np.all(np.isfinite(rates))) or np.linalg.norm(q) < 0.5:
                self.dropped += 1
                return None, False
            self._attitude = (mavlink_attitude_to_ros(q), frd_to_flu(rates))
            return None, False
        if kind == "LOCAL_POSITION_NED":
            self._check_boot(msg.time_boot_ms)
            if self.pose_source != "local_position" or self._attitude is None:
                return None, False
            p = np.array([msg.x, msg.y, msg.z], dtype=float)
            v = np.array([msg.vx, msg.vy, msg.vz], dtype=float)
            if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v))):
                self.dropped += 1
                return None, False
            att, rates = self._attitude
            self._note_pose(msg.time_boot_ms * 1_000_000, arrival_ns)
            stamp = self._stamp(msg.time_boot_ms * 1_000_000, arrival_ns)
            return VehiclePose(stamp, ned_to_enu(p), ned_to_enu(v), att, rates), False
        if kind == "ODOMETRY":
            return (self._odometry(msg, arrival_ns) if self.pose_source == "odometry" else None), False
        if kind == "SYS_STATUS":
            volts = math.nan if msg.voltage_battery in (0xFFFF, 0) else msg.voltage_battery / 1000.0
            pct = math.nan if msg.battery_remaining < 0 else float(msg.battery_remaining)
            return None, self._update(battery_v=volts, battery_pct=pct)
        if kind == "EXTENDED_SYS_STATE":
            landed = {mavlink.MAV_LANDED_STATE_ON_GROUND: True, mavlink.MAV_LANDED_STATE_IN_AIR: False,
                      mavlink.MAV_LANDED_STATE_TAKEOFF: False, mavlink.MAV_LANDED_STATE_LANDING: False}
            return None, self._update(landed=landed.get(msg.landed_state))
        if kind == "ESTIMATOR_STATUS":
            flags = int(msg.flags)
            ok = (flags & ESTIMATOR_REQUIRED) == ESTIMATOR_REQUIRED and not flags & mavlink.ESTIMATOR_ACCEL_ERROR
            return None, self._update(estimator_ok=bool(ok))
        if kind == "EKF_STATUS_REPORT":  # ArduPilot: the same flag bits (EKF_ATTITUDE = ESTIMATOR_ATTITUDE, ...)
            flags = int(msg.flags)
            ok = (flags & EKF_REQUIRED) == EKF_REQUIRED and not flags & mavlink.EKF_UNINITIALIZED
            return None, self._update(estimator_ok=bool(ok))
        if kind == "HOME_POSITION":
            self.home_altitude_amsl = msg.altitude / 1000.0
        return None, False

    def _odometry(self, msg: Any, arrival_ns: int) -> VehiclePose | None:
        if msg.frame_id not in (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_FRD):
            self.dropped += 1
            return None
        p = np.array([msg.x, msg.y, msg.z], dtype=float)
        q = np.array(msg.q, dtype=float)
        v = np.array([msg.vx, msg.vy, msg.vz], dtype=float)
        rates = np.array([msg.rollspeed, msg.pitchspeed, msg.yawspeed], dtype=float)
        if not all(np.all(np.isfinite(a)) for a in (p, q, v, rates)) or np.linalg.norm(q) < 0.5:
            self.dropped += 1
            return None
        if msg.child_frame_id in (mavlink.MAV_FRAME_BODY_FRD, mavlink.MAV_FRAME_BODY_NED):
            v = quat_to_matrix(wxyz_to_xyzw(q)) @ v  # body FRD -> local NED
        self._note_pose(msg.time_usec * 1000, arrival_ns)
        stamp = self._stamp(msg.time_usec * 1000, arrival_ns)
        return VehiclePose(stamp, ned_to_enu(p), ned_to_enu(v), mavlink_attitude_to_ros(q), frd_to_flu(rates))

    def _note_pose(self, fcu_ns: int, arrival_ns: int) -> None:
        if self._last_pose is not None and fcu_ns >= self._last_pose[0]:
            self.pose_gap_fcu_max = max(self.pose_gap_fcu_max, (fcu_ns - self._last_pose[0]) / 1e9)
            self.pose_gap_arrival_max = max(self.pose_gap_arrival_max, (arrival_ns - self._last_pose[1]) / 1e9)
        self._last_pose = (fcu_ns, arrival_ns)

    def _stamp(self, fcu_ns: int, arrival_ns: int) -> int:
        local = self.timesync.fcu_to_local_ns(fcu_ns)
        # a stamp in the future or long past means the sync is stale (an FCU reboot): use the arrival
        if local is None or local > arrival_ns + 5_000_000 or local < arrival_ns - 1_000_000_000:
            return arrival_ns
        return local

    def _check_boot(self, boot_ms: int) -> None:
        if self._last_boot_ms >= 0 and boot_ms + REBOOT_BACKSTEP_MS < self._last_boot_ms:
            self.rebooted = True
        self._last_boot_ms = boot_ms

    def _update(self, **changes: Any) -> bool:
        new = replace(self.state, **changes)
        changed = new.key_values() != self.state.key_values()
        self.state = new
        return changed
