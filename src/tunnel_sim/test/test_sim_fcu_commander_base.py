"""What the simulated PX4 and ArduCopter commanders share (sim_fcu_commander_base.AutopilotCommander):
arming bookkeeping and the forced disarm, command dispatch, take-off climbs and landed states,
parameters, and a HEARTBEAT that the bridge's personality decodes as the commander's mode."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pytest

from tunnel_mavlink_bridge.bridge import PERSONALITIES
from tunnel_mavlink_bridge.personality import FORCE_MAGIC
from tunnel_mavlink_bridge.wire import mavlink
from tunnel_sim.sim_fcu_commander import (
    COMMANDERS,
    ArduPilotCommander,
    CommanderConfig,
    Px4Commander,
    geodetic,
    local_enu,
    make_commander,
)
from tunnel_sim.sim_fcu_commander_base import AutopilotCommander

M = mavlink
ARM = M.MAV_CMD_COMPONENT_ARM_DISARM
ACCEPTED = M.MAV_RESULT_ACCEPTED
BOTH = ["px4", "ardupilot"]


@dataclass
class State:
    position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    attitude_xyzw: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 0.0, 1.0]))
    landed: bool = True


def ready(autopilot: str, **config: object) -> AutopilotCommander:
    """A commander that may arm: ArduCopter gets its EKF origin first."""
    cmd = make_commander(autopilot, CommanderConfig(**config))
    cmd.on_origin(-35.0, 149.0, 584.0)
    return cmd


def arm(cmd: AutopilotCommander, t: float, state: State, on: bool = True, force: bool = False) -> int:
    return cmd.command(t, ARM, [1.0 if on else 0.0, FORCE_MAGIC if force else 0.0, 0, 0, 0, 0, 0], state)


def take_off(cmd: AutopilotCommander, t: float, state: State, height: float) -> int:
    """Each autopilot's way up: PX4 NAV_TAKEOFF to an AMSL altitude, ArduCopter GUIDED then m above home."""
    if isinstance(cmd, ArduPilotCommander):
        assert cmd.set_mode(t, 4, state) == ACCEPTED  # GUIDED
        return cmd.command(t, M.MAV_CMD_NAV_TAKEOFF, [0] * 6 + [height], state)
    return cmd.command(t, M.MAV_CMD_NAV_TAKEOFF, [0] * 6 + [cmd.config.origin_amsl + height], state)


def test_make_commander_and_the_abstract_base():
    assert isinstance(make_commander("px4", CommanderConfig()), Px4Commander)
    assert isinstance(make_commander("ardupilot", CommanderConfig()), ArduPilotCommander)
    assert set(COMMANDERS) == set(PERSONALITIES)
    with pytest.raises(TypeError):
        AutopilotCommander()  # type: ignore[abstract]


@pytest.mark.parametrize("autopilot", BOTH)
def test_heartbeat_is_what_the_bridge_decodes(autopilot):
    personality = PERSONALITIES[autopilot]()
    boot, landing = make_commander(autopilot, CommanderConfig()), make_commander(autopilot, CommanderConfig())
    assert landing.command(0.0, M.MAV_CMD_NAV_LAND, [0] * 7, State()) == ACCEPTED
    for cmd in (boot, landing):
        assert cmd.autopilot_id == personality.autopilot
        assert personality.mode_name_of(cmd.custom_mode) == cmd.mode_name
    assert boot.mode_name != landing.mode_name


@pytest.mark.parametrize("autopilot", BOTH)
def test_arming_records_home_and_disarming_in_the_air_needs_force(autopilot):
    cmd, s = ready(autopilot), State(position=np.array([1.0, 2.0, 0.0]))
    assert arm(cmd, 0.0, s) == ACCEPTED and cmd.armed and np.allclose(cmd.home, s.position)
    assert cmd.texts[-1] == (M.MAV_SEVERITY_INFO, cmd.armed_text)
    n = len(cmd.texts)
    assert arm(cmd, 0.1, s) == ACCEPTED and len(cmd.texts) == n  # already armed: nothing to say
    s.landed = False
    result, text = cmd.flying_refusal
    assert arm(cmd, 1.0, s, on=False) == result != ACCEPTED and cmd.armed
    assert cmd.texts[-1] == (M.MAV_SEVERITY_CRITICAL, text)
    assert arm(cmd, 1.0, s, on=False, force=True) == ACCEPTED and not cmd.armed
    assert cmd.texts[-1] == (M.MAV_SEVERITY_INFO, cmd.disarmed_text)
    assert arm(cmd, 1.1, s, on=False) == ACCEPTED  # already disarmed


