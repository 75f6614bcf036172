"""sim_truth: a SITL's ground truth (PX4 SIH HIL_STATE_QUATERNION, ArduPilot SIM_STATE) as a local ENU pose."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tunnel_mavlink_bridge.frames import mavlink_attitude_to_ros
from tunnel_mavlink_bridge.sim_truth import SimTruthDecoder, geodetic_to_local_enu
from tunnel_mavlink_bridge.wire import mavlink

# nose 30 deg east of north, 5 deg right roll: FRD in NED [w, x, y, z]
Q_NED = np.array([math.cos(0.2618), 0.0, 0.0, math.sin(0.2618)])
Q_NED = Q_NED / np.linalg.norm(Q_NED)


def hil_state(lat: float, lon: float, alt: float, v_ned=(0.0, 0.0, 0.0)):
    return mavlink.MAVLink_hil_state_quaternion_message(
        0, list(Q_NED), 0, 0, 0, round(lat * 1e7), round(lon * 1e7), round(alt * 1e3),
        *(round(v * 100) for v in v_ned), 0, 0, 0, 0, 0)


def sim_state(lat: float, lon: float, alt: float, v_ned=(0.0, 0.0, 0.0)):
    # as ArduPilot SITL sends it: the float lat/lon in degE7 too (against the spec), the int fields exact
    return mavlink.MAVLink_sim_state_message(*Q_NED, 0, 0, 0, 0, 0, 0, 0, 0, 0, lat * 1e7, lon * 1e7, alt, 0, 0,
                                             *v_ned, round(lat * 1e7), round(lon * 1e7))


def test_the_local_plane_has_the_wgs84_degree_lengths():
    # one degree of latitude: 110.574 km at the equator, 111.132 km at 45 deg; of longitude 111.320 km at 0
    assert geodetic_to_local_enu(1e-3, 0, 0, (0, 0, 0))[1] == pytest.approx(110.574, abs=0.002)
    assert geodetic_to_local_enu(45.001, 0, 0, (45, 0, 0))[1] == pytest.approx(111.132, abs=0.002)
    assert geodetic_to_local_enu(0, 1e-3, 0, (0, 0, 0))[0] == pytest.approx(111.320, abs=0.002)
    assert geodetic_to_local_enu(0, 0, 512.5, (0, 0, 500))[2] == pytest.approx(12.5)


@pytest.mark.parametrize("make", [hil_state, sim_state])
def test_the_truth_is_metres_from_the_first_fix_in_enu(make):
    decoder = SimTruthDecoder()
    first = decoder.handle(make(-35.363261, 149.165230, 584.0, (1.0, -2.0, 0.5)))
    np.testing.assert_allclose(first.position, 0.0, atol=1e-9)
    np.testing.assert_allclose(first.velocity, [-2.0, 1.0, -0.5], atol=0.01)  # NED -> ENU
    np.testing.assert_allclose(first.attitude, mavlink_attitude_to_ros(Q_NED), atol=1e-6)
    # 10 m north, 5 m east, 2 m up (degE7 quantisation: ~1 cm)
    north, east = 10.0 / 110_935.0, 5.0 / (111_319.5 * math.cos(math.radians(-35.363261)))
    later = decoder.handle(make(-35.363261 + north, 149.165230 + east, 586.0))
    np.testing.assert_allclose(later.position, [5.0, 10.0, 2.0], atol=0.03)
    assert decoder.received == 2


def test_no_fix_and_bad_values_are_no_truth():
    decoder = SimTruthDecoder()
    assert decoder.handle(hil_state(0.0, 0.0, 0.0)) is None  # SIH before its first position
    bad = sim_state(-35.0, 149.0, 584.0)
    bad.q1 = float("nan")
    assert decoder.handle(bad) is None
    assert decoder.handle(mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 0, 3)) is None
    assert decoder.origin is None and decoder.received == 0
