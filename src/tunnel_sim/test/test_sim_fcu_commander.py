"""The simulated PX4 commander without sockets: offboard rules, failsafes, arming, auto-disarm, and
the dynamics + position controller that fly its AUTO modes."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pytest

from tunnel_common.geometry import quat_to_matrix
from tunnel_mavlink_bridge import px4
from tunnel_mavlink_bridge.personality import FORCE_MAGIC
from tunnel_mavlink_bridge.wire import mavlink
from tunnel_sim.sim_fcu_commander import CommanderConfig, OffboardSetpoint, Px4Commander
from tunnel_sim.sim_fcu_control import PositionGains, position_setpoint, thrust_attitude
from tunnel_sim.sim_fcu_dynamics import PointMassModel, make_dynamics

ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
SET_MODE = mavlink.MAV_CMD_DO_SET_MODE
CUSTOM = float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
LEVEL = np.array([0.0, 0.0, 0.0, 1.0])


@dataclass
class State:
    position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    attitude_xyzw: np.ndarray = field(default_factory=lambda: LEVEL.copy())
    landed: bool = True


def offboard(cmd: Px4Commander, t: float, state: State) -> int:
    return cmd.command(t, SET_MODE, [CUSTOM, px4.MAIN_OFFBOARD, 0, 0, 0, 0, 0], state)


def stream(cmd: Px4Commander, t0: float, t1: float, rate: float = 20.0, thrust: float = 0.5) -> None:
    t = t0
    while t <= t1 + 1e-9:
        cmd.on_setpoint(t, OffboardSetpoint(LEVEL, thrust, 0.0))
        t += 1.0 / rate


def test_offboard_entry_needs_a_second_of_setpoints_above_2_hz():
    cmd, s = Px4Commander(), State()
    assert offboard(cmd, 0.0, s) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert "Offboard denied" in cmd.texts[-1][1]
    stream(cmd, 10.0, 10.8)
    assert offboard(cmd, 10.8, s) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED  # only 0.8 s
    stream(cmd, 10.85, 11.1)
    assert offboard(cmd, 11.1, s) == mavlink.MAV_RESULT_ACCEPTED and cmd.mode_name == "OFFBOARD"
    slow = Px4Commander()
    stream(slow, 0.0, 3.0, rate=1.5)  # below 2 Hz: the stream never counts
    assert offboard(slow, 3.0, s) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED


@pytest.mark.parametrize(("action", "mode"), [("land", "AUTO.LAND"), ("hold", "AUTO.LOITER")])
def test_offboard_loss_after_com_of_loss_t(action, mode):
    cmd = Px4Commander(CommanderConfig(offboard_loss_timeout=1.0, offboard_loss_action=action))
    s = State(position=np.array([0.0, 0.0, 1.0]), landed=False)
    stream(cmd, 0.0, 1.5)
    assert cmd.command(1.5, ARM, [1, 0, 0, 0, 0, 0, 0], s) == mavlink.MAV_RESULT_ACCEPTED
    assert offboard(cmd, 1.5, s) == mavlink.MAV_RESULT_ACCEPTED
    cmd.control(2.4, s)  # 0.9 s after the last setpoint: still offboard
    assert cmd.mode_name == "OFFBOARD" and not cmd.failsafe
    cmd.control(2.6, s)
    assert cmd.mode_name == mode and cmd.failsafe
    assert any("offboard control lost" in text for _, text in cmd.texts)
    stream(cmd, 2.7, 3.5)  # setpoints come back: PX4 does not return to offboard by itself
    cmd.control(3.5, s)
    assert cmd.mode_name == mode


def test_arming_rules():
    cmd, s = Px4Commander(CommanderConfig(vision_required=True)), State()
    assert cmd.command(0.0, ARM, [1, 0, 0, 0, 0, 0, 0], s) == mavlink.MAV_RESULT_DENIED
    assert cmd.texts[-1][1] == "Arming denied: no position estimate (vision)"
    cmd.on_vision(0.1)
    assert cmd.command(0.2, ARM, [1, 0, 0, 0, 0, 0, 0], s) == mavlink.MAV_RESULT_ACCEPTED and cmd.armed
    assert np.allclose(cmd.home, s.position)
    s.landed = False
    assert cmd.command(1.0, ARM, [0, 0, 0, 0, 0, 0, 0], s) == mavlink.MAV_RESULT_DENIED  # in the air
    assert cmd.armed and cmd.texts[-1][1] == "Disarming denied: not landed"
    assert cmd.command(1.0, ARM, [0, FORCE_MAGIC, 0, 0, 0, 0, 0], s) == mavlink.MAV_RESULT_ACCEPTED
    assert not cmd.armed


def test_auto_disarm_after_landing_and_preflight():
    cmd = Px4Commander(CommanderConfig(disarm_land_s=2.0, disarm_preflight_s=10.0))
    s = State()
    cmd.command(0.0, ARM, [1, 0, 0, 0, 0, 0, 0], s)
    cmd.control(9.9, s)
    assert cmd.armed
    cmd.control(10.1, s)
    assert not cmd.armed  # COM_DISARM_PRFLT: armed on the ground without taking off
    cmd.command(20.0, ARM, [1, 0, 0, 0, 0, 0, 0], s)
    s.landed = False
    cmd.control(21.0, s)
    s.landed = True
    cmd.control(22.0, s)
    cmd.control(23.9, s)
    assert cmd.armed
    cmd.control(24.1, s)
    assert not cmd.armed  # COM_DISARM_LAND after the touchdown at 22 s


def test_takeoff_and_mode_refusals():
    cmd = Px4Commander(CommanderConfig(takeoff_altitude=1.5, origin_amsl=500.0))
    s = State()
    assert cmd.command(0.0, mavlink.MAV_CMD_NAV_TAKEOFF, [0] * 6 + [math.nan], s) == mavlink.MAV_RESULT_DENIED
    cmd.command(0.0, ARM, [1, 0, 0, 0, 0, 0, 0], s)
    assert cmd.command(0.0, mavlink.MAV_CMD_NAV_TAKEOFF, [0] * 6 + [500.1], s) == mavlink.MAV_RESULT_DENIED
    assert cmd.command(0.0, mavlink.MAV_CMD_NAV_TAKEOFF, [0] * 6 + [502.0], s) == mavlink.MAV_RESULT_ACCEPTED
    assert cmd.mode_name == "AUTO.TAKEOFF"
    s.position = np.array([0.0, 0.0, 1.95])
    s.landed = False
    cmd.control(1.0, s)
    assert cmd.mode_name == "AUTO.LOITER"  # reached 2.0 m (502 m AMSL) within 0.1 m
    assert cmd.command(1.0, SET_MODE, [CUSTOM, px4.MAIN_ACRO, 0, 0, 0, 0, 0], s) == mavlink.MAV_RESULT_DENIED
    assert cmd.command(1.0, SET_MODE, [0.0, 0, 0, 0, 0, 0, 0], s) == mavlink.MAV_RESULT_UNSUPPORTED
    assert cmd.command(1.0, 31000, [0] * 7, s) == mavlink.MAV_RESULT_UNSUPPORTED
    assert cmd.command(1.0, mavlink.MAV_CMD_NAV_LAND, [0] * 7, s) == mavlink.MAV_RESULT_ACCEPTED
    assert cmd.mode_name == "AUTO.LAND"


@pytest.mark.parametrize("kind", ["point_mass", "quadrotor"])
def test_dynamics_hover_and_ground_contact(kind):
    model = make_dynamics(kind, 0.4, [0.0, 0.0, 0.0], 0.3, ground_z=0.0)
    assert model.state.landed
    for _ in range(100):
        model.step(LEVEL, 0.2, 0.004)  # below hover: stays on the ground
    assert model.state.landed and model.state.position[2] == 0.0
    for _ in range(100):
        model.step(LEVEL, 0.6, 0.004)
    assert not model.state.landed and model.state.velocity[2] > 0.5
    z, vz = float(model.state.position[2]), float(model.state.velocity[2])
    for _ in range(250):  # 1 s at exactly the hover thrust: the climb rate holds (no gravity loss) ...
        model.step(LEVEL, 0.4, 0.004)
    assert model.state.velocity[2] == pytest.approx(vz, abs=0.2)  # ... but for the rotor lag (< 0.15 m/s)
    assert model.state.position[2] > z


def test_position_controller_takes_off_holds_and_lands_a_point_mass():
    model = PointMassModel(0.5, [1.0, 2.0, 0.0], yaw=0.5, ground_z=0.0)
    target = np.array([1.0, 2.0, 1.5])
    for _ in range(int(6.0 / 0.004)):
        q, u = position_setpoint(model.state, target, 0.5, 0.5, climb_speed=1.0, descent_speed=0.7)
        model.step(q, u, 0.004)
    assert np.allclose(model.state.position, target, atol=0.05)
    for _ in range(int(4.0 / 0.004)):
        q, u = position_setpoint(model.state, target, 0.5, 0.5, 1.0, 0.7, vertical_speed=-0.7)
        model.step(q, u, 0.004)
    assert model.state.landed


def test_thrust_attitude_tilt_limit():
    gains = PositionGains(max_tilt=math.radians(30))
    q, u = thrust_attitude(np.array([50.0, 0.0, 0.0]), 0.0, 0.5, gains)
    z_b = quat_to_matrix(q)[:, 2]
    assert math.degrees(math.acos(z_b[2])) == pytest.approx(30.0, abs=1e-6)
    assert z_b[0] > 0  # tilted toward +x to accelerate there
    assert u <= gains.max_thrust
