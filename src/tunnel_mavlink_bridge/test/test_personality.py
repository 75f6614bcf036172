"""What both autopilot personalities share (personality.AutopilotPersonality) and where they differ:
the shared commands are the same bytes on the wire, both decode HEARTBEAT alike, set_mode round-trips
through each autopilot's mode encoding, unknown mode names raise one error family."""

from __future__ import annotations

import math

import pytest

from tunnel_common.errors import InputError
from tunnel_mavlink_bridge import ardupilot, px4
from tunnel_mavlink_bridge.ardupilot import ArduPilotPersonality
from tunnel_mavlink_bridge.bridge import AUTOPILOT_IDS, PERSONALITIES
from tunnel_mavlink_bridge.personality import AutopilotPersonality, CommandSpec, UnknownModeError
from tunnel_mavlink_bridge.px4 import Px4Personality
from tunnel_mavlink_bridge.wire import mavlink

M = mavlink
CUSTOM = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
BOTH = [Px4Personality(), ArduPilotPersonality()]
#: each autopilot's mode names, and how DO_SET_MODE's params become HEARTBEAT.custom_mode
MODE_NAMES = {"px4": list(px4.MODES), "ardupilot": list(ardupilot.MODE_NUMBERS)}
CUSTOM_MODE_OF = {"px4": lambda p: px4.custom_mode(int(p[1]), int(p[2])), "ardupilot": lambda p: int(p[1])}


class _Heartbeat:
    def __init__(self, base_mode: int, custom_mode: int):
        self.base_mode, self.custom_mode = base_mode, custom_mode


def wire(spec: CommandSpec) -> bytes:
    """The COMMAND_LONG the command client would send first (params padded to 7, confirmation 0)."""
    params = [float(x) for x in spec.params] + [0.0] * (7 - len(spec.params))
    mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
    return M.MAVLink_command_long_message(1, 1, spec.command, 0, *params).pack(mav)


@pytest.mark.parametrize("make", [lambda p: p.arm(), lambda p: p.disarm(), lambda p: p.message_interval(32, 50.0),
                                  lambda p: p.message_interval(147, 0.0), lambda p: p.set_home(-35.0, 149.0, 584.0)],
                         ids=["arm", "disarm", "interval", "interval-off", "home"])
def test_shared_commands_are_the_same_bytes_on_both(make):
    px, ap = (make(p) for p in BOTH)
    assert wire(px) == wire(ap) and px.name == ap.name


def test_shared_command_encodings():
    p = BOTH[0]
    assert (p.arm().command, p.arm().params) == (M.MAV_CMD_COMPONENT_ARM_DISARM, (1.0, 0.0))
    assert p.disarm().params == (0.0, 0.0)
    assert p.message_interval(M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 50.0).params == (32.0, 20_000.0)
    assert p.message_interval(32, 0.0).params == (32.0, -1.0) == p.message_interval(32, -3.0).params
    home = p.set_home(-35.0, 149.0, 584.0)
    assert home.command == M.MAV_CMD_DO_SET_HOME and home.params[0] == 0.0 and math.isnan(home.params[3])
    assert home.params[4:] == (-35.0, 149.0, 584.0)


@pytest.mark.parametrize("p", BOTH, ids=lambda p: p.name)
def test_heartbeat_decoding_is_shared(p):
    armed = M.MAV_MODE_FLAG_SAFETY_ARMED
    assert p.mode_of(_Heartbeat(armed, 0)) == "UNKNOWN"  # no custom-mode flag: no mode to decode
    assert p.armed_of(_Heartbeat(CUSTOM | armed, 0)) and not p.armed_of(_Heartbeat(CUSTOM, 0))
    assert AutopilotPersonality.armed_of(_Heartbeat(armed, 0))  # the telemetry decoder's check, no personality
    offboard = p.offboard()
    assert wire(offboard) == wire(p.set_mode(p.offboard_mode_name))
    assert p.mode_of(_Heartbeat(CUSTOM, CUSTOM_MODE_OF[p.name](offboard.params))) == p.offboard_mode_name
    assert p.is_offboard(p.offboard_mode_name) and not p.is_offboard("UNKNOWN")


@pytest.mark.parametrize("p", BOTH, ids=lambda p: p.name)
def test_set_mode_round_trips_through_each_mode_encoding(p):
    for name in MODE_NAMES[p.name]:
        spec = p.set_mode(name)
        assert (spec.command, spec.params[0], spec.name) == (M.MAV_CMD_DO_SET_MODE, float(CUSTOM), f"mode {name}")
        assert p.mode_name_of(CUSTOM_MODE_OF[p.name](spec.params)) == name


#: names neither knows, and the other autopilot's land and attitude modes
OTHERS_MODES = {"px4": ("LAND", "GUIDED_NOGPS"), "ardupilot": ("AUTO.LAND", "OFFBOARD")}
UNKNOWN_NAMES = [(p, name) for p in BOTH for name in ("", "NOT_A_MODE", "guided", *OTHERS_MODES[p.name])]


@pytest.mark.parametrize(("p", "name"), UNKNOWN_NAMES, ids=[f"{p.name}-{n}" for p, n in UNKNOWN_NAMES])
def test_unknown_mode_names_raise_one_error_family(p, name):
    assert name not in MODE_NAMES[p.name]
    with pytest.raises(UnknownModeError) as err:
        p.set_mode(name)
    assert isinstance(err.value, InputError) and isinstance(err.value, KeyError)
    text = str(err.value)
    assert f"mode '{name}'" in text and "\n" not in text and not text.startswith("'")


def test_takeoff_sequences_differ_as_each_autopilot_flies():
    px, ap = BOTH
    (takeoff,) = px.takeoff_sequence(2.0, 500.25)
    assert takeoff.command == M.MAV_CMD_NAV_TAKEOFF and takeoff.params[6] == 502.25  # AMSL
    (default,) = px.takeoff_sequence(2.0, None)
    assert math.isnan(default.params[6])  # no HOME_POSITION yet: PX4's MIS_TAKEOFF_ALT
    guided, climb = ap.takeoff_sequence(2.0, 500.25)
    assert wire(guided) == wire(ap.set_mode("GUIDED"))
    assert climb.command == M.MAV_CMD_NAV_TAKEOFF and climb.params[6] == 2.0  # above home
    assert [s.name for s in ap.takeoff_sequence(2.0, None)] == ["mode GUIDED", "takeoff"]


def test_the_base_is_abstract_and_the_tables_agree():
    with pytest.raises(TypeError):
        AutopilotPersonality()  # type: ignore[abstract]
    for name, cls in PERSONALITIES.items():
        assert issubclass(cls, AutopilotPersonality) and cls.name == name and AUTOPILOT_IDS[cls.autopilot] == name
    px, ap = BOTH
    assert (px.offboard_entry_rule, px.rates_all_or_none, px.needs_origin) == (True, False, False)
    assert (ap.offboard_entry_rule, ap.rates_all_or_none, ap.needs_origin) == (False, True, True)
    assert (px.estimator_message, ap.estimator_message) == (M.MAVLINK_MSG_ID_ESTIMATOR_STATUS,
                                                            M.MAVLINK_MSG_ID_EKF_STATUS_REPORT)
