"""The simulated FCU's knobs (hover thrust, attitude lag, telemetry noise and latency), stepped
offline (no sockets, no wall clock: deterministic), and its ArduPilot personality over UDP with a
plain pymavlink client."""

from __future__ import annotations

import math
import subprocess
import sys
import time

import numpy as np
import pytest

from tunnel_common.geometry import quat_from_yaw, quat_multiply
from tunnel_mavlink_bridge import ardupilot
from tunnel_mavlink_bridge.frames import mavlink_attitude_to_ros
from tunnel_mavlink_bridge.wire import mavlink, open_connection
from tunnel_sim.sim_fcu import SimFcu, SimFcuConfig
from tunnel_sim.sim_fcu_commander import CommanderConfig, OffboardSetpoint

M = mavlink
RATE = 250.0
DT = 1.0 / RATE
FAST = CommanderConfig(takeoff_altitude=1.0, climb_speed=1.0, disarm_preflight_s=0.0)


def offline(**kw) -> SimFcu:
    commander = {k: kw.pop(k) for k in list(kw) if k in CommanderConfig.__dataclass_fields__}
    from dataclasses import replace
    return SimFcu(SimFcuConfig(port=0, remote_port=0, physics_rate=RATE, commander=replace(FAST, **commander), **kw))


class Stepper:
    def __init__(self, fcu: SimFcu):
        self.fcu, self.t = fcu, 0.0

    def run(self, seconds: float, each=None) -> None:
        for _ in range(int(round(seconds * RATE))):
            if each is not None:
                each(self.t)
            self.fcu._physics(self.t, DT)
            self.t += DT


def take_off_and_hold(fcu: SimFcu) -> Stepper:
    st, cmd, s = Stepper(fcu), fcu.commander, fcu.dynamics.state
    if fcu.config.autopilot == "ardupilot":
        cmd.on_origin(-35.0, 149.0, 584.0)
        assert cmd.command(0.0, M.MAV_CMD_COMPONENT_ARM_DISARM, [1, 0, 0, 0, 0, 0, 0], s) == M.MAV_RESULT_ACCEPTED
        assert cmd.set_mode(0.0, ardupilot.GUIDED, s) == M.MAV_RESULT_ACCEPTED
        assert cmd.command(0.0, M.MAV_CMD_NAV_TAKEOFF, [0, 0, 0, 0, 0, 0, 1.0], s) == M.MAV_RESULT_ACCEPTED
    else:
        assert cmd.command(0.0, M.MAV_CMD_COMPONENT_ARM_DISARM, [1, 0, 0, 0, 0, 0, 0], s) == M.MAV_RESULT_ACCEPTED
        assert cmd.command(0.0, M.MAV_CMD_NAV_TAKEOFF, [0] * 6 + [math.nan], s) == M.MAV_RESULT_ACCEPTED
    st.run(8.0)
    return st


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
@pytest.mark.parametrize("hover", [0.35, 0.65])
def test_hover_needs_the_configured_thrust(hover, autopilot):
    fcu = offline(hover_thrust=hover, autopilot=autopilot)
    st = take_off_and_hold(fcu)
    snap = fcu.snapshot()
    assert abs(snap.position[2] - 1.0) < 0.15 and abs(snap.velocity[2]) < 0.05, snap  # take-off done at 0.1 m
    thrusts = []
    st.run(1.0, lambda _t: thrusts.append(fcu.snapshot().thrust))
    assert np.mean(thrusts) == pytest.approx(hover, abs=0.01)  # the FCU's own hold needs exactly that
    # open loop: the hover thrust, level, holds the vertical speed (no acceleration)
    if autopilot == "px4":
        cmd = fcu.commander
        level = quat_from_yaw(0.0)
        st.run(1.2, lambda t: cmd.on_setpoint(t, OffboardSetpoint(level, hover, 0.0)))
        assert cmd.command(st.t, M.MAV_CMD_DO_SET_MODE, [1, 6, 0, 0, 0, 0, 0], fcu.dynamics.state) == 0
        v0 = float(fcu.snapshot().velocity[2])
        st.run(1.0, lambda t: cmd.on_setpoint(t, OffboardSetpoint(level, hover, 0.0)))
        assert abs(float(fcu.snapshot().velocity[2]) - v0) < 0.05
        st.run(0.5, lambda t: cmd.on_setpoint(t, OffboardSetpoint(level, hover * 1.2, 0.0)))
        assert fcu.snapshot().velocity[2] - v0 > 0.5  # 20 % more than hover: about 2 m/s^2 up


def tilt_after(lag: float, seconds: float) -> float:
    fcu = offline(attitude_lag=lag, dynamics="point_mass")
    st = take_off_and_hold(fcu)
    cmd = fcu.commander
    tilted = quat_multiply(quat_from_yaw(0.0), np.array([math.sin(math.radians(5)), 0.0, 0.0,
                                                         math.cos(math.radians(5))]))  # 10 deg roll
    st.run(1.2, lambda t: cmd.on_setpoint(t, OffboardSetpoint(quat_from_yaw(0.0), 0.5, 0.0)))
    assert cmd.command(st.t, M.MAV_CMD_DO_SET_MODE, [1, 6, 0, 0, 0, 0, 0], fcu.dynamics.state) == 0
    st.run(seconds, lambda t: cmd.on_setpoint(t, OffboardSetpoint(tilted, 0.5, 0.0)))
    q = fcu.snapshot().attitude_xyzw
    return math.degrees(2 * math.asin(min(1.0, math.hypot(q[0], q[1]))))


