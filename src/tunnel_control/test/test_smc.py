"""Sliding-mode controller (15)-(24), velocity mode (28), thrust mapping."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tunnel_common.errors import ParameterError
from tunnel_common.geometry import quat_to_matrix, yaw_from_quat
from tunnel_control.quadrotor_model import QuadrotorModel, QuadrotorParams, QuadrotorState, normalised_thrust
from tunnel_control.smc import CONTROLLER_PARAMS, Reference, SlidingModeController, desired_rotation


@pytest.mark.parametrize("seed", range(8))
def test_attitude_and_thrust_round_trip_a_cmd(seed):
    """(20)-(24): with R = R_des, T R e3 reproduces a_cmd and x_B,des lies in the plane of x_C and z."""
    rng = np.random.default_rng(seed)
    ctl = SlidingModeController({"max_tilt": 1.2})
    a_cmd = np.array([*rng.normal(0, 2.0, 2), 9.81 + rng.normal(0, 1.5)])
    yaw = float(rng.uniform(-math.pi, math.pi))
    R_des = desired_rotation(a_cmd, yaw)
    np.testing.assert_allclose(R_des.T @ R_des, np.eye(3), atol=1e-12)
    assert np.linalg.det(R_des) == pytest.approx(1.0)
    out = ctl.attitude_thrust(a_cmd, yaw, _quat(R_des))
    R = quat_to_matrix(out.attitude_xyzw)
    np.testing.assert_allclose(out.thrust * R[:, 2], a_cmd, atol=1e-9)  # (23) with R = R_des
    x_c = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    assert abs(np.dot(R[:, 1], x_c)) < 1e-9  # y_B,des is orthogonal to x_C (21)
    assert np.dot(R[:, 0], x_c) > 0
    assert out.thrust_normalised == pytest.approx(min(0.5 * np.linalg.norm(a_cmd) / 9.81, 0.75))


def _quat(R):
    from tunnel_common.geometry import matrix_to_quat

    return matrix_to_quat(R)


def test_hover_reference_gives_hover_thrust_and_level_attitude():
    ctl = SlidingModeController({"hover_thrust": 0.42})
    out = ctl.track(Reference.still([1, 2, 3], 0.7), [1, 2, 3], np.zeros(3), [0, 0, 0, 1])
    assert out.thrust_normalised == pytest.approx(0.42)
    assert yaw_from_quat(out.attitude_xyzw) == pytest.approx(0.7)
    np.testing.assert_allclose(quat_to_matrix(out.attitude_xyzw)[:, 2], [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(out.sigma, 0.0)


def test_thrust_mapping_and_cap():
    assert normalised_thrust(9.81, 0.5) == pytest.approx(0.5)
    assert normalised_thrust(2 * 9.81, 0.3) == pytest.approx(0.6)
    ctl = SlidingModeController()
    out = ctl.attitude_thrust(np.array([0, 0, 30.0]), 0.0, [0, 0, 0, 1])
    assert out.thrust_normalised == 0.75 and out.saturated
    assert out.thrust == pytest.approx(30.0)


def test_tilt_and_vertical_guards():
    ctl = SlidingModeController({"max_tilt": 0.3})
    a, changed = ctl.guard(np.array([20.0, 0.0, 9.81]))
    assert changed and math.atan2(a[0], a[2]) == pytest.approx(0.3)
    a, changed = ctl.guard(np.array([0.0, 0.0, -5.0]))
    assert changed and a[2] == pytest.approx(ctl.p["min_vertical_accel"])


def test_sliding_dynamics_19_with_an_ideal_thrust():
    """Feeding a_cmd straight into (12) gives d sigma/dt = -K2 tanh(mu sigma) (19)."""
    ctl = SlidingModeController({"max_tilt": 1.5, "min_vertical_accel": 0.01})
    g = 9.81
    ref_fn = lambda t: Reference(np.array([np.sin(t), np.cos(t), 0.2 * t]),  # noqa: E731
                                 np.array([np.cos(t), -np.sin(t), 0.2]), np.array([-np.sin(t), -np.cos(t), 0.0]), 0.0)
    c, V = np.array([0.5, -0.3, 0.4]), np.array([0.2, 0.1, -0.3])
    dt = 1e-4
    for k in range(3000):
        t = k * dt
        a_cmd, sigma = ctl.command_acceleration(ref_fn(t), c, V)
        c, V = c + V * dt, V + (a_cmd - g * np.array([0, 0, 1.0])) * dt
        sigma_next = ctl.sliding_variable(ref_fn(t + dt), c, V)
        np.testing.assert_allclose((sigma_next - sigma) / dt, -ctl.K2 * np.tanh(ctl.mu * sigma), atol=2e-3)


@pytest.mark.parametrize("seed", range(4))
def test_smc_drives_the_model_from_random_errors_to_the_reference(seed):
    rng = np.random.default_rng(seed)
    ctl = SlidingModeController()
    model = QuadrotorModel(QuadrotorParams(), QuadrotorState(
        position=rng.normal(0, 0.8, 3), velocity=rng.normal(0, 0.5, 3),
        attitude_xyzw=np.array([*rng.normal(0, 0.1, 3), 1.0]), body_rates=rng.normal(0, 0.3, 3)))
    ref_fn = lambda t: Reference(np.array([0.4 * t, 0.3 * np.sin(0.5 * t), 1.0]),  # noqa: E731
                                 np.array([0.4, 0.15 * np.cos(0.5 * t), 0.0]),
                                 np.array([0.0, -0.075 * np.sin(0.5 * t), 0.0]), 0.3, 0.0)
    sigmas = []
    dt = 0.01
    for k in range(1500):
        t = k * dt
        s = model.state
        out = ctl.track(ref_fn(t), s.position, s.velocity, s.attitude_xyzw)
        sigmas.append(np.linalg.norm(out.sigma))
        model.step(out.attitude_xyzw, out.thrust_normalised, dt, out.yaw_rate_ff)
    final = ref_fn(15.0)
    assert sigmas[-1] < 0.02 < sigmas[0]
    assert np.linalg.norm(model.state.position - final.position) < 0.05
    assert np.linalg.norm(model.state.velocity - final.velocity) < 0.05
    assert abs(model.state.yaw - 0.3) < 0.02


def test_velocity_mode_28_converges_to_the_command():
    ctl = SlidingModeController()
    model = QuadrotorModel(QuadrotorParams(), QuadrotorState.at_rest([0, 0, 1]))
    V_cmd = np.array([0.4, -0.2, 0.1])
    for _ in range(800):
        s = model.state
        out = ctl.track_velocity(V_cmd, s.velocity, s.attitude_xyzw, 0.0)
        model.step(out.attitude_xyzw, out.thrust_normalised, 0.01)
    np.testing.assert_allclose(model.state.velocity, V_cmd, atol=0.02)


def test_bad_gains_are_rejected():
    with pytest.raises(ParameterError, match="k1"):
        CONTROLLER_PARAMS.validate({"k1": [1.0, -1.0, 1.0]})
    with pytest.raises(ParameterError, match="max_thrust"):
        CONTROLLER_PARAMS.validate({"max_thrust": 0.4})
