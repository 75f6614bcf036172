"""TIMESYNC offset estimation, telemetry decoding (NED/FRD -> ENU/FLU, state keys), vision encoding."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tunnel_common.geometry import quat_from_rpy
from tunnel_mavlink_bridge import px4
from tunnel_mavlink_bridge.frames import enu_to_ned, ros_attitude_to_mavlink
from tunnel_mavlink_bridge.telemetry import TelemetryDecoder
from tunnel_mavlink_bridge.timesync import TimeSync, reply
from tunnel_mavlink_bridge.vision import VisionForwarder
from tunnel_mavlink_bridge.wire import mavlink

MS = 1_000_000


def test_timesync_picks_the_least_delayed_sample():
    ts = TimeSync(window=10)
    offset = 7_000 * MS  # FCU clock ahead by 7 s
    rng = np.random.default_rng(1)
    local = 1_000_000 * MS
    for _ in range(10):
        up, down = rng.uniform(0.2, 5.0) * MS, rng.uniform(0.2, 5.0) * MS  # asymmetric queueing
        _, ts1 = ts.request(local)
        tc1 = int(local + up + offset)
        assert ts.handle_response(tc1, ts1, int(local + up + down))
        local += 1000 * MS
    assert ts.synced and abs(ts.offset_ns - offset) < 2.5 * MS
    assert ts.fcu_to_local_ns(offset + 5 * 10**9) == pytest.approx(5 * 10**9, abs=2.5 * MS)


def test_timesync_follows_a_drifting_fcu_clock():
    """PX4 SITL's clock ran 1 % slow (its simulation's pace): the offset moves 10 ms a second, and
    the least-queued of the last ten samples alone would map stamps up to 0.1 s off."""
    ts = TimeSync(window=10)
    rng = np.random.default_rng(2)
    local, offset0, rate = 1_000_000 * MS, 7_000 * MS, -0.01
    for _ in range(12):
        fcu_at = lambda t: int(t + offset0 + rate * (t - 1_000_000 * MS))  # noqa: E731
        up, down = rng.uniform(0.1, 0.5) * MS, rng.uniform(0.1, 0.5) * MS
        _, ts1 = ts.request(local)
        assert ts.handle_response(fcu_at(local + up), ts1, int(local + up + down))
        local += 1000 * MS
    assert ts.drift == pytest.approx(rate, rel=0.05)
    now = local - 500 * MS  # an FCU stamp half a second after the last sample
    assert ts.fcu_to_local_ns(fcu_at(now)) == pytest.approx(now, abs=1 * MS)


def test_timesync_ignores_foreign_and_slow_answers_and_restarts_after_a_jump():
    ts = TimeSync(max_rtt_ns=50 * MS)
    assert not ts.handle_response(123, 456, 789)  # not one of our requests
    _, ts1 = ts.request(0)
    assert not ts.handle_response(10, ts1, 200 * MS)  # 200 ms round trip: rejected
    assert not ts.synced and ts.rejected == 1
    _, ts1 = ts.request(1000 * MS)
    ts.handle_response(5000 * MS, ts1, 1002 * MS)
    first = ts.offset_ns
    _, ts1 = ts.request(2000 * MS)
    ts.handle_response(10 * MS, ts1, 2001 * MS)  # the FCU rebooted: its clock restarted
    assert ts.offset_ns != first and abs(ts.offset_ns - (10 * MS - 2000 * MS)) < MS
    assert reply(0, 42, 1000) == (1000, 42) and reply(5, 42, 1000) is None


def decoder(source: str = "local_position") -> TelemetryDecoder:
    return TelemetryDecoder(TimeSync(), px4.Px4Personality(), source)


def test_pose_from_local_position_and_attitude_quaternion():
    d = decoder()
    q_enu = quat_from_rpy(0.05, -0.1, 0.7)
    q_mav = ros_attitude_to_mavlink(q_enu)
    rates_frd = [0.1, -0.2, 0.3]
    assert d.handle(mavlink.MAVLink_attitude_quaternion_message(1000, *q_mav, *rates_frd), 5)[0] is None
    pos_enu, vel_enu = np.array([1.0, 2.0, 3.0]), np.array([0.5, -0.5, 0.2])
    pose, _ = d.handle(mavlink.MAVLink_local_position_ned_message(1010, *enu_to_ned(pos_enu),
                                                                   *enu_to_ned(vel_enu)), 77)
    assert np.allclose(pose.position, pos_enu) and np.allclose(pose.velocity, vel_enu)
    assert abs(abs(np.dot(pose.attitude, q_enu)) - 1) < 1e-6
    assert np.allclose(pose.body_rates, [0.1, 0.2, -0.3])  # FRD -> FLU
    assert pose.stamp_ns == 77  # not synced yet: the arrival time


def test_pose_from_odometry_with_body_velocity():
    d = decoder("odometry")
    q_enu = quat_from_rpy(0.0, 0.0, math.pi / 2)  # facing north
    q_mav = ros_attitude_to_mavlink(q_enu)
    # 1 m/s forward in FRD = north = ENU +y
    msg = mavlink.MAVLink_odometry_message(5_000_000, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD,
                                           1.0, 0.0, -2.0, q_mav, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                                           [math.nan] + [0.0] * 20, [math.nan] + [0.0] * 20)
    pose, _ = d.handle(msg, 10)
    assert np.allclose(pose.position, [0.0, 1.0, 2.0])
    assert np.allclose(pose.velocity, [0.0, 1.0, 0.0], atol=1e-6)
    bad = mavlink.MAVLink_odometry_message(0, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD, math.nan,
                                           0.0, 0.0, q_mav, 0, 0, 0, 0, 0, 0, [0.0] * 21, [0.0] * 21)
    assert d.handle(bad, 10)[0] is None and d.dropped == 1


def test_state_keys_from_heartbeat_and_status_messages():
    d = decoder()
    assert d.state.key_values() == {"armed": "false", "mode": "UNKNOWN", "offboard": "false", "link": "lost",
                                    "landed": "unknown", "battery_v": "nan", "battery_pct": "nan",
                                    "estimator_ok": "unknown"}
    assert d.state.level == "ERROR"
    d.set_link(True)
    hb = mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
        mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED,
        px4.custom_mode(px4.MAIN_OFFBOARD), mavlink.MAV_STATE_ACTIVE, 3)
    assert d.handle(hb, 0)[1]
    assert not d.handle(hb, 0)[1]  # unchanged
    land = mavlink.MAVLink_heartbeat_message(2, 12, 1 | 128, px4.custom_mode(px4.MAIN_AUTO, px4.SUB_LAND), 4, 3)
    d.handle(land, 0)
    assert d.state.mode == "AUTO.LAND" and not d.state.offboard
    d.handle(mavlink.MAVLink_sys_status_message(0, 0, 0, 0, 15210, 500, 64, 0, 0, 0, 0, 0, 0), 0)
    d.handle(mavlink.MAVLink_extended_sys_state_message(0, mavlink.MAV_LANDED_STATE_IN_AIR), 0)
    d.handle(mavlink.MAVLink_estimator_status_message(0, 0x1F, 0, 0, 0, 0, 0, 0, 0, 0), 0)
    kv = d.state.key_values()
    assert (kv["armed"], kv["battery_v"], kv["battery_pct"], kv["landed"], kv["estimator_ok"]) == (
        "true", "15.21", "64", "false", "true")
    d.handle(mavlink.MAVLink_estimator_status_message(0, mavlink.ESTIMATOR_ATTITUDE, 0, 0, 0, 0, 0, 0, 0, 0), 0)
    assert d.state.key_values()["estimator_ok"] == "false" and d.state.level == "WARN"


def test_reboot_is_detected_from_boot_time_going_back():
    d = decoder()
    q = [1.0, 0.0, 0.0, 0.0]
    d.handle(mavlink.MAVLink_attitude_quaternion_message(60_000, *q, 0, 0, 0), 0)
    assert not d.rebooted
    d.handle(mavlink.MAVLink_attitude_quaternion_message(500, *q, 0, 0, 0), 0)
    assert d.rebooted


def test_px4_mode_numbers():
    assert px4.custom_mode(px4.MAIN_OFFBOARD) == 6 << 16
    assert px4.custom_mode(px4.MAIN_AUTO, px4.SUB_LAND) == (4 << 16) | (6 << 24)
    for name in ("OFFBOARD", "POSCTL", "AUTO.LAND", "AUTO.TAKEOFF", "AUTO.LOITER", "ALTCTL"):
        assert px4.mode_name(*px4.mode_from_name(name)) == name
    assert px4.mode_name(*px4.split_custom_mode(px4.custom_mode(9, 0))) == "UNKNOWN(9.0)"
    spec = px4.Px4Personality().offboard()
    assert spec.command == mavlink.MAV_CMD_DO_SET_MODE and spec.params == (1.0, 6.0, 0.0)


def test_vision_odometry_message():
    fwd = VisionForwarder(rate_hz=30.0, position_std=(0.1, 0.2, 0.3), angle_std=(0.01, 0.02, 0.03))
    q = quat_from_rpy(0.0, 0.0, math.pi / 2)
    msg = fwd.encode([1.0, 2.0, 3.0], q, 123_456)
    assert msg.get_type() == "ODOMETRY"
    assert (msg.frame_id, msg.child_frame_id) == (mavlink.MAV_FRAME_LOCAL_FRD, mavlink.MAV_FRAME_BODY_FRD)
    assert (msg.x, msg.y, msg.z) == (2.0, 1.0, -3.0) and msg.time_usec == 123_456
    assert np.allclose(msg.q, [1.0, 0.0, 0.0, 0.0])  # facing north: the NED identity
    assert math.isnan(msg.vx) and math.isnan(msg.velocity_covariance[0])
    cov = msg.pose_covariance
    assert [cov[0], cov[6], cov[11]] == pytest.approx([0.04, 0.01, 0.09])  # north var = map y var
    assert [cov[15], cov[18], cov[20]] == pytest.approx([1e-4, 4e-4, 9e-4])
    with pytest.raises(ValueError):
        fwd.encode([math.nan, 0.0, 0.0], q, 200_000)
    with pytest.raises(ValueError):
        fwd.encode([0.0, 0.0, 0.0], q, 300_000, velocity_enu=[math.inf, 0.0, 0.0])
    vpe = VisionForwarder(message="vision_position_estimate").encode([0, 0, 0], q, 5)
    assert vpe.get_type() == "VISION_POSITION_ESTIMATE" and vpe.yaw == pytest.approx(0.0, abs=1e-9)


def test_vision_velocity_goes_out_in_body_frd():
    fwd = VisionForwarder(velocity_std=0.1)
    q = quat_from_rpy(0.0, 0.0, math.pi / 2)  # facing north (map y)
    msg = fwd.encode([0.0, 0.0, 0.0], q, 1_000, velocity_enu=[0.0, 2.0, 0.5])  # 2 m/s north, climbing
    assert (msg.vx, msg.vy, msg.vz) == pytest.approx((2.0, 0.0, -0.5), abs=1e-9)  # forward, down negative
    cov = msg.velocity_covariance
    assert [cov[0], cov[6], cov[11]] == pytest.approx([0.01] * 3) and math.isnan(cov[15])
    east = fwd.encode([0.0, 0.0, 0.0], q, 1_000_000, velocity_enu=[1.0, 0.0, 0.0])
    assert (east.vx, east.vy) == pytest.approx((0.0, 1.0), abs=1e-9)  # east of a north-facing vehicle: right


def _forwarded(stamps_us: list[int], rate_hz: float = 30.0) -> tuple[int, VisionForwarder]:
    fwd = VisionForwarder(rate_hz=rate_hz)
    q = [0.0, 0.0, 0.0, 1.0]
    return sum(fwd.encode([0.0, 0.0, 0.0], q, t) is not None for t in stamps_us), fwd


def test_vision_rate_limit_keeps_an_uneven_camera_at_the_rate_whole():
    rng = np.random.default_rng(3)
    # 30 Hz, each stamp up to 30 ms late (a timer behind a busy executor): intervals 3-63 ms
    stamps = np.sort(np.arange(1, 601) * 1e6 / 30 + rng.uniform(0, 30_000, 600)).astype(int)
    n, fwd = _forwarded(list(stamps))
    assert n == len(stamps), (n, fwd.decimated)
    # the rule it replaces (0.9 periods since the last one forwarded) held back a third of them
    kept, last = 0, -math.inf
    for t in stamps:
        if t - last >= 0.9e6 / 30:
            kept, last = kept + 1, t
    assert kept < 0.85 * len(stamps)


def test_vision_rate_limit_thins_a_faster_camera_to_the_rate():
    stamps = [int(k * 1e6 / 100) for k in range(1, 1001)]  # 100 Hz for 10 s
    n, fwd = _forwarded(stamps)
    assert 299 <= n <= 302 and fwd.decimated == 1000 - n
    # never more than two in a row without a period of stamps between them
    fwd = VisionForwarder(rate_hz=30.0)
    sent = [t for t in stamps if fwd.encode([0, 0, 0], [0, 0, 0, 1], t) is not None]
    assert np.all(np.diff(sent)[1:] >= 20_000)


def test_vision_rate_limit_drops_stale_poses_and_survives_a_clock_restart():
    q = [0.0, 0.0, 0.0, 1.0]
    fwd = VisionForwarder(rate_hz=30.0)
    assert fwd.encode([0, 0, 0], q, 5_000_000) is not None
    assert fwd.encode([0, 0, 0], q, 5_000_000) is None and fwd.encode([0, 0, 0], q, 4_900_000) is None
    assert fwd.stale == 2
    assert fwd.encode([0, 0, 0], q, 1_000) is not None  # 5 s back: a restarted clock, counted afresh
    assert fwd.encode([0, 0, 0], q, 40_000) is not None
