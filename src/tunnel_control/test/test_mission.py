"""The mission state machine: every transition and every failsafe, without ROS."""

from __future__ import annotations

from dataclasses import replace

import pytest

from tunnel_control.mission import Mission, MissionInputs, MissionState, Track

S = MissionState


def healthy(t: float, **kw) -> MissionInputs:
    """Everything alive and fresh at t (a flying vehicle in offboard)."""
    base = dict(t=t, cloud_t=t, pose_t=t, axis_t=t, link_up=True, armed=True, offboard=True, fcu_landed=False,
                streaming_since=0.0)
    base.update(kw)
    return MissionInputs(**base)


def fly_to(state: MissionState, **params) -> tuple[Mission, float]:
    """A mission driven to ``state`` through the nominal sequence; returns it and the time."""
    m = Mission(params)
    t = 0.0
    m.update(healthy(t, armed=False, offboard=False, fcu_landed=True))
    steps = [
        (S.ARMING, dict(armed=False, offboard=False, fcu_landed=True)),
        (S.TAKEOFF, dict()),
        (S.AUTONOMOUS, dict(takeoff_done=True)),
        (S.TERMINATING, dict(terminated_t=None)),
        (S.LANDING, dict(stop_done=True)),
        (S.LANDED, dict(touchdown=True)),
    ]
    for target, kw in steps:
        if m.state == state:
            return m, t
        for _ in range(400):
            t += 0.01
            if target == S.TERMINATING:
                kw = dict(terminated_t=t)
            m.update(healthy(t, **kw))
            if m.state == target or m.state == state:
                break
        assert m.state in (target, state), (target, m.state, m.reason)
    return m, t


def test_preflight_waits_for_every_check_and_the_offboard_lead():
    m = Mission({"preflight_settle": 0.5, "offboard_lead": 1.0})
    on_ground = dict(armed=False, offboard=False, fcu_landed=True)
    assert m.update(healthy(0.0, cloud_t=None, **on_ground)).state == S.PREFLIGHT
    for missing in (dict(cloud_t=None), dict(pose_t=None), dict(link_up=False), dict(streaming_since=None),
                    dict(estimator_ok=False)):
        m = Mission({"preflight_settle": 0.5, "offboard_lead": 1.0})
        for k in range(300):
            step = m.update(healthy(k * 0.01, **{**on_ground, **missing}))
        assert step.state == S.PREFLIGHT, missing
    m = Mission({"preflight_settle": 0.5, "offboard_lead": 1.0})
    states = []
    for k in range(300):
        t = k * 0.01
        step = m.update(healthy(t, streaming_since=0.2, **on_ground))
        states.append((t, step.state, step.actions))
    t_arm, _, actions = next(x for x in states if x[1] == S.ARMING)
    assert t_arm == pytest.approx(1.2, abs=0.011)  # streamed for offboard_lead = 1 s since 0.2 s
    assert actions == ("offboard", "arm")
    assert m.track(healthy(0.0, **on_ground)) == Track.IDLE


def test_arming_retries_then_times_out():
    m, t = fly_to(S.ARMING, arming_retry=1.0, arming_timeout=3.0)
    requests = []
    for k in range(1, 400):
        step = m.update(healthy(t + k * 0.01, armed=False, offboard=True, fcu_landed=True))
        requests += step.actions
        if step.state != S.ARMING:
            break
    assert requests.count("arm") >= 2 and "offboard" not in requests
    assert step.state == S.LANDED and "arming failed" in step.reason


def test_arming_falls_back_to_preflight_when_a_check_fails():
    m, t = fly_to(S.ARMING)
    step = m.update(healthy(t + 0.01, armed=True, offboard=False, link_up=False))
    assert step.state == S.PREFLIGHT and step.actions == ("disarm",)


def test_no_arming_while_the_fcu_reports_no_position_estimate():
    """PX4 arms for offboard attitude control without any position estimate (docs/autopilots.md): the
    preflight waits, says why, and arms once the estimator is good (unknown counts as good: not every
    FCU reports it); an estimator lost while arming goes back to the preflight and disarms."""
    on_ground = dict(armed=False, offboard=False, fcu_landed=True)
    m = Mission({"preflight_settle": 0.5, "offboard_lead": 1.0})
    for k in range(300):
        step = m.update(healthy(k * 0.01, estimator_ok=False, **on_ground))
    assert step.state == S.PREFLIGHT and "arm" not in step.actions
    assert m.waiting == ("the FCU's estimator has no position",)
    for k in range(300, 500):
        step = m.update(healthy(k * 0.01, estimator_ok=True, **on_ground))
        if step.state == S.ARMING:
            break
    assert step.state == S.ARMING and step.actions == ("offboard", "arm") and m.waiting == ()
    step = m.update(healthy(5.0, estimator_ok=False, armed=True, offboard=False, fcu_landed=True))
    assert step.state == S.PREFLIGHT and step.actions == ("disarm",) and "estimator" in step.reason
    m, _ = fly_to(S.LANDED)  # estimator_ok None (not reported) all the way


