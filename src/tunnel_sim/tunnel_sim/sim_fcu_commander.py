"""The simulated FCU's commanders: PX4's (:class:`Px4Commander`) and ArduCopter's
(:class:`ArduPilotCommander`) in miniature, on the shared logic of :mod:`.sim_fcu_commander_base`
(command dispatch, arming bookkeeping, holding, landing, take-off climbs, parameters).

PX4, with PX4's parameter names:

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

ArduCopter, no GPS: the EKF has no origin until SET_GPS_GLOBAL_ORIGIN arrives.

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

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from tunnel_common.geometry import quat_to_matrix, yaw_from_quat
from tunnel_mavlink_bridge import ardupilot, px4
from tunnel_mavlink_bridge.ardupilot import ArduPilotPersonality
from tunnel_mavlink_bridge.px4 import OFFBOARD_MIN_RATE_HZ, OFFBOARD_MIN_STREAM_S, Px4Personality
from tunnel_mavlink_bridge.wire import mavlink
from tunnel_sim.sim_fcu_commander_base import (
    MAV_RESULT,
    AutopilotCommander,
    CommanderConfig,
    Control,
    OffboardSetpoint,
    Refusal,
    here,
)
from tunnel_sim.sim_fcu_control import G, PositionGains, thrust_attitude

Px4Mode = tuple[int, int]
OFFBOARD: Px4Mode = (px4.MAIN_OFFBOARD, 0)
AUTO_TAKEOFF: Px4Mode = (px4.MAIN_AUTO, px4.SUB_TAKEOFF)
AUTO_LOITER: Px4Mode = (px4.MAIN_AUTO, px4.SUB_LOITER)
AUTO_LAND: Px4Mode = (px4.MAIN_AUTO, px4.SUB_LAND)
SIMULATED_MODES = {(px4.MAIN_POSCTL, 0), (px4.MAIN_ALTCTL, 0), OFFBOARD, AUTO_LOITER, AUTO_TAKEOFF, AUTO_LAND}


@dataclass
class Px4Commander(AutopilotCommander):
    """PX4 in miniature (the module docstring lists what is simulated)."""

    personality = Px4Personality()
    stack = "PX4"
    attitude_mode = OFFBOARD
    land_mode = AUTO_LAND
    armed_text = "Armed by external command"
    disarmed_text = "Disarmed by external command"
    flying_refusal = (mavlink.MAV_RESULT_DENIED, "Disarming denied: not landed")

    mode: Px4Mode = (px4.MAIN_POSCTL, 0)
    _stream_start: float = -math.inf

    @property
    def main(self) -> int:
        return self.mode[0]

    @property
    def sub(self) -> int:
        return self.mode[1]

    def name_of(self, mode: Px4Mode) -> str:
        return px4.mode_name(*mode)

    @property
    def custom_mode(self) -> int:
        return px4.custom_mode(*self.mode)

    def on_setpoint(self, t: float, sp: OffboardSetpoint | None) -> None:
        if t - self._last_setpoint > 1.0 / OFFBOARD_MIN_RATE_HZ:
            self._stream_start = t
        super().on_setpoint(t, sp)

    def offboard_signal(self, t: float) -> bool:
        """PX4's proof of life: setpoints above 2 Hz, for at least a second."""
        return (t - self._last_setpoint <= 1.0 / OFFBOARD_MIN_RATE_HZ
                and t - self._stream_start >= OFFBOARD_MIN_STREAM_S)

    def _commanded_mode(self, params: list[float]) -> Px4Mode:
        return int(params[1]), int(params[2])

    def set_mode(self, t: float, mode: Px4Mode, state: Any) -> MAV_RESULT:
        main, sub = mode
        mode = (main, sub if main == px4.MAIN_AUTO else 0)
        name = self.name_of(mode)
        if mode not in SIMULATED_MODES:
            return self._refuse(mavlink.MAV_RESULT_DENIED, f"sim_fcu: mode {name} is not simulated")
        if mode == OFFBOARD and not self.offboard_signal(t):
            return self._refuse(mavlink.MAV_RESULT_TEMPORARILY_REJECTED,
                                "Offboard denied: no setpoint stream >2 Hz for 1 s")
        if mode != AUTO_LAND and not self.estimator_ok(t):
            return self._refuse(mavlink.MAV_RESULT_TEMPORARILY_REJECTED, f"{name} denied: no position estimate")
        if mode == AUTO_TAKEOFF:
            return self._takeoff(t, math.nan, state)
        self._enter(mode, state)
        return mavlink.MAV_RESULT_ACCEPTED

    def _arming_refusal(self, t: float) -> Refusal | None:
        if not self.estimator_ok(t):
            return mavlink.MAV_RESULT_DENIED, "Arming denied: no position estimate (vision)"
        if self.mode == OFFBOARD and not self.offboard_signal(t):
            return mavlink.MAV_RESULT_DENIED, "Arming denied: no offboard signal"
        if self.mode == AUTO_LAND:
            return mavlink.MAV_RESULT_DENIED, "Arming denied: in Land mode"
        return None

    def _on_arm(self, state: Any) -> None:
        self.home = np.array(state.position, dtype=float)

    def _takeoff(self, t: float, altitude_amsl: float, state: Any) -> MAV_RESULT:
        """To ``altitude_amsl``, or MIS_TAKEOFF_ALT above home when it is NaN; needs the vehicle armed."""
        if not self.armed:
            return self._refuse(mavlink.MAV_RESULT_DENIED, "Takeoff denied: not armed")
        z = self._home_z(state) + self.config.takeoff_altitude if not math.isfinite(altitude_amsl) else (
            altitude_amsl - self.config.origin_amsl)
        if z < float(state.position[2]) + 0.2:
            return self._refuse(mavlink.MAV_RESULT_DENIED, f"Takeoff denied: target {z:.1f} m below vehicle")
        self._enter(AUTO_TAKEOFF, state)
        self._takeoff_z = z
        return mavlink.MAV_RESULT_ACCEPTED

    def _takeoff_reached(self, state: Any) -> None:
        self._enter(AUTO_LOITER, state)

    def _fly_attitude_target(self, t: float, state: Any, level: np.ndarray) -> Control:
        sp = self._setpoint
        return (level, 0.0, 0.0) if sp is None else (sp.q_enu_flu, sp.thrust, sp.yaw_rate_ff)

    def _failsafes(self, t: float, state: Any) -> None:
        """COM_OF_LOSS_T without a setpoint in OFFBOARD: COM_OBL_RC_ACT (Land, or Hold)."""
        cfg = self.config
        if self.mode != OFFBOARD or t - self._last_setpoint <= cfg.offboard_loss_timeout:
            return
        hold = cfg.offboard_loss_action == "hold"
        self._enter(AUTO_LOITER if hold else AUTO_LAND, state)
        self.failsafe = True
        self.texts.append((mavlink.MAV_SEVERITY_CRITICAL, "Failsafe: offboard control lost, "
                           + ("holding" if hold else "landing")))

    def _auto_disarm(self, t: float, landed_for: float) -> None:
        """COM_DISARM_LAND after a landing (or on the ground in AUTO.LAND), COM_DISARM_PRFLT without a take-off."""
        cfg = self.config
        if (self._took_off or self.mode == AUTO_LAND) and cfg.disarm_land_s > 0 and landed_for >= cfg.disarm_land_s:
            self._do_disarm("Landing detected, disarmed")
        elif not self._took_off and cfg.disarm_preflight_s > 0 and t - self._armed_at >= cfg.disarm_preflight_s:
            self._do_disarm("Disarmed: no takeoff within COM_DISARM_PRFLT")


