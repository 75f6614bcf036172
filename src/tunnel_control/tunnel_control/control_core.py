"""One 100 Hz control cycle of control_node, without ROS: the mission state machine, the
reference generator, the sliding-mode controller and the online hover-thrust estimate
(:mod:`tunnel_control.hover_thrust`, fed by every velocity sample and every commanded thrust) glued
together. The closed-loop simulator (``tunnelnav sim --model quadrotor``) runs exactly this object.

Inputs arrive through ``on_*`` methods (receipt time t and, where messages carry one, their
stamp); :meth:`ControlCore.step` returns the setpoint to publish (or None), the mission step
and the requests for the flight controller. One clock for everything (seconds).

Stale data is never used: a goal / velocity command older than ``goal_max_age`` (by its stamp)
is dropped; with a stale pose no setpoint is computed (the mission lands through the FCU); every
reference plan ends in a hold, so a lost estimator stops the vehicle instead of flying on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from tunnel_common.geometry import angle_between, quat_from_yaw, unit, wrap_angle, yaw_from_quat
from tunnel_common.params import Param, ParamSet
from tunnel_control.hover_thrust import HOVER_THRUST_PARAMS, HoverThrustEstimator
from tunnel_control.mission import MISSION_PARAMS, Mission, MissionInputs, MissionState, MissionStep, Track
from tunnel_control.reference import TRAJECTORY_PARAMS, ReferenceGenerator
from tunnel_control.smc import CONTROLLER_PARAMS, AttitudeThrust, Reference, SlidingModeController
from tunnel_control.trapezoid import YawRamp

_XY = np.array([1.0, 1.0, 0.0])


def _horizontal_from(ahead: Reference, now: Reference) -> Reference:
    """``ahead``'s horizontal position, velocity and acceleration with ``now``'s vertical ones and yaw."""
    pick = _XY > 0
    return Reference(np.where(pick, ahead.position, now.position), np.where(pick, ahead.velocity, now.velocity),
                     np.where(pick, ahead.acceleration, now.acceleration), now.yaw, now.yaw_rate)

#: A cycle this many periods late means the node itself was not running (a loaded computer): the
#: inputs that arrived meanwhile are still queued, so their receipt times say nothing yet.
STALL_PERIODS = 5

LOOP_PARAMS = ParamSet(
    "control loop",
    (
        Param("rate", 100.0, "control loop rate", "Hz", at_least=10.0, at_most=500.0),
        Param("goal_max_age", 0.5, "an axis goal or velocity command older than this (by its stamp) is dropped",
              "s", greater_than=0.0),
        Param("goal_filter_tau", 0.7, "time constant of the exponential smoothing of successive goals (G1 and "
              "the direction to G2) against estimate noise; 0 = off", "s", at_least=0.0),
        Param("velocity_filter_tau", 0.4, "time constant of the low-pass on law (6) for mode (28)", "s",
              greater_than=0.0),
        Param("velocity_accel_max", 0.8, "bound on dV_cmd/dt of the filtered law (6) in mode (28)", "m/s^2",
              greater_than=0.0),
        Param("resume_max_angle", 1.3, "stop_policy=continue: an estimate resumes the flight only if its direction "
              "is within this angle of the direction flown before the first stop (never back down the tunnel)", "rad",
              greater_than=0.0, at_most=math.pi),
        Param("takeoff_tolerance", 0.15, "takeoff done within this distance of the target, settled", "m",
              greater_than=0.0),
        Param("stop_speed", 0.1, "stopped below this speed", "m/s", greater_than=0.0),
        Param("touchdown_speed", 0.1, "touchdown: vertical speed below this while the descent reference is "
              "well below the vehicle", "m/s", greater_than=0.0),
        Param("touchdown_time", 1.0, "... for this long", "s", greater_than=0.0),
        Param("state_prediction", 0.0, "track with the horizontal state predicted this far ahead, against the "
              "reference as far ahead (a Smith predictor for the autopilot's attitude response, modelled as a "
              "first-order lag of this time constant); 0 = the measured state", "s", at_least=0.0, at_most=0.5),
    ),
)

CONTROL_PARAMS = CONTROLLER_PARAMS.merged(HOVER_THRUST_PARAMS, TRAJECTORY_PARAMS, MISSION_PARAMS, LOOP_PARAMS,
                                          name="control")


@dataclass(frozen=True)
class ControlOutput:
    setpoint: AttitudeThrust | None  # publish on /control/setpoint (None: publish nothing)
    mission: MissionStep
    reference: Reference | None  # the reference tracked in this cycle (None when idle / not publishing)


@dataclass
class VehicleFeedback:
    position: np.ndarray | None = None
    attitude_xyzw: np.ndarray | None = None
    velocity: np.ndarray | None = None
    pose_t: float | None = None
    twist_t: float | None = None


class ControlCore:
    """Mission + reference + sliding-mode controller (module docstring)."""

    STAMP_TOLERANCE = 0.5  # s: a velocity stamp further than this from its receipt is not trusted

    def __init__(self, params: dict[str, Any] | None = None):
        self.p = CONTROL_PARAMS.validate(params or {}, allow_unknown=True)
        self.controller = SlidingModeController(self.p)
        self.hover = HoverThrustEstimator(self.p)  # the controller's hover thrust, learned in flight
        self._takeoff_began: float | None = None
        self._a_cmd = np.zeros(3)  # state_prediction: the last horizontal command and the modelled response
        self._a_model = np.zeros(3)
        self._ground_z: float | None = None  # height of the pose where the vehicle was last on the ground
        self.reference = ReferenceGenerator(self.p)
        self.mission = Mission(self.p)
        self.fb = VehicleFeedback()
        self.mode = self.p["trajectory"]
        self.cloud_t: float | None = None
        self.axis_t: float | None = None
        self.terminated_t: float | None = None
        self._terminated = False
        self.link_up = False
        self.armed = False
        self.offboard = False
        self.fcu_landed: bool | None = None
        self.estimator_ok: bool | None = None  # None: the FCU reports no estimator status
        self._goal: tuple[np.ndarray, np.ndarray] | None = None
        self._goal_t: float | None = None
        self._goal_state: tuple[np.ndarray, float, np.ndarray] | None = None
        self._v_target = np.zeros(3)
        self._v_target_t: float | None = None
        self._v_filtered = np.zeros(3)
        self._vel_yaw = 0.0
        self._away: np.ndarray | None = None
        self._track = Track.NONE
        self._ref_anchored = False  # the reference chain describes where the vehicle is meant to be
        self._takeoff_target: np.ndarray | None = None
        self._travel_dir: np.ndarray | None = None  # direction flown when the first stop began
        self._streaming_since: float | None = None
        self._last_t: float | None = None
        self._credit = 0.0  # this cycle: how long the node itself was not running (not the inputs' fault)
        self.stalls = 0  # cycles that came STALL_PERIODS late or more
        self.longest_stall = 0.0
        self.stall = 0.0  # this cycle's lateness when it was a stall, else 0
        self.pose_gap_max = 0.0  # the longest wait between two poses received
        self._slow_since: float | None = None
        self._start = False
        self._abort = False

    # --- inputs ------------------------------------------------------------------------------

    def on_pose(self, t: float, position: Any, attitude_xyzw: Any) -> None:
        if self.fb.pose_t is not None:
            self.pose_gap_max = max(self.pose_gap_max, t - self.fb.pose_t)
        self.fb.position = np.asarray(position, dtype=float).copy()
        self.fb.attitude_xyzw = np.asarray(attitude_xyzw, dtype=float).copy()
        self.fb.pose_t = t
        if self._ground_z is None or self.fcu_landed or not self.armed:
            self._ground_z = float(self.fb.position[2])

    def on_twist(self, t: float, velocity: Any, stamp: float | None = None) -> None:
        """Velocity (map) received at t; ``stamp``: when the FCU measured it, in the same clock (the
        bridge's time-synced stamp). The hover-thrust estimate differences the velocity at its stamps
        (receipt times jitter with the transport) unless the stamp is missing or more than
        STAMP_TOLERANCE from t (a clock mismatch)."""
        self.fb.velocity = np.asarray(velocity, dtype=float).copy()
        self.fb.twist_t = t
        ts = stamp if stamp is not None and math.isfinite(stamp) and abs(t - stamp) <= self.STAMP_TOLERANCE else t
        self.hover.on_velocity(ts, float(self.fb.velocity[2]), self._hover_airborne())

    def on_cloud(self, t: float) -> None:
        self.cloud_t = t

    def on_vehicle_state(self, armed: bool, offboard: bool, link_up: bool, landed: bool | None,
                         estimator_ok: bool | None = None) -> None:
        self.armed, self.offboard, self.link_up, self.fcu_landed = bool(armed), bool(offboard), bool(link_up), landed
        self.estimator_ok = estimator_ok

    def on_terminated(self, t: float, value: bool) -> None:
        if value and not self._terminated:
            self.terminated_t = t
        self._terminated = bool(value)

    def set_away_direction(self, direction: Any | None) -> None:
        """Direction (map) pointing away from the nearest wall, for stop_policy=land (else the
        direction toward the last axis line is used)."""
        self._away = None if direction is None else np.asarray(direction, dtype=float).copy()

    def request_start(self) -> None:
        self._start = True

    def request_abort(self) -> None:
        self._abort = True

    def _fresh(self, t: float, stamp: float | None) -> bool:
        return stamp is None or t - stamp <= self.p["goal_max_age"]

    def on_goal(self, t: float, g1: Any, direction: Any, stamp: float | None = None) -> bool:
        """A new axis estimate as a goal in map: G1 and the unit direction G1 -> G2. Replans at once
        in autonomous flight (minjerk | trapezoid). Returns False when dropped (stale or degenerate)."""
        g1 = np.asarray(g1, dtype=float)
        d = np.asarray(direction, dtype=float)
        if not (self._fresh(t, stamp) and np.all(np.isfinite(g1)) and np.all(np.isfinite(d))
                and np.linalg.norm(d) > 1e-6):
            return False
        if self._track == Track.SEARCH and self._travel_dir is not None \
                and angle_between(d, self._travel_dir) > self.p["resume_max_angle"]:
            return False  # searching: this estimate would turn the vehicle back
        self._goal = self._smoothed_goal(t, g1, unit(d))
        self._goal_t = t
        if self.mode != "velocity":
            self.axis_t = t
            if self._track == Track.FOLLOW and self._ref_anchored:
                self.reference.to_goal(t, *self._goal, self.fb.position, self.fb.velocity)
        return True

    def _smoothed_goal(self, t: float, g1: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Exponential smoothing (goal_filter_tau) against estimate noise: the direction, G1 across
        the direction in map, and G1's distance ahead of the vehicle along the direction. (Smoothing
        G1 in map alone would lag it behind by speed x tau; smoothing it relative to the vehicle
        alone would let it follow the vehicle sideways.) Restarts after a gap of more than
        goal_max_age between goals."""
        tau = self.p["goal_filter_tau"]
        here = self.fb.position if self.fb.position is not None else np.zeros(3)
        prev = self._goal_state
        if tau <= 0 or prev is None or self._goal_t is None or t - self._goal_t > self.p["goal_max_age"]:
            self._goal_state = (g1.copy(), float((g1 - here) @ d), d.copy())
            return g1.copy(), d.copy()
        a = 1.0 - math.exp(-max(t - self._goal_t, 0.0) / tau)
        g_abs, ahead, d_prev = prev
        d_f = d_prev + a * (d - d_prev)
        d_f = unit(d_f) if np.linalg.norm(d_f) > 1e-6 else d.copy()
        g_abs = g_abs + a * (g1 - g_abs)
        ahead = ahead + a * (float((g1 - here) @ d_f) - ahead)
        self._goal_state = (g_abs, ahead, d_f)
        return g_abs + (ahead - float((g_abs - here) @ d_f)) * d_f, d_f

    def on_velocity_command(self, t: float, V: Any, stamp: float | None = None) -> bool:
        """Law (6)'s velocity for mode (28). Returns False when dropped."""
        V = np.asarray(V, dtype=float)
        if not (self._fresh(t, stamp) and V.shape == (3,) and np.all(np.isfinite(V))):
            return False
        self._v_target = V.copy()
        self._v_target_t = t
        if self.mode == "velocity":
            self.axis_t = t
        return True

    # --- the cycle ---------------------------------------------------------------------------

    def _seen(self, receipt_t: float | None) -> float | None:
        """A receipt time for freshness checks: moved on by this cycle's stall (``step``)."""
        return None if receipt_t is None else receipt_t + self._credit

    def _pose_t(self) -> float | None:
        if self.fb.pose_t is None or self.fb.twist_t is None:
            return None
        return min(self.fb.pose_t, self.fb.twist_t)

    def _flags(self, t: float) -> dict[str, bool]:
        """Completion flags of the current track, for the mission."""
        f = {"takeoff_done": False, "stop_done": False, "search_done": False, "touchdown": False}
        if self.fb.position is None or self.fb.velocity is None or not self._ref_anchored:
            return f
        speed = float(np.linalg.norm(self.fb.velocity))
        if self._track == Track.TAKEOFF and self._takeoff_target is not None:
            f["takeoff_done"] = (t >= self.reference.settled_time and speed < 2 * self.p["stop_speed"]
                                 and np.linalg.norm(self.fb.position - self._takeoff_target)
                                 < self.p["takeoff_tolerance"])
        elif self._track == Track.STOP:
            f["stop_done"] = (t >= self.reference.settled_time and t >= self.reference.yaw_settled_time
                              and speed < self.p["stop_speed"])
        elif self._track == Track.SEARCH:
            f["search_done"] = t >= self.reference.yaw_settled_time
        elif self._track == Track.LAND:
            below = self.reference.sample(t).position[2] < self.fb.position[2] - 0.3
            slow = abs(float(self.fb.velocity[2])) < self.p["touchdown_speed"]
            if below and slow:
                self._slow_since = t if self._slow_since is None else self._slow_since
                f["touchdown"] = t - self._slow_since >= self.p["touchdown_time"]
            else:
                self._slow_since = None
        return f

    def step(self, t: float) -> ControlOutput:
        """One control cycle at time t."""
        period = 1.0 / self.p["rate"]
        gap = None if self._last_t is None else t - self._last_t
        dt = period if gap is None else min(max(gap, 0.0), 0.1)
        self._last_t = t
        # A late cycle is judged as if on time: a pose is stale when none came while the node ran, not
        # when the node did not run. The queued messages are read right after this cycle, and the
        # next one judges them (a source that really stopped fails it, one period later).
        self._credit = gap - period if gap is not None and gap >= STALL_PERIODS * period else 0.0
        self.stall = gap if self._credit else 0.0
        if self._credit:
            self.stalls += 1
            self.longest_stall = max(self.longest_stall, gap)
        inputs = MissionInputs(
            t=t, cloud_t=self._seen(self.cloud_t), pose_t=self._seen(self._pose_t()), axis_t=self._seen(self.axis_t),
            link_up=self.link_up,
            armed=self.armed, offboard=self.offboard, fcu_landed=self.fcu_landed, estimator_ok=self.estimator_ok,
            terminated_t=self.terminated_t,
            streaming_since=self._streaming_since, start=self._start, abort=self._abort, **self._flags(t),
        )
        self._abort = False
        mstep = self.mission.update(inputs)
        if mstep.track != self._track or mstep.changed:
            self._enter(t, mstep.track)
        self._spool_up(t, dt)
        self.controller.hover_thrust = self.hover.estimate
        setpoint, ref = self._setpoint(t, dt)
        flown = setpoint is not None and self._track != Track.IDLE and self.armed and self.offboard
        self.hover.record_thrust(t, setpoint.thrust_normalised if flown else None, self.fb.attitude_xyzw)
        if setpoint is None:
            self._streaming_since = None
        elif self._streaming_since is None:
            self._streaming_since = t
        return ControlOutput(setpoint, mstep, ref)

    def _spool_up(self, t: float, dt: float) -> None:
        """A take-off still on the ground ``takeoff_spool_delay`` after it began: the airframe is heavier
        than the hover-thrust estimate, which only learns in the air: raise it until the vehicle lifts."""
        if self._track != Track.TAKEOFF or not (self.armed and self.offboard) or self._takeoff_began is None:
            return
        if self._hover_airborne() or t - self._takeoff_began < self.p["takeoff_spool_delay"]:
            return
        z = None if self.fb.position is None else float(self.fb.position[2])
        if z is not None and self._ground_z is not None and z > self._ground_z + 0.05:
            return  # moving up: the thrust is enough
        self.hover.spool_up(self.p["takeoff_spool_rate"] * dt)

    def _hover_airborne(self) -> bool:
        """The hover-thrust estimate may learn: flying our setpoints clear of the ground (armed, offboard,
        not landed, hover_thrust_min_height above where it was last landed) and not landing (touchdown
        and ground effect would bias it)."""
        z = None if self.fb.position is None else float(self.fb.position[2])
        return (self.armed and self.offboard and self.fcu_landed is not True and z is not None
                and self._ground_z is not None and z >= self._ground_z + self.p["hover_thrust_min_height"]
                and self._track in (Track.TAKEOFF, Track.FOLLOW, Track.STOP, Track.SEARCH, Track.HOLD))

    # --- tracks ------------------------------------------------------------------------------

    def _anchor(self, t: float) -> None:
        """Make the reference chain start from the vehicle when it does not describe the flight
        (after idle or velocity mode, or when the vehicle is far from it)."""
        pos, vel = self.fb.position, self.fb.velocity
        if pos is None or vel is None or self.fb.attitude_xyzw is None:
            return
        yaw = yaw_from_quat(self.fb.attitude_xyzw)
        far = self._ref_anchored and np.linalg.norm(self.reference.sample(t).position - pos) > self.p["replan_error"]
        if not self._ref_anchored or far:
            self.reference.brake_from_state(t, pos, vel, yaw)
            self._ref_anchored = True

    def _enter(self, t: float, track: Track) -> None:
        prev, self._track = self._track, track
        pos, att = self.fb.position, self.fb.attitude_xyzw
        if track in (Track.NONE, Track.IDLE) or pos is None or att is None:
            self._ref_anchored = False
            return
        yaw = yaw_from_quat(att)
        if track == Track.TAKEOFF:
            self._takeoff_began = t
            if self._takeoff_target is None or (self.fcu_landed and prev == Track.IDLE):
                self._takeoff_target = pos + np.array([0.0, 0.0, self.p["takeoff_altitude"]])
                self.reference.takeoff(t, pos, yaw, self.p["takeoff_altitude"])
                self._ref_anchored = True
            else:  # resumed after a hold: climb on to the same height from where the reference is
                self._anchor(t)
                here = self.reference.sample(t).position
                self._takeoff_target = self.reference.takeoff(
                    t, here, yaw, max(float(self._takeoff_target[2] - here[2]), 0.05))
            return
        if track == Track.FOLLOW and self.mode == "velocity":
            self._v_filtered = np.zeros(3) if self.fb.velocity is None else self.fb.velocity.copy()
            self._vel_yaw = yaw
            self._ref_anchored = False
            return
        self._anchor(t)
        if track == Track.FOLLOW:
            if self._goal is not None and self.axis_t is not None and self._fresh(t, self.axis_t):
                self.reference.to_goal(t, *self._goal, self.fb.position, self.fb.velocity)
            else:
                self.reference.brake(t)
        elif track in (Track.STOP, Track.HOLD):
            if track == Track.STOP and self._travel_dir is None and self._goal is not None:
                self._travel_dir = self._goal[1].copy()  # the first stop's: resumes never turn back from it
            self.reference.brake(t)
            away = self._away_direction()
            if track == Track.STOP and self.p["stop_policy"] == "land" and away is not None:
                self.reference.yaw_to(t, math.atan2(away[1], away[0]), max(self.p["yaw_rate"], self.p["search_rate"]))
        elif track == Track.SEARCH:
            self.reference.brake(t)
            away = self._away_direction()
            sign = 1.0
            if away is not None:
                sign = 1.0 if wrap_angle(math.atan2(away[1], away[0]) - yaw) >= 0 else -1.0
            ref = self.reference.sample(t)
            self.reference.set_yaw(t, YawRamp.turn(ref.yaw, sign * self.p["search_angle"], self.p["search_rate"]))
        elif track == Track.LAND:
            self._slow_since = None
            self.reference.descend(t)

    def _away_direction(self) -> np.ndarray | None:
        """Horizontal direction away from the nearest wall: the one set by the caller, else toward
        the last axis line (the vehicle is off the axis on the side of its nearest wall)."""
        cand = None
        if self._away is not None:
            cand = self._away
        elif self._goal is not None and self.fb.position is not None:
            g1, d = self._goal
            rel = self.fb.position - g1
            foot = g1 + float(rel @ d) * d
            cand = foot - self.fb.position
        if cand is None or math.hypot(cand[0], cand[1]) < 0.05:
            return None
        return np.array([cand[0], cand[1], 0.0]) / math.hypot(cand[0], cand[1])

    def _setpoint(self, t: float, dt: float) -> tuple[AttitudeThrust | None, Reference | None]:
        track = self._track
        pos, vel, att = self.fb.position, self.fb.velocity, self.fb.attitude_xyzw
        pose_t = self._seen(self._pose_t())
        pose_fresh = pose_t is not None and t - pose_t <= self.p["pose_timeout"]
        if track == Track.NONE or not pose_fresh or pos is None or vel is None or att is None:
            return None, None
        if track == Track.IDLE:
            self._a_cmd, self._a_model = np.zeros(3), np.zeros(3)  # on the ground: nothing in flight
            yaw = yaw_from_quat(att)
            return AttitudeThrust(quat_from_yaw(yaw), 0.0, 0.0, 0.0, np.zeros(3), np.zeros(3), False), None
        if track == Track.FOLLOW and self.mode == "velocity":
            return self._velocity_mode(t, dt, vel, att)
        lead = self.p["state_prediction"]
        if lead > 0:
            pos, vel = self._predicted(pos, vel, lead, dt)
        ref = self.reference.sample(t)
        tracked = _horizontal_from(self.reference.sample(t + lead), ref) if lead > 0 else ref
        out = self.controller.track(tracked, pos, vel, att)
        self._a_cmd = out.a_cmd * _XY
        return out, ref

    def _predicted(self, pos: np.ndarray, vel: np.ndarray, lead: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """The horizontal state ``lead`` s ahead (a Smith predictor): the tilt, and so the horizontal
        acceleration, follows the commanded one with the time constant ``lead`` (a model of the
        autopilot's attitude response, not its measured attitude: that feedback made a 2 Hz
        oscillation on PX4); over the horizon the last command is held."""
        self._a_model += (self._a_cmd - self._a_model) * (1.0 - math.exp(-dt / lead))
        a_c, a_m = self._a_cmd, self._a_model
        decay = lead * (1.0 - math.exp(-1.0))  # the lag's share of the horizon (time constant = horizon)
        dv = a_c * lead + (a_m - a_c) * decay
        dp = vel * lead * _XY + 0.5 * a_c * lead * lead + (a_m - a_c) * lead * (lead - decay)
        return pos + dp, vel + dv

    def _velocity_mode(self, t: float, dt: float, vel: np.ndarray, att: np.ndarray
                       ) -> tuple[AttitudeThrust, Reference]:
        """Mode (28) on law (6) filtered by a first-order low-pass and a bound on dV_cmd/dt."""
        target = self._v_target if self._fresh(t, self._v_target_t) else np.zeros(3)
        step = (target - self._v_filtered) * (dt / (self.p["velocity_filter_tau"] + dt))
        n = float(np.linalg.norm(step))
        limit = self.p["velocity_accel_max"] * dt
        if n > limit:
            step *= limit / n
        self._v_filtered = self._v_filtered + step
        vf = self._v_filtered
        yaw_rate = 0.0
        if math.hypot(vf[0], vf[1]) > 0.1:
            err = wrap_angle(math.atan2(vf[1], vf[0]) - self._vel_yaw)
            dyaw = max(-self.p["yaw_rate"] * dt, min(self.p["yaw_rate"] * dt, err))
            self._vel_yaw = wrap_angle(self._vel_yaw + dyaw)
            yaw_rate = dyaw / dt if dt > 0 else 0.0
        out = self.controller.track_velocity(vf, vel, att, self._vel_yaw, yaw_rate)
        assert self.fb.position is not None
        return out, Reference(self.fb.position.copy(), vf.copy(), np.zeros(3), self._vel_yaw, yaw_rate)

    @property
    def state(self) -> MissionState:
        return self.mission.state
