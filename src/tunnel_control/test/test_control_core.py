"""ControlCore: mission + reference + SMC against the quadrotor model in a straight corridor whose
axis estimates are synthesised (no perception): the three trajectory modes and the stale-data rules."""

from __future__ import annotations

import numpy as np
import pytest

from tunnel_control.control_core import ControlCore
from tunnel_control.mission import MissionState, Track
from tunnel_control.quadrotor_model import QuadrotorModel, QuadrotorParams, QuadrotorState
from tunnel_navigation.law import navigation_law

AXIS_Y, AXIS_Z, END_X = 0.0, 1.2, 5.0


class Fcu:
    """Accepts every request at once; reports the model's landed flag."""

    def __init__(self):
        self.armed = self.offboard = False

    def handle(self, actions):
        for a in actions:
            if a == "arm":
                self.armed = True
            elif a == "offboard":
                self.offboard = True
            elif a == "disarm":
                self.armed = self.offboard = False


def fly(params: dict, duration: float = 60.0, pose_gap: tuple[float, float] | None = None,
        stall: tuple[float, float] | None = None, attitude_time_constant: float = 0.15, state_delay: int = 0):
    """``pose_gap``: no pose or velocity in [t0, t1). ``stall``: the node is not scheduled in [t0, t1)
    (no cycle, no input read); the first cycle after it runs before the queued inputs are read, as
    an rclpy executor runs a due timer first. ``state_delay``: the pose and velocity reach the core
    this many 10 ms cycles late."""
    core = ControlCore(params)
    model = QuadrotorModel(QuadrotorParams(ground_z=0.0, attitude_time_constant=attitude_time_constant),
                           QuadrotorState.at_rest([0, 0.3, 0], yaw=0.2))
    reported = []
    fcu = Fcu()
    log = []
    dt = 0.01
    held = None  # the setpoint the FCU keeps flying while the node does not run
    for k in range(int(duration / dt)):
        t = k * dt
        s = model.state
        if stall is not None and stall[0] <= t < stall[1]:
            model.step(held.attitude_xyzw, held.thrust_normalised, dt, held.yaw_rate_ff) if held else \
                model.step([0, 0, 0, 1], 0.0, dt)
            continue
        if stall is not None and t - dt < stall[1] <= t:
            fcu.handle(core.step(t).mission.actions)  # the late cycle: the queued inputs are read after it
        reported.append(s.copy())
        late = reported[max(0, len(reported) - 1 - state_delay)]
        if pose_gap is None or not pose_gap[0] <= t < pose_gap[1]:
            core.on_pose(t, late.position, late.attitude_xyzw)
            core.on_twist(t, late.velocity)
        core.on_cloud(t)
        core.on_vehicle_state(fcu.armed, fcu.offboard, True, model.landed)
        if k % 10 == 0 and s.position[0] < END_X:
            g1 = np.array([s.position[0] + 1.25, AXIS_Y, AXIS_Z])
            g2 = g1 + np.array([0.5, 0.0, 0.0])
            core.on_goal(t, g1, g2 - g1, stamp=t)
            core.on_velocity_command(t, navigation_law(s.position, g1, g2, 0.4, 0.6, 0.6, 0.1).V, stamp=t)
        core.on_terminated(t, bool(s.position[0] >= END_X))
        out = core.step(t)
        fcu.handle(out.mission.actions)
        held = out.setpoint
        if out.setpoint is not None:
            model.step(out.setpoint.attitude_xyzw, out.setpoint.thrust_normalised, dt, out.setpoint.yaw_rate_ff)
        else:
            model.step([0, 0, 0, 1], 0.0, dt)
        log.append((t, out, s.copy()))
        if out.mission.state == MissionState.LANDED and not fcu.armed:
            break
    return core, model, log


@pytest.mark.parametrize("mode", ["minjerk", "trapezoid", "velocity"])
def test_full_mission_in_a_corridor(mode):
    core, model, log = fly({"trajectory": mode})
    states = [s for _, s, _ in core.mission.history]
    assert states == [MissionState.PREFLIGHT, MissionState.ARMING, MissionState.TAKEOFF, MissionState.AUTONOMOUS,
                      MissionState.TERMINATING, MissionState.LANDING, MissionState.LANDED]
    assert model.landed and model.state.position[0] > END_X
    thrusts = [out.setpoint.thrust_normalised for _, out, _ in log if out.setpoint is not None]
    assert max(thrusts) <= 0.75
    cruise = [st for _, out, st in log if out.mission.state == MissionState.AUTONOMOUS and st.position[0] > 2.5]
    speeds = np.array([np.linalg.norm(st.velocity) for st in cruise])
    assert np.median(speeds) == pytest.approx(0.4, abs=0.05)
    if mode != "velocity":  # the trajectory modes converge onto the axis estimate (velocity mode: law (6) M1)
        z = np.array([st.position[2] for st in cruise])
        y = np.array([st.position[1] for st in cruise])
        assert np.all(np.abs(z[-50:] - AXIS_Z) < 0.05) and np.all(np.abs(y[-50:] - AXIS_Y) < 0.05)
    # setpoints never stop once streaming began until landed (PX4 offboard rule)
    flying = [out.setpoint is not None for _, out, _ in log
              if out.mission.state not in (MissionState.PREFLIGHT, MissionState.LANDED)]
    assert all(flying)


def test_tracking_error_is_small_in_minjerk_mode():
    _, _, log = fly({"trajectory": "minjerk"})
    errs = [np.linalg.norm(out.reference.position - st.position) for _, out, st in log
            if out.reference is not None and out.mission.state == MissionState.AUTONOMOUS]
    assert np.sqrt(np.mean(np.square(errs))) < 0.03


