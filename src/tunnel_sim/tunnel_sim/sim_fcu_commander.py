"""The simulated FCU's commander: PX4's (:class:`Px4Commander`) or ArduCopter's
(:class:`ArduPilotCommander`, at the end) in miniature. PX4's: arming, flight modes, the offboard
rules, failsafes, auto-disarm.

Pure logic (no sockets, no clock of its own): the simulated FCU feeds it setpoints, vision poses
and commands with their times, and asks :meth:`Px4Commander.control` for the attitude + thrust to
fly each physics step. What it implements, with PX4's parameter names:

- Modes (PX4 custom main/sub modes, :mod:`tunnel_mavlink_bridge.px4`): POSCTL and ALTCTL (hold the
  position), AUTO.LOITER (hold), AUTO.TAKEOFF (climb to MIS_TAKEOFF_ALT or the commanded AMSL
  altitude, then AUTO.LOITER), AUTO.LAND (descend at MPC_LAND_SPEED), OFFBOARD (fly the newest
  SET_ATTITUDE_TARGET). Other modes are refused (not simulated). The FCU boots in POSCTL.
- Offboard entry: only after setpoints have arrived above 2 Hz for at least 1 s; otherwise
  MAV_RESULT_TEMPORARILY_REJECTED. Offboard loss: no setpoint for COM_OF_LOSS_T (1 s) while in
  OFFBOARD -> the failsafe COM_OBL_RC_ACT (Land, or Hold). The failsafe is not undone when the
  setpoints come back (as in PX4: the pilot or the mission must switch back).
- Arming: denied without a position estimate (``vision_required``: a vision pose within 0.5 s),
  in OFFBOARD without a setpoint stream, and in AUTO.LAND. Disarming in the air is denied unless
  forced (param2 = 21196). Auto-disarm: COM_DISARM_LAND (2 s) after landing, COM_DISARM_PRFLT (10 s)
  when armed on the ground without taking off.
- MAV_CMD_NAV_TAKEOFF needs the vehicle armed (refused otherwise); MAV_CMD_NAV_LAND always switches
  to AUTO.LAND.

Refusals come with a STATUSTEXT (at most 50 characters), as PX4 explains its refusals.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tunnel_common.geometry import quat_from_yaw, quat_to_matrix, yaw_from_quat
from tunnel_mavlink_bridge import ardupilot, px4
from tunnel_mavlink_bridge.px4 import OFFBOARD_MIN_RATE_HZ, OFFBOARD_MIN_STREAM_S
from tunnel_mavlink_bridge.wire import mavlink
from tunnel_sim.sim_fcu_control import G, PositionGains, position_setpoint, thrust_attitude

SIMULATED_MODES = {
    (px4.MAIN_POSCTL, 0), (px4.MAIN_ALTCTL, 0), (px4.MAIN_OFFBOARD, 0), (px4.MAIN_AUTO, px4.SUB_LOITER),
    (px4.MAIN_AUTO, px4.SUB_TAKEOFF), (px4.MAIN_AUTO, px4.SUB_LAND),
}
HOLD_MODES = {(px4.MAIN_POSCTL, 0), (px4.MAIN_ALTCTL, 0), (px4.MAIN_AUTO, px4.SUB_LOITER)}
VISION_FRESH_S = 0.5
TAKEOFF_REACHED_M = 0.1

MAV_RESULT = int
Text = tuple[int, str]


@dataclass(frozen=True)
class CommanderConfig:
    hover_thrust: float = 0.5
    offboard_loss_timeout: float = 1.0  # COM_OF_LOSS_T
    offboard_loss_action: str = "land"  # COM_OBL_RC_ACT: land or hold
    takeoff_altitude: float = 1.5  # MIS_TAKEOFF_ALT, m above home
    land_speed: float = 0.7  # MPC_LAND_SPEED
    climb_speed: float = 1.0  # MPC_TKO_SPEED
    disarm_land_s: float = 2.0  # COM_DISARM_LAND (0 = never)
    disarm_preflight_s: float = 10.0  # COM_DISARM_PRFLT (0 = never)
    vision_required: bool = False
    origin_amsl: float = 500.0  # altitude of the local origin above mean sea level
    guid_timeout: float = 3.0  # ArduPilot GUID_TIMEOUT (s)
    guid_options: int = 0  # ArduPilot GUID_OPTIONS (bit 3 = 8: SET_ATTITUDE_TARGET thrust is thrust)


@dataclass
class OffboardSetpoint:
    q_enu_flu: np.ndarray
    thrust: float
    yaw_rate_ff: float


@dataclass
class Px4Commander:
    config: CommanderConfig = field(default_factory=CommanderConfig)
    armed: bool = False
    main: int = px4.MAIN_POSCTL
    sub: int = 0
    failsafe: bool = False
    home: np.ndarray | None = None
    texts: list[Text] = field(default_factory=list)
    _setpoint: OffboardSetpoint | None = None
    _last_setpoint: float = -math.inf
    _stream_start: float = -math.inf
    _last_vision: float = -math.inf
    _hold: tuple[np.ndarray, float] | None = None
    _takeoff_z: float = 0.0
    _armed_at: float = 0.0
    _landed_at: float | None = None
    _took_off: bool = False

    # --- inputs -------------------------------------------------------------------------------

    @property
    def mode(self) -> tuple[int, int]:
        return self.main, self.sub

    @property
    def mode_name(self) -> str:
        return px4.mode_name(self.main, self.sub)

    autopilot_id = mavlink.MAV_AUTOPILOT_PX4

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT.custom_mode."""
        return px4.custom_mode(self.main, self.sub)

    def attitude_target_ok(self, type_mask: int) -> bool:
        """PX4 takes any combination of ignored rates."""
        return True

    def parameter(self, name: str) -> float | None:
        """PX4's parameters are not simulated (PARAM_* goes unanswered)."""
        return None

    def set_parameter(self, name: str, value: float) -> float | None:
        return None

    def on_origin(self, lat: float, lon: float, alt: float) -> bool:
        """SET_GPS_GLOBAL_ORIGIN: recorded (PX4 sends no answer in the simulation)."""
        return False

    def on_setpoint(self, t: float, sp: OffboardSetpoint | None) -> None:
        """A SET_ATTITUDE_TARGET arrived (None: proof of life without a usable attitude)."""
        if t - self._last_setpoint > 1.0 / OFFBOARD_MIN_RATE_HZ:
            self._stream_start = t
        self._last_setpoint = t
        if sp is not None:
            self._setpoint = sp

    @property
    def setpoint(self) -> OffboardSetpoint | None:
        """The newest offboard setpoint."""
        return self._setpoint

    def on_vision(self, t: float) -> None:
        self._last_vision = t

    def offboard_signal(self, t: float) -> bool:
        """PX4's proof of life: setpoints above 2 Hz, for at least a second."""
        return (t - self._last_setpoint <= 1.0 / OFFBOARD_MIN_RATE_HZ
                and t - self._stream_start >= OFFBOARD_MIN_STREAM_S)

    def estimator_ok(self, t: float) -> bool:
        return not self.config.vision_required or t - self._last_vision <= VISION_FRESH_S

    # --- commands -----------------------------------------------------------------------------

    def command(self, t: float, command: int, params: list[float], state: Any) -> MAV_RESULT:
        """Execute a COMMAND_LONG; returns the MAV_RESULT (reasons go to ``texts``)."""
        if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if params[0] > 0.5:
                return self._arm(t, state, force=params[1] == px4.FORCE_MAGIC)
            return self._disarm(state, force=params[1] == px4.FORCE_MAGIC)
        if command == mavlink.MAV_CMD_DO_SET_MODE:
            if not int(params[0]) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return self._refuse(mavlink.MAV_RESULT_UNSUPPORTED, "only custom (PX4) modes are simulated")
            return self._set_mode(t, int(params[1]), int(params[2]), state)
        if command == mavlink.MAV_CMD_NAV_TAKEOFF:
            return self._takeoff(t, params[6], state)
        if command == mavlink.MAV_CMD_NAV_LAND:
            self._enter(px4.MAIN_AUTO, px4.SUB_LAND, state)
            return mavlink.MAV_RESULT_ACCEPTED
        return mavlink.MAV_RESULT_UNSUPPORTED

    def _refuse(self, result: int, text: str) -> int:
        self.texts.append((mavlink.MAV_SEVERITY_CRITICAL, text))
        return result

    def _arm(self, t: float, state: Any, force: bool) -> int:
        if self.armed:
            return mavlink.MAV_RESULT_ACCEPTED
        if not force:
            if not self.estimator_ok(t):
                return self._refuse(mavlink.MAV_RESULT_DENIED, "Arming denied: no position estimate (vision)")
            if self.mode == (px4.MAIN_OFFBOARD, 0) and not self.offboard_signal(t):
                return self._refuse(mavlink.MAV_RESULT_DENIED, "Arming denied: no offboard signal")
            if self.mode == (px4.MAIN_AUTO, px4.SUB_LAND):
                return self._refuse(mavlink.MAV_RESULT_DENIED, "Arming denied: in Land mode")
        self.armed = True
        self.failsafe = False
        self._armed_at = t
        self._took_off = not state.landed
        self._landed_at = t if state.landed else None
        self.home = np.array(state.position, dtype=float)
        self._hold = (np.array(state.position, dtype=float), yaw_from_quat(state.attitude_xyzw))
        self.texts.append((mavlink.MAV_SEVERITY_INFO, "Armed by external command"))
        return mavlink.MAV_RESULT_ACCEPTED

    def _disarm(self, state: Any, force: bool) -> int:
        if not self.armed:
            return mavlink.MAV_RESULT_ACCEPTED
        if not state.landed and not force:
            return self._refuse(mavlink.MAV_RESULT_DENIED, "Disarming denied: not landed")
        self._do_disarm("Disarmed by external command")
        return mavlink.MAV_RESULT_ACCEPTED

    def _do_disarm(self, text: str) -> None:
        self.armed = False
        self.texts.append((mavlink.MAV_SEVERITY_INFO, text))

    def _set_mode(self, t: float, main: int, sub: int, state: Any) -> int:
        if main != px4.MAIN_AUTO:
            sub = 0
        name = px4.mode_name(main, sub)
        if (main, sub) not in SIMULATED_MODES:
            return self._refuse(mavlink.MAV_RESULT_DENIED, f"sim_fcu: mode {name} is not simulated")
        if (main, sub) == (px4.MAIN_OFFBOARD, 0) and not self.offboard_signal(t):
            return self._refuse(mavlink.MAV_RESULT_TEMPORARILY_REJECTED,
                                "Offboard denied: no setpoint stream >2 Hz for 1 s")
        if (main, sub) != (px4.MAIN_AUTO, px4.SUB_LAND) and not self.estimator_ok(t):
            return self._refuse(mavlink.MAV_RESULT_TEMPORARILY_REJECTED, f"{name} denied: no position estimate")
        if (main, sub) == (px4.MAIN_AUTO, px4.SUB_TAKEOFF):
            return self._takeoff(t, math.nan, state)
        self._enter(main, sub, state)
        return mavlink.MAV_RESULT_ACCEPTED

    def _takeoff(self, t: float, altitude_amsl: float, state: Any) -> int:
        if not self.armed:
            return self._refuse(mavlink.MAV_RESULT_DENIED, "Takeoff denied: not armed")
        home_z = float(self.home[2]) if self.home is not None else float(state.position[2])
        z = home_z + self.config.takeoff_altitude if not math.isfinite(altitude_amsl) else (
            altitude_amsl - self.config.origin_amsl)
        if z < float(state.position[2]) + 0.2:
            return self._refuse(mavlink.MAV_RESULT_DENIED, f"Takeoff denied: target {z:.1f} m below vehicle")
        self._enter(px4.MAIN_AUTO, px4.SUB_TAKEOFF, state)
        self._takeoff_z = z
        return mavlink.MAV_RESULT_ACCEPTED

    def _enter(self, main: int, sub: int, state: Any) -> None:
        if (main, sub) != self.mode:
            self.texts.append((mavlink.MAV_SEVERITY_INFO, f"Mode {px4.mode_name(main, sub)}"))
        self.main, self.sub = main, sub
        self._hold = (np.array(state.position, dtype=float), yaw_from_quat(state.attitude_xyzw))
        if (main, sub) != (px4.MAIN_AUTO, px4.SUB_LAND):
            self.failsafe = False

    # --- every physics step -------------------------------------------------------------------

    def control(self, t: float, state: Any) -> tuple[np.ndarray, float, float]:
        """Failsafes and mode transitions at time t, then (attitude [x, y, z, w], thrust, yaw-rate ff)."""
        self._supervise(t, state)
        level = quat_from_yaw(yaw_from_quat(state.attitude_xyzw))
        if not self.armed:
            return level, 0.0, 0.0
        cfg = self.config
        if self.mode == (px4.MAIN_OFFBOARD, 0):
            sp = self._setpoint
            return (level, 0.0, 0.0) if sp is None else (sp.q_enu_flu, sp.thrust, sp.yaw_rate_ff)
        hold_pos, hold_yaw = self._hold if self._hold is not None else (np.array(state.position), 0.0)
        if self.mode == (px4.MAIN_AUTO, px4.SUB_TAKEOFF):
            target = np.array([hold_pos[0], hold_pos[1], self._takeoff_z])
            q, u = position_setpoint(state, target, hold_yaw, cfg.hover_thrust, cfg.climb_speed, cfg.land_speed)
            return q, u, 0.0
        if self.mode == (px4.MAIN_AUTO, px4.SUB_LAND):
            if state.landed:
                return level, 0.0, 0.0
            q, u = position_setpoint(state, hold_pos, hold_yaw, cfg.hover_thrust, cfg.climb_speed, cfg.land_speed,
                                     vertical_speed=-cfg.land_speed)
            return q, u, 0.0
        if state.landed:  # holding on the ground: PX4 idles until it is told to take off
            return level, 0.0, 0.0
        q, u = position_setpoint(state, hold_pos, hold_yaw, cfg.hover_thrust, cfg.climb_speed, cfg.land_speed,
                                 PositionGains())
        return q, u, 0.0

    def _supervise(self, t: float, state: Any) -> None:
        cfg = self.config
        if not self.armed:
            return
        if not state.landed:
            self._took_off = True
            self._landed_at = None
        elif self._landed_at is None:
            self._landed_at = t
        if self.mode == (px4.MAIN_OFFBOARD, 0) and t - self._last_setpoint > cfg.offboard_loss_timeout:
            self.failsafe = True
            if cfg.offboard_loss_action == "hold":
                self._enter(px4.MAIN_AUTO, px4.SUB_LOITER, state)
            else:
                self._enter(px4.MAIN_AUTO, px4.SUB_LAND, state)
            self.failsafe = True
            self.texts.append((mavlink.MAV_SEVERITY_CRITICAL, "Failsafe: offboard control lost, "
                               + ("holding" if cfg.offboard_loss_action == "hold" else "landing")))
        if self.mode == (px4.MAIN_AUTO, px4.SUB_TAKEOFF) and state.position[2] >= self._takeoff_z - TAKEOFF_REACHED_M:
            self._enter(px4.MAIN_AUTO, px4.SUB_LOITER, state)
        if self._landed_at is not None:
            landed_for = t - self._landed_at
            land_mode = self.mode == (px4.MAIN_AUTO, px4.SUB_LAND)
            if (self._took_off or land_mode) and cfg.disarm_land_s > 0 and landed_for >= cfg.disarm_land_s:
                self._do_disarm("Landing detected, disarmed")
            elif not self._took_off and cfg.disarm_preflight_s > 0 and t - self._armed_at >= cfg.disarm_preflight_s:
                self._do_disarm("Disarmed: no takeoff within COM_DISARM_PRFLT")

    def landed_state(self, state: Any) -> int:
        """MAV_LANDED_STATE for EXTENDED_SYS_STATE."""
        if state.landed:
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if self.armed and self.mode == (px4.MAIN_AUTO, px4.SUB_TAKEOFF):
            return mavlink.MAV_LANDED_STATE_TAKEOFF
        if self.mode == (px4.MAIN_AUTO, px4.SUB_LAND):
            return mavlink.MAV_LANDED_STATE_LANDING
        return mavlink.MAV_LANDED_STATE_IN_AIR


