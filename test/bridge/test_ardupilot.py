"""ArduPilot through the bridge: the personality's encodings, auto-detection of the flight stack,
and the vision-only sequence (EKF origin, arm, GUIDED_NOGPS, attitude targets, LAND, disarm)
against the simulated ArduCopter over UDP on 127.0.0.1."""

from __future__ import annotations

import math

import pytest

from tunnel_mavlink_bridge import ardupilot, px4
from tunnel_mavlink_bridge.ardupilot import ArduPilotPersonality
from tunnel_mavlink_bridge.params import BridgeConfig
from tunnel_mavlink_bridge.setpoints import attitude_target_fields, make_setpoint
from tunnel_mavlink_bridge.wire import mavlink

M = mavlink
HOVER = 0.5


def url(port: int) -> str:
    return f"udpout:127.0.0.1:{port}"


class _Heartbeat:
    def __init__(self, base_mode: int, custom_mode: int):
        self.base_mode, self.custom_mode = base_mode, custom_mode


def test_ardupilot_modes_match_pymavlink_and_commands_encode():
    from pymavlink import mavutil

    for number, name in ardupilot.MODES.items():
        assert mavutil.mode_mapping_acm[number] == name
    assert (ardupilot.GUIDED_NOGPS, ardupilot.GUIDED, ardupilot.LAND, ardupilot.STABILIZE) == (20, 4, 9, 0)
    ap = ArduPilotPersonality()
    custom = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert ap.mode_of(_Heartbeat(custom | M.MAV_MODE_FLAG_SAFETY_ARMED, 20)) == "GUIDED_NOGPS"
    assert ap.armed_of(_Heartbeat(custom | M.MAV_MODE_FLAG_SAFETY_ARMED, 20))
    assert ap.mode_of(_Heartbeat(0, 20)) == "UNKNOWN" and ap.mode_of(_Heartbeat(custom, 99)) == "UNKNOWN(99)"
    assert ap.is_offboard("GUIDED_NOGPS") and not ap.is_offboard("GUIDED")
    mode = ap.offboard()
    assert (mode.command, mode.params[:2]) == (M.MAV_CMD_DO_SET_MODE, (float(custom), 20.0))
    assert ap.land().params[:2] == (float(custom), 9.0)  # LAND is a mode on ArduPilot
    takeoff = ap.takeoff(2.5)
    assert takeoff.command == M.MAV_CMD_NAV_TAKEOFF and takeoff.params[6] == 2.5  # relative to home
    assert ap.arm().params[:2] == (1.0, 0.0) and ap.disarm().params[:2] == (0.0, 0.0)
    assert ap.message_interval(M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 50.0).params == (32.0, 20_000.0)
    home = ap.set_home(-35.0, 149.0, 584.0)
    assert home.command == M.MAV_CMD_DO_SET_HOME and home.params[0] == 0.0 and home.params[4:] == (-35.0, 149.0, 584.0)
    with pytest.raises(KeyError):
        ap.set_mode("OFFBOARD")


def test_rates_are_all_or_none_for_ardupilot():
    sp = make_setpoint([0.0, 0.0, 0.0, 1.0], 0.5, 0.3, 1.0)
    px4_mask, _, _, _ = attitude_target_fields(sp)
    ap_mask, _, yaw_rate, _ = attitude_target_fields(sp, rates_all_or_none=True)
    rates = (M.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE | M.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
             | M.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE)
    assert px4_mask & rates == rates & ~M.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE  # PX4: a partial set is fine
    assert ap_mask & rates == 0 and yaw_rate == pytest.approx(-0.3)  # ArduPilot: all three (FLU -> FRD sign)
    no_ff = make_setpoint([0.0, 0.0, 0.0, 1.0], 0.5, 0.0, 1.0)
    assert attitude_target_fields(no_ff, rates_all_or_none=True)[0] & rates == rates