def test_nominal_mission_to_landed_and_disarm():
    m, t = fly_to(S.LANDED)
    assert [s for _, s, _ in m.history] == [S.PREFLIGHT, S.ARMING, S.TAKEOFF, S.AUTONOMOUS, S.TERMINATING,
                                            S.LANDING, S.LANDED]
    step = m.update(healthy(t + 0.01, fcu_landed=True))
    assert "disarm" not in step.actions  # asked once on entry, again only after arming_retry
    step = m.update(healthy(t + 2.0, fcu_landed=True))
    assert step.actions == ("disarm",)
    assert m.update(healthy(t + 2.1, armed=False, fcu_landed=True)).track == Track.NONE


def test_takeoff_timeout_lands():
    m, t = fly_to(S.TAKEOFF, takeoff_timeout=2.0)
    step = m.update(healthy(t + 2.5))
    assert step.state == S.LANDING and step.track == Track.LAND


def test_autonomous_tracks_and_terminates_on_the_perception_counter():
    m, t = fly_to(S.AUTONOMOUS)
    assert m.update(healthy(t + 0.01)).track == Track.FOLLOW
    # a termination edge from before autonomous flight began does not count
    assert m.update(healthy(t + 0.02, terminated_t=t - 5.0)).state == S.AUTONOMOUS
    step = m.update(healthy(t + 0.03, terminated_t=t + 0.03))
    assert step.state == S.TERMINATING and step.track == Track.STOP


def test_mission_timeout_terminates():
    m, t = fly_to(S.AUTONOMOUS, mission_timeout=5.0)
    assert m.update(healthy(t + 6.0)).state == S.TERMINATING


def test_continue_policy_hovers_rotates_and_resumes_then_gives_up():
    m, t = fly_to(S.TERMINATING, stop_policy="continue", search_settle=0.5, max_resumes=1)
    step = m.update(healthy(t + 0.01, stop_done=True, axis_t=t - 1.0))
    assert step.state == S.HOLD and step.track == Track.SEARCH
    t_hold = t + 0.01
    assert m.update(healthy(t_hold + 0.2, axis_t=t_hold + 0.1)).state == S.HOLD  # too soon after the stop
    step = m.update(healthy(t_hold + 1.0, axis_t=t_hold + 0.9))
    assert step.state == S.AUTONOMOUS and m.resumes == 1
    t2 = t_hold + 2.0
    assert m.update(healthy(t2, terminated_t=t2)).state == S.TERMINATING
    assert m.update(healthy(t2 + 0.1, stop_done=True)).state == S.LANDING  # max_resumes used


def test_search_without_axis_lands():
    m, t = fly_to(S.TERMINATING, stop_policy="continue")
    m.update(healthy(t + 0.01, stop_done=True, axis_t=t))
    assert m.update(healthy(t + 20.0, search_done=True, axis_t=t)).state == S.LANDING


def test_clouds_lost_holds_then_resumes():
    m, t = fly_to(S.AUTONOMOUS)
    assert m.update(healthy(t + 0.4, cloud_t=t)).state == S.AUTONOMOUS
    step = m.update(healthy(t + 0.6, cloud_t=t))
    assert step.state == S.FAILSAFE_HOLD and step.track == Track.HOLD
    assert m.update(healthy(t + 1.0, cloud_t=t + 0.95)).state == S.AUTONOMOUS


def test_clouds_lost_longer_lands():
    m, t = fly_to(S.AUTONOMOUS)
    m.update(healthy(t + 0.6, cloud_t=t))
    assert m.update(healthy(t + 1.9, cloud_t=t)).state == S.FAILSAFE_HOLD
    step = m.update(healthy(t + 2.1, cloud_t=t))
    assert step.state == S.FAILSAFE_LAND and step.track == Track.LAND  # pose fresh: our descent
    assert m.update(healthy(t + 5.0, cloud_t=t, touchdown=True)).state == S.LANDED