def test_attitude_lag_is_the_inner_loop_time_constant():
    for lag in (0.1, 0.4):
        assert tilt_after(lag, lag) == pytest.approx(10.0 * (1 - math.exp(-1)), abs=1.0)  # 63 % after one tau
    assert tilt_after(0.1, 0.1) > tilt_after(0.4, 0.1) + 3.0


def test_latency_shifts_the_reported_state():
    fcu = offline(telemetry_latency=0.2)
    st, cmd = Stepper(fcu), fcu.commander
    up = OffboardSetpoint(quat_from_yaw(0.0), 0.7, 0.0)
    st.run(1.2, lambda t: cmd.on_setpoint(t, up))
    assert cmd.command(st.t, M.MAV_CMD_COMPONENT_ARM_DISARM, [1, 0, 0, 0, 0, 0, 0], fcu.dynamics.state) == 0
    assert cmd.command(st.t, M.MAV_CMD_DO_SET_MODE, [1, 6, 0, 0, 0, 0, 0], fcu.dynamics.state) == 0
    truth: list[tuple[float, float]] = []
    st.run(1.5, lambda t: (cmd.on_setpoint(t, up), truth.append((t, float(fcu.snapshot().position[2])))))
    reported = -fcu._message(M.MAVLINK_MSG_ID_LOCAL_POSITION_NED).z
    now_z = float(fcu.snapshot().position[2])
    past = dict((round(t / DT), z) for t, z in truth)
    assert reported == pytest.approx(past[round((st.t - 0.2) / DT)], abs=1e-6)  # the state 0.2 s ago, exactly
    assert now_z - reported > 0.2  # climbing at > 1 m/s: 0.2 s behind is well below
    assert fcu.snapshot().position[2] == pytest.approx(now_z)  # snapshot() is the true state