def test_autopilot_parameter_and_defaults():
    cfg = BridgeConfig.from_params({})
    assert cfg.autopilot == "auto" and cfg.ekf_origin == "auto"
    assert cfg.origin == pytest.approx((-35.363261, 149.165230, 584.0))
    assert BridgeConfig.from_params({"autopilot": "ardupilot"}).autopilot == "ardupilot"
    from tunnel_common.errors import InputError
    with pytest.raises(InputError):
        BridgeConfig.from_params({"autopilot": "betaflight"})


@pytest.mark.parametrize(("autopilot", "name", "mode"), [("px4", "px4", "POSCTL"),
                                                           ("ardupilot", "ardupilot", "STABILIZE")])
def test_auto_detects_the_flight_stack(make_fcu, make_bridge, wait, autopilot, name, mode):
    fcu = make_fcu(autopilot=autopilot)
    bridge, _ = make_bridge(url(fcu.port), autopilot="auto")
    assert wait(lambda: bridge.personality is not None, 15.0), "no HEARTBEAT"
    assert bridge.personality.name == name
    assert wait(lambda: bridge.state.mode == mode, 15.0), bridge.state.mode
    assert wait(lambda: bridge.streams_requested > 0, 20.0)
    assert fcu.stream_rate(M.MAVLINK_MSG_ID_LOCAL_POSITION_NED) == 50.0
    estimator = M.MAVLINK_MSG_ID_EKF_STATUS_REPORT if name == "ardupilot" else M.MAVLINK_MSG_ID_ESTIMATOR_STATUS
    assert fcu.stream_rate(estimator) == 2.0
    assert bridge.diagnostics()["autopilot"] == name
    if name == "px4":
        assert bridge.origin_state == "not needed"  # PX4 in OFFBOARD needs no global origin


def test_commands_wait_for_the_identification(make_bridge):
    bridge, _ = make_bridge("udpout:127.0.0.1:9", autopilot="auto")  # nobody there: never identified
    out = bridge.arm()
    assert not out.ok and "not identified" in out.words


def test_arming_refused_without_an_ekf_origin_says_why(make_fcu, make_bridge, wait):
    fcu = make_fcu(autopilot="ardupilot")
    bridge, _ = make_bridge(url(fcu.port), ekf_origin="never")
    assert wait(lambda: bridge.personality is not None and bridge.streams_requested > 0, 20.0)
    out = bridge.arm()
    assert not out.ok and out.result == M.MAV_RESULT_FAILED
    assert out.words.startswith("failed: PreArm:") and "origin" in out.words, out.words
    assert not fcu.snapshot().armed and bridge.origin_state == "not needed"


def test_ardupilot_vision_only_sequence(make_fcu, make_bridge, altitude_hold, wait, true_height):
    fcu = make_fcu(autopilot="ardupilot")
    bridge, rec = make_bridge(url(fcu.port))
    assert wait(lambda: bridge.origin_state == "set", 40.0), bridge.origin_state  # origin + home at link-up
    assert fcu.commander.origin == pytest.approx((-35.363261, 149.165230, 584.0), abs=1e-6)
    assert fcu.commander.home is not None
    assert wait(lambda: bridge.state.estimator_ok is True, 15.0)
    refused = bridge.offboard()  # no setpoint stream yet
    assert not refused.ok and "no setpoint stream" in refused.words
    arm = bridge.arm()
    assert arm.ok and arm.words == "accepted"
    assert fcu.commander.params["GUID_OPTIONS"] == 0  # ArduPilot's default: thrust would be a climb rate
    with altitude_hold(bridge, rec, HOVER) as pilot:
        assert wait(lambda: bridge.streamer.streaming, 15.0)
        guided = bridge.offboard()
        assert guided.ok, guided.words
        assert fcu.commander.params["GUID_OPTIONS"] == 8  # set by the bridge before GUIDED_NOGPS
        assert wait(lambda: bridge.state.mode == "GUIDED_NOGPS" and bridge.state.offboard, 15.0)
        pilot.target_z = 1.0
        assert wait(lambda: abs(true_height(fcu) - 1.0) < 0.15, 40.0), f"did not climb: {true_height(fcu):.2f} m"
        assert bridge.state.landed is False and fcu.snapshot().mode == "GUIDED_NOGPS"
        assert abs(rec.last_pose.position[2] - true_height(fcu)) < 0.1
        land = bridge.land()
        assert land.ok, land.words
    assert wait(lambda: bridge.state.mode == "LAND", 15.0)
    assert wait(lambda: bridge.state.landed is True and not bridge.state.armed, 40.0), bridge.state
    assert bridge.disarm().ok
    assert rec.modes()[-3:] == ["STABILIZE", "GUIDED_NOGPS", "LAND"], rec.modes()