def test_clouds_lost_during_takeoff_holds_and_resumes_takeoff():
    m, t = fly_to(S.TAKEOFF)
    assert m.update(healthy(t + 0.6, cloud_t=t)).state == S.FAILSAFE_HOLD
    assert m.update(healthy(t + 0.7)).state == S.TAKEOFF


def test_landing_does_not_need_clouds():
    m, t = fly_to(S.LANDING)
    assert m.update(healthy(t + 3.0, cloud_t=t)).state == S.LANDING


@pytest.mark.parametrize("state", [S.TAKEOFF, S.AUTONOMOUS, S.TERMINATING, S.LANDING])
def test_pose_lost_lands_through_the_fcu_and_stops_setpoints(state):
    m, t = fly_to(state)
    step = m.update(healthy(t + 0.5, pose_t=t))
    assert step.state == S.FAILSAFE_LAND and step.actions == ("land",) and step.track == Track.NONE
    assert m.update(healthy(t + 0.6)).track == Track.NONE  # the FCU stays in charge
    assert m.update(healthy(t + 9.0, fcu_landed=True)).state == S.LANDED


def test_link_lost_lands():
    m, t = fly_to(S.AUTONOMOUS)
    step = m.update(healthy(t + 0.01, link_up=False))
    assert step.state == S.FAILSAFE_LAND and "link" in step.reason and step.track == Track.NONE


def test_offboard_left_hands_over_to_the_fcu():
    m, t = fly_to(S.AUTONOMOUS)
    step = m.update(healthy(t + 0.01, offboard=False))
    assert step.state == S.FAILSAFE_LAND and step.track == Track.NONE and step.actions == ()


def test_disarm_in_flight_ends_the_mission():
    m, t = fly_to(S.AUTONOMOUS)
    assert m.update(healthy(t + 0.01, armed=False)).state == S.LANDED


def test_axis_lost_holds_then_lands_or_resumes():
    m, t = fly_to(S.AUTONOMOUS, axis_timeout=1.0, axis_hold_timeout=2.0)
    assert m.update(healthy(t + 0.9, axis_t=t)).state == S.AUTONOMOUS
    assert m.update(healthy(t + 1.1, axis_t=t)).state == S.FAILSAFE_HOLD
    assert m.update(healthy(t + 1.5, axis_t=t + 1.4)).state == S.AUTONOMOUS
    m.update(healthy(t + 2.6, axis_t=t + 1.4))
    assert m.state == S.FAILSAFE_HOLD
    assert m.update(healthy(t + 4.7, axis_t=t + 1.4)).state == S.FAILSAFE_LAND


def test_axis_lost_then_terminated_terminates():
    m, t = fly_to(S.AUTONOMOUS, axis_timeout=1.0)
    m.update(healthy(t + 1.1, axis_t=t))
    assert m.update(healthy(t + 1.2, axis_t=t, terminated_t=t + 1.2)).state == S.TERMINATING


def test_land_mode_fcu_asks_the_fcu_to_land():
    m, t = fly_to(S.TERMINATING, land_mode="fcu")
    step = m.update(healthy(t + 0.01, stop_done=True))
    assert step.state == S.LANDING and step.actions == ("land",) and step.track == Track.NONE
    # the FCU's land mode is not offboard: that is expected, not a failsafe
    assert m.update(healthy(t + 0.5, offboard=False)).state == S.LANDING
    assert m.update(healthy(t + 9.0, offboard=False, fcu_landed=True)).state == S.LANDED


def test_operator_abort():
    m, t = fly_to(S.AUTONOMOUS)
    assert m.update(healthy(t + 0.01, abort=True)).state == S.LANDING
    m, t = fly_to(S.ARMING)
    assert m.update(healthy(t + 0.01, abort=True)).state == S.LANDED


def test_autostart_false_waits_for_start():
    m = Mission({"autostart": False, "preflight_settle": 0.0, "offboard_lead": 0.0})
    ground = dict(armed=False, offboard=False, fcu_landed=True)
    assert m.update(healthy(0.0, **ground)).state == S.PREFLIGHT
    assert m.update(healthy(1.0, **ground)).state == S.PREFLIGHT
    assert m.update(healthy(1.1, start=True, **ground)).state == S.ARMING
    assert m.update(replace(healthy(1.2, **ground), pose_t=0.0)).state == S.PREFLIGHT  # pose went stale
