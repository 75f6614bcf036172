"""PX4's side of the protocol: custom modes, the offboard rules, take-off and landing.

PX4 packs its flight mode into HEARTBEAT.custom_mode as ``main_mode << 16 | sub_mode << 24``
(``px4_custom_mode.h``) with MAV_MODE_FLAG_CUSTOM_MODE_ENABLED set in base_mode. Main modes:
MANUAL 1, ALTCTL 2, POSCTL 3, AUTO 4, ACRO 5, OFFBOARD 6, STABILIZED 7, RATTITUDE 8; AUTO sub-modes:
READY 1, TAKEOFF 2, LOITER 3, MISSION 4, RTL 5, LAND 6, (7 reserved), FOLLOW_TARGET 8, PRECLAND 9.
Mode names follow MAVROS (``AUTO.LAND``, ``OFFBOARD``, ...).

Offboard (PX4 user guide, "Offboard Mode"): PX4 enters OFFBOARD only after it has received a
setpoint stream above 2 Hz for more than a second, and leaves it (the offboard-loss failsafe,
COM_OBL_RC_ACT) when no setpoint arrives for COM_OF_LOSS_T seconds. The mode is switched with
MAV_CMD_DO_SET_MODE(base_mode = CUSTOM_MODE_ENABLED, main, sub).

What PX4 shares with ArduPilot (arming, stream intervals, home) is :mod:`.personality`.
"""

from __future__ import annotations

import math

from tunnel_mavlink_bridge.personality import AutopilotPersonality, CommandSpec, UnknownModeError
from tunnel_mavlink_bridge.wire import mavlink

(MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO, MAIN_ACRO, MAIN_OFFBOARD, MAIN_STABILIZED,
 MAIN_RATTITUDE) = range(1, 9)
SUB_READY, SUB_TAKEOFF, SUB_LOITER, SUB_MISSION, SUB_RTL, SUB_LAND = range(1, 7)
SUB_FOLLOW_TARGET, SUB_PRECLAND = 8, 9

MAIN_NAMES = {MAIN_MANUAL: "MANUAL", MAIN_ALTCTL: "ALTCTL", MAIN_POSCTL: "POSCTL", MAIN_ACRO: "ACRO",
              MAIN_OFFBOARD: "OFFBOARD", MAIN_STABILIZED: "STABILIZED", MAIN_RATTITUDE: "RATTITUDE"}
AUTO_NAMES = {SUB_READY: "AUTO.READY", SUB_TAKEOFF: "AUTO.TAKEOFF", SUB_LOITER: "AUTO.LOITER",
              SUB_MISSION: "AUTO.MISSION", SUB_RTL: "AUTO.RTL", SUB_LAND: "AUTO.LAND",
              SUB_FOLLOW_TARGET: "AUTO.FOLLOW_TARGET", SUB_PRECLAND: "AUTO.PRECLAND"}
#: MAVROS-style name -> (main, sub)
MODES = {**{name: (main, 0) for main, name in MAIN_NAMES.items()},
         **{name: (MAIN_AUTO, sub) for sub, name in AUTO_NAMES.items()}}

#: PX4's offboard entry rule: a stream above this rate ...
OFFBOARD_MIN_RATE_HZ = 2.0
#: ... for at least this long.
OFFBOARD_MIN_STREAM_S = 1.0
#: PX4's COM_OF_LOSS_T default (s): offboard is lost after this long without a setpoint.
COM_OF_LOSS_T_DEFAULT = 1.0


def custom_mode(main: int, sub: int = 0) -> int:
    """HEARTBEAT.custom_mode of a PX4 (main, sub) mode."""
    return (int(main) & 0xFF) << 16 | (int(sub) & 0xFF) << 24


def split_custom_mode(value: int) -> tuple[int, int]:
    """(main, sub) of a PX4 HEARTBEAT.custom_mode."""
    return (int(value) >> 16) & 0xFF, (int(value) >> 24) & 0xFF


def mode_name(main: int, sub: int = 0) -> str:
    """MAVROS-style name of a PX4 mode; unknown numbers as ``UNKNOWN(main.sub)``."""
    if main == MAIN_AUTO:
        return AUTO_NAMES.get(sub, f"UNKNOWN({main}.{sub})")
    return MAIN_NAMES.get(main, f"UNKNOWN({main}.{sub})")


def mode_from_name(name: str) -> tuple[int, int]:
    """(main, sub) of a MAVROS-style PX4 mode name; raises :class:`.UnknownModeError` for an unknown name."""
    try:
        return MODES[name]
    except KeyError:
        raise UnknownModeError(f"unknown PX4 mode '{name}' (known: {', '.join(MODES)})") from None


class Px4Personality(AutopilotPersonality):
    """PX4: main/sub custom modes, OFFBOARD after a second of setpoints, NAV_TAKEOFF to an AMSL altitude."""

    name = "px4"
    title = "PX4"
    autopilot = mavlink.MAV_AUTOPILOT_PX4
    offboard_mode_name = "OFFBOARD"
    offboard_entry_rule = True
    #: PX4 takes any subset of SET_ATTITUDE_TARGET's body rates
    rates_all_or_none = False
    #: PX4 arms in OFFBOARD on a local (vision) position without a global origin
    needs_origin = False
    estimator_message = mavlink.MAVLINK_MSG_ID_ESTIMATOR_STATUS

    def mode_name_of(self, custom_mode: int) -> str:
        return mode_name(*split_custom_mode(custom_mode))

    def mode_params(self, name: str) -> tuple[float, ...]:
        main, sub = mode_from_name(name)
        return float(main), float(sub)

    def takeoff(self, altitude_amsl: float = math.nan) -> CommandSpec:
        """MAV_CMD_NAV_TAKEOFF: PX4 reads param7 as the altitude above mean sea level; NaN lets it
        climb to MIS_TAKEOFF_ALT above home. Yaw (param4) NaN keeps the current heading."""
        return CommandSpec(mavlink.MAV_CMD_NAV_TAKEOFF,
                           (math.nan, 0.0, 0.0, math.nan, math.nan, math.nan, float(altitude_amsl)), "takeoff")

    def takeoff_sequence(self, height_above_home: float, home_amsl: float | None) -> tuple[CommandSpec, ...]:
        """One NAV_TAKEOFF to home + height AMSL (MIS_TAKEOFF_ALT while PX4 has not reported HOME_POSITION)."""
        return (self.takeoff(home_amsl + height_above_home if home_amsl is not None else math.nan),)

    def land(self) -> CommandSpec:
        """MAV_CMD_NAV_LAND at the current position (NaN position params): PX4 switches to AUTO.LAND."""
        return CommandSpec(mavlink.MAV_CMD_NAV_LAND, (0.0, 0.0, 0.0, math.nan, math.nan, math.nan, math.nan), "land")
