"""The simulated FCU's own position controller, flying its AUTO modes (take off, hold, land).

A PX4-like cascade (mc_pos_control in miniature): position error -> velocity setpoint (P, clipped
to the horizontal speed, climb speed and descent speed limits) -> acceleration (P on velocity) ->
thrust vector ``a + g e3`` with the tilt limited -> attitude whose body z is along the thrust and
whose heading is the held yaw, and normalised thrust ``hover_thrust |f| / g`` (capped at
``max_thrust``). Everything is in map ENU / base_link FLU.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from tunnel_common.geometry import matrix_to_quat

G = 9.81


@dataclass(frozen=True)
class PositionGains:
    position_p: float = 1.2  # 1/s (PX4 MPC_XY_P / MPC_Z_P ~ 0.95-1)
    velocity_p: float = 3.0  # 1/s
    max_horizontal_speed: float = 1.0  # m/s
    max_tilt: float = math.radians(30.0)
    max_thrust: float = 0.9


def thrust_attitude(acc_enu: np.ndarray, yaw: float, hover_thrust: float, gains: PositionGains,
                    g: float = G) -> tuple[np.ndarray, float]:
    """(attitude [x, y, z, w], normalised thrust) that produces the acceleration ``acc_enu``
    at heading ``yaw``, tilt-limited."""
    f = np.asarray(acc_enu, dtype=float) + np.array([0.0, 0.0, g])
    f[2] = max(f[2], 0.2 * g)
    horizontal = math.hypot(f[0], f[1])
    limit = f[2] * math.tan(gains.max_tilt)
    if horizontal > limit:
        f[:2] *= limit / horizontal
    z_b = f / np.linalg.norm(f)
    x_c = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    y_b = np.cross(z_b, x_c)
    y_b /= np.linalg.norm(y_b)
    x_b = np.cross(y_b, z_b)
    q = matrix_to_quat(np.column_stack([x_b, y_b, z_b]))
    thrust = min(hover_thrust * float(np.linalg.norm(f)) / g, gains.max_thrust)
    return q, thrust


def position_setpoint(state: Any, target: np.ndarray, yaw: float, hover_thrust: float, climb_speed: float,
                      descent_speed: float, gains: PositionGains = PositionGains(),
                      vertical_speed: float | None = None) -> tuple[np.ndarray, float]:
    """Attitude and thrust flying toward ``target`` (ENU). ``vertical_speed`` (m/s, negative down)
    replaces the vertical position loop (the constant descent of AUTO.LAND)."""
    p = np.asarray(state.position, dtype=float)
    v = np.asarray(state.velocity, dtype=float)
    v_sp = gains.position_p * (np.asarray(target, dtype=float) - p)
    h = math.hypot(v_sp[0], v_sp[1])
    if h > gains.max_horizontal_speed:
        v_sp[:2] *= gains.max_horizontal_speed / h
    v_sp[2] = min(max(v_sp[2], -descent_speed), climb_speed) if vertical_speed is None else vertical_speed
    acc = gains.velocity_p * (v_sp - v)
    return thrust_attitude(acc, yaw, hover_thrust, gains)
