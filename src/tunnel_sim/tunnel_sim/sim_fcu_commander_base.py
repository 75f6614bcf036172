"""What the simulated FCU's two commanders (PX4's and ArduCopter's, :mod:`.sim_fcu_commander`) share.

Pure logic (no sockets, no clock of its own): the simulated FCU feeds a commander setpoints, vision
poses and commands with their times, and asks :meth:`AutopilotCommander.control` for the attitude +
thrust to fly each physics step. The base does what both flight stacks do alike:

- COMMAND_LONG dispatch: COMPONENT_ARM_DISARM (param2 = 21196 forces), DO_SET_MODE (custom modes
  only), NAV_TAKEOFF, NAV_LAND (always switches to the land mode); anything else UNSUPPORTED.
- Arming: records home, hold point and times after the autopilot's own checks; disarming in the air
  is refused unless forced. Refusals come with a STATUSTEXT (at most 50 characters), as both
  flight stacks explain them.
- Every physics step: landed/took-off bookkeeping, the autopilot's failsafes, take-off completion,
  its auto-disarm rules; then the attitude mode flies the newest SET_ATTITUDE_TARGET, the land mode
  descends at ``land_speed``, a take-off climbs to its target and everything else holds the position
  (idle on the ground).
- The position estimate (fresh vision with ``vision_required``), parameters (``params``; none
  unless the autopilot has some) and EXTENDED_SYS_STATE's landed state.

A take-off is in progress exactly while ``_takeoff_z`` is set; entering any mode ends it.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from tunnel_common.geometry import quat_from_yaw, yaw_from_quat
from tunnel_mavlink_bridge.personality import FORCE_MAGIC, AutopilotPersonality
from tunnel_mavlink_bridge.wire import mavlink
from tunnel_sim.sim_fcu_control import PositionGains, position_setpoint

VISION_FRESH_S = 0.5
TAKEOFF_REACHED_M = 0.1

MAV_RESULT = int
Text = tuple[int, str]
Refusal = tuple[int, str]  # (MAV_RESULT, STATUSTEXT)
Control = tuple[np.ndarray, float, float]  # attitude [x, y, z, w], thrust, yaw-rate feed-forward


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


def here(state: Any) -> tuple[np.ndarray, float]:
    """(position, heading) of ``state``: a hold point."""
    return np.array(state.position, dtype=float), yaw_from_quat(state.attitude_xyzw)


@dataclass
class AutopilotCommander(ABC):
    """A flight stack's commander in miniature; a subclass supplies its modes and rules (see the module
    docstring). ``mode`` is the subclass's own mode value (PX4: (main, sub), ArduCopter: a number)."""

    #: the bridge's view of this flight stack (HEARTBEAT.autopilot, estimator message, ...)
    personality: ClassVar[AutopilotPersonality]
    #: the flight stack's name in STATUSTEXTs
    stack: ClassVar[str]
    #: the mode that flies SET_ATTITUDE_TARGET, and the land mode
    attitude_mode: ClassVar[Any]
    land_mode: ClassVar[Any]
    #: STATUSTEXTs of arming and disarming, and the refusal to disarm in the air
    armed_text: ClassVar[str]
    disarmed_text: ClassVar[str]
    flying_refusal: ClassVar[Refusal]

    config: CommanderConfig = field(default_factory=CommanderConfig)
    mode: Any = None
    armed: bool = False
    failsafe: bool = False
    home: np.ndarray | None = None
    origin: tuple[float, float, float] | None = None
    texts: list[Text] = field(default_factory=list)
    params: dict[str, float] = field(default_factory=dict)
    _setpoint: OffboardSetpoint | None = None
    _last_setpoint: float = -math.inf
    _last_vision: float = -math.inf
    _hold: tuple[np.ndarray, float] | None = None
    _takeoff_z: float | None = None
    _armed_at: float = 0.0
    _landed_at: float | None = None
    _took_off: bool = False

    # --- what a flight stack supplies ---------------------------------------------------------

    @abstractmethod
    def name_of(self, mode: Any) -> str:
        """The flight stack's name of a mode value."""

    @property
    @abstractmethod
    def custom_mode(self) -> int:
        """HEARTBEAT.custom_mode."""

    @abstractmethod
    def set_mode(self, t: float, mode: Any, state: Any) -> MAV_RESULT:
        """Switch to ``mode`` if the flight stack allows it now."""

    @abstractmethod
    def _commanded_mode(self, params: list[float]) -> Any:
        """The mode value of MAV_CMD_DO_SET_MODE's params."""

    @abstractmethod
    def _arming_refusal(self, t: float) -> Refusal | None:
        """Why arming is refused now (unless forced), or None."""

    @abstractmethod
    def _on_arm(self, state: Any) -> None:
        """What else arming does (home)."""

    @abstractmethod
    def _takeoff(self, t: float, altitude: float, state: Any) -> MAV_RESULT:
        """MAV_CMD_NAV_TAKEOFF with param7 = ``altitude`` (the flight stack's meaning)."""

    @abstractmethod
    def _takeoff_reached(self, state: Any) -> None:
        """The take-off target is reached: end the take-off."""

    @abstractmethod
    def _auto_disarm(self, t: float, landed_for: float) -> None:
        """Disarm on the ground by the flight stack's rules (landed for ``landed_for`` s)."""

    @abstractmethod
    def _fly_attitude_target(self, t: float, state: Any, level: np.ndarray) -> Control:
        """What the attitude mode flies now (``level``: level at the current heading)."""

    @abstractmethod
    def _failsafes(self, t: float, state: Any) -> None:
        """The flight stack's failsafes while armed (before take-off completion and auto-disarm)."""

    def _other_command(self, t: float, command: int, params: list[float], state: Any) -> MAV_RESULT:
        return mavlink.MAV_RESULT_UNSUPPORTED

    def _clamp_parameter(self, name: str, value: float) -> float:
        return value

    # --- status -------------------------------------------------------------------------------

    @property
    def autopilot_id(self) -> int:
        """HEARTBEAT.autopilot."""
        return self.personality.autopilot

    @property
    def mode_name(self) -> str:
        return self.name_of(self.mode)

    @property
    def setpoint(self) -> OffboardSetpoint | None:
        """The newest attitude target."""
        return self._setpoint

    def estimator_ok(self, t: float) -> bool:
        """A position estimate: always, or with ``vision_required`` a vision pose within 0.5 s."""
        return not self.config.vision_required or t - self._last_vision <= VISION_FRESH_S

    def landed_state(self, state: Any) -> int:
        """MAV_LANDED_STATE for EXTENDED_SYS_STATE."""
        if state.landed:
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if self.armed and self._takeoff_z is not None:
            return mavlink.MAV_LANDED_STATE_TAKEOFF
        if self.mode == self.land_mode:
            return mavlink.MAV_LANDED_STATE_LANDING
        return mavlink.MAV_LANDED_STATE_IN_AIR

    # --- inputs -------------------------------------------------------------------------------

    def attitude_target_ok(self, type_mask: int) -> bool:
        """Whether a SET_ATTITUDE_TARGET with this type_mask is taken (any, by default)."""
        return True

    def on_setpoint(self, t: float, sp: OffboardSetpoint | None) -> None:
        """A SET_ATTITUDE_TARGET arrived (None: proof of life without a usable attitude)."""
        self._last_setpoint = t
        if sp is not None:
            self._setpoint = sp

    def on_vision(self, t: float) -> None:
        self._last_vision = t

    def on_origin(self, lat: float, lon: float, alt: float) -> bool:
        """SET_GPS_GLOBAL_ORIGIN; True when it was set now (and is to be answered). Ignored by default."""
        return False

    def parameter(self, name: str) -> float | None:
        """A parameter's value (None: not simulated, PARAM_* goes unanswered)."""
        return self.params.get(name)

    def set_parameter(self, name: str, value: float) -> float | None:
        """Set a simulated parameter (clamped as the flight stack would); the value now, or None."""
        if name not in self.params or not math.isfinite(value):
            return None
        self.params[name] = float(self._clamp_parameter(name, value))
        return self.params[name]

    # --- commands -----------------------------------------------------------------------------

    def command(self, t: float, command: int, params: list[float], state: Any) -> MAV_RESULT:
        """Execute a COMMAND_LONG; returns the MAV_RESULT (reasons go to ``texts``)."""
        if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            force = params[1] == FORCE_MAGIC
            return self._arm(t, state, force) if params[0] > 0.5 else self._disarm(state, force)
        if command == mavlink.MAV_CMD_DO_SET_MODE:
            if not int(params[0]) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return self._refuse(mavlink.MAV_RESULT_UNSUPPORTED, f"only custom ({self.stack}) modes are simulated")
            return self.set_mode(t, self._commanded_mode(params), state)
        if command == mavlink.MAV_CMD_NAV_TAKEOFF:
            return self._takeoff(t, params[6], state)
        if command == mavlink.MAV_CMD_NAV_LAND:
            self._enter(self.land_mode, state)
            return mavlink.MAV_RESULT_ACCEPTED
        return self._other_command(t, command, params, state)

    def _refuse(self, result: int, text: str) -> int:
        self.texts.append((mavlink.MAV_SEVERITY_CRITICAL, text))
        return result

    def _arm(self, t: float, state: Any, force: bool) -> int:
        if self.armed:
            return mavlink.MAV_RESULT_ACCEPTED
        refusal = None if force else self._arming_refusal(t)
        if refusal is not None:
            return self._refuse(*refusal)
        self.armed = True
        self.failsafe = False
        self._armed_at = t
        self._took_off = not state.landed
        self._landed_at = t if state.landed else None
        self._on_arm(state)
        self._hold = here(state)
        self.texts.append((mavlink.MAV_SEVERITY_INFO, self.armed_text))
        return mavlink.MAV_RESULT_ACCEPTED

    def _disarm(self, state: Any, force: bool) -> int:
        if not self.armed:
            return mavlink.MAV_RESULT_ACCEPTED
        if not state.landed and not force:
            return self._refuse(*self.flying_refusal)
        self._do_disarm(self.disarmed_text)
        return mavlink.MAV_RESULT_ACCEPTED

    def _do_disarm(self, text: str) -> None:
        self.armed = False
        self.texts.append((mavlink.MAV_SEVERITY_INFO, text))

    def _enter(self, mode: Any, state: Any) -> None:
        """Switch to ``mode`` (no checks): hold where the vehicle is; a take-off in progress ends."""
        if mode != self.mode:
            self.texts.append((mavlink.MAV_SEVERITY_INFO, f"Mode {self.name_of(mode)}"))
        self.mode = mode
        self._hold = here(state)
        self._takeoff_z = None
        if mode != self.land_mode:
            self.failsafe = False

    def _home_z(self, state: Any) -> float:
        return float(self.home[2]) if self.home is not None else float(state.position[2])

    # --- every physics step -------------------------------------------------------------------

    def control(self, t: float, state: Any) -> Control:
        """Failsafes and mode transitions at time t, then (attitude [x, y, z, w], thrust, yaw-rate ff)."""
        self._supervise(t, state)
        yaw = yaw_from_quat(state.attitude_xyzw)
        level = quat_from_yaw(yaw)
        if not self.armed:
            return level, 0.0, 0.0
        if self.mode == self.attitude_mode:
            return self._fly_attitude_target(t, state, level)
        cfg = self.config
        hold_pos, hold_yaw = self._hold if self._hold is not None else (np.array(state.position), yaw)
        if self.mode == self.land_mode:
            if state.landed:
                return level, 0.0, 0.0
            q, u = position_setpoint(state, hold_pos, hold_yaw, cfg.hover_thrust, cfg.climb_speed, cfg.land_speed,
                                     vertical_speed=-cfg.land_speed)
            return q, u, 0.0
        if self._takeoff_z is not None:
            target = np.array([hold_pos[0], hold_pos[1], self._takeoff_z])
            q, u = position_setpoint(state, target, hold_yaw, cfg.hover_thrust, cfg.climb_speed, cfg.land_speed)
            return q, u, 0.0
        if state.landed:  # holding on the ground: idle until told to take off
            return level, 0.0, 0.0
        q, u = position_setpoint(state, hold_pos, hold_yaw, cfg.hover_thrust, cfg.climb_speed, cfg.land_speed,
                                 PositionGains())
        return q, u, 0.0

    def _supervise(self, t: float, state: Any) -> None:
        if not self.armed:
            return
        if not state.landed:
            self._took_off = True
            self._landed_at = None
        elif self._landed_at is None:
            self._landed_at = t
        self._failsafes(t, state)
        if self._takeoff_z is not None and state.position[2] >= self._takeoff_z - TAKEOFF_REACHED_M:
            self._takeoff_reached(state)
        if self._landed_at is not None:
            self._auto_disarm(t, t - self._landed_at)