@pytest.mark.parametrize("autopilot", BOTH)
def test_force_arms_past_the_checks(autopilot):
    cmd, s = make_commander(autopilot, CommanderConfig(vision_required=True)), State()  # no vision, no origin
    assert not cmd.estimator_ok(0.0)
    assert arm(cmd, 0.0, s) != ACCEPTED and not cmd.armed and cmd.texts[-1][0] == M.MAV_SEVERITY_CRITICAL
    assert arm(cmd, 0.0, s, force=True) == ACCEPTED and cmd.armed


@pytest.mark.parametrize("autopilot", BOTH)
def test_dispatch_land_and_refusals(autopilot):
    cmd, s = ready(autopilot), State(position=np.array([0.0, 0.0, 3.0]), landed=False)
    assert cmd.command(0.0, M.MAV_CMD_NAV_LAND, [0] * 7, s) == ACCEPTED and cmd.mode == cmd.land_mode
    assert cmd.texts[-1] == (M.MAV_SEVERITY_INFO, f"Mode {cmd.mode_name}")
    assert cmd.landed_state(s) == M.MAV_LANDED_STATE_LANDING
    assert cmd.command(0.0, M.MAV_CMD_DO_SET_MODE, [0.0] * 7, s) == M.MAV_RESULT_UNSUPPORTED  # not a custom mode
    assert cmd.texts[-1][1] == f"only custom ({cmd.stack}) modes are simulated"
    assert cmd.command(0.0, 31000, [0.0] * 7, s) == M.MAV_RESULT_UNSUPPORTED


@pytest.mark.parametrize("autopilot", BOTH)
def test_take_off_climbs_then_holds(autopilot):
    cfg = CommanderConfig(hover_thrust=0.5)
    cmd, s = ready(autopilot, hover_thrust=cfg.hover_thrust), State()
    assert arm(cmd, 0.0, s) == ACCEPTED and take_off(cmd, 0.0, s, 2.0) == ACCEPTED
    _, thrust, _ = cmd.control(0.1, s)
    assert thrust > cfg.hover_thrust  # climbing off the ground
    s.landed, s.position = False, np.array([0.0, 0.0, 1.0])
    assert cmd.landed_state(s) == M.MAV_LANDED_STATE_TAKEOFF
    s.position = np.array([0.0, 0.0, 1.95])  # within 0.1 m of the target: the take-off is over
    cmd.control(0.2, s)
    assert cmd.landed_state(s) == M.MAV_LANDED_STATE_IN_AIR and cmd.armed
    assert cmd.mode_name == ("AUTO.LOITER" if autopilot == "px4" else "GUIDED")
    _, thrust, _ = cmd.control(0.3, s)
    assert thrust == pytest.approx(cfg.hover_thrust, abs=0.1)  # holding where it is


@pytest.mark.parametrize("autopilot", BOTH)
def test_parameters_exist_only_where_the_autopilot_has_them(autopilot):
    cmd = make_commander(autopilot, CommanderConfig(guid_timeout=3.0))
    assert cmd.parameter("NOT_A_PARAM") is None and cmd.set_parameter("NOT_A_PARAM", 1.0) is None
    if autopilot == "px4":
        assert cmd.params == {} and cmd.parameter("GUID_TIMEOUT") is None
        return
    assert cmd.set_parameter("GUID_TIMEOUT", 9.0) == 5.0 == cmd.parameter("GUID_TIMEOUT")  # clamped
    assert cmd.set_parameter("GUID_TIMEOUT", math.nan) is None and cmd.parameter("GUID_TIMEOUT") == 5.0


def test_flat_earth_round_trip():
    origin = (-35.363261, 149.165230, 584.0)
    for enu in ([0.0, 0.0, 0.0], [12.5, -40.0, 3.0], [-300.0, 250.0, -1.5]):
        back = local_enu(origin, geodetic(origin, np.array(enu)))
        assert np.allclose(back, enu, atol=1e-6)