def test_noise_has_the_requested_std():
    fcu = offline(position_noise=0.05, velocity_noise=0.1, attitude_noise=0.02, start=(1.0, 2.0, 0.0))
    pos, vel, ang = [], [], []
    for _ in range(3000):
        lp = fcu._message(M.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
        pos.append([lp.y - 1.0, lp.x - 2.0, -lp.z])  # NED -> ENU error
        vel.append([lp.vy, lp.vx, -lp.vz])
        aq = fcu._message(M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION)
        q = mavlink_attitude_to_ros(np.array([aq.q1, aq.q2, aq.q3, aq.q4]))
        ang.append(2.0 * np.array(q[:3]) * np.sign(q[3]))  # small rotation vector from level, yaw 0
    assert np.std(pos, axis=0) == pytest.approx([0.05] * 3, rel=0.1)
    assert np.abs(np.mean(pos, axis=0)).max() < 0.01
    assert np.std(vel, axis=0) == pytest.approx([0.1] * 3, rel=0.1)
    assert np.std(ang, axis=0) == pytest.approx([0.02] * 3, rel=0.1)
    assert np.allclose(fcu.dynamics.state.position, [1.0, 2.0, 0.0])  # the truth is untouched
    quiet = offline()
    lp = quiet._message(M.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
    assert (lp.x, lp.y, lp.z) == (0.0, 0.0, 0.0)


def test_knob_validation():
    from tunnel_common.errors import InputError
    for bad in ({"hover_thrust": 0.97}, {"hover_thrust": 0.04}, {"attitude_lag": 0.0}, {"position_noise": -1.0},
                {"autopilot": "betaflight"}, {"telemetry_latency": 5.0}):
        with pytest.raises(InputError):
            SimFcuConfig.from_params(bad)
    cfg = SimFcuConfig.from_params({"hover_thrust": 0.3, "attitude_lag": 0.3, "telemetry_latency": 0.05,
                                    "position_noise": 0.01, "autopilot": "ardupilot"})
    assert (cfg.commander.hover_thrust, cfg.attitude_lag, cfg.telemetry_latency, cfg.autopilot) == \
        (0.3, 0.3, 0.05, "ardupilot")


# --- the ArduPilot personality over UDP ------------------------------------------------------------

def receive(conn, kind: str, timeout: float = 15.0, condition=None):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        msg = conn.recv_match(type=kind, blocking=True, timeout=0.1)
        if msg is not None and (condition is None or condition(msg)):
            return msg
    raise AssertionError(f"no {kind} within {timeout} s")


def command(conn, cmd: int, *params: float, seen: list | None = None):
    conn.mav.command_long_send(1, 1, cmd, 0, *(list(params) + [0.0] * (7 - len(params))))
    deadline = time.monotonic() + 15.0  # liveness: the ACK comes in milliseconds
    while time.monotonic() < deadline:
        msg = conn.recv_match(blocking=True, timeout=0.1)
        if msg is not None and msg.get_type() == "COMMAND_ACK" and msg.command == cmd:
            return msg
        if msg is not None and seen is not None:
            seen.append(msg)
    raise AssertionError(f"no COMMAND_ACK for {cmd}")


def until(condition, timeout: float = 15.0) -> bool:
    """Liveness: poll ``condition`` until it holds, at most ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while not condition() and time.monotonic() < deadline:
        time.sleep(0.01)
    return condition()


@pytest.fixture
def ap_client():
    sim = SimFcu(SimFcuConfig(port=0, remote_port=0, autopilot="ardupilot")).start()
    conn = open_connection(f"udpout:127.0.0.1:{sim.port}", 0, 255, 190)
    conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    yield sim, conn
    conn.close()
    sim.stop()


def test_ardupilot_heartbeat_origin_arming_and_params(ap_client):
    sim, conn = ap_client
    hb = receive(conn, "HEARTBEAT")
    assert (hb.autopilot, hb.custom_mode) == (M.MAV_AUTOPILOT_ARDUPILOTMEGA, ardupilot.STABILIZE)
    receive(conn, "EKF_STATUS_REPORT", condition=lambda m: m.flags & M.EKF_UNINITIALIZED)
    seen: list = []
    ack = command(conn, M.MAV_CMD_COMPONENT_ARM_DISARM, 1, seen=seen)
    assert ack.result == M.MAV_RESULT_FAILED
    assert any(m.text.startswith("PreArm:") for m in seen if m.get_type() == "STATUSTEXT")
    assert command(conn, M.MAV_CMD_DO_SET_HOME, 0, 0, 0, 0, -35.0, 149.0, 584.0).result == M.MAV_RESULT_FAILED
    conn.mav.set_gps_global_origin_send(1, -353632610, 1491652300, 584000, 0)
    origin = receive(conn, "GPS_GLOBAL_ORIGIN")
    assert (origin.latitude, origin.longitude, origin.altitude) == (-353632610, 1491652300, 584000)
    assert command(conn, M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    conn.mav.param_request_read_send(1, 1, b"GUID_OPTIONS", -1)
    assert receive(conn, "PARAM_VALUE", condition=lambda m: m.param_id == "GUID_OPTIONS").param_value == 0.0
    conn.mav.param_set_send(1, 1, b"GUID_OPTIONS", 8.0, M.MAV_PARAM_TYPE_INT32)
    assert receive(conn, "PARAM_VALUE", condition=lambda m: m.param_id == "GUID_OPTIONS").param_value == 8.0
    ack = command(conn, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, ardupilot.GUIDED_NOGPS)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    receive(conn, "HEARTBEAT", condition=lambda m: m.custom_mode == ardupilot.GUIDED_NOGPS)
    partial = 0b00000011  # roll and pitch rates ignored, yaw rate not: ArduCopter drops it
    before = sim.counters.setpoints_dropped
    conn.mav.set_attitude_target_send(0, 1, 1, partial, [1.0, 0.0, 0.0, 0.0], 0, 0, 0.1, 0.6)
    assert until(lambda: sim.counters.setpoints_dropped == before + 1)  # handled, and dropped ...
    assert sim.commander.setpoint is None  # ... not taken
    conn.mav.set_attitude_target_send(0, 1, 1, 0b00000111, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, 0.6)
    assert until(lambda: sim.commander.setpoint is not None)
    assert sim.commander.setpoint.thrust == pytest.approx(0.6) and sim.counters.setpoints_dropped == before + 1
    conn.mav.set_mode_send(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, ardupilot.LAND)
    receive(conn, "HEARTBEAT", condition=lambda m: m.custom_mode == ardupilot.LAND)


def test_cli_lists_the_knobs_and_runs_ardupilot():
    out = subprocess.run([sys.executable, "-m", "tunnel_sim.sim_fcu", "--help"], capture_output=True, text=True,
                         timeout=30).stdout
    for flag in ("--autopilot", "--hover-thrust", "--attitude-lag", "--telemetry-noise", "--telemetry-latency",
                 "--param"):
        assert flag in out
    proc = subprocess.run([sys.executable, "-m", "tunnel_sim.sim_fcu", "--port", "0", "--remote-port", "0",
                           "--autopilot", "ardupilot", "--hover-thrust", "0.65", "--attitude-lag", "0.2",
                           "--telemetry-noise", "0.01", "0.02", "0.005", "--telemetry-latency", "0.05",
                           "--param", "guid_timeout=1.0", "--duration", "0.5"], capture_output=True, text=True,
                          timeout=30)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("sim_fcu: ArduPilot-like (ArduCopter) flight controller, MAVLink 2 on udp")
    bad = subprocess.run([sys.executable, "-m", "tunnel_sim.sim_fcu", "--port", "0", "--param", "attitude_lag=-1"],
                         capture_output=True, text=True, timeout=30)
    assert bad.returncode == 2 and "attitude_lag" in bad.stderr and len(bad.stderr.strip().splitlines()) == 1