# --- ArduCopter -------------------------------------------------------------------------------------

AP_SIMULATED = {ardupilot.STABILIZE, ardupilot.ALT_HOLD, ardupilot.GUIDED, ardupilot.LOITER, ardupilot.LAND,
                ardupilot.GUIDED_NOGPS}
AP_NEEDS_POSITION = {ardupilot.GUIDED, ardupilot.LOITER}
AP_GUIDED = {ardupilot.GUIDED, ardupilot.GUIDED_NOGPS}
AP_PARAMS = ("GUID_OPTIONS", "GUID_TIMEOUT")
ALL_RATES_IGNORED = (mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                     | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
                     | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE)


@dataclass
class ArduPilotCommander:
    """ArduCopter in miniature (the same interface as :class:`Px4Commander`), no GPS: the EKF has
    no origin until SET_GPS_GLOBAL_ORIGIN arrives.

    - Modes (ArduCopter numbers, :mod:`tunnel_mavlink_bridge.ardupilot`): STABILIZE, ALT_HOLD, LOITER
      and GUIDED hold the position (on the ground: idle); GUIDED flies MAV_CMD_NAV_TAKEOFF (armed,
      landed, param7 = m above home); GUIDED_NOGPS flies SET_ATTITUDE_TARGET; LAND descends at
      ``land_speed`` and disarms on touchdown. It boots in STABILIZE. GUIDED and LOITER need a
      position (origin set, and fresh vision with ``vision_required``); others refused (FAILED).
    - SET_ATTITUDE_TARGET: only in GUIDED/GUIDED_NOGPS; body rates all ignored or all given
      (a partial set, or THROTTLE_IGNORE, is dropped and the vehicle holds: level, zero climb);
      thrust is thrust with GUID_OPTIONS bit 3, otherwise a climb rate (0.5 = hold, 1 = climb at
      ``climb_speed``, 0 = descend at ``land_speed``). After GUID_TIMEOUT without a target the
      angle controller levels at the current heading and holds the altitude (mode unchanged).
    - Arming: FAILED after "PreArm: ..." without an EKF origin, in LAND; disarming in the air FAILED
      unless forced (21196). DISARM_DELAY (``disarm_preflight_s``): disarm when armed on the ground
      without taking off. MAV_CMD_DO_SET_HOME needs the origin.
    """

    config: CommanderConfig = field(default_factory=CommanderConfig)
    armed: bool = False
    mode: int = ardupilot.STABILIZE
    failsafe: bool = False
    home: np.ndarray | None = None
    origin: tuple[float, float, float] | None = None
    texts: list[Text] = field(default_factory=list)
    params: dict[str, float] = field(default_factory=dict)
    _setpoint: OffboardSetpoint | None = None
    _climb_rate: float | None = None  # the newest target's climb rate (thrust-as-climb-rate), m/s
    _last_setpoint: float = -math.inf
    _last_vision: float = -math.inf
    _hold: tuple[np.ndarray, float] | None = None
    _takeoff_z: float | None = None
    _armed_at: float = 0.0
    _landed_at: float | None = None
    _took_off: bool = False
    _timed_out: bool = False

    autopilot_id = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA

    def __post_init__(self) -> None:
        self.params = {"GUID_OPTIONS": float(self.config.guid_options), "GUID_TIMEOUT": float(self.config.guid_timeout)}

    @property
    def custom_mode(self) -> int:
        return int(self.mode)

    @property
    def mode_name(self) -> str:
        return ardupilot.mode_name(self.mode)

    @property
    def thrust_as_thrust(self) -> bool:
        return bool(int(self.params["GUID_OPTIONS"]) & ardupilot.GUID_OPTIONS_THRUST_AS_THRUST)

    # --- inputs -------------------------------------------------------------------------------

    def attitude_target_ok(self, type_mask: int) -> bool:
        """ArduCopter's checks: in a guided mode, thrust used, body rates all or none."""
        if self.mode not in AP_GUIDED:
            return False
        rates = type_mask & ALL_RATES_IGNORED
        return not type_mask & mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE and rates in (0, ALL_RATES_IGNORED)

    def on_setpoint(self, t: float, sp: OffboardSetpoint | None) -> None:
        self._last_setpoint = t
        self._timed_out = False
        if sp is None:
            return
        if not self.thrust_as_thrust:
            u = min(max(sp.thrust, 0.0), 1.0)
            self._climb_rate = ((u - 0.5) * 2.0 * self.config.climb_speed if u >= 0.5
                                else (u - 0.5) * 2.0 * self.config.land_speed)
        self._setpoint = sp

    @property
    def setpoint(self) -> OffboardSetpoint | None:
        return self._setpoint

    def on_vision(self, t: float) -> None:
        self._last_vision = t

    def on_origin(self, lat: float, lon: float, alt: float) -> bool:
        """SET_GPS_GLOBAL_ORIGIN: taken only when none is set (ArduPilot); True when it was set now."""
        if self.origin is not None:
            return False
        self.origin = (lat, lon, alt)
        self.texts.append((mavlink.MAV_SEVERITY_INFO, "EKF3 IMU0 origin set"))
        return True

    def estimator_ok(self, t: float) -> bool:
        vision = not self.config.vision_required or t - self._last_vision <= VISION_FRESH_S
        return self.origin is not None and vision

    def parameter(self, name: str) -> float | None:
        return self.params.get(name)

    def set_parameter(self, name: str, value: float) -> float | None:
        if name not in self.params or not math.isfinite(value):
            return None
        if name == "GUID_TIMEOUT":
            value = min(max(value, 0.1), 5.0)
        elif name == "GUID_OPTIONS":
            value = float(int(value))
        self.params[name] = float(value)
        return self.params[name]

    # --- commands -----------------------------------------------------------------------------

    def command(self, t: float, command: int, params: list[float], state: Any) -> MAV_RESULT:
        if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            force = params[1] == px4.FORCE_MAGIC
            return self._arm(t, state, force) if params[0] > 0.5 else self._disarm(state, force)
        if command == mavlink.MAV_CMD_DO_SET_MODE:
            if not int(params[0]) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return self._refuse(mavlink.MAV_RESULT_UNSUPPORTED, "only custom (ArduCopter) modes are simulated")
            return self.set_mode(t, int(params[1]), state)
        if command == mavlink.MAV_CMD_NAV_TAKEOFF:
            return self._takeoff(params[6], state)
        if command == mavlink.MAV_CMD_NAV_LAND:
            return self.set_mode(t, ardupilot.LAND, state)
        if command == mavlink.MAV_CMD_DO_SET_HOME:
            return self._set_home(params, state)
        return mavlink.MAV_RESULT_UNSUPPORTED

    def _refuse(self, result: int, text: str) -> int:
        self.texts.append((mavlink.MAV_SEVERITY_CRITICAL, text))
        return result

    def _arm(self, t: float, state: Any, force: bool) -> int:
        if self.armed:
            return mavlink.MAV_RESULT_ACCEPTED
        if not force:
            if self.origin is None:
                return self._refuse(mavlink.MAV_RESULT_FAILED, "PreArm: EKF origin not set (no GPS)")
            if not self.estimator_ok(t):
                return self._refuse(mavlink.MAV_RESULT_FAILED, "PreArm: vision position not healthy")
            if self.mode == ardupilot.LAND:
                return self._refuse(mavlink.MAV_RESULT_FAILED, "Arm: Mode not armable")
        self.armed = True
        self.failsafe = False
        self._armed_at = t
        self._took_off = not state.landed
        self._landed_at = t if state.landed else None
        if self.home is None:
            self.home = np.array(state.position, dtype=float)
        self._hold = (np.array(state.position, dtype=float), yaw_from_quat(state.attitude_xyzw))
        self._takeoff_z = None
        self.texts.append((mavlink.MAV_SEVERITY_INFO, "Arming motors"))
        return mavlink.MAV_RESULT_ACCEPTED

    def _disarm(self, state: Any, force: bool) -> int:
        if not self.armed:
            return mavlink.MAV_RESULT_ACCEPTED
        if not state.landed and not force:
            return self._refuse(mavlink.MAV_RESULT_FAILED, "Disarm: vehicle is flying (use force)")
        self._do_disarm("Disarming motors")
        return mavlink.MAV_RESULT_ACCEPTED

    def _do_disarm(self, text: str) -> None:
        self.armed = False
        self.texts.append((mavlink.MAV_SEVERITY_INFO, text))

    def set_mode(self, t: float, number: int, state: Any) -> int:
        name = ardupilot.mode_name(number)
        if number not in AP_SIMULATED:
            return self._refuse(mavlink.MAV_RESULT_FAILED, f"sim_fcu: mode {name} is not simulated")
        if number in AP_NEEDS_POSITION and not self.estimator_ok(t):
            return self._refuse(mavlink.MAV_RESULT_FAILED, f"Mode change to {name} failed: requires position")
        self._enter(number, state)
        return mavlink.MAV_RESULT_ACCEPTED

    def _enter(self, number: int, state: Any) -> None:
        if number != self.mode:
            self.texts.append((mavlink.MAV_SEVERITY_INFO, f"Mode {ardupilot.mode_name(number)}"))
        self.mode = number
        self._hold = (np.array(state.position, dtype=float), yaw_from_quat(state.attitude_xyzw))
        self._takeoff_z = None
        if number == ardupilot.GUIDED_NOGPS:  # angle_control_start: level at the current heading, zero climb
            self._setpoint = None
            self._climb_rate = None

    def _takeoff(self, altitude_above_home: float, state: Any) -> int:
        if self.mode != ardupilot.GUIDED:
            return self._refuse(mavlink.MAV_RESULT_FAILED, "Takeoff: not in GUIDED")
        if not self.armed or not state.landed:
            return self._refuse(mavlink.MAV_RESULT_FAILED, "Takeoff: must be armed and landed")
        if not math.isfinite(altitude_above_home) or altitude_above_home <= 0.0:
            return self._refuse(mavlink.MAV_RESULT_FAILED, "Takeoff: bad altitude")
        home_z = float(self.home[2]) if self.home is not None else float(state.position[2])
        self._hold = (np.array(state.position, dtype=float), yaw_from_quat(state.attitude_xyzw))
        self._takeoff_z = home_z + float(altitude_above_home)
        return mavlink.MAV_RESULT_ACCEPTED

    def _set_home(self, params: list[float], state: Any) -> int:
        if self.origin is None:
            return self._refuse(mavlink.MAV_RESULT_FAILED, "Set home: EKF origin not set")
        if params[0] > 0.5:
            self.home = np.array(state.position, dtype=float)
            return mavlink.MAV_RESULT_ACCEPTED
        lat, lon, alt = params[4], params[5], params[6]
        if not all(math.isfinite(x) for x in (lat, lon, alt)) or abs(lat) > 90 or abs(lon) > 180:
            return mavlink.MAV_RESULT_DENIED
        self.home = np.array(local_enu(self.origin, (lat, lon, alt)))
        return mavlink.MAV_RESULT_ACCEPTED

    # --- every physics step -------------------------------------------------------------------

    def control(self, t: float, state: Any) -> tuple[np.ndarray, float, float]:
        self._supervise(t, state)
        yaw = yaw_from_quat(state.attitude_xyzw)
        level = quat_from_yaw(yaw)
        if not self.armed:
            return level, 0.0, 0.0
        cfg = self.config
        if self.mode == ardupilot.GUIDED_NOGPS:
            return self._angle_control(t, state, level)
        hold_pos, hold_yaw = self._hold if self._hold is not None else (np.array(state.position), yaw)
        if self.mode == ardupilot.LAND:
            if state.landed:
                return level, 0.0, 0.0
            q, u = position_setpoint(state, hold_pos, hold_yaw, cfg.hover_thrust, cfg.climb_speed, cfg.land_speed,
                                     vertical_speed=-cfg.land_speed)
            return q, u, 0.0
        if self._takeoff_z is not None:
            target = np.array([hold_pos[0], hold_pos[1], self._takeoff_z])
            q, u = position_setpoint(state, target, hold_yaw, cfg.hover_thrust, cfg.climb_speed, cfg.land_speed)
            return q, u, 0.0
        if state.landed:
            return level, 0.0, 0.0
        q, u = position_setpoint(state, hold_pos, hold_yaw, cfg.hover_thrust, cfg.climb_speed, cfg.land_speed,
                                 PositionGains())
        return q, u, 0.0

    def _angle_control(self, t: float, state: Any, level: np.ndarray) -> tuple[np.ndarray, float, float]:
        cfg = self.config
        sp = self._setpoint
        timed_out = t - self._last_setpoint > self.params["GUID_TIMEOUT"]
        if timed_out and not self._timed_out:
            self._timed_out = True
            self.texts.append((mavlink.MAV_SEVERITY_WARNING, "sim_fcu: GUID_TIMEOUT: level, holding altitude"))
        gains = PositionGains()
        if sp is None or timed_out:  # level at the current heading, zero climb rate
            if state.landed:
                return level, 0.0, 0.0
            acc = np.array([0.0, 0.0, gains.velocity_p * (0.0 - float(state.velocity[2]))])
            q, u = thrust_attitude(acc, yaw_from_quat(state.attitude_xyzw), cfg.hover_thrust, gains)
            return q, u, 0.0
        if self.thrust_as_thrust:
            return sp.q_enu_flu, sp.thrust, sp.yaw_rate_ff
        climb = self._climb_rate or 0.0
        if state.landed and climb <= 0.0:
            return level, 0.0, sp.yaw_rate_ff
        tilt_cos = max(float(quat_to_matrix(sp.q_enu_flu)[2, 2]), 0.5)
        az = gains.velocity_p * (climb - float(state.velocity[2]))
        u = min(cfg.hover_thrust * (G + az) / (G * tilt_cos), gains.max_thrust)
        return sp.q_enu_flu, max(u, 0.0), sp.yaw_rate_ff

    def _supervise(self, t: float, state: Any) -> None:
        cfg = self.config
        if not self.armed:
            return
        if not state.landed:
            self._took_off = True
            self._landed_at = None
        elif self._landed_at is None:
            self._landed_at = t
        if self._takeoff_z is not None and state.position[2] >= self._takeoff_z - TAKEOFF_REACHED_M:
            self._hold = (np.array(state.position, dtype=float), yaw_from_quat(state.attitude_xyzw))
            self._takeoff_z = None
        if self._landed_at is not None and self._takeoff_z is None:
            landed_for = t - self._landed_at
            if self.mode == ardupilot.LAND and (self._took_off or landed_for >= cfg.disarm_land_s):
                if landed_for >= cfg.disarm_land_s:
                    self._do_disarm("Land complete, disarming")
            elif cfg.disarm_preflight_s > 0 and landed_for >= cfg.disarm_preflight_s and \
                    t - self._armed_at >= cfg.disarm_preflight_s:
                self._do_disarm("Auto disarm: DISARM_DELAY")

    def landed_state(self, state: Any) -> int:
        if state.landed:
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if self.armed and self._takeoff_z is not None:
            return mavlink.MAV_LANDED_STATE_TAKEOFF
        if self.mode == ardupilot.LAND:
            return mavlink.MAV_LANDED_STATE_LANDING
        return mavlink.MAV_LANDED_STATE_IN_AIR


EARTH_RADIUS_M = 6378137.0


def local_enu(origin: tuple[float, float, float], point: tuple[float, float, float]) -> tuple[float, float, float]:
    """Flat-earth ENU offset (m) of ``point`` (lat, lon deg, alt m) from ``origin``."""
    lat0, lon0, alt0 = origin
    north = math.radians(point[0] - lat0) * EARTH_RADIUS_M
    east = math.radians(point[1] - lon0) * EARTH_RADIUS_M * math.cos(math.radians(lat0))
    return east, north, point[2] - alt0


def make_commander(autopilot: str, config: CommanderConfig) -> Px4Commander | ArduPilotCommander:
    """The commander of a personality: ``px4`` or ``ardupilot``."""
    return ArduPilotCommander(config) if autopilot == "ardupilot" else Px4Commander(config)
