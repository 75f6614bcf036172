"""The simulated PX4 over real UDP with a plain pymavlink client (not the bridge): what it sends,
in which frames, how it answers commands, and the ``sim_fcu`` command line."""

from __future__ import annotations

import math
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from tunnel_mavlink_bridge import px4
from tunnel_mavlink_bridge.wire import mavlink, open_connection
from tunnel_sim.sim_fcu import SimFcu, SimFcuConfig

M = mavlink


@pytest.fixture
def fcu():
    sim = SimFcu(SimFcuConfig(port=0, remote_port=0, start=(1.0, 2.0, 0.5), start_yaw=math.pi / 2)).start()
    yield sim
    sim.stop()


@pytest.fixture
def client(fcu):
    conn = open_connection(f"udpout:127.0.0.1:{fcu.port}", 0, 255, 190)
    conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)  # the FCU answers the sender
    yield conn
    conn.close()


def receive(conn, kind: str, timeout: float = 15.0, condition=None):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        msg = conn.recv_match(type=kind, blocking=True, timeout=0.1)
        if msg is not None and (condition is None or condition(msg)):
            return msg
    raise AssertionError(f"no {kind} within {timeout} s")


def command(conn, cmd: int, *params: float, seen: list | None = None, between=None, poll: float = 0.1):
    """Send a COMMAND_LONG and return its ACK; messages received meanwhile go to ``seen``;
    ``between()`` runs after every wait of ``poll`` s that brought no ACK."""
    p = list(params) + [0.0] * (7 - len(params))
    conn.mav.command_long_send(1, 1, cmd, 0, *p)
    deadline = time.monotonic() + 15.0  # liveness: the ACK comes in milliseconds
    while time.monotonic() < deadline:
        msg = conn.recv_match(blocking=True, timeout=poll)
        if msg is not None and msg.get_type() == "COMMAND_ACK" and msg.command == cmd:
            return msg
        if msg is not None and seen is not None:
            seen.append(msg)
        if between is not None:
            between()
    raise AssertionError(f"no COMMAND_ACK for {cmd}")


def test_heartbeat_is_px4_and_the_state_is_sent_in_ned_frd(fcu, client):
    hb = receive(client, "HEARTBEAT")
    assert (hb.autopilot, hb.type) == (M.MAV_AUTOPILOT_PX4, M.MAV_TYPE_QUADROTOR)
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert px4.split_custom_mode(hb.custom_mode) == (px4.MAIN_POSCTL, 0)
    pos = receive(client, "LOCAL_POSITION_NED")
    assert (pos.x, pos.y, pos.z) == pytest.approx((2.0, 1.0, -0.5))  # ENU (1, 2, 0.5) in NED
    att = receive(client, "ATTITUDE_QUATERNION")
    assert np.allclose([att.q1, att.q2, att.q3, att.q4], [1.0, 0.0, 0.0, 0.0], atol=1e-6)  # facing north
    ext = receive(client, "EXTENDED_SYS_STATE")
    assert ext.landed_state == M.MAV_LANDED_STATE_ON_GROUND
    status = receive(client, "SYS_STATUS")
    assert status.voltage_battery == 16800 and status.battery_remaining == 100


def test_message_interval_sets_the_rate(fcu, client):
    ack = command(client, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ODOMETRY, 20_000)  # 50 Hz
    assert ack.result == M.MAV_RESULT_ACCEPTED and fcu.stream_rate(M.MAVLINK_MSG_ID_ODOMETRY) == 50.0
    odom = receive(client, "ODOMETRY")
    assert (odom.frame_id, odom.child_frame_id) == (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_FRD)
    assert (odom.x, odom.y, odom.z) == pytest.approx((2.0, 1.0, -0.5))
    assert command(client, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ODOMETRY, -1).result == \
        M.MAV_RESULT_ACCEPTED
    assert fcu.stream_rate(M.MAVLINK_MSG_ID_ODOMETRY) == 0.0
    assert command(client, M.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000).result == M.MAV_RESULT_UNSUPPORTED
    seen: list = []
    ack = command(client, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION, seen=seen)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    home = [m for m in seen if m.get_type() == "HOME_POSITION"]
    assert home and home[0].altitude == 500_500  # origin 500 m AMSL + 0.5 m


