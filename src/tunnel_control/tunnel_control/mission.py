"""The mission state machine of the experiments (Section 6.2, the regions of Fig. 15-16): sensor
and safety checks, arm, take off, autonomous navigation, termination, stopping policy, land,
disarm -- plus the failsafes. A pure core: inputs are times and flags, outputs are the state,
what the controller should track and the requests for the flight controller.

States (``/control/mission_state``):

=============== ==================================================================================
PREFLIGHT       checks: clouds alive, pose fresh, FCU link up, the FCU's estimator not reported bad
                (PX4 arms for offboard attitude without any position estimate), setpoints
                streamed >= offboard_lead
ARMING          requests offboard + arm (retried), waits for the FCU to report both
TAKEOFF         vertical climb to takeoff_altitude
AUTONOMOUS      follows the axis estimates (minjerk | trapezoid | velocity)
TERMINATING     perception's counter reached k (or the mission timed out): brake to a stop; with
                stop_policy=land also yaw away from the nearest wall (experiment 1)
HOLD            stop_policy=continue: hover and rotate until a new axis estimate appears, then
                AUTONOMOUS again (the simple algorithm in the simulator); a full turn without -> land
LANDING         descend (land_mode=controller) or the FCU's land mode (land_mode=fcu)
LANDED          on the floor: disarm (terminal)
FAILSAFE_HOLD   clouds lost > cloud_hold_timeout (0.5 s) or no axis estimate for axis_timeout: hold
                position; clouds back -> resume, lost > cloud_land_timeout (2 s) -> FAILSAFE_LAND
FAILSAFE_LAND   land now: controller descent while the pose is fresh, else the FCU's land mode
=============== ==================================================================================

Failsafes while airborne (checked first, in this order): FCU disarmed -> LANDED; pose stale
(> pose_timeout) or link lost -> FAILSAFE_LAND via the FCU (no setpoints: they would be computed
from a stale state); FCU left offboard (someone else flies) -> FAILSAFE_LAND, FCU in charge;
then the cloud and axis timeouts above. During landing clouds are not needed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

from tunnel_common.params import Param, ParamSet, require


class MissionState(StrEnum):
    PREFLIGHT = "PREFLIGHT"
    ARMING = "ARMING"
    TAKEOFF = "TAKEOFF"
    AUTONOMOUS = "AUTONOMOUS"
    TERMINATING = "TERMINATING"
    HOLD = "HOLD"
    LANDING = "LANDING"
    LANDED = "LANDED"
    FAILSAFE_HOLD = "FAILSAFE_HOLD"
    FAILSAFE_LAND = "FAILSAFE_LAND"


class Track(StrEnum):
    """What the controller does in a state."""

    NONE = "none"  # publish no setpoint
    IDLE = "idle"  # on the floor: level attitude, zero thrust
    TAKEOFF = "takeoff"  # climb to the takeoff altitude
    FOLLOW = "follow"  # the axis-following reference (or velocity mode)
    STOP = "stop"  # brake to a stop (and, stop_policy=land, yaw away from the nearest wall)
    SEARCH = "search"  # hover and rotate
    HOLD = "hold"  # brake to a stop and hold the position
    LAND = "land"  # controller descent


#: Requests for the flight controller (the bridge's std_srvs/Trigger services /vehicle/<name>).
ACTIONS = ("offboard", "arm", "land", "disarm")

AIRBORNE = (MissionState.TAKEOFF, MissionState.AUTONOMOUS, MissionState.TERMINATING, MissionState.HOLD,
            MissionState.LANDING, MissionState.FAILSAFE_HOLD, MissionState.FAILSAFE_LAND)
#: States in which the vehicle is on or near the floor by intent (a simulator judges its clearance
#: at the contact height there: the floor under the landing gear is not a wall).
NEAR_FLOOR = (MissionState.PREFLIGHT, MissionState.ARMING, MissionState.TAKEOFF, MissionState.LANDING,
              MissionState.FAILSAFE_LAND, MissionState.LANDED)
_NEED_CLOUDS = (MissionState.TAKEOFF, MissionState.AUTONOMOUS, MissionState.TERMINATING, MissionState.HOLD)

STOP_POLICIES = ("land", "continue")
LAND_MODES = ("controller", "fcu")

MISSION_PARAMS = ParamSet(
    "mission",
    (
        Param("takeoff_altitude", 1.0, "climb above the take-off point before autonomous flight", "m",
              greater_than=0.0),
        Param("stop_policy", "land", "after termination: 'land' (yaw away from the nearest wall and land, "
              "experiment 1) or 'continue' (hover, rotate, continue with a new estimate)", choices=STOP_POLICIES),
        Param("land_mode", "controller", "landing by our descent ('controller') or the FCU's land mode ('fcu')",
              choices=LAND_MODES),
        Param("autostart", True, "arm and take off as soon as the preflight checks pass"),
        Param("cloud_hold_timeout", 0.5, "clouds silent this long -> hold position", "s", greater_than=0.0),
        Param("cloud_land_timeout", 2.0, "clouds silent this long -> land", "s", greater_than=0.0),
        Param("pose_timeout", 0.3, "vehicle pose older than this is stale -> land (FCU)", "s", greater_than=0.0),
        Param("axis_timeout", 3.0, "no axis estimate this long in autonomous flight -> hold", "s", greater_than=0.0),
        Param("axis_hold_timeout", 5.0, "holding for want of an axis estimate this long -> land", "s",
              greater_than=0.0),
        Param("offboard_lead", 1.0, "stream setpoints this long before requesting offboard (PX4 rule)", "s",
              at_least=0.0),
        Param("preflight_settle", 1.0, "the checks must hold this long before arming", "s", at_least=0.0),
        Param("estimator_check", True, "no arming while the FCU reports its estimator without a position "
              "(estimator_ok false on /vehicle/state; PX4 arms for offboard attitude without one)"),
        Param("arming_retry", 1.0, "repeat an unanswered arm / offboard / disarm request after this long", "s",
              greater_than=0.0),
        Param("arming_timeout", 10.0, "give up arming after this long", "s", greater_than=0.0),
        Param("takeoff_timeout", 20.0, "land if the takeoff altitude is not reached in this time", "s",
              greater_than=0.0),
        Param("mission_timeout", 900.0, "terminate autonomous flight after this long", "s", greater_than=0.0),
        Param("search_rate", 0.4, "yaw rate of the hover-and-rotate search (stop_policy=continue)", "rad/s",
              greater_than=0.0),
        Param("search_angle", 2 * math.pi, "give up the search after turning this much", "rad", greater_than=0.0),
        Param("search_settle", 1.0, "an axis estimate counts for resuming only this long after the search began",
              "s", at_least=0.0),
        Param("max_resumes", 3, "at most this many hover-rotate-continue cycles, then land", at_least=0),
    ),
    relations=(
        lambda p: require(p["cloud_land_timeout"] > p["cloud_hold_timeout"],
                          f"parameter 'cloud_land_timeout' = {p['cloud_land_timeout']:g} must exceed "
                          f"cloud_hold_timeout = {p['cloud_hold_timeout']:g}"),
    ),
)


@dataclass(frozen=True)
class MissionInputs:
    """Everything the state machine looks at, at time t (seconds, one clock). Times of the last
    message are receipt times; None = never."""

    t: float
    cloud_t: float | None = None  # last point cloud (any camera)
    pose_t: float | None = None  # last vehicle pose AND velocity (the older of the two)
    axis_t: float | None = None  # last axis estimate / goal (velocity command in velocity mode)
    link_up: bool = False
    armed: bool = False
    offboard: bool = False
    fcu_landed: bool | None = None  # the FCU's land detector (None = unknown)
    estimator_ok: bool | None = None  # the FCU's estimator has a position (None = not reported)
    terminated_t: float | None = None  # last rising edge of perception's terminated flag
    streaming_since: float | None = None  # setpoints published without a gap since then
    takeoff_done: bool = False  # at the takeoff altitude, settled
    stop_done: bool = False  # braked to a stop (and turned away from the wall)
    search_done: bool = False  # the search rotation has turned search_angle
    touchdown: bool = False  # the controller detected touchdown
    start: bool = False  # operator start (autostart=false)
    abort: bool = False  # operator: land now


@dataclass(frozen=True)
class MissionStep:
    state: MissionState
    track: Track
    actions: tuple[str, ...]  # requests to send now (subset of ACTIONS, in order)
    changed: bool  # the state changed in this update
    reason: str  # why the current state was entered


@dataclass
class Mission:
    """The state machine; call :meth:`update` every control cycle."""

    params: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.p = MISSION_PARAMS.validate(self.params, allow_unknown=True)
        self.state = MissionState.PREFLIGHT
        self.entered_t: float | None = None
        self.reason = "start"
        self.history: list[tuple[float, MissionState, str]] = []
        self.fcu_in_charge = False
        self.resumes = 0
        self._checks_since: float | None = None
        self.waiting: tuple[str, ...] = ()  # the preflight checks failing (PREFLIGHT, ARMING)
        self._requested: dict[str, float] = {}
        self._hold_cause = ""
        self._resume_state = MissionState.AUTONOMOUS
        self._autonomous_since = -math.inf
        self._autonomous_total = 0.0
        self._started = False

    # --- helpers -----------------------------------------------------------------------------

    @staticmethod
    def _age(t: float, last: float | None) -> float:
        return math.inf if last is None else t - last

    def _go(self, t: float, state: MissionState, reason: str) -> None:
        if self.state == MissionState.AUTONOMOUS:
            self._autonomous_total += t - self._autonomous_since
        if state == MissionState.AUTONOMOUS:
            self._autonomous_since = t
        self.state = state
        self.entered_t = t
        self.reason = reason
        self._requested.clear()
        self.history.append((t, state, reason))

    def _request(self, t: float, action: str, actions: list[str]) -> None:
        """Ask once, then again every arming_retry until the state changes."""
        last = self._requested.get(action)
        if last is None or t - last >= self.p["arming_retry"]:
            self._requested[action] = t
            actions.append(action)

    def track(self, inp: MissionInputs) -> Track:
        """What the controller does in the current state."""
        s = self.state
        pose_ok = self._age(inp.t, inp.pose_t) <= self.p["pose_timeout"]
        if s in (MissionState.PREFLIGHT, MissionState.ARMING):
            return Track.IDLE if pose_ok else Track.NONE
        if s == MissionState.LANDED:
            return Track.IDLE if pose_ok and inp.armed else Track.NONE
        if not pose_ok or self.fcu_in_charge:
            return Track.NONE
        return {
            MissionState.TAKEOFF: Track.TAKEOFF, MissionState.AUTONOMOUS: Track.FOLLOW,
            MissionState.TERMINATING: Track.STOP, MissionState.HOLD: Track.SEARCH,
            MissionState.LANDING: Track.LAND, MissionState.FAILSAFE_HOLD: Track.HOLD,
            MissionState.FAILSAFE_LAND: Track.LAND,
        }[s]

    # --- the machine -------------------------------------------------------------------------

    def update(self, inp: MissionInputs) -> MissionStep:
        t = inp.t
        p = self.p
        before = self.state
        actions: list[str] = []
        if self.entered_t is None:
            self._go(t, MissionState.PREFLIGHT, "start")
            before = self.state
        pose_ok = self._age(t, inp.pose_t) <= p["pose_timeout"]
        cloud_age = self._age(t, inp.cloud_t)
        s = self.state

        if inp.abort and s in (MissionState.PREFLIGHT, MissionState.ARMING):
            self._go(t, MissionState.LANDED, "aborted by the operator before takeoff")
        elif inp.abort and s in (MissionState.TAKEOFF, MissionState.AUTONOMOUS, MissionState.TERMINATING,
                                 MissionState.HOLD, MissionState.FAILSAFE_HOLD):
            self._enter_landing(t, "operator requested landing", actions)
        elif s in AIRBORNE and not self._airborne_failsafes(inp, pose_ok, actions):
            self._cloud_failsafes(inp, cloud_age)
        if self.state == s:  # no failsafe fired: the state's own logic
            self._state_logic(inp, pose_ok, cloud_age, actions)
        if self.state == MissionState.LANDED and inp.armed:
            self._request(t, "disarm", actions)
        if self.state not in (MissionState.PREFLIGHT, MissionState.ARMING):
            self.waiting = ()
        return MissionStep(self.state, self.track(inp), tuple(actions), self.state != before, self.reason)

    def _ground_checks(self, inp: MissionInputs, pose_ok: bool, cloud_age: float) -> tuple[str, ...]:
        """The preflight checks that fail now (``waiting``, in the node's status)."""
        failing = (("no point cloud", cloud_age > self.p["cloud_hold_timeout"]), ("vehicle pose stale", not pose_ok),
                   ("FCU link down", not inp.link_up),
                   ("the FCU's estimator has no position", inp.estimator_ok is False and self.p["estimator_check"]))
        return tuple(name for name, bad in failing if bad)

    def _airborne_failsafes(self, inp: MissionInputs, pose_ok: bool, actions: list[str]) -> bool:
        """Disarm, pose/link loss, offboard loss; True when one fired."""
        t = inp.t
        if not inp.armed:
            self._go(t, MissionState.LANDED, "disarmed by the flight controller")
            return True
        if self.fcu_in_charge:
            return False
        if not pose_ok or not inp.link_up:
            what = "FCU link lost" if not inp.link_up else f"vehicle pose stale (> {self.p['pose_timeout']:g} s)"
            self.fcu_in_charge = True
            self._go(t, MissionState.FAILSAFE_LAND, f"{what}: landing by the flight controller")
            self._request(t, "land", actions)
            return True
        if not inp.offboard:
            self.fcu_in_charge = True
            self._go(t, MissionState.FAILSAFE_LAND, "the flight controller left offboard mode: it flies now")
            return True
        return False

    def _cloud_failsafes(self, inp: MissionInputs, cloud_age: float) -> None:
        t, p = inp.t, self.p
        if self.state in _NEED_CLOUDS and cloud_age > p["cloud_hold_timeout"]:
            self._hold_cause = "clouds"
            self._resume_state = self.state
            self._go(t, MissionState.FAILSAFE_HOLD, f"no cloud heartbeat for more than {p['cloud_hold_timeout']:g} s")
        elif self.state == MissionState.FAILSAFE_HOLD and cloud_age > p["cloud_land_timeout"]:
            self._go(t, MissionState.FAILSAFE_LAND, f"no cloud heartbeat for more than {p['cloud_land_timeout']:g} s")

    def _enter_landing(self, t: float, reason: str, actions: list[str]) -> None:
        self._go(t, MissionState.LANDING, reason)
        if self.p["land_mode"] == "fcu":
            self.fcu_in_charge = True
            self._request(t, "land", actions)

    def _state_logic(self, inp: MissionInputs, pose_ok: bool, cloud_age: float, actions: list[str]) -> None:
        t, p, s = inp.t, self.p, self.state
        since = t - (self.entered_t if self.entered_t is not None else t)
        if s == MissionState.PREFLIGHT:
            if inp.start:
                self._started = True
            self.waiting = self._ground_checks(inp, pose_ok, cloud_age)
            ok = not self.waiting and (p["autostart"] or self._started)
            self._checks_since = (self._checks_since if self._checks_since is not None else t) if ok else None
            streamed = inp.streaming_since is not None and t - inp.streaming_since >= p["offboard_lead"]
            if ok and streamed and t - self._checks_since >= p["preflight_settle"]:
                self._go(t, MissionState.ARMING, "preflight checks passed")
                self._request(t, "offboard", actions)
                self._request(t, "arm", actions)
        elif s == MissionState.ARMING:
            self.waiting = self._ground_checks(inp, pose_ok, cloud_age)
            if self.waiting:
                self._go(t, MissionState.PREFLIGHT, f"a preflight check failed while arming: {self.waiting[0]}")
                self._checks_since = None
                if inp.armed:
                    actions.append("disarm")
            elif inp.armed and inp.offboard:
                self._go(t, MissionState.TAKEOFF, "armed in offboard mode")
            elif since > p["arming_timeout"]:
                self._go(t, MissionState.LANDED, f"arming failed: no armed + offboard within {p['arming_timeout']:g} s")
            else:
                if not inp.offboard:
                    self._request(t, "offboard", actions)
                if not inp.armed:
                    self._request(t, "arm", actions)
        elif s == MissionState.TAKEOFF:
            if inp.takeoff_done:
                self._go(t, MissionState.AUTONOMOUS, f"reached the takeoff altitude {p['takeoff_altitude']:g} m")
            elif since > p["takeoff_timeout"]:
                self._enter_landing(t, f"takeoff altitude not reached in {p['takeoff_timeout']:g} s", actions)
        elif s == MissionState.AUTONOMOUS:
            flown = self._autonomous_total + (t - self._autonomous_since)
            if inp.terminated_t is not None and inp.terminated_t >= self._autonomous_since:
                self._go(t, MissionState.TERMINATING, "perception terminated (step-9 counter reached k)")
            elif flown > p["mission_timeout"]:
                self._go(t, MissionState.TERMINATING, f"mission timeout {p['mission_timeout']:g} s")
            elif t - max(inp.axis_t if inp.axis_t is not None else -math.inf, self._autonomous_since) \
                    > p["axis_timeout"]:
                self._hold_cause = "axis"
                self._resume_state = MissionState.AUTONOMOUS
                self._go(t, MissionState.FAILSAFE_HOLD, f"no axis estimate for {p['axis_timeout']:g} s")
        elif s == MissionState.TERMINATING:
            if inp.stop_done:
                if p["stop_policy"] == "continue" and self.resumes < p["max_resumes"]:
                    self._go(t, MissionState.HOLD, "stopped: hover and rotate to find the axis again")
                else:
                    why = "stopped" if p["stop_policy"] == "land" else f"{self.resumes} resumes used"
                    self._enter_landing(t, f"{why}: landing", actions)
        elif s == MissionState.HOLD:
            assert self.entered_t is not None
            if inp.axis_t is not None and inp.axis_t >= self.entered_t + p["search_settle"]:
                self.resumes += 1
                self._go(t, MissionState.AUTONOMOUS, f"axis found again (resume {self.resumes})")
            elif inp.search_done:
                self._enter_landing(t, "no axis found in a full search rotation: landing", actions)
        elif s == MissionState.FAILSAFE_HOLD:
            assert self.entered_t is not None
            if self._hold_cause == "clouds" and cloud_age <= p["cloud_hold_timeout"]:
                self._go(t, self._resume_state, "cloud heartbeat back")
            elif self._hold_cause == "axis":
                if inp.terminated_t is not None and inp.terminated_t >= self.entered_t:
                    self._go(t, MissionState.TERMINATING, "perception terminated while holding")
                elif inp.axis_t is not None and inp.axis_t > self.entered_t:
                    self._go(t, MissionState.AUTONOMOUS, "axis estimates back")
                elif since > p["axis_hold_timeout"]:
                    self._go(t, MissionState.FAILSAFE_LAND, f"no axis estimate for a further "
                             f"{p['axis_hold_timeout']:g} s")
        elif s in (MissionState.LANDING, MissionState.FAILSAFE_LAND) and (inp.fcu_landed or inp.touchdown):
            self._go(t, MissionState.LANDED, "touchdown")
            self._request(t, "disarm", actions)
