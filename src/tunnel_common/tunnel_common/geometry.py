"""Vectors and rotations shared by every TunnelNav package.

Quaternions are ROS order ``[x, y, z, w]``; rotation matrices map child-frame vectors to the
parent frame (``v_parent = R @ v_child``). Euler angles are roll-pitch-yaw about the fixed
x, y, z axes (``R = Rz(yaw) Ry(pitch) Rx(roll)``), as in REP-103.
"""

from __future__ import annotations

import math

import numpy as np

from tunnel_common.errors import InputError

ArrayLike = np.ndarray | list[float] | tuple[float, ...]


def unit(v: ArrayLike) -> np.ndarray:
    """``v / ||v||``; raises ValueError for a zero (or non-finite) vector."""
    v = np.asarray(v, dtype=float)
    flat = v.ravel()
    n = math.sqrt(float(flat.dot(flat)))  # numpy.linalg.norm's own sum, without its ~3 us a call
    if not math.isfinite(n) or n < 1e-12:
        raise ValueError(f"cannot normalise vector {v.tolist()}")
    return v / n


def cross(a: ArrayLike, b: ArrayLike) -> np.ndarray:
    """a x b of two 3-vectors (numpy.cross's axis handling costs ~20 us a call, ten times this)."""
    a0, a1, a2 = float(a[0]), float(a[1]), float(a[2])
    b0, b1, b2 = float(b[0]), float(b[1]), float(b[2])
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


#: A line steeper than this (|unit direction . z|) takes its first axis across from x, not from z.
STEEP = 0.95


def axes_across(direction: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Two unit axes across the line along ``direction``, (e1, e2) with e1 x e2 along it: e1 level
    (direction x z), or direction x x when the line is steeper than :data:`STEEP`. The sections'
    angles, the junction tests and the path search all measure around a line this way."""
    d = unit(direction)
    e1 = unit(cross(d, (0.0, 0.0, 1.0) if abs(float(d[2])) < STEEP else (1.0, 0.0, 0.0)))
    return e1, cross(d, e1)


def angle_between(a: ArrayLike, b: ArrayLike) -> float:
    """Angle in radians between two non-zero vectors, robust near 0 and pi."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    return math.atan2(float(np.linalg.norm(cross(a, b))), float(np.dot(a, b)))


def rotate_toward(a: ArrayLike, b: ArrayLike, angle: float) -> np.ndarray:
    """Unit vector obtained by rotating ``a`` by ``angle`` toward ``b`` in the plane of a and b.

    A negative angle rotates away from b. If b is parallel to a there is no plane: a is returned.
    """
    a = unit(a)
    b = np.asarray(b, dtype=float)
    perp = b - np.dot(b, a) * a
    n = float(np.linalg.norm(perp))
    if n < 1e-12:
        return a
    return math.cos(angle) * a + math.sin(angle) * (perp / n)


def distance_to_line(p: ArrayLike, a: ArrayLike, b: ArrayLike) -> tuple[float, np.ndarray]:
    """Distance from point p to the infinite line through a and b, and the foot of the
    perpendicular on that line."""
    p = np.asarray(p, dtype=float)
    a = np.asarray(a, dtype=float)
    d = unit(np.asarray(b, dtype=float) - a)
    foot = a + np.dot(p - a, d) * d
    return float(np.linalg.norm(p - foot)), foot


def quat_to_matrix(q: ArrayLike) -> np.ndarray:
    """Rotation matrix of a unit quaternion ``[x, y, z, w]`` (normalised first)."""
    x, y, z, w = unit(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternion ``[x, y, z, w]`` with w >= 0 of a rotation matrix (Shepperd's method)."""
    R = np.asarray(R, dtype=float)
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = [(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s, (R[2, 1] - R[1, 2]) / s]
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s, (R[0, 2] - R[2, 0]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s, (R[1, 0] - R[0, 1]) / s]
    q = unit(q)
    return -q if q[3] < 0 else q


def quat_from_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Quaternion ``[x, y, z, w]`` of ``Rz(yaw) Ry(pitch) Rx(roll)``."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array(
        [
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy,
        ]
    )


def rpy_from_quat(q: ArrayLike) -> tuple[float, float, float]:
    """Roll, pitch, yaw (radians) of a quaternion ``[x, y, z, w]``."""
    x, y, z, w = unit(q)
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def quat_multiply(a: ArrayLike, b: ArrayLike) -> np.ndarray:
    """Hamilton product ``a * b`` (apply b, then a) of ``[x, y, z, w]`` quaternions."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    )


def quat_conjugate(q: ArrayLike) -> np.ndarray:
    """Inverse rotation of a unit quaternion."""
    x, y, z, w = q
    return np.array([-x, -y, -z, w])


def yaw_from_quat(q: ArrayLike) -> float:
    """Heading (rotation about z) of a quaternion, radians."""
    return rpy_from_quat(q)[2]


def quat_from_yaw(yaw: float) -> np.ndarray:
    """Quaternion of a pure rotation about z."""
    return np.array([0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)])


def wrap_angle(a: float) -> float:
    """Angle wrapped to [-pi, pi)."""
    return (a + math.pi) % (2 * math.pi) - math.pi


def transform_points(points: np.ndarray, R: np.ndarray, t: ArrayLike) -> np.ndarray:
    """``points @ R.T + t`` for an (N, 3) array: child-frame points into the parent frame."""
    return points @ np.asarray(R, dtype=points.dtype).T + np.asarray(t, dtype=points.dtype)


def rotation_from_spec(spec: ArrayLike, what: str = "rotation") -> np.ndarray:
    """Rotation matrix from a user-given rotation: 4 numbers = quaternion xyzw (must be unit
    within 1e-3), 3 numbers = roll, pitch, yaw in radians. Raises InputError otherwise."""
    values = [float(x) for x in spec]
    if not all(math.isfinite(x) for x in values):
        raise InputError(f"{what} {values} contains a non-finite number")
    if len(values) == 4:
        n = math.sqrt(sum(x * x for x in values))
        if abs(n - 1.0) > 1e-3:
            raise InputError(f"{what} quaternion {values} is not unit length (norm {n:.4f})")
        return quat_to_matrix(values)
    if len(values) == 3:
        return quat_to_matrix(quat_from_rpy(*values))
    raise InputError(f"{what} must be a quaternion [x, y, z, w] or roll-pitch-yaw [r, p, y], got {values}")
