"""Quadrotor model (11)-(14): hover, inner-loop response, ground contact."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tunnel_common.geometry import quat_from_rpy, rpy_from_quat
from tunnel_control.quadrotor_model import (
    QUADROTOR_PARAMS,
    QuadrotorModel,
    QuadrotorParams,
    QuadrotorState,
    mass_normalised_thrust,
)


def test_hover_thrust_holds_altitude():
    m = QuadrotorModel(QuadrotorParams(hover_thrust=0.4, thrust_time_constant=0.0), QuadrotorState.at_rest([0, 0, 2]))
    m.step([0, 0, 0, 1], 0.4, 3.0)
    np.testing.assert_allclose(m.state.position, [0, 0, 2], atol=1e-9)
    np.testing.assert_allclose(m.specific_force_body, [0, 0, 9.81], atol=1e-9)
    assert mass_normalised_thrust(0.4, 0.4) == pytest.approx(9.81)


def test_free_fall_without_thrust_matches_12():
    m = QuadrotorModel(QuadrotorParams(thrust_time_constant=0.0), QuadrotorState.at_rest([0, 0, 100]))
    m.step([0, 0, 0, 1], 0.0, 2.0)
    assert m.state.velocity[2] == pytest.approx(-9.81 * 2.0, rel=1e-9)
    assert m.state.position[2] == pytest.approx(100 - 0.5 * 9.81 * 4, abs=0.05)


def test_attitude_step_response_matches_the_documented_loop():
    p = QuadrotorParams()
    m = QuadrotorModel(p, QuadrotorState.at_rest([0, 0, 5]))
    target = 0.2
    rolls = []
    for _ in range(150):
        m.step(quat_from_rpy(target, 0, 0), 0.5, 0.01)
        rolls.append(rpy_from_quat(m.state.attitude_xyzw)[0])
    rolls = np.array(rolls)
    # over-damped second order (poles -9.2, -24 rad/s): no overshoot, 63 % after ~0.15-0.2 s
    assert rolls.max() < target * 1.01
    t63 = (np.argmax(rolls > 0.632 * target) + 1) * 0.01
    assert 0.1 < t63 < 0.3
    assert rolls[-1] == pytest.approx(target, abs=1e-3)
    assert 0.8 < p.attitude_bandwidth_hz < 2.0


def test_yaw_rate_feed_forward_turns_the_vehicle():
    m = QuadrotorModel(QuadrotorParams(), QuadrotorState.at_rest([0, 0, 5]))
    for k in range(200):  # follow a yaw ramp at 0.5 rad/s with its feed-forward
        m.step(quat_from_rpy(0, 0, 0.5 * (k + 1) * 0.01), 0.5, 0.01, yaw_rate_ff=0.5)
    assert m.state.yaw == pytest.approx(1.0, abs=0.02)
    assert m.state.body_rates[2] == pytest.approx(0.5, abs=0.02)


def test_ground_contact_landed_liftoff_touchdown():
    p = QuadrotorParams(ground_z=0.0)
    m = QuadrotorModel(p, QuadrotorState.at_rest([1, 2, 0.0]))
    assert m.landed
    m.step(quat_from_rpy(0.3, 0, 0), 0.3, 1.0)  # tilted, less than hover: stays on the floor, level
    assert m.landed and m.state.position[2] == 0.0
    np.testing.assert_allclose(m.state.position, [1, 2, 0])
    assert abs(rpy_from_quat(m.state.attitude_xyzw)[0]) < 1e-12
    m.step([0, 0, 0, 1], 0.6, 1.0)  # lifts off
    assert not m.landed and m.state.position[2] > 0.3
    m.step([0, 0, 0, 1], 0.0, 3.0)  # falls back: cannot sink below the floor
    assert m.landed and m.state.position[2] == 0.0 and m.touchdown_speed > 1.0
    np.testing.assert_allclose(m.state.velocity, 0.0)


def test_bad_inputs_do_not_break_the_model():
    m = QuadrotorModel(QuadrotorParams(), QuadrotorState.at_rest([0, 0, 1]))
    m.step([0, 0, 0, 0], float("nan"), 0.1, yaw_rate_ff=float("inf"))
    assert np.all(np.isfinite(m.state.position)) and np.all(np.isfinite(m.state.attitude_xyzw))
    m.step([0, 0, 0, 1], 5.0, 0.1)  # thrust clipped to max_thrust_physical
    assert m.thrust <= 2 * 9.81 + 1e-9
    assert math.isfinite(m.state.yaw)


def test_params_validation():
    p = QuadrotorParams.from_params({"hover_thrust": "0.45", "inertia": [0.01, 0.01, 0.02]}, ground_z=0.1)
    assert p.hover_thrust == 0.45 and p.ground_z == 0.1 and p.inertia == (0.01, 0.01, 0.02)
    from tunnel_common.errors import ParameterError

    with pytest.raises(ParameterError):
        QUADROTOR_PARAMS.validate({"hover_thrust": 1.5})
