"""ENU/FLU <-> NED/FRD: property tests over random attitudes and vectors, and known attitudes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tunnel_common.geometry import quat_from_rpy, quat_to_matrix, rpy_from_quat
from tunnel_mavlink_bridge.frames import (
    R_FLU_FRD,
    R_NED_ENU,
    attitude_enu_flu_to_ned_frd,
    attitude_ned_frd_to_enu_flu,
    covariance_urt,
    enu_to_ned,
    flu_to_frd,
    frd_to_flu,
    mavlink_attitude_to_ros,
    ned_to_enu,
    pose_covariance_enu_flu_to_ned_frd,
    ros_attitude_to_mavlink,
    wxyz_to_xyzw,
    xyzw_to_wxyz,
    yaw_enu_to_ned,
    yaw_ned_to_enu,
)

RNG = np.random.default_rng(20220835)
N = 400


def random_quats(n: int = N) -> np.ndarray:
    q = RNG.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def same_rotation(a: np.ndarray, b: np.ndarray, tol: float = 1e-9) -> bool:
    """q and -q are the same rotation."""
    return bool(abs(abs(float(np.dot(a, b))) - 1.0) < tol)


def wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def test_vector_round_trips_and_values():
    v = RNG.normal(size=(N, 3))
    assert np.allclose(ned_to_enu(enu_to_ned(v)), v)
    assert np.allclose(frd_to_flu(flu_to_frd(v)), v)
    assert np.allclose(enu_to_ned(v), v @ R_NED_ENU.T)
    assert np.allclose(flu_to_frd(v), v @ R_FLU_FRD.T)
    assert enu_to_ned([1.0, 2.0, 3.0]).tolist() == [2.0, 1.0, -3.0]  # east, north, up -> north, east, down
    assert flu_to_frd([1.0, 2.0, 3.0]).tolist() == [1.0, -2.0, -3.0]


def test_attitude_round_trip_and_unit_norm():
    q = random_quats()
    there = attitude_enu_flu_to_ned_frd(q)
    back = attitude_ned_frd_to_enu_flu(there)
    assert np.allclose(np.linalg.norm(there, axis=1), 1.0)
    assert np.all(there[:, 3] >= 0.0)
    assert all(same_rotation(a, b) for a, b in zip(q, back, strict=True))
    assert np.allclose(wxyz_to_xyzw(xyzw_to_wxyz(q)), q)
    assert all(same_rotation(a, b) for a, b in zip(q, mavlink_attitude_to_ros(ros_attitude_to_mavlink(q)),
                                                   strict=True))


def test_single_quaternion_fast_path_equals_the_batch_path():
    q = random_quats(200) * RNG.uniform(0.5, 2.0, size=(200, 1))  # not normalised on purpose
    batch = attitude_enu_flu_to_ned_frd(q)
    single = np.array([attitude_enu_flu_to_ned_frd(x) for x in q])
    assert np.allclose(single, batch, atol=1e-12)


def test_attitude_is_the_change_of_both_frames():
    """R_ned_frd = R_NED_ENU R_enu_flu R_FLU_FRD, and a body vector lands on the same world direction."""
    for q in random_quats(100):
        R = quat_to_matrix(q)
        Rn = quat_to_matrix(attitude_enu_flu_to_ned_frd(q))
        assert np.allclose(Rn, R_NED_ENU @ R @ R_FLU_FRD, atol=1e-12)
        v_flu = RNG.normal(size=3)
        assert np.allclose(Rn @ flu_to_frd(v_flu), enu_to_ned(R @ v_flu))


def test_euler_angles_map_as_roll_minus_pitch_and_quarter_turn_minus_yaw():
    for _ in range(N):
        roll, pitch, yaw = RNG.uniform(-math.pi, math.pi), RNG.uniform(-1.4, 1.4), RNG.uniform(-math.pi, math.pi)
        r, p, y = rpy_from_quat(attitude_enu_flu_to_ned_frd(quat_from_rpy(roll, pitch, yaw)))
        assert r == pytest.approx(roll, abs=1e-9)
        assert p == pytest.approx(-pitch, abs=1e-9)
        assert wrap(y - (math.pi / 2 - yaw)) == pytest.approx(0.0, abs=1e-9)
        assert wrap(y - yaw_enu_to_ned(yaw)) == pytest.approx(0.0, abs=1e-9)


def test_level_facing_north_is_the_ned_identity():
    q_north = quat_from_rpy(0.0, 0.0, math.pi / 2)  # yawed 90 deg in ENU = facing north
    assert same_rotation(attitude_enu_flu_to_ned_frd(q_north), np.array([0.0, 0.0, 0.0, 1.0]))
    assert np.allclose(ros_attitude_to_mavlink(q_north), [1.0, 0.0, 0.0, 0.0])  # MAVLink w first


def test_level_facing_east_is_yawed_90_in_ned():
    r, p, y = rpy_from_quat(attitude_enu_flu_to_ned_frd([0.0, 0.0, 0.0, 1.0]))
    assert (r, p) == pytest.approx((0.0, 0.0), abs=1e-12)
    assert y == pytest.approx(math.pi / 2)
    assert yaw_enu_to_ned(0.0) == pytest.approx(math.pi / 2) and yaw_ned_to_enu(math.pi / 2) == pytest.approx(0.0)


def test_nose_up_and_right_wing_down():
    nose_up = quat_from_rpy(0.0, -math.radians(10), 0.0)  # FLU: nose up is negative pitch
    forward = quat_to_matrix(nose_up)[:, 0]
    assert forward[2] > 0  # the nose points up in ENU
    _, p_ned, _ = rpy_from_quat(attitude_enu_flu_to_ned_frd(nose_up))
    assert p_ned == pytest.approx(math.radians(10))  # FRD: nose up is positive pitch
    right_down = quat_from_rpy(math.radians(15), 0.0, 0.0)
    right_wing = quat_to_matrix(right_down) @ np.array([0.0, -1.0, 0.0])  # FLU right = -y
    assert right_wing[2] < 0
    r_ned, _, _ = rpy_from_quat(attitude_enu_flu_to_ned_frd(right_down))
    assert r_ned == pytest.approx(math.radians(15))  # roll keeps its sign


def test_yaw_map_is_an_involution():
    for yaw in RNG.uniform(-math.pi, math.pi, size=50):
        assert wrap(yaw_ned_to_enu(yaw_enu_to_ned(yaw)) - yaw) == pytest.approx(0.0, abs=1e-12)


def test_covariance_layout_and_rotation():
    cov = np.diag([1.0, 4.0, 9.0, 0.1, 0.2, 0.3])  # x (east) 1, y (north) 4, z 9
    ned = pose_covariance_enu_flu_to_ned_frd(cov)
    assert np.allclose(np.diag(ned), [4.0, 1.0, 9.0, 0.1, 0.2, 0.3])  # north first
    urt = covariance_urt(ned)
    assert len(urt) == 21
    assert [urt[i] for i in (0, 6, 11, 15, 18, 20)] == pytest.approx([4.0, 1.0, 9.0, 0.1, 0.2, 0.3])
    full = np.arange(36.0).reshape(6, 6)
    sym = full + full.T
    assert covariance_urt(sym)[:6] == sym[0].tolist() and covariance_urt(sym)[6:11] == sym[1, 1:].tolist()
