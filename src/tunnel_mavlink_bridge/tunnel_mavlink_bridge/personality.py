"""What PX4 and ArduPilot share on the wire, and the shape of an autopilot personality.

The bridge talks to either flight stack through an :class:`AutopilotPersonality`: the base holds
what both encode alike (HEARTBEAT's armed flag and custom-mode flag, COMPONENT_ARM_DISARM,
SET_MESSAGE_INTERVAL, DO_SET_HOME, DO_SET_MODE with base_mode = CUSTOM_MODE_ENABLED), each
autopilot (:mod:`.px4`, :mod:`.ardupilot`) what differs: how HEARTBEAT.custom_mode encodes a mode,
which mode flies attitude targets, how take-off and landing are commanded, and the facts the
bridge acts on (``offboard_entry_rule``, ``rates_all_or_none``, ``needs_origin``,
``estimator_message``).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar

from tunnel_common.errors import InputError
from tunnel_mavlink_bridge.wire import mavlink

#: COMPONENT_ARM_DISARM param2 that forces arming/disarming past the checks (PX4; ArduPilot's
#: force-disarm value).
FORCE_MAGIC = 21196.0


class UnknownModeError(InputError, KeyError):
    """A flight-mode name the autopilot does not have (an InputError, and a KeyError for lookups)."""

    __str__ = InputError.__str__  # one line, not KeyError's quoted repr


@dataclass(frozen=True)
class CommandSpec:
    """A COMMAND_LONG to send: command id, the 7 params, and a name for messages."""

    command: int
    params: tuple[float, ...]
    name: str


class AutopilotPersonality(ABC):
    """The autopilot-specific parts of the bridge: mode names, the offboard mode, command encodings."""

    #: ``px4`` or ``ardupilot`` (the ``autopilot`` parameter's values)
    name: ClassVar[str]
    #: the flight stack's name in log lines
    title: ClassVar[str]
    #: HEARTBEAT.autopilot (MAV_AUTOPILOT)
    autopilot: ClassVar[int]
    #: the mode that flies SET_ATTITUDE_TARGET
    offboard_mode_name: ClassVar[str]
    #: the mode needs a setpoint stream above 2 Hz for 1 s before it is entered (PX4)
    offboard_entry_rule: ClassVar[bool]
    #: SET_ATTITUDE_TARGET's body rates must be all ignored or all given
    rates_all_or_none: ClassVar[bool]
    #: the EKF needs SET_GPS_GLOBAL_ORIGIN + home before arming on vision alone
    needs_origin: ClassVar[bool]
    #: the message that reports estimator health
    estimator_message: ClassVar[int]

    # --- what differs -------------------------------------------------------------------------

    @abstractmethod
    def mode_name_of(self, custom_mode: int) -> str:
        """Name of the mode in HEARTBEAT.custom_mode (``UNKNOWN(...)`` for numbers it does not know)."""

    @abstractmethod
    def mode_params(self, name: str) -> tuple[float, ...]:
        """MAV_CMD_DO_SET_MODE param2... of a mode name; raises :class:`UnknownModeError`."""

    @abstractmethod
    def takeoff_sequence(self, height_above_home: float, home_amsl: float | None) -> tuple[CommandSpec, ...]:
        """The commands, in order, that take off to ``height_above_home`` (each must be accepted
        before the next is sent); ``home_amsl`` is the FCU's home altitude when it has reported one."""

    @abstractmethod
    def land(self) -> CommandSpec:
        """Land where the vehicle is."""

    # --- what both do alike -------------------------------------------------------------------

    def mode_of(self, heartbeat: object) -> str:
        """Mode name of a HEARTBEAT; ``UNKNOWN`` without MAV_MODE_FLAG_CUSTOM_MODE_ENABLED."""
        base = int(getattr(heartbeat, "base_mode", 0))
        if not base & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return "UNKNOWN"
        return self.mode_name_of(int(getattr(heartbeat, "custom_mode", 0)))

    @staticmethod
    def armed_of(heartbeat: object) -> bool:
        return bool(int(getattr(heartbeat, "base_mode", 0)) & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    def is_offboard(self, mode: str) -> bool:
        return mode == self.offboard_mode_name

    def arm(self) -> CommandSpec:
        return CommandSpec(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1.0, 0.0), "arm")

    def disarm(self) -> CommandSpec:
        return CommandSpec(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (0.0, 0.0), "disarm")

    def set_mode(self, name: str) -> CommandSpec:
        """MAV_CMD_DO_SET_MODE(base_mode = CUSTOM_MODE_ENABLED, the autopilot's mode numbers)."""
        return CommandSpec(mavlink.MAV_CMD_DO_SET_MODE,
                           (float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), *self.mode_params(name)), f"mode {name}")

    def offboard(self) -> CommandSpec:
        return self.set_mode(self.offboard_mode_name)

    def message_interval(self, message_id: int, rate_hz: float) -> CommandSpec:
        """MAV_CMD_SET_MESSAGE_INTERVAL: param2 in microseconds (-1 disables the stream)."""
        interval = -1.0 if rate_hz <= 0 else 1e6 / rate_hz
        return CommandSpec(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (float(message_id), interval),
                           f"interval {message_id}")

    @staticmethod
    def set_home(lat_deg: float, lon_deg: float, alt_amsl_m: float) -> CommandSpec:
        """MAV_CMD_DO_SET_HOME at a given location (param1 = 0: not the current position)."""
        return CommandSpec(mavlink.MAV_CMD_DO_SET_HOME, (0.0, 0.0, 0.0, math.nan, float(lat_deg), float(lon_deg),
                                                         float(alt_amsl_m)), "set home")