def _roll_spread(log) -> float:
    """Standard deviation of the commanded roll in AUTONOMOUS (deg): the lateral convergence onto the axis
    from 0.3 m off, and any ringing of the position loop on top."""
    rolls = [np.degrees(np.arcsin(np.clip(2 * (q[3] * q[0] + q[1] * q[2]), -1, 1)))
             for q in (out.setpoint.attitude_xyzw for _, out, _ in log
                       if out.setpoint is not None and out.mission.state == MissionState.AUTONOMOUS)]
    return float(np.std(rolls))


def test_state_prediction_damps_a_slow_autopilot():
    """PX4 SITL: an attitude response of 0.17 s and the state ~0.1 s old ring the position loop at ~1 Hz
    (docs/autopilots.md); predicting the state 0.2 s ahead through a model of that response damps it,
    and leaves the tracking of our own quadrotor model as it was."""
    slow = {"attitude_time_constant": 0.17, "state_delay": 10}
    _, _, measured = fly({"trajectory": "minjerk", "state_prediction": 0.0}, **slow)
    _, model, predicted = fly({"trajectory": "minjerk", "state_prediction": 0.2}, **slow)
    _, _, ours = fly({"trajectory": "minjerk", "state_prediction": 0.2})
    # measured: 0.46 deg without the prediction, 0.33 with it, 0.28 on our own model
    assert _roll_spread(predicted) < 0.8 * _roll_spread(measured)
    assert _roll_spread(predicted) < 1.3 * _roll_spread(ours)
    assert model.landed and model.state.position[0] > END_X
    errs = [np.linalg.norm(out.reference.position - st.position) for _, out, st in ours
            if out.reference is not None and out.mission.state == MissionState.AUTONOMOUS]
    assert np.sqrt(np.mean(np.square(errs))) < 0.03


def test_stale_goal_is_dropped_and_pose_gap_stops_setpoints_then_lands():
    core = ControlCore()
    assert not core.on_goal(10.0, [1, 0, 1], [1, 0, 0], stamp=9.0)  # 1 s old > goal_max_age
    assert not core.on_goal(10.0, [np.nan, 0, 1], [1, 0, 0], stamp=10.0)
    assert not core.on_goal(10.0, [1, 0, 1], [0, 0, 0], stamp=10.0)
    assert core.on_goal(10.0, [1, 0, 1], [1, 0, 0], stamp=9.8)
    assert not core.on_velocity_command(10.0, [1, 0], stamp=10.0)

    core, _model, log = fly({"trajectory": "minjerk"}, duration=25.0, pose_gap=(12.0, 30.0))
    during = [(t, out) for t, out, _ in log if t >= 12.35]
    assert during and all(out.setpoint is None for _, out in during)
    assert all(out.mission.track == Track.NONE for _, out in during)
    fs = [(t, reason) for t, st, reason in core.mission.history if st == MissionState.FAILSAFE_LAND]
    assert fs and fs[0][0] == pytest.approx(12.31, abs=0.02) and "pose stale" in fs[0][1]
    assert any("land" in out.mission.actions for t, out, _ in log if 12.0 <= t < 12.5)
    assert not any(out.setpoint is not None for t, out, _ in log if t >= 12.31)


def test_a_node_not_scheduled_for_longer_than_pose_timeout_is_not_a_stale_pose():
    # the whole process stops for 0.9 s (> pose_timeout 0.8) in the autonomous flight; poses kept coming
    core, _model, _log = fly({"trajectory": "minjerk", "pose_timeout": 0.8}, duration=25.0, stall=(8.0, 8.9))
    assert not [h for h in core.mission.history if h[1] in (MissionState.FAILSAFE_LAND, MissionState.FAILSAFE_HOLD)]
    assert core.stalls == 1 and core.longest_stall == pytest.approx(0.91, abs=0.015)
    assert core.mission.history[-1][1] == MissionState.LANDED


def test_a_pose_source_that_stopped_during_a_stall_fails_the_next_cycle():
    core, _model, _log = fly({"trajectory": "minjerk", "pose_timeout": 0.8}, duration=25.0, stall=(8.0, 8.9),
                            pose_gap=(8.0, 30.0))
    fs = [(t, reason) for t, st, reason in core.mission.history if st == MissionState.FAILSAFE_LAND]
    assert fs and "pose stale" in fs[0][1] and fs[0][0] == pytest.approx(8.91, abs=0.015)


def test_stop_policy_land_yaws_away_from_the_nearest_wall():
    _core, model, _ = fly({"trajectory": "velocity", "stop_policy": "land"})
    # velocity mode keeps the 0.3 m offset (law (6), M1): the nearest wall is on +y, away is -y
    assert model.state.yaw == pytest.approx(-np.pi / 2, abs=0.05)


def test_continue_policy_searches_and_lands_after_a_full_turn():
    core, _model, _ = fly({"trajectory": "minjerk", "stop_policy": "continue", "search_rate": 1.0}, duration=60.0)
    states = [s for _, s, _ in core.mission.history]
    assert MissionState.HOLD in states and states[-1] == MissionState.LANDED
    assert "full search rotation" in core.mission.history[-2][2]


def test_search_never_resumes_back_down_the_tunnel():
    core = ControlCore({"stop_policy": "continue", "resume_max_angle": 1.0})
    core._track = Track.SEARCH  # hovering and rotating after a stop while flying along +x
    core._travel_dir = np.array([1.0, 0.0, 0.0])
    assert not core.on_goal(5.0, [-1.0, 0.0, 1.0], [-1.0, 0.1, 0.0], stamp=5.0)  # back where we came from
    assert core.axis_t is None
    assert core.on_goal(5.1, [1.0, 0.5, 1.0], [1.0, 0.8, 0.0], stamp=5.1)  # 39 deg off: a bend ahead
    assert core.axis_t == 5.1