# --- ArduCopter -------------------------------------------------------------------------------------

AP_SIMULATED = {ardupilot.STABILIZE, ardupilot.ALT_HOLD, ardupilot.GUIDED, ardupilot.LOITER, ardupilot.LAND,
                ardupilot.GUIDED_NOGPS}
AP_NEEDS_POSITION = {ardupilot.GUIDED, ardupilot.LOITER}
AP_GUIDED = {ardupilot.GUIDED, ardupilot.GUIDED_NOGPS}
ALL_RATES_IGNORED = (mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                     | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
                     | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE)


@dataclass
class ArduPilotCommander(AutopilotCommander):
    """ArduCopter in miniature (the module docstring lists what is simulated)."""

    personality = ArduPilotPersonality()
    stack = "ArduCopter"
    attitude_mode = ardupilot.GUIDED_NOGPS
    land_mode = ardupilot.LAND
    armed_text = "Arming motors"
    disarmed_text = "Disarming motors"
    flying_refusal = (mavlink.MAV_RESULT_FAILED, "Disarm: vehicle is flying (use force)")

    mode: int = ardupilot.STABILIZE
    _climb_rate: float | None = None  # the newest target's climb rate (thrust-as-climb-rate), m/s
    _timed_out: bool = False

    def __post_init__(self) -> None:
        self.params = {"GUID_OPTIONS": float(self.config.guid_options), "GUID_TIMEOUT": float(self.config.guid_timeout)}

    def name_of(self, mode: int) -> str:
        return ardupilot.mode_name(mode)

    @property
    def custom_mode(self) -> int:
        return int(self.mode)

    @property
    def thrust_as_thrust(self) -> bool:
        return bool(int(self.params["GUID_OPTIONS"]) & ardupilot.GUID_OPTIONS_THRUST_AS_THRUST)

    def estimator_ok(self, t: float) -> bool:
        """The EKF has a position only with an origin (and fresh vision with ``vision_required``)."""
        return self.origin is not None and super().estimator_ok(t)

    # --- inputs -------------------------------------------------------------------------------

    def attitude_target_ok(self, type_mask: int) -> bool:
        """ArduCopter's checks: in a guided mode, thrust used, body rates all or none."""
        if self.mode not in AP_GUIDED:
            return False
        rates = type_mask & ALL_RATES_IGNORED
        return not type_mask & mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE and rates in (0, ALL_RATES_IGNORED)

    def on_setpoint(self, t: float, sp: OffboardSetpoint | None) -> None:
        self._timed_out = False
        if sp is not None and not self.thrust_as_thrust:
            u = min(max(sp.thrust, 0.0), 1.0)
            self._climb_rate = ((u - 0.5) * 2.0 * self.config.climb_speed if u >= 0.5
                                else (u - 0.5) * 2.0 * self.config.land_speed)
        super().on_setpoint(t, sp)

    def on_origin(self, lat: float, lon: float, alt: float) -> bool:
        """SET_GPS_GLOBAL_ORIGIN: taken only when none is set (ArduPilot); True when it was set now."""
        if self.origin is not None:
            return False
        self.origin = (lat, lon, alt)
        self.texts.append((mavlink.MAV_SEVERITY_INFO, "EKF3 IMU0 origin set"))
        return True

    def _clamp_parameter(self, name: str, value: float) -> float:
        if name == "GUID_TIMEOUT":
            return min(max(value, 0.1), 5.0)
        if name == "GUID_OPTIONS":
            return float(int(value))
        return value

    # --- commands -----------------------------------------------------------------------------

    def _commanded_mode(self, params: list[float]) -> int:
        return int(params[1])

    def set_mode(self, t: float, mode: int, state: Any) -> MAV_RESULT:
        """DO_SET_MODE or SET_MODE to an ArduCopter mode number."""
        name = self.name_of(mode)
        if mode not in AP_SIMULATED:
            return self._refuse(mavlink.MAV_RESULT_FAILED, f"sim_fcu: mode {name} is not simulated")
        if mode in AP_NEEDS_POSITION and not self.estimator_ok(t):
            return self._refuse(mavlink.MAV_RESULT_FAILED, f"Mode change to {name} failed: requires position")
        self._enter(mode, state)
        return mavlink.MAV_RESULT_ACCEPTED

    def _other_command(self, t: float, command: int, params: list[float], state: Any) -> MAV_RESULT:
        if command == mavlink.MAV_CMD_DO_SET_HOME:
            return self._set_home(params, state)
        return mavlink.MAV_RESULT_UNSUPPORTED

    def _arming_refusal(self, t: float) -> Refusal | None:
        if self.origin is None:
            return mavlink.MAV_RESULT_FAILED, "PreArm: EKF origin not set (no GPS)"
        if not self.estimator_ok(t):
            return mavlink.MAV_RESULT_FAILED, "PreArm: vision position not healthy"
        if self.mode == ardupilot.LAND:
            return mavlink.MAV_RESULT_FAILED, "Arm: Mode not armable"
        return None

    def _on_arm(self, state: Any) -> None:
        """Home where it arms unless DO_SET_HOME placed one; a pending take-off is dropped."""
        if self.home is None:
            self.home = np.array(state.position, dtype=float)
        self._takeoff_z = None

    def _enter(self, mode: int, state: Any) -> None:
        super()._enter(mode, state)
        if mode == ardupilot.GUIDED_NOGPS:  # angle_control_start: level at the current heading, zero climb
            self._setpoint = None
            self._climb_rate = None

    def _takeoff(self, t: float, altitude_above_home: float, state: Any) -> MAV_RESULT:
        """In GUIDED, armed and landed, to ``altitude_above_home`` (m, > 0); the mode stays GUIDED."""
        if self.mode != ardupilot.GUIDED:
            return self._refuse(mavlink.MAV_RESULT_FAILED, "Takeoff: not in GUIDED")
        if not self.armed or not state.landed:
            return self._refuse(mavlink.MAV_RESULT_FAILED, "Takeoff: must be armed and landed")
        if not math.isfinite(altitude_above_home) or altitude_above_home <= 0.0:
            return self._refuse(mavlink.MAV_RESULT_FAILED, "Takeoff: bad altitude")
        self._hold = here(state)
        self._takeoff_z = self._home_z(state) + float(altitude_above_home)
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

    def _takeoff_reached(self, state: Any) -> None:
        self._hold = here(state)
        self._takeoff_z = None

    def _fly_attitude_target(self, t: float, state: Any, level: np.ndarray) -> Control:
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

    def _failsafes(self, t: float, state: Any) -> None:
        """None here: GUID_TIMEOUT levels the vehicle in the angle controller and the mode stays."""

    def _auto_disarm(self, t: float, landed_for: float) -> None:
        """LAND: disarm ``disarm_land_s`` after touchdown; DISARM_DELAY when armed on the ground without
        taking off. Not while a take-off is starting."""
        cfg = self.config
        if self._takeoff_z is not None:
            return
        if self.mode == ardupilot.LAND and (self._took_off or landed_for >= cfg.disarm_land_s):
            if landed_for >= cfg.disarm_land_s:
                self._do_disarm("Land complete, disarming")
        elif cfg.disarm_preflight_s > 0 and landed_for >= cfg.disarm_preflight_s and \
                t - self._armed_at >= cfg.disarm_preflight_s:
            self._do_disarm("Auto disarm: DISARM_DELAY")