def test_guided_nogps_refused_when_the_thrust_option_may_not_be_set(make_fcu, make_bridge, altitude_hold, wait):
    fcu = make_fcu(autopilot="ardupilot")
    bridge, rec = make_bridge(url(fcu.port), ardupilot_thrust_option=False)
    assert wait(lambda: bridge.origin_state == "set", 40.0)
    with altitude_hold(bridge, rec, HOVER):
        assert wait(lambda: bridge.streamer.streaming, 15.0)
        out = bridge.offboard()
    assert not out.ok and "GUID_OPTIONS is 0" in out.words and "climb rate" in out.words
    assert fcu.snapshot().mode == "STABILIZE"


def test_ardupilot_takeoff_in_guided(make_fcu, make_bridge, wait, true_height):
    fcu = make_fcu(autopilot="ardupilot")
    bridge, _ = make_bridge(url(fcu.port), takeoff_altitude=1.0)
    assert wait(lambda: bridge.origin_state == "set", 40.0)
    assert bridge.arm().ok
    out = bridge.takeoff()
    assert out.ok, out.words
    assert wait(lambda: abs(true_height(fcu) - 1.0) < 0.15, 40.0), true_height(fcu)
    assert fcu.snapshot().mode == "GUIDED"


def test_guid_timeout_levels_and_holds_altitude(make_fcu, make_bridge, altitude_hold, wait, true_height, fcu_sleep):
    fcu = make_fcu(autopilot="ardupilot", guid_timeout=0.5)
    bridge, rec = make_bridge(url(fcu.port), setpoint_timeout=0.25)
    assert wait(lambda: bridge.origin_state == "set", 40.0)
    assert bridge.arm().ok
    with altitude_hold(bridge, rec, HOVER) as pilot:
        assert wait(lambda: bridge.streamer.streaming, 15.0)
        assert bridge.offboard().ok
        pilot.target_z = 1.0
        assert wait(lambda: abs(true_height(fcu) - 1.0) < 0.15, 40.0)
        pilot.paused = True  # the controller stalls
        assert wait(lambda: not bridge.streamer.streaming, 15.0)
        fcu_sleep(fcu, 2.0)  # well past GUID_TIMEOUT, on the FCU's clock
        snap = fcu.snapshot()
    assert snap.mode == "GUIDED_NOGPS" and snap.armed  # ArduPilot keeps the mode ...
    assert abs(snap.velocity[2]) < 0.2 and snap.position[2] > 0.6  # ... holds the altitude ...
    tilt = math.degrees(math.acos(min(1.0, 1 - 2 * (snap.attitude_xyzw[0] ** 2 + snap.attitude_xyzw[1] ** 2))))
    assert tilt < 3.0  # ... and is level


def test_px4_is_unchanged_by_the_detection(make_fcu, make_bridge, wait):
    fcu = make_fcu()
    bridge, _ = make_bridge(url(fcu.port), autopilot="px4")
    assert wait(lambda: bridge.state.link_up and bridge.state.mode == "POSCTL", 15.0)
    assert isinstance(bridge.personality, px4.Px4Personality) and not bridge.streamer.rates_all_or_none
