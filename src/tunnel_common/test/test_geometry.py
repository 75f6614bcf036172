import math

import numpy as np
import pytest

from tunnel_common import geometry as g
from tunnel_common.errors import InputError

rng = np.random.default_rng(7)


def random_quat():
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


def test_quat_matrix_round_trip():
    for _ in range(200):
        q = random_quat()
        R = g.quat_to_matrix(q)
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
        q2 = g.matrix_to_quat(R)
        assert min(np.linalg.norm(q2 - q), np.linalg.norm(q2 + q)) < 1e-9


def test_rpy_round_trip_and_known_attitudes():
    for _ in range(200):
        r, p, y = rng.uniform(-3, 3), rng.uniform(-1.5, 1.5), rng.uniform(-3, 3)
        assert np.allclose(g.rpy_from_quat(g.quat_from_rpy(r, p, y)), (r, p, y), atol=1e-9)
    # yaw 90 deg turns body x (forward) into world y (left in ENU)
    R = g.quat_to_matrix(g.quat_from_yaw(math.pi / 2))
    assert np.allclose(R @ [1, 0, 0], [0, 1, 0])
    # positive pitch (REP-103, about y) puts the nose down: body x goes toward -z
    R = g.quat_to_matrix(g.quat_from_rpy(0, 0.3, 0))
    assert (R @ [1, 0, 0])[2] < 0


def test_multiply_matches_matrices():
    for _ in range(50):
        a, b = random_quat(), random_quat()
        assert np.allclose(g.quat_to_matrix(g.quat_multiply(a, b)), g.quat_to_matrix(a) @ g.quat_to_matrix(b))
        assert np.allclose(g.quat_to_matrix(g.quat_conjugate(a)), g.quat_to_matrix(a).T)


def test_rotate_toward():
    v = g.rotate_toward([1, 0, 0], [1, 1, 0], math.pi / 6)
    assert np.linalg.norm(v) == pytest.approx(1.0)
    assert g.angle_between(v, [1, 0, 0]) == pytest.approx(math.pi / 6)
    assert v[1] > 0
    assert np.allclose(g.rotate_toward([1, 0, 0], [2, 0, 0], 0.5), [1, 0, 0])


def test_distance_to_line():
    d, foot = g.distance_to_line([0, 2, 0], [-1, 0, 0], [3, 0, 0])
    assert d == pytest.approx(2.0) and np.allclose(foot, 0)


def test_rotation_from_spec():
    assert np.allclose(g.rotation_from_spec([0, 0, 0, 1]), np.eye(3))
    assert np.allclose(g.rotation_from_spec([0, 0, math.pi / 2]), g.quat_to_matrix(g.quat_from_yaw(math.pi / 2)))
    with pytest.raises(InputError, match="not unit length"):
        g.rotation_from_spec([0, 0, 0, 2])
    with pytest.raises(InputError, match="quaternion"):
        g.rotation_from_spec([1, 2])
    with pytest.raises(InputError, match="non-finite"):
        g.rotation_from_spec([0, 0, float("nan")])


def test_unit_rejects_zero():
    with pytest.raises(ValueError):
        g.unit([0, 0, 0])


def test_cross_is_numpys():
    rng = np.random.default_rng(5)
    for a, b in rng.normal(size=(20, 2, 3)):
        assert np.allclose(g.cross(a, b), np.cross(a, b))
    assert np.array_equal(g.cross([1, 0, 0], (0, 1, 0)), [0.0, 0.0, 1.0])


@pytest.mark.parametrize("direction", [(1.0, 0.0, 0.0), (0.3, -2.0, 0.5), (0.0, 0.0, 1.0), (0.1, 0.2, -3.0)])
def test_the_axes_across_a_line_are_orthonormal_and_level_unless_it_is_steep(direction):
    e1, e2 = g.axes_across(direction)
    d = np.asarray(direction) / np.linalg.norm(direction)
    np.testing.assert_allclose([e1 @ e1, e2 @ e2, e1 @ e2, e1 @ d, e2 @ d], [1, 1, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(np.cross(e1, e2), d, atol=1e-12)
    if abs(d[2]) < g.STEEP:
        assert abs(e1[2]) < 1e-12  # level
    else:
        assert abs(e1[0]) < 1e-12  # across x