# --- flat earth around the EKF origin ---------------------------------------------------------------

EARTH_RADIUS_M = 6378137.0


def local_enu(origin: tuple[float, float, float], point: tuple[float, float, float]) -> tuple[float, float, float]:
    """Flat-earth ENU offset (m) of ``point`` (lat, lon deg, alt m) from ``origin``."""
    lat0, lon0, alt0 = origin
    north = math.radians(point[0] - lat0) * EARTH_RADIUS_M
    east = math.radians(point[1] - lon0) * EARTH_RADIUS_M * math.cos(math.radians(lat0))
    return east, north, point[2] - alt0


def geodetic(origin: tuple[float, float, float], enu: Any) -> tuple[float, float, float]:
    """(lat, lon deg, alt m) of the flat-earth ENU offset ``enu`` (m) from ``origin``: :func:`local_enu` inverted."""
    lat0, lon0, alt0 = origin
    east, north, up = (float(v) for v in enu[:3])
    return (lat0 + math.degrees(north / EARTH_RADIUS_M),
            lon0 + math.degrees(east / EARTH_RADIUS_M / math.cos(math.radians(lat0))), alt0 + up)


COMMANDERS: dict[str, type[AutopilotCommander]] = {"px4": Px4Commander, "ardupilot": ArduPilotCommander}


def make_commander(autopilot: str, config: CommanderConfig) -> AutopilotCommander:
    """The commander of a personality: ``px4`` or ``ardupilot`` (anything else: PX4)."""
    return COMMANDERS.get(autopilot, Px4Commander)(config)
