"""ArduPilot's (ArduCopter's) side of the protocol: custom modes, GUIDED_NOGPS, take-off and landing.

ArduCopter puts its flight mode number straight into HEARTBEAT.custom_mode (``Mode::Number`` in
ArduCopter/mode.h, pymavlink's ``mode_mapping_acm``) with MAV_MODE_FLAG_CUSTOM_MODE_ENABLED in
base_mode. Attitude targets (SET_ATTITUDE_TARGET) are flown only in the guided modes; the one that
needs no position estimate is GUIDED_NOGPS (20): it is our "offboard" mode. Unlike PX4 there is no
"a second of setpoints first" rule (the bridge streams first anyway). Behaviour worth knowing
(ArduCopter GCS_MAVLink_Copter.cpp, mode_guided.cpp):

- SET_ATTITUDE_TARGET's body rates are all or none: a mask ignoring only some of them makes
  ArduCopter drop the target and hold (the setpoint encoder sends all three when a yaw-rate
  feed-forward is set, :data:`RATES_ALL_OR_NONE`).
- Its thrust field is a climb rate (0.5 = hold altitude) unless GUID_OPTIONS bit 3 (8,
  SetAttitudeTarget_ThrustAsThrust) is set; the bridge sets that bit before entering GUIDED_NOGPS.
- With no target for GUID_TIMEOUT seconds (default 3) the angle controller levels the vehicle at
  its current heading and holds its altitude (zero climb rate); the mode stays GUIDED_NOGPS.
- Modes change with MAV_CMD_DO_SET_MODE(base = CUSTOM_MODE_ENABLED, custom mode) (or SET_MODE);
  arming with MAV_CMD_COMPONENT_ARM_DISARM (refusals: MAV_RESULT_FAILED after a "PreArm: ..."
  STATUSTEXT); MAV_CMD_NAV_TAKEOFF (param7 = altitude above home, m) in GUIDED while armed and
  landed; landing is the LAND mode.
- On vision alone the EKF has no origin: SET_GPS_GLOBAL_ORIGIN (answered by GPS_GLOBAL_ORIGIN,
  no ACK) and a home (MAV_CMD_DO_SET_HOME) are needed before it will arm.
- EKF health comes in EKF_STATUS_REPORT (ardupilotmega), not ESTIMATOR_STATUS.

What ArduPilot shares with PX4 (arming, stream intervals, home) is :mod:`.personality`.
"""

from __future__ import annotations

import math

from tunnel_mavlink_bridge.personality import AutopilotPersonality, CommandSpec, UnknownModeError
from tunnel_mavlink_bridge.wire import mavlink

#: ArduCopter's Mode::Number (ArduCopter/mode.h); 8 (POSITION) and 10 (OF_LOITER) are retired.
MODES = {
    0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL", 7: "CIRCLE",
    9: "LAND", 11: "DRIFT", 13: "SPORT", 14: "FLIP", 15: "AUTOTUNE", 16: "POSHOLD", 17: "BRAKE", 18: "THROW",
    19: "AVOID_ADSB", 20: "GUIDED_NOGPS", 21: "SMART_RTL", 22: "FLOWHOLD", 23: "FOLLOW", 24: "ZIGZAG",
    25: "SYSTEMID", 26: "AUTOROTATE", 27: "AUTO_RTL", 28: "TURTLE", 29: "RATE_ACRO",
}
MODE_NUMBERS = {name: number for number, name in MODES.items()}
STABILIZE, ALT_HOLD, GUIDED, LOITER, LAND, GUIDED_NOGPS = 0, 2, 4, 5, 9, 20

#: GUID_OPTIONS bit 3: SET_ATTITUDE_TARGET.thrust is thrust, not a climb rate.
GUID_OPTIONS_THRUST_AS_THRUST = 8
#: GUID_TIMEOUT default (s): the guided angle controller levels and holds altitude after this.
GUID_TIMEOUT_DEFAULT = 3.0
#: ArduCopter rejects a SET_ATTITUDE_TARGET that ignores only some of the body rates.
RATES_ALL_OR_NONE = True


def mode_name(custom_mode: int) -> str:
    return MODES.get(int(custom_mode), f"UNKNOWN({int(custom_mode)})")


def mode_number(name: str) -> int:
    """ArduCopter mode number of a name; raises :class:`.UnknownModeError` for an unknown name."""
    try:
        return MODE_NUMBERS[name]
    except KeyError:
        raise UnknownModeError(f"unknown ArduCopter mode '{name}' (known: {', '.join(MODE_NUMBERS)})") from None


class ArduPilotPersonality(AutopilotPersonality):
    """ArduCopter: mode numbers, GUIDED_NOGPS for attitude targets, take-off in GUIDED, LAND as a mode."""

    name = "ardupilot"
    title = "ArduPilot"
    autopilot = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    offboard_mode_name = "GUIDED_NOGPS"
    #: no "1 s of setpoints above 2 Hz" rule before the attitude mode
    offboard_entry_rule = False
    rates_all_or_none = RATES_ALL_OR_NONE
    #: the EKF has no origin on vision alone: send SET_GPS_GLOBAL_ORIGIN + home before arming
    needs_origin = True
    estimator_message = mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT

    def mode_name_of(self, custom_mode: int) -> str:
        return mode_name(custom_mode)

    def mode_params(self, name: str) -> tuple[float, ...]:
        return (float(mode_number(name)),)

    def takeoff(self, altitude_above_home: float) -> CommandSpec:
        """MAV_CMD_NAV_TAKEOFF: ArduCopter reads param7 as the altitude above home (m), in GUIDED."""
        return CommandSpec(mavlink.MAV_CMD_NAV_TAKEOFF, (0.0, 0.0, 0.0, math.nan, 0.0, 0.0, float(altitude_above_home)),
                           "takeoff")

    def takeoff_sequence(self, height_above_home: float, home_amsl: float | None) -> tuple[CommandSpec, ...]:
        """GUIDED, then NAV_TAKEOFF to the height above home (the home altitude is not needed)."""
        return self.set_mode("GUIDED"), self.takeoff(height_above_home)

    def land(self) -> CommandSpec:
        """The LAND mode (lands where it is, with or without a position estimate)."""
        return self.set_mode("LAND")