def test_commands_are_acked_with_reasons(fcu, client):
    seen: list = []
    ack = command(client, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, px4.MAIN_OFFBOARD, 0, seen=seen)
    assert ack.result == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert (ack.target_system, ack.target_component) == (255, 190)
    assert any("Offboard denied" in m.text for m in seen if m.get_type() == "STATUSTEXT")  # the reason comes first
    assert command(client, 31000).result == M.MAV_RESULT_UNSUPPORTED
    assert command(client, M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    assert receive(client, "HEARTBEAT", condition=lambda m: m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
    assert fcu.snapshot().armed


def level_target(client, thrust: float) -> None:
    """One level attitude target (facing north) at ``thrust``."""
    client.mav.set_attitude_target_send(0, 1, 1, 0b00000111, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, thrust)


def stream_until(client, done, thrust: float, timeout: float = 15.0) -> int:
    """Level attitude targets at about 50 Hz until ``done()`` (the FCU's own state), at most
    ``timeout`` s; returns how many were sent."""
    sent, deadline = 0, time.monotonic() + timeout
    while not done():
        assert time.monotonic() < deadline, f"not done after {sent} setpoints"
        level_target(client, thrust)
        sent += 1
        time.sleep(0.02)
    return sent


def command_streaming(client, thrust: float, cmd: int, *params: float):
    """A COMMAND_LONG sent, and its ACK awaited, while level attitude targets go on at about 50 Hz
    (an offboard client never pauses its stream: PX4 judges the proof of life when it handles the
    command, which on a loaded machine can be later than the last setpoint before it); returns
    (the ACK, how many setpoints were sent)."""
    sent = [0]

    def one() -> None:
        level_target(client, thrust)
        sent[0] += 1

    one()
    ack = command(client, cmd, *params, between=one, poll=0.02)
    return ack, sent[0]


def test_attitude_setpoints_fly_the_model_in_offboard(fcu, client):
    def proof_of_life() -> bool:  # PX4's offboard entry rule, as the FCU itself judges it now
        return fcu.commander.offboard_signal(fcu.snapshot().time)

    sent = stream_until(client, proof_of_life, 0.3)
    assert command(client, M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    sent += stream_until(client, proof_of_life, 0.3)  # (still running, unless arming took long)
    ack, more = command_streaming(client, 0.3, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                  px4.MAIN_OFFBOARD, 0)
    sent += more
    assert ack.result == M.MAV_RESULT_ACCEPTED
    sent += stream_until(client, lambda: fcu.snapshot().position[2] > 0.7 and fcu.snapshot().velocity[2] > 0.5,
                         0.7)  # above hover (0.5): it climbs
    snap = fcu.snapshot()
    assert snap.mode == "OFFBOARD" and not snap.landed
    deadline = time.monotonic() + 15.0
    while fcu.counters.setpoints < sent and time.monotonic() < deadline:
        time.sleep(0.02)
    assert fcu.counters.setpoints == sent  # every one was taken


def test_timesync_is_answered(fcu, client):
    client.mav.timesync_send(0, 123_456_789)
    answer = receive(client, "TIMESYNC", condition=lambda m: m.ts1 == 123_456_789)
    assert answer.tc1 > 0


def test_cli_runs_and_refuses_a_busy_port():
    holder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    holder.bind(("127.0.0.1", 0))
    busy = holder.getsockname()[1]
    try:
        proc = subprocess.run([sys.executable, "-m", "tunnel_sim.sim_fcu", "--port", str(busy)],
                              capture_output=True, text=True, timeout=30)
        assert proc.returncode == 2
        assert proc.stderr.strip() == f"sim_fcu: UDP port {busy} on 127.0.0.1 is already in use"
        proc = subprocess.run([sys.executable, "-m", "tunnel_sim.sim_fcu", "--port", "0", "--param",
                               "hover_thrust=1.5"], capture_output=True, text=True, timeout=30)
        assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1 and "hover_thrust" in proc.stderr
    finally:
        holder.close()
    proc = subprocess.run([sys.executable, "-m", "tunnel_sim.sim_fcu", "--port", "0", "--remote-port", "0",
                           "--duration", "0.5"], capture_output=True, text=True, timeout=30)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("sim_fcu: PX4-like flight controller, MAVLink 2 on udp 127.0.0.1:")
